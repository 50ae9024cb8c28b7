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

ROOT = Path(__file__).resolve().parents[2]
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


# ------------------------------------------------------------------ presets and reports
_TRAIN_PROBE = r"""
import json, sys
from mjrescue.train.cli import main

rc = main(["train", "evacuation-ppo", "--timesteps", "32", "--n-copies", "1",
           "--hp", "n_steps=8", "--hp", "batch_size=16", "--eval-episodes", "1",
           "--set", "max_steps=5", "--no-progress", "--out", sys.argv[1]])
mods = sorted(m for m in sys.modules if m.startswith("mjrescue.train."))
from mjrescue.train import registry

# every study's preset resolves by name, wherever its study registers it
exp1 = registry.get_preset("formation-exp1").env_id
print(json.dumps({"rc": rc, "modules": mods, "exp1": exp1}))
"""


def test_train_command_imports_no_report(tmp_path):
    """``mjrescue train`` (a whole run: preset, trainer, the task's evaluator, the run
    folder) imports presets only, no module of ``mjrescue.train.reports``; in a fresh
    interpreter, as the tests import reports into this one."""
    import json
    import os
    import subprocess
    import sys

    out = tmp_path / "run"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run([sys.executable, "-c", _TRAIN_PROBE, str(out)], capture_output=True,
                          text=True, timeout=300, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["rc"] == 0
    mods = res["modules"]
    assert "mjrescue.train.presets.evacuation" in mods and "mjrescue.train.trainer" in mods
    reports = [m for m in mods if m == "mjrescue.train.reports"
               or m.startswith("mjrescue.train.reports.")]
    assert not reports, f"mjrescue train imported reports: {reports}"
    assert res["exp1"] == "pz:formation_v1"
    # the study's evaluator (registered by its presets module) ran the evaluations
    metrics = json.loads((out / "metrics.json").read_text())
    assert "eval_all_evacuated_share" in metrics and "eval_evacuated_fraction" in metrics


def test_a_module_in_the_presets_or_reports_package_is_found(tmp_path, monkeypatch):
    """Presets and reports register by being in their package: a module that appears in
    the package's folder is loaded, with no list to edit; a report module is loaded by
    ``load_reports`` only."""
    import sys

    from mjrescue.train import presets, registry, reports

    (tmp_path / "p").mkdir()
    (tmp_path / "r").mkdir()
    (tmp_path / "p" / "layout_probe_study.py").write_text(
        "from mjrescue.train.registry import Preset, register_preset\n"
        "register_preset(Preset(name='layout-probe', description='probe', "
        "env_id='pz:formation_v0'))\n")
    (tmp_path / "r" / "layout_probe_report.py").write_text(
        "from mjrescue.train.registry import register_report\n"
        "@register_report('layout-probe-report', 'probe')\n"
        "def run(out_dir, **kw):\n    return {}\n")
    monkeypatch.setattr(presets, "__path__", [*presets.__path__, str(tmp_path / "p")])
    monkeypatch.setattr(reports, "__path__", [*reports.__path__, str(tmp_path / "r")])
    probe_p = "mjrescue.train.presets.layout_probe_study"
    probe_r = "mjrescue.train.reports.layout_probe_report"
    try:
        assert probe_p in registry.load_presets()
        assert probe_r not in sys.modules
        assert registry.get_preset("layout-probe").env_id == "pz:formation_v0"
        assert probe_r not in sys.modules, "a preset lookup loaded a report"
        assert probe_r in registry.load_reports()
        assert registry.get_report("layout-probe-report").description == "probe"
        # every module of the folders, the real ones too
        found = registry.package_modules(registry.PRESETS_PACKAGE)
        assert {"mjrescue.train.presets.evacuation", "mjrescue.train.presets.smoke"} <= set(found)
        assert {"mjrescue.train.reports.evacuation_table2", "mjrescue.train.reports.toolkit"} \
            <= set(registry.package_modules(registry.REPORTS_PACKAGE))
    finally:
        registry.PRESETS.pop("layout-probe", None)
        registry.REPORTS.pop("layout-probe-report", None)
        sys.modules.pop(probe_p, None)
        sys.modules.pop(probe_r, None)
