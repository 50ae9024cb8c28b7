"""The package's structure: no import circle, and data flows models -> envs -> agents -> train.

The imports are read from the source (``ast``), every ``import`` and ``from ... import``
anywhere in a file (inside functions too: a lazy import is still a dependency), with
relative imports resolved and the package's folder mapping of ``pyproject.toml``
(``mjrescue.envs`` is ``envs/`` and so on) applied. An import of a package counts as
an import of its ``__init__.py``; ``from pkg import name`` counts as an import of the
module ``pkg.name`` where that module exists.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("mjrescue.models", "mjrescue.envs", "mjrescue.agents", "mjrescue.train")


def _modules() -> dict[str, Path]:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    mods: dict[str, Path] = {}
    for pkg in cfg["packages"]:
        top = max((p for p in cfg["package-dir"] if pkg == p or pkg.startswith(p + ".")),
                  key=len)
        folder = ROOT / cfg["package-dir"][top] / Path(*pkg[len(top):].split(".")[1:])
        for f in sorted(folder.glob("*.py")):
            name = pkg if f.stem == "__init__" else f"{pkg}.{f.stem}"
            mods[name] = f
    return mods


def import_graph() -> nx.DiGraph:
    mods = _modules()
    g = nx.DiGraph()
    for name, path in mods.items():
        g.add_node(name)
        pkg = name if path.stem == "__init__" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = pkg.split(".")
                    parts = parts[:len(parts) - node.level + 1]
                    base = ".".join(parts + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                           for a in node.names]
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    g.add_edge(name, t)
    return g


def test_the_package_has_modules_in_every_layer():
    g = import_graph()
    for layer in LAYERS:
        assert any(n.startswith(layer + ".") for n in g), layer
    assert "mjrescue.envs.formation.env" in g and "mjrescue.train.factory" in g


def test_no_import_circle():
    g = import_graph()
    circles = [c for c in nx.simple_cycles(g)]
    assert not circles, "import circles: " + "; ".join(" -> ".join(c + [c[0]])
                                                       for c in circles[:5])


def test_data_flows_one_way():
    """models -> envs -> agents -> train: no module imports a layer above its own."""
    g = import_graph()

    def layer(mod: str) -> int:
        return next((i for i, p in enumerate(LAYERS) if mod == p or mod.startswith(p + ".")),
                    -1)

    upward = [(a, b) for a, b in g.edges if layer(b) > layer(a) >= 0]
    assert not upward, f"imports against the flow: {upward}"


def test_the_checker_sees_a_circle():
    """The graph is real: a circle added by hand is found."""
    g = import_graph()
    g.add_edge("mjrescue.train.factory", "mjrescue.train.cli")
    assert list(nx.simple_cycles(g))


def test_readme_layout_is_the_tree():
    """Every folder the README's Layout tree names exists, and every package folder
    (one with Python files) of models/, envs/, agents/ and train/ is named."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## Layout", 1)[1].split("```", 2)[1]
    named, stack = set(), []
    for line in block.splitlines():
        if not line.strip():
            continue
        depth = (len(line) - len(line.lstrip())) // 2
        name = line.split()[0].rstrip("/")
        stack[depth:] = [name]
        named.add("/".join(stack))
    for folder in named:
        assert (ROOT / folder).is_dir(), f"README Layout names {folder}/, which does not exist"
    for top in ("models", "envs", "agents", "train"):
        for d in (ROOT / top).rglob("*"):
            if d.is_dir() and any(d.glob("*.py")) and "__pycache__" not in d.parts:
                rel = d.relative_to(ROOT).as_posix()
                assert rel in named, f"README Layout does not name {rel}/"


@pytest.mark.slow
def test_readme_python_api_runs(tmp_path, monkeypatch):
    """The README's Python API block runs as written."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## Python API", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)
    exec(compile(block, "README.md:Python API", "exec"), {})
