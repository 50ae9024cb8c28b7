"""The README's code runs as written, and so does every script in ``examples/``.

README.md is read in document order, in one fresh working folder: every ```python
block runs in a namespace of its own, and every ```bash block made only of
``mjrescue ...`` lines runs those commands first (they make the files a later Python
block reads, e.g. the run folder that "Load a finished run" opens). A bash block with
any other line is left out only when it is a recipe of ``make`` targets (the set-up),
or a block with no language (the layout tree): any other block fails the test, so that
a new block is not skipped unnoticed.

The examples run with ``--fast`` where they take it (each example's docstring says what
the flag shrinks), else as they are.
"""

from __future__ import annotations

import re
import runpy
import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))

_FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)


def code_blocks(text: str) -> list[tuple[str, int, str]]:
    """``(language, first line number, code)`` of every fenced block, in order."""
    out = []
    for m in _FENCE.finditer(text):
        line = text.count("\n", 0, m.start(2)) + 1
        out.append((m.group(1), line, m.group(2)))
    return out


def mjrescue_commands(code: str) -> list[list[str]] | None:
    """The argument lists of a bash block made only of ``mjrescue ...`` lines (comments
    and blank lines aside); None for any other block."""
    cmds = []
    for line in code.splitlines():
        words = shlex.split(line, comments=True)
        if not words:
            continue
        if words[0] != "mjrescue":
            return None
        cmds.append(words[1:])
    return cmds or None


def test_the_block_reader_sees_fences_and_commands():
    text = "a\n```python\nx = 1\n```\n```bash\nmjrescue list  # all\n```\n```bash\nmake demo\n```\n"
    blocks = code_blocks(text)
    assert [(b[0], b[1]) for b in blocks] == [("python", 3), ("bash", 6), ("bash", 9)]
    assert mjrescue_commands(blocks[1][2]) == [["list"]]
    assert mjrescue_commands(blocks[2][2]) is None


@pytest.mark.slow
def test_every_readme_block_runs_as_written(tmp_path, monkeypatch, capsys):
    from mjrescue.train.cli import main

    monkeypatch.chdir(tmp_path)
    ran, left = [], []
    for lang, line, code in code_blocks(README.read_text()):
        where = f"README.md:{line}"
        if lang == "python":
            exec(compile(code, where, "exec"), {"__name__": "__readme__"})
            ran.append(where)
        elif lang == "bash" and (cmds := mjrescue_commands(code)) is not None:
            for args in cmds:
                assert main(args) == 0, f"{where}: mjrescue {' '.join(args)} failed"
            ran.append(where)
        else:
            left.append((where, lang, code))
    # what is left out is a tree (no language) or a recipe of make targets
    for where, lang, code in left:
        assert lang == "" or (lang == "bash" and any(
            w.startswith("make ") for w in code.splitlines())), (
            f"{where}: a ```{lang} block this test does not run; make it a Python block or "
            "a bash block of mjrescue commands")
    assert len(ran) >= 6, ran


@pytest.mark.slow
@pytest.mark.parametrize("script", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_every_example_runs(script, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    fast = ["--fast"] if '"--fast"' in script.read_text() else []
    monkeypatch.setattr(sys, "argv", [str(script), *fast])
    runpy.run_path(str(script), run_name="__main__")


def test_there_are_examples_of_the_common_tasks():
    names = {p.stem for p in EXAMPLES}
    assert {"train_evaluate_sb3", "custom_reward", "pettingzoo_aec_loop",
            "dm_control_viewer", "export_trajectories"} <= names, names
