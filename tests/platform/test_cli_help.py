"""The CLI speaks for itself: a description for every command, defaults shown, choices
listed, "did you mean", ``python -m mjrescue``, and a snapshot of the whole help.

The snapshot (``tests/data/cli_help.txt``) changes only when the CLI does: after an
intended change, rewrite it with ``MJRESCUE_UPDATE_SNAPSHOT=1 pytest tests/platform/test_cli_help.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mjrescue.train.cli import build_parser, main

SNAPSHOT = Path(__file__).parents[1] / "data" / "cli_help.txt"


def _help_text(monkeypatch) -> str:
    monkeypatch.setenv("COLUMNS", "100")
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    parts = [parser.format_help()]
    for name, p in sub.choices.items():
        parts.append(f"==== mjrescue {name} --help\n{p.format_help()}")
    return "\n".join(parts)


def test_every_command_has_a_description_and_an_example(monkeypatch):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert {"list", "train", "evaluate", "reproduce", "video", "sweep", "bench", "demo",
            "export-trajectories"} <= set(sub.choices)
    for name, p in sub.choices.items():
        assert p.description and len(p.description) > 20, name
        assert p.epilog and "example: mjrescue" in p.epilog, name


def test_defaults_and_choices_are_shown(monkeypatch):
    text = _help_text(monkeypatch)
    assert "--eval-episodes EVAL_EPISODES\n                        episodes per evaluation " \
           "(default: 5)" in text
    assert "formation, batched, vmas" in text  # bench's sections named
    assert "{local,ray}" in text


def test_help_snapshot(monkeypatch):
    text = _help_text(monkeypatch)
    if os.environ.get("MJRESCUE_UPDATE_SNAPSHOT"):
        SNAPSHOT.write_text(text)
    assert text == SNAPSHOT.read_text(), (
        "the CLI help changed; if intended, rewrite tests/data/cli_help.txt with "
        "MJRESCUE_UPDATE_SNAPSHOT=1")


def test_did_you_mean(capsys):
    assert main(["train", "formation-exp22"]) == 2
    assert "did you mean 'formation-exp2'?" in capsys.readouterr().err
    assert main(["reproduce", "evacuation-tabel-2", "--quick"]) == 2
    assert "did you mean 'evacuation-table-2'?" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["bench", "--sections", "nope"])  # argparse lists the choices


def test_python_dash_m_mjrescue():
    out = subprocess.run([sys.executable, "-m", "mjrescue", "--help"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and "export-trajectories" in out.stdout


def test_export_trajectories_pedpy_reads_them(tmp_path):
    import pedpy

    from mjrescue.train.evaluation import export_trajectories

    paths = export_trajectories("evacuation-ppo", tmp_path, controller="evac_guide",
                                episodes=2, seed=3, env_overrides={"max_steps": 30})
    assert [p.name for p in paths] == ["episode_3.sqlite", "episode_4.sqlite"]
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=paths[0])
    area = pedpy.load_walkable_area_from_jupedsim_sqlite(trajectory_file=paths[0])
    assert len(traj.data) > 0 and area.polygon.area > 0
    form = export_trajectories("formation-smoke", tmp_path / "f", controller="bb",
                               env_overrides={"max_steps": 10})
    t = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=form[0])
    assert sorted(t.data["id"].unique()) == [0, 1, 2] and t.data["frame"].max() == 10
    with pytest.raises(ValueError, match="not a physical task"):
        export_trajectories("rescue-ppo", tmp_path / "r", controller="random")
    last = t.data[t.data["frame"] == 10]
    assert last["x"].between(0, 10).all() and last["y"].between(0, 10).all()  # not parked
