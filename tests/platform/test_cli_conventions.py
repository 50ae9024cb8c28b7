"""The command-line habits people expect: no abbreviated options, a default output the
first line names and a rerun does not trip over, controllers refused on tasks they do
not drive, defaults that do not warn about themselves, progress bars that end at 100 %,
one progress library, and a ``list`` that imports nothing heavy."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from mjrescue.train.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[2]
_FAST = ["--hp", "n_steps=32", "--set", "max_steps=20", "--eval-episodes", "1"]


def _subparsers(parser):
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def test_no_option_is_taken_by_its_prefix(tmp_path, capsys):
    parser = build_parser()
    assert parser.allow_abbrev is False
    assert all(p.allow_abbrev is False for p in _subparsers(parser).choices.values())
    rc = None
    with pytest.raises(SystemExit) as exc:
        rc = main(["train", "formation-smoke", "--timestep", "1000", "--out", str(tmp_path)])
    assert rc is None and exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == ("mjrescue train: error: unrecognized arguments: --timestep 1000 "
                   "(--timestep: did you mean --timesteps?)")
    assert not (tmp_path / "config.json").exists()


def test_a_top_level_option_is_suggested_too(capsys):
    with pytest.raises(SystemExit):
        main(["--debu", "list"])
    assert "--debu: did you mean --debug?" in capsys.readouterr().err


def test_the_default_out_is_named_first_and_a_rerun_gets_a_new_folder(tmp_path, monkeypatch,
                                                                     capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["train", "formation-smoke", "--timesteps", "96", "--no-progress", *_FAST]
    firsts = []
    for _ in range(2):
        assert main(argv) == 0
        firsts.append(capsys.readouterr().out.splitlines()[0])
    assert firsts == [
        "mjrescue train formation-smoke: writing runs/train/formation-smoke-ppo-s0 (the "
        "default --out; a new numbered folder for each run)",
        "mjrescue train formation-smoke: writing runs/train/formation-smoke-ppo-s0-2 (the "
        "default --out; a new numbered folder for each run)"]
    for d in ("formation-smoke-ppo-s0", "formation-smoke-ppo-s0-2"):
        assert (tmp_path / "runs" / "train" / d / "model.zip").is_file()
    # an explicit --out is named too
    assert main([*argv, "--out", "mine"]) == 0
    assert capsys.readouterr().out.splitlines()[0] == \
        "mjrescue train formation-smoke: writing mine"


def test_export_without_out_twice_writes_two_folders(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["export-trajectories", "formation-smoke", "--controller", "zero",
            "--set", "max_steps=5"]
    assert main(argv) == 0 and main(argv) == 0
    base = tmp_path / "runs" / "trajectories"
    assert sorted(p.name for p in base.iterdir()) == ["formation-smoke-zero",
                                                      "formation-smoke-zero-2"]
    assert "writing runs/trajectories/formation-smoke-zero-2" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["evaluate", "formation-smoke", "--controller", "evac_guide", "--episodes", "1"],
    ["video", "formation-smoke", "--controller", "evac_guide", "--out", "x.mp4"],
    ["export-trajectories", "evacuation-ppo", "--controller", "bb"],
])
def test_a_controller_of_another_task_is_refused_with_those_that_fit(argv, tmp_path,
                                                                     monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    if "bb" in argv:
        assert ("--controller bb does not fit preset 'evacuation-ppo': controller 'bb' "
                "drives formation_v0, formation_v1, not evacuation_v0; controllers for evacuation_v0: "
                "evac_guide, random, zero") in err[0]
    else:
        assert ("--controller evac_guide does not fit preset 'formation-smoke': controller "
                "'evac_guide' drives evacuation_v0, not formation_v0; controllers for "
                "formation_v0: bb, bb-full, bb-full-cautious, goal-quarter, random, zero"
                ) in err[0]


def test_the_controller_registry_refuses_a_misfit_env():
    from mjrescue.agents.controllers import controllers_for, get_controller
    from mjrescue.envs import evacuation_v0

    env = evacuation_v0.parallel_env()
    with pytest.raises(ValueError, match="controller 'bb' drives formation_v0, formation_v1, "
                                         "not evacuation_v0"):
        get_controller("bb", env)
    assert callable(get_controller("evac_guide", env)) and callable(get_controller("zero", env))
    env.close()
    assert controllers_for("rescue_city_v0") == ["nearest", "random", "zero"]


def test_default_intervals_are_whole_rollouts_and_do_not_warn(tmp_path, capsys):
    """A tenth and a fifth of the budget, rounded to rollouts (32 steps x 3 robots = 96
    agent-steps): checkpoints every 96, evaluations every 192 of 960; no note."""
    out = tmp_path / "run"
    assert main(["train", "formation-smoke", "--timesteps", "960", "--no-progress", *_FAST,
                 "--out", str(out)]) == 0
    assert "not a multiple" not in capsys.readouterr().err
    t = json.loads((out / "config.json").read_text())["train"]
    assert (t["checkpoint_every"], t["eval_every"]) == (96, 192)
    rows = (out / "metrics.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [192, 384, 576, 768, 960]
    # a value given that falls between rollouts still says how it is rounded
    assert main(["train", "formation-smoke", "--timesteps", "192", "--no-progress", *_FAST,
                 "--eval-every", "100", "--out", str(tmp_path / "r2")]) == 0
    assert "--eval-every 100 is not a multiple of the rollout (96" in capsys.readouterr().err


def test_the_train_bar_ends_at_100_percent_of_the_steps_run(tmp_path, capsys):
    """A budget of 1,000 runs as 11 rollouts of 96 = 1,056 agent-steps: the bar counts
    to 1,056 of 1,056, and says the budget was rounded (tqdm, not SB3's rich bar)."""
    out = tmp_path / "run"
    assert main(["train", "formation-smoke", "--timesteps", "1000", *_FAST, "--out",
                 str(out)]) == 0
    bars = capsys.readouterr().err.replace("\r", "\n").splitlines()
    last = [b for b in bars if b.startswith("train formation-smoke")][-1]
    assert "100%" in last and "1056/1056" in last, last
    assert "(budget 1,000 in whole rollouts of 96)" in last
    assert json.loads((out / "metrics.json").read_text())["timesteps"] == 1056


def test_the_video_bar_says_why_the_episode_stopped(tmp_path, capsys):
    assert main(["video", "formation-smoke", "--controller", "zero", "--set", "max_steps=12",
                 "--size", "64x48", "--out", str(tmp_path / "a.mp4")]) == 0
    text = capsys.readouterr()
    bar = text.err.replace("\r", "\n").strip().splitlines()[-1]
    assert "100%" in bar and "12/12" in bar and "time limit: 12 steps" in bar, bar
    assert "13 frames (time limit: 12 steps)" in text.out
    assert main(["video", "evacuation-ppo", "--controller", "evac_guide", "--size", "64x48",
                 "--out", str(tmp_path / "b.mp4")]) == 0
    text = capsys.readouterr()
    bar = text.err.replace("\r", "\n").strip().splitlines()[-1]
    steps = bar.split("|")[2].split("[")[0].strip()
    done, total = steps.split("/")
    assert done == total and "100%" in bar, bar
    assert f"every agent finished at step {done} of 400: 2 of 2 robots evacuated" in bar


def test_one_progress_library():
    """tqdm draws every bar; SB3's progress_bar (rich) is not used, nor rich itself."""
    sources = [p.read_text() for p in (ROOT / "train").rglob("*.py")]
    assert not any("progress_bar=" in s for s in sources)
    assert not any("import rich" in s or "from rich" in s for s in sources)
    assert not any(d.startswith("rich") for d in
                   __import__("tomllib").loads((ROOT / "pyproject.toml").read_text())
                   ["project"]["dependencies"])


def test_list_imports_nothing_heavy():
    """What ``mjrescue list`` shows is found without MuJoCo, torch, SB3 or a report
    module (a report imports SciPy, statsmodels and matplotlib), which is what keeps it
    under a second."""
    code = ("import io, sys, contextlib\n"
            "from mjrescue.train.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    main(['list'])\n"
            "heavy = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('torch', 'mujoco', 'stable_baselines3', 'scipy', 'matplotlib', 'numba') "
            "or m.startswith('mjrescue.train.reports.'))\n"
            "print(heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout


def test_list_reads_what_the_registries_hold(capsys):
    """The names and descriptions ``list`` reads off the source are those that importing
    the modules registers."""
    from mjrescue.agents.controllers import CONTROLLER_TASKS, load_all
    from mjrescue.train import registry

    declared = registry.declared_reports()
    registry.load_reports()
    assert declared == {n: r.description for n, r in registry.REPORTS.items()}
    controllers = registry.declared_controllers()
    load_all()
    assert controllers == CONTROLLER_TASKS
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name, report in registry.REPORTS.items():
        assert f"  {name:28s} {report.description}\n" in out
    assert f"--controller): {', '.join(sorted(CONTROLLER_TASKS))}\n" in out


def test_the_rescue_qlearning_description_names_its_budget():
    """Its description is a literal (``list`` reads it unimported): the phase lengths in
    it are the full budget's."""
    from mjrescue.train import registry
    from mjrescue.train.reports import rescue_trials as rt

    b = rt.budget(False)
    text = registry.declared_reports()["rescue-qlearning"]
    assert f"offline ({b['q_off']}) and online ({b['q_on']})" in text
