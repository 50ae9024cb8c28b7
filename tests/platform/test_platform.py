"""The experiment platform: command line, run folders, kill-and-resume, sweeps."""

from __future__ import annotations

import json

import numpy as np
import os
import signal
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import pytest

from mjrescue.train import registry
from mjrescue.train.cli import build_parser, main
from mjrescue.train.sweep import (MissingExtra, episode_trial, grid, make_trials, run_trials,
                                  trial_seed, write_results_csv)

REPO = Path(__file__).resolve().parents[2]


def _cli(*args: str, timeout: float = 240) -> subprocess.Popen:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "mjrescue.train", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


# ------------------------------------------------------------------ names
def test_unknown_preset_lists_valid_ones(capsys):
    with pytest.raises(ValueError) as err:
        registry.get_preset("no-such-preset")
    assert "formation-smoke" in str(err.value) and "valid presets" in str(err.value)
    assert main(["train", "no-such-preset", "--out", "/nonexistent/x"]) == 2
    assert "formation-smoke" in capsys.readouterr().err
    assert main(["reproduce", "no-such-report"]) == 2
    assert "valid reports" in capsys.readouterr().err


def test_every_command_has_help():
    parser = build_parser()
    for cmd in ("list", "train", "evaluate", "reproduce", "video", "bench", "demo"):
        with pytest.raises(SystemExit) as ex:
            parser.parse_args([cmd, "--help"])
        assert ex.value.code == 0


def test_bad_learner_and_spaces_are_value_errors(tmp_path):
    from mjrescue.train import trainer

    with pytest.raises(ValueError, match="valid algos"):
        trainer.resolve_config("formation-smoke", tmp_path, algo="sarsa")
    with pytest.raises(ValueError, match="timesteps"):
        trainer.resolve_config("formation-smoke", tmp_path, timesteps=0)
    cfg = trainer.resolve_config("formation-smoke", tmp_path / "d", algo="dqn", timesteps=100,
                                 progress=False)
    with pytest.raises(ValueError, match="discrete=true"):
        trainer.train(cfg)


# ---------------------------------------------------------- kill + resume
def _checkpoints_intact(run: Path, algo_cls) -> list[int]:
    ck = run / "checkpoints"
    latest = json.loads((ck / "latest.json").read_text())
    assert (ck / latest["model"]).exists()
    assert not list(ck.glob(".*.tmp")), "a temporary file was left behind"
    steps = []
    for z in sorted(ck.glob("model_*.zip")):
        with zipfile.ZipFile(z) as f:
            assert f.testzip() is None
        m = algo_cls.load(str(z), device="cpu")
        steps.append(int(m.num_timesteps))
    return steps


@pytest.mark.slow
def test_sigkill_after_first_checkpoint_then_resume(tmp_path):
    from stable_baselines3 import PPO

    run = tmp_path / "run"
    total = 3000
    args = ["train", "formation-smoke", "--algo", "ppo", "--timesteps", str(total),
            "--seed", "1", "--checkpoint-every", "500", "--eval-every", "1500",
            "--eval-episodes", "1", "--no-progress", "--out", str(run)]
    p = _cli(*args)
    latest = run / "checkpoints" / "latest.json"
    t0 = time.time()
    while not latest.exists() and p.poll() is None and time.time() - t0 < 180:
        time.sleep(0.05)
    assert latest.exists(), p.communicate()[0] if p.poll() is not None else "no checkpoint"
    p.send_signal(signal.SIGKILL)
    p.wait(30)
    assert p.returncode == -signal.SIGKILL
    assert not (run / "model.zip").exists(), "the run finished before it was killed"
    first = json.loads(latest.read_text())["timesteps"]
    assert 0 < first < total

    p = _cli(*args, "--resume")
    out, _ = p.communicate(timeout=240)
    assert p.returncode == 0, out
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["timesteps"] >= total
    assert metrics["eval_timesteps"] == metrics["timesteps"]
    steps = _checkpoints_intact(run, PPO)
    assert steps == sorted(steps) and steps[-1] > first
    events = list((run / "tb").rglob("events.out.tfevents.*"))
    assert events
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for f in events:
        acc = EventAccumulator(str(f))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    assert "rollout/ep_rew_mean" in tags  # SB3's own
    assert any(t.startswith("task/") for t in tags), tags  # the env's episode_metrics
    assert any(t.startswith("eval/") for t in tags), tags
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["train"]["timesteps"] == total and cfg["versions"]["stable-baselines3"]
    rows = (run / "metrics.csv").read_text().splitlines()
    ts = [int(r.split(",")[0]) for r in rows[1:]]
    assert ts == sorted(set(ts)) and ts[-1] == metrics["timesteps"]


def test_dqn_checkpoints_carry_the_replay_buffer(tmp_path):
    from mjrescue.train import trainer
    from mjrescue.train.evaluation import evaluate_command

    cfg = trainer.resolve_config("formation-smoke-discrete", tmp_path, algo="dqn",
                                 timesteps=800, seed=2, checkpoint_every=300, eval_every=800,
                                 eval_episodes=1, progress=False, normalize=True,
                                 video=True,
                                 env_overrides={"max_steps": 15, "render_size": (96, 96)})
    m = trainer.train(cfg)
    assert m["timesteps"] >= 800
    latest = json.loads((tmp_path / "checkpoints" / "latest.json").read_text())
    with np.load(tmp_path / "checkpoints" / latest["replay_buffer"],
                 allow_pickle=False) as buf:  # arrays, no pickle
        assert int(buf["pos"]) > 0 and buf["observations"].ndim >= 2
    assert latest["vecnormalize"].endswith(".npz")
    assert (tmp_path / "checkpoints" / latest["vecnormalize"]).exists()
    assert (tmp_path / "vecnormalize.npz").exists()
    assert not list(tmp_path.rglob("*.pkl"))
    assert (tmp_path / "plots" / "evaluations.png").stat().st_size > 0
    assert (tmp_path / "videos" / "final.mp4").stat().st_size > 0
    # resuming a finished run does nothing more and keeps the budget
    assert latest["timesteps"] == m["timesteps"]
    stamp = (tmp_path / "model.zip").stat().st_mtime_ns
    assert trainer.resume(tmp_path, progress=False)["timesteps"] == m["timesteps"]
    assert json.loads((tmp_path / "checkpoints" / "latest.json").read_text()) == latest
    assert (tmp_path / "model.zip").stat().st_mtime_ns >= stamp
    ev = evaluate_command("formation-smoke-discrete", policy_path=str(tmp_path), episodes=1,
                          seed=0, out=tmp_path / "eval", env_overrides={"max_steps": 15})
    assert ev["episodes"] == 1
    with pytest.raises(ValueError, match="--resume"):
        trainer.train(cfg)  # the folder holds a run


def test_timings_say_where_the_run_went(tmp_path):
    """``timings.json``: the phases of ``train`` in seconds, none negative, adding up to at
    most the whole (the rest is Python between them)."""
    from mjrescue.train import trainer

    cfg = trainer.resolve_config("formation-smoke", tmp_path / "t", timesteps=400, seed=3,
                                 eval_every=200, eval_episodes=1, progress=False,
                                 env_overrides={"max_steps": 30})
    trainer.train(cfg)
    t = json.loads((tmp_path / "t" / "timings.json").read_text())
    parts = ("setup_s", "learning_s", "evaluation_s", "checkpoints_s", "finish_s")
    assert set(t) == set(parts) | {"run_s"}
    assert all(t[k] >= 0 for k in t) and t["learning_s"] > 0 and t["evaluation_s"] > 0
    assert sum(t[k] for k in parts) <= t["run_s"] + 1e-3


def test_same_seed_same_run(tmp_path):
    from mjrescue.train import trainer

    out = []
    for name in ("a", "b"):
        cfg = trainer.resolve_config("formation-smoke", tmp_path / name, timesteps=400, seed=3,
                                     eval_every=200, eval_episodes=1, progress=False,
                                     env_overrides={"max_steps": 30})
        m = trainer.train(cfg)
        out.append({k: v for k, v in m.items() if k not in ("wall_time_s", "fps")})
    assert json.dumps(out[0], sort_keys=True) == json.dumps(out[1], sort_keys=True)  # NaN too
    strip = [[line.split(",", 2)[0] + line.split(",", 2)[2]
              for line in (tmp_path / n / "metrics.csv").read_text().splitlines()[1:]]
             for n in ("a", "b")]
    assert strip[0] == strip[1]  # the same rows but for wall_time_s


# ------------------------------------------------------------- evaluate
def test_evaluate_and_video_write_their_files(tmp_path):
    out = tmp_path / "ev"
    assert main(["evaluate", "formation-smoke", "--controller", "zero", "--episodes", "2",
                 "--seed", "3", "--out", str(out), "--set", "max_steps=30"]) == 0
    m = json.loads((out / "metrics.json").read_text(),
                   parse_constant=lambda c: pytest.fail(f"metrics.json is not strict JSON: {c}"))
    # numbers, or null for a figure that is undefined (iterations_to_goal when no episode
    # reached the goal)
    assert m["episodes"] == 2 and all(isinstance(v, (int, float)) or v is None
                                      for v in m.values())
    with pytest.raises(ValueError, match="valid controllers"):
        from mjrescue.train.factory import ControllerPolicy

        ControllerPolicy("nope")
    mp4 = tmp_path / "ep.mp4"
    assert main(["video", "formation-smoke", "--controller", "random", "--out", str(mp4),
                 "--set", "max_steps=10"]) == 0
    assert mp4.stat().st_size > 1000


def test_generic_evaluator_is_deterministic():
    from mjrescue.train.evaluation import evaluate_policy
    from mjrescue.train.factory import ControllerPolicy

    a = evaluate_policy("formation-smoke", ControllerPolicy("random"), 2, seed=5,
                        env_overrides={"max_steps": 20}, generic=True)
    b = evaluate_policy("formation-smoke", ControllerPolicy("random"), 2, seed=5,
                        env_overrides={"max_steps": 20}, generic=True)
    assert a == b and a["mean_episode_len"] == 20


# ----------------------------------------------------------------- sweeps
def test_trial_seeds_depend_on_master_and_key_only():
    t1 = make_trials(grid(a=[1, 2], b=["x", "y"]), seed=7)
    t2 = make_trials(list(reversed(grid(a=[1, 2], b=["x", "y"]))), seed=7)
    assert {t.key: t.seed for t in t1} == {t.key: t.seed for t in t2}
    assert len({t.seed for t in t1}) == 4
    assert trial_seed(8, t1[0].key) != t1[0].seed
    with pytest.raises(ValueError, match="unique"):
        make_trials([{"a": 1}, {"a": 1}], seed=0)


_HELPERS = textwrap.dedent('''
    import os, signal
    from pathlib import Path

    def square(params, seed):
        return {"y": params["x"] ** 2 + seed % 7}

    def die_once(params, seed):
        marker = Path(params["marker"])
        if params["x"] == 1 and not marker.exists():
            marker.write_text("killed")
            os.kill(os.getpid(), signal.SIGKILL)
        Path(params["log"]).joinpath(str(params["x"])).write_text("ran")
        return {"y": params["x"] * 10}
''')


@pytest.fixture
def helpers(tmp_path, monkeypatch):
    mod_dir = tmp_path / "mods"
    mod_dir.mkdir()
    (mod_dir / "sweep_helpers_platform.py").write_text(_HELPERS)
    monkeypatch.syspath_prepend(str(mod_dir))
    monkeypatch.delitem(sys.modules, "sweep_helpers_platform", raising=False)
    import importlib

    return importlib.import_module("sweep_helpers_platform")


def test_sweep_cache_and_a_killed_worker(helpers, tmp_path):
    log = tmp_path / "log"
    log.mkdir()
    params = [{"x": x, "marker": str(tmp_path / "marker"), "log": str(log)} for x in range(4)]
    trials = make_trials(params, seed=1, keys=[f"x={p['x']}" for p in params])
    cache = tmp_path / "cache"
    rows = run_trials(helpers.die_once, trials, workers=2, cache_dir=cache, progress=False)
    assert (tmp_path / "marker").exists(), "the worker was not killed"
    assert [r["y"] for r in rows] == [0, 10, 20, 30]
    assert len(list(cache.glob("*.json"))) == 4
    for f in log.iterdir():
        f.unlink()
    again = run_trials(helpers.die_once, trials, workers=2, cache_dir=cache, progress=False)
    assert again == rows and not list(log.iterdir()), "cached trials were run again"
    inproc = run_trials(helpers.square, make_trials(grid(x=range(3)), seed=4), workers=0,
                        progress=False)
    pooled = run_trials(helpers.square, make_trials(grid(x=range(3)), seed=4), workers=2,
                        progress=False)
    assert inproc == pooled


def test_ray_missing_gives_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(MissingExtra, match=r"pip install 'mjrescue\[ray\]'"):
        run_trials(episode_trial, make_trials([{}], seed=0), backend="ray", progress=False)
    with pytest.raises(ValueError, match="backend"):
        run_trials(episode_trial, [], backend="dask")


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_sweep_matches_local(tmp_path, ray_local):
    trials = make_trials(grid(controller=["zero", "random"], rep=range(2)), seed=11)
    trials = [t.__class__(t.key, {**t.params, "max_steps": 25, "generic": True}, t.seed)
              for t in trials]
    local = run_trials(episode_trial, trials, backend="local", workers=2, progress=False)
    ray_rows = run_trials(episode_trial, trials, backend="ray", workers=2, progress=False)
    assert ray_local.is_initialized()  # a Ray instance it did not start is left running
    a = write_results_csv(local, tmp_path / "local.csv").read_text()
    b = write_results_csv(ray_rows, tmp_path / "ray.csv").read_text()
    assert a == b and len(a.splitlines()) == 5


@pytest.mark.slow
def test_ray_sweep_survives_a_killed_worker(helpers, tmp_path, ray_local):
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(helpers)  # Ray workers cannot import tmp_path
    log = tmp_path / "log"
    log.mkdir()
    params = [{"x": x, "marker": str(tmp_path / "marker"), "log": str(log)} for x in range(3)]
    trials = make_trials(params, seed=1, keys=[f"x={p['x']}" for p in params])
    rows = run_trials(helpers.die_once, trials, backend="ray", workers=2, progress=False)
    assert (tmp_path / "marker").exists(), "the worker was not killed"
    assert [r["y"] for r in rows] == [0, 10, 20]


@pytest.mark.slow
def test_reproduce_on_ray_writes_the_same_rows_as_local(tmp_path, ray_local):
    registry.load_all()
    if "evacuation-table-2" not in registry.REPORTS:
        pytest.skip("report evacuation-table-2 not registered")
    for backend in ("local", "ray"):
        assert main(["reproduce", "evacuation-table-2", "--quick", "--backend", backend,
                     "--out", str(tmp_path / backend)]) == 0
    for name in ("results.csv", "per_trial.csv"):
        assert (tmp_path / "local" / name).read_text() == (tmp_path / "ray" / name).read_text()
    assert not (tmp_path / "local" / ".trials").exists()  # cache removed once written


@pytest.mark.slow
def test_sweep_command_trains_seeds_and_skips_finished_runs(tmp_path):
    out = tmp_path / "sw"
    args = ["sweep", "formation-smoke", "--timesteps", "300", "--seeds", "2",
            "--eval-episodes", "1", "--workers", "2", "--seed", "4", "--out", str(out)]
    assert main(args) == 0
    first = (out / "results.csv").read_text()
    assert len(first.splitlines()) == 3 and (out / "summary.csv").exists()
    runs = sorted((out / "runs").iterdir())
    assert len(runs) == 2 and all((r / "model.zip").exists() for r in runs)
    stamp = [(r / "metrics.json").stat().st_mtime_ns for r in runs]
    assert main(args) == 0
    assert (out / "results.csv").read_text() == first
    assert [(r / "metrics.json").stat().st_mtime_ns for r in runs] == stamp
    # a rerun with a larger budget trains the runs on to it: no stale rows come back
    more = [a if a != "300" else "600" for a in args]
    assert main(more) == 0
    import csv

    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(int(float(r["timesteps"])) >= 600 for r in rows)


# ------------------------------------------------------------------- demo
def test_demo_goes_on_when_a_part_is_missing(tmp_path, monkeypatch, capsys):
    from mjrescue.train import demo

    def missing(*a, **k):
        raise ImportError("part not installed")

    for part in ("formation_rl_tour", "evacuation_tour", "rescue_tour"):
        monkeypatch.setattr(demo, part, missing)
    scene = demo.formation_scene_tour
    monkeypatch.setattr(demo, "formation_scene_tour",
                        lambda out, seed, max_steps: scene(out, seed, max_steps=12))
    m = demo.run_demo(tmp_path, quick=True)
    assert m["parts_skipped"] == 3 and m["formation_demo_steps"] > 0
    for f in ("scene.png", "episode.mp4", "metrics.json", "config.json"):
        assert (tmp_path / f).stat().st_size > 0
    printed = capsys.readouterr().out
    assert "skipped: formation PPO" in printed and "episode.mp4" in printed
    # a status line per part, and its end
    assert "demo [1/4] formation: FC drives three robots to the goal ..." in printed
    assert "demo [1/4] formation: done in" in printed
    assert "demo [2/4] formation PPO: skipped (ImportError: part not installed;" in printed


def _video_meta(path) -> tuple[float, tuple[int, int], int]:
    """(fps, (width, height), frames) of an MP4 as ffmpeg reads it (imageio-ffmpeg)."""
    import imageio.v2 as imageio

    r = imageio.get_reader(str(path))
    try:
        meta = r.get_meta_data()
        return float(meta["fps"]), tuple(meta["size"]), r.count_frames()
    finally:
        r.close()


def test_demo_videos_share_the_video_defaults(tmp_path):
    """The demo's four MP4s (formation with FC, the PPO episode, the physical evacuation,
    the rescue city) all have ``mjrescue video``'s fps and size, whatever the reports'
    own video settings are, and each its side panel with the HUD and a legend."""
    import imageio.v2 as imageio

    from mjrescue.envs.rendering import PANEL_WIDTH, VIDEO_FPS, VIDEO_SIZE
    from mjrescue.train import demo

    files = [demo.formation_scene_tour(tmp_path, 0, max_steps=12)["files"][1]]
    rl = demo.formation_rl_tour(tmp_path, quick=True, preset_name="formation-smoke",
                                timesteps=384, env_overrides={"max_steps": 24})
    files.append(next(f for f in rl["files"] if str(f).endswith(".mp4")))
    evac = demo.evacuation_tour(tmp_path, quick=True, max_steps=10)
    files.append(next(f for f in evac["files"] if str(f).endswith(".mp4")))
    files += demo.rescue_tour(tmp_path, quick=True, n_cycles=12, n_buildings=60,
                              n_civilians=8)["files"]
    assert [Path(f).name for f in files] == ["episode.mp4", "ppo_episode.mp4",
                                             "guide_episode.mp4", "nearest_episode.mp4"]
    metas = [_video_meta(f) for f in files]
    assert {(fps, size) for fps, size, _ in metas} == {(float(VIDEO_FPS), tuple(VIDEO_SIZE))}
    assert all(n >= 2 for _, _, n in metas)
    for f in files:
        frame = imageio.get_reader(str(f)).get_data(0)
        panel = frame[:, -PANEL_WIDTH + 4:]
        assert np.median(panel) < 40, f  # the dark side panel ...
        assert (panel[:60] > 200).any(), f  # ... with the HUD's text on top
        assert (panel[-200:] > 200).any(), f  # ... and the legend's at the bottom


def test_corrupt_checkpoint_and_metrics_give_clear_errors(tmp_path):
    from mjrescue.train import trainer
    from mjrescue.train.runio import read_json

    cfg = trainer.resolve_config("formation-smoke", tmp_path, timesteps=300, seed=0,
                                 checkpoint_every=150, eval_every=300, eval_episodes=1,
                                 progress=False, env_overrides={"max_steps": 20})
    trainer.train(cfg)
    latest = json.loads((tmp_path / "checkpoints" / "latest.json").read_text())
    (tmp_path / "checkpoints" / latest["model"]).write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="corrupt"):
        trainer.resume(tmp_path, progress=False)
    (tmp_path / "metrics.json").write_text("{\"timesteps\": 3")
    with pytest.raises(ValueError, match="corrupt"):
        read_json(tmp_path / "metrics.json")


# ------------------------------------------------- schedules and best model
def test_linear_lr_schedule_anneals_to_zero(tmp_path):
    from mjrescue.train import trainer

    sched = trainer.LinearSchedule(5e-4)
    assert sched(1.0) == 5e-4 and sched(0.5) == 2.5e-4 and sched(0.0) == 0.0
    assert sched(-0.1) == 0.0
    cfg = trainer.resolve_config("formation-smoke", tmp_path / "bad", timesteps=128,
                                 progress=False, hp_overrides={"lr_schedule": "cosine"})
    with pytest.raises(ValueError, match="lr_schedule must be one of"):
        trainer.train(cfg)
    cfg = trainer.resolve_config("formation-smoke", tmp_path / "lin", timesteps=256, seed=1,
                                 eval_every=256, eval_episodes=1, progress=False,
                                 hp_overrides={"lr_schedule": "linear"},
                                 env_overrides={"max_steps": 20})
    trainer.train(cfg)
    from mjrescue.train.factory import load_policy

    model = trainer.algo_class("ppo").load(str(tmp_path / "lin" / "model.zip"), device="cpu")
    assert isinstance(model.learning_rate, trainer.LinearSchedule)
    # loaded to act, the schedule is not needed (and its defining module could move)
    assert load_policy(tmp_path / "lin").model.learning_rate == 0.0


def test_preset_env_settings_per_learner(tmp_path):
    """The formation study's DQN family acts in Discrete(5): the preset says so per algo."""
    from mjrescue.train import trainer

    cfg = trainer.resolve_config("formation-exp7", tmp_path, algo="ddqn", timesteps=10)
    assert cfg.env_kwargs["discrete"] is True
    assert "discrete" not in trainer.resolve_config("formation-exp7", tmp_path,
                                                    algo="ppo").env_kwargs
    over = trainer.resolve_config("formation-exp7", tmp_path, algo="ddqn",
                                  env_overrides={"discrete": False})
    assert over.env_kwargs["discrete"] is False  # --set wins


def test_best_model_is_kept_and_restored_on_resume(tmp_path):
    """best_model.zip follows the highest evaluation; a resume restores it as it stood
    at the checkpoint (an evaluation after the checkpoint died with the kill)."""
    import csv

    from mjrescue.train import trainer

    run = tmp_path / "run"
    cfg = trainer.resolve_config("formation-smoke", run, timesteps=768, seed=4,
                                 eval_every=192, checkpoint_every=384, eval_episodes=1,
                                 keep_checkpoints=5, best_metric="mean_reward",
                                 progress=False,
                                 env_overrides={"max_steps": 20, "k_fd": 1.0, "k_oc": 1.0})
    m = trainer.train(cfg)
    with open(run / "metrics.csv", newline="") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    assert len({r["mean_reward"] for r in rows}) > 1  # the evaluations differ
    best = max(rows, key=lambda r: (r["mean_reward"], -r["timesteps"]))
    assert m["best_timesteps"] == best["timesteps"]
    assert m["best_mean_reward"] == best["mean_reward"]
    assert (run / "best_model.zip").exists()
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    assert latest["best"]["timesteps"] <= latest["timesteps"]
    kept = (run / "checkpoints" / latest["best_model"]).read_bytes()
    # a best model from after the checkpoint (what a kill leaves) is rolled back
    (run / "best_model.zip").write_bytes(b"written after the checkpoint")
    r = trainer.Run(trainer.load_run_config(run))
    r._restore_best(latest)
    assert (run / "best_model.zip").read_bytes() == kept
    assert r.best == latest["best"]
    with pytest.raises(ValueError, match="not a metric"):
        bad = trainer.resolve_config("formation-smoke", tmp_path / "bad", timesteps=192,
                                     eval_every=192, eval_episodes=1, best_metric="nope",
                                     progress=False, env_overrides={"max_steps": 20})
        trainer.train(bad)


# ------------------------------------------------------------------ video
def test_video_options_and_hud(tmp_path):
    import imageio.v2 as imageio

    from mjrescue.envs.rendering import VIDEO_FPS, draw_hud, fit_frame
    from mjrescue.train.evaluation import record_video

    path, m = record_video("formation-smoke", tmp_path / "a.mp4", controller="bb",
                           max_steps=6, size=(320, 200), env_overrides={"max_steps": 50})
    assert m["frames"] == 7 and m["mean_episode_len"] == 6  # the reset frame + 6 steps
    r = imageio.get_reader(str(path))
    assert r.get_meta_data()["fps"] == VIDEO_FPS
    assert r.get_data(0).shape == (200, 320, 3)
    r.close()
    _, m2 = record_video("formation-smoke", tmp_path / "b.mp4", controller="bb", max_steps=3,
                         fps=25, hud=False)
    assert imageio.get_reader(str(tmp_path / "b.mp4")).get_meta_data()["fps"] == 25
    with pytest.raises(ValueError, match="--size"):
        record_video("formation-smoke", tmp_path / "c.mp4", controller="bb", size=(8, 8))
    with pytest.raises(ValueError, match="--max-steps"):
        record_video("formation-smoke", tmp_path / "c.mp4", controller="bb", max_steps=0)
    # fitting keeps the aspect (black bars), the HUD writes into the corner only
    img = np.full((100, 200, 3), 200, np.uint8)
    fit = fit_frame(img, (200, 200))
    assert fit.shape == (200, 200, 3) and fit[0, 100].sum() == 0 and fit[100, 100, 0] == 200
    hud = draw_hud(fit, ["step 3"])
    assert not np.array_equal(hud[:20, :60], fit[:20, :60])
    assert np.array_equal(hud[60:], fit[60:])


def _gl_marker_centroid(renderer, data, camera, p) -> np.ndarray:
    """Where MuJoCo itself draws a small box scene geom at world point ``p``: the
    centroid (x, y) of the pixels it changes."""
    import mujoco

    r = renderer._renderer
    r.update_scene(data, camera=camera, scene_option=renderer._opt)
    base = r.render().copy()
    r.update_scene(data, camera=camera, scene_option=renderer._opt)
    scn = r.scene
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_BOX, np.array([0.05, 0.05, 0.05]),
                        np.asarray(p, float), np.eye(3).reshape(-1),
                        np.array([1, 0, 1, 1], np.float32))
    scn.ngeom += 1
    img = r.render()
    ys, xs = np.nonzero(np.abs(img.astype(int) - base.astype(int)).sum(2) > 30)
    assert len(xs) > 0
    return np.array([xs.mean() + 0.5, ys.mean() + 0.5])  # pixel centres


def test_overlay_projection_matches_mujoco():
    """Overlays are drawn in 2D through :func:`project`; it puts a point where
    MuJoCo's own rendering puts it, for the orthographic top view and a tilted
    perspective camera."""
    import mujoco

    from mjrescue.envs import formation_v0
    from mjrescue.envs.rendering import SceneRenderer, project

    env = formation_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    env.render_frame()
    ren = env._renderer
    for p in ([1.0, 1.0, 0.3], [9.0, 2.0, 0.3], [5.0, 5.0, 0.3], [2.5, 8.5, 0.1]):
        want = _gl_marker_centroid(ren, env.data, "top", p)
        got, _ = project(ren.camera(), [p], 640, 480)
        assert np.abs(got[0] - want).max() < 1.5, (p, got, want)
    env.close()
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><light pos="0 0 5" castshadow="false"/>'
        '<geom name="floor" type="plane" size="5 5 .1" rgba=".8 .8 .8 1"/>'
        '<camera name="persp" pos="0.3 -4 3" xyaxes="1 0 0 0 0.6 0.8" fovy="50"/>'
        '</worldbody></mujoco>')
    ren = SceneRenderer(model, width=320, height=240)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for p in ([0.0, 0.0, 0.2], [1.0, 1.5, 0.2], [-1.2, -0.5, 0.5]):
        want = _gl_marker_centroid(ren, data, "persp", p)
        got, depth = project(ren.camera(), [p], 320, 240)
        assert depth[0] > 0 and np.abs(got[0] - want).max() < 2.0, (p, got, want)
    ren.close()


def test_overlays_draw_pixels_where_they_belong():
    """The formation frame's overlays (sensor rings, rays, formation lines, trails)
    change pixels, in their colours, near the robots and nowhere far from them."""
    from mjrescue.envs import formation_v0
    from mjrescue.envs.rendering import Overlays, project

    env = formation_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(6):
        env.step({a: np.array([0.5, 0.3], np.float32) for a in env.agents})
    plain = env.render_frame(overlays=False)
    with_ov = env.render_frame(overlays=True)
    assert with_ov.shape == plain.shape and with_ov.dtype == np.uint8
    changed = np.abs(with_ov.astype(int) - plain.astype(int)).sum(2) > 20
    assert changed.sum() > 200  # rings and lines of three robots
    ov = env._overlays()
    env._trail_overlays(ov)
    assert ov.segments and ov.points
    # every changed pixel lies within the sensor ring of a robot (plus the lines)
    ren = env._renderer
    c = env.config
    ctr, _ = project(ren.camera(), [[*q, 0.12] for q in env.positions()], 640, 480)
    edge, _ = project(ren.camera(), [[*(env.positions()[0] + [c.agent_radius + c.sensor_range,
                                                              0.0]), 0.12]], 640, 480)
    r_px = np.linalg.norm(edge[0] - ctr[0]) + 4
    ys, xs = np.nonzero(changed)
    near = np.zeros(len(xs), bool)
    for cx, cy in ctr:
        near |= np.hypot(xs - cx, ys - cy) <= r_px
    assert near.mean() > 0.9
    # a lone opaque red segment comes out red where it is drawn
    one = Overlays()
    one.segment([2.0, 5.0, 0.2], [8.0, 5.0, 0.2], (1, 0, 0, 1))
    img = ren.render(env.data, overlays=one)
    (mid,), _ = project(ren.camera(), [[5.0, 5.0, 0.2]], 640, 480)
    px = img[int(mid[1]), int(mid[0])]
    assert px[0] > 200 and px[1] < 60 and px[2] < 60
    env.close()


def test_eval_and_checkpoint_rounding_is_said(tmp_path, capsys):
    from mjrescue.train import trainer

    cfg = trainer.resolve_config("formation-smoke", tmp_path, timesteps=768, seed=0,
                                 eval_every=500, checkpoint_every=384, eval_episodes=1,
                                 progress=False, env_overrides={"max_steps": 20})
    notes = trainer.schedule_notes(cfg, 384)
    assert len(notes) == 1 and "--eval-every 500" in notes[0] and "384" in notes[0]
    trainer.train(cfg)  # smoke PPO: n_steps 128 x 3 robots = 384 agent-steps a rollout
    err = capsys.readouterr().err
    assert "--eval-every 500 is not a multiple of the rollout (384" in err
    assert "--checkpoint-every" not in err


def test_version_and_a_closed_pipe():
    """``mjrescue --version`` prints the version; ``mjrescue list | head -1`` ends quietly
    with exit 0 when the reader closes the pipe."""
    from mjrescue import __version__

    out = subprocess.run([sys.executable, "-m", "mjrescue.train", "--version"],
                         capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0 and out.stdout.strip() == f"mjrescue {__version__}"
    p = subprocess.run(f"{sys.executable} -m mjrescue.train list | head -1", shell=True,
                       capture_output=True, text=True, cwd=REPO,
                       executable="/bin/bash")
    assert p.stdout.count("\n") == 1 and p.stderr == "", p.stderr
    p = subprocess.run(f"set -o pipefail; {sys.executable} -m mjrescue.train list | head -1",
                       shell=True, capture_output=True, text=True, cwd=REPO,
                       executable="/bin/bash")
    assert p.returncode == 0, p.stderr


def test_a_run_keeps_the_env_version_it_was_trained_on(tmp_path, monkeypatch):
    """A run of a preset that later moves to a new env version (here formation v0 ->
    v1, as the study's presets did) keeps the env its config.json records: it loads,
    resumes, evaluates and records a video on v0, while a new run of the preset
    trains on v1."""
    import dataclasses

    from mjrescue.train import registry, trainer
    from mjrescue.train.evaluation import evaluate_command, record_video
    from mjrescue.train.factory import load_policy

    smoke = registry.get_preset("formation-smoke")
    assert smoke.env_id == "pz:formation_v0"
    cfg = trainer.resolve_config("formation-smoke", tmp_path / "old", timesteps=128,
                                 seed=0, checkpoint_every=64, eval_every=128,
                                 eval_episodes=1, progress=False,
                                 hp_overrides={"n_steps": 32, "batch_size": 32},
                                 env_overrides={"max_steps": 20})
    trainer.train(cfg)
    moved = dataclasses.replace(smoke, env_id="pz:formation_v1")
    monkeypatch.setitem(registry.PRESETS, "formation-smoke", moved)
    policy = load_policy(tmp_path / "old")
    assert policy.model.observation_space.shape == (25,)
    assert policy.run_env_id == "pz:formation_v0"
    m = trainer.resume(tmp_path / "old", progress=False, timesteps=192)
    assert m["timesteps"] >= 192
    assert load_policy(tmp_path / "old").model.observation_space.shape == (25,)
    ev = evaluate_command("formation-smoke", policy_path=str(tmp_path / "old"), episodes=1,
                          out=tmp_path / "eval", env_overrides={"max_steps": 20})
    assert ev["episodes"] == 1
    assert json.loads((tmp_path / "eval" / "config.json").read_text())["env_id"] == \
        "pz:formation_v0"
    mp4, _ = record_video("formation-smoke", tmp_path / "old.mp4",
                          policy_path=str(tmp_path / "old"), max_steps=3, size=(64, 48))
    assert mp4.stat().st_size > 0
    new = trainer.resolve_config("formation-smoke", tmp_path / "new", timesteps=64, seed=0,
                                 eval_every=64, eval_episodes=1, progress=False,
                                 hp_overrides={"n_steps": 32, "batch_size": 32},
                                 env_overrides={"max_steps": 20})
    assert new.env_id is None
    trainer.train(new)
    assert load_policy(tmp_path / "new").model.observation_space.shape == (26,)


def test_task_names_follow_the_env_version():
    from mjrescue.train import registry
    from mjrescue.train.factory import task_name

    for env_id, task in (("mjrescue/Formation-v1", "formation_v1"),
                         ("mjrescue/Formation-v0", "formation_v0"),
                         ("mjrescue/EvacuationGrid-v0", "evacuation_grid_v0"),
                         ("pz:formation_v1", "formation_v1")):
        assert task_name(registry.Preset("x", "", env_id)) == task
    assert registry.get_evaluator("formation_v1").fn.__name__ == "evaluate_formation_v1"
    assert registry.get_evaluator("formation_v0").fn.__name__ == "evaluate_formation_v0"
    assert {"formation_v0", "formation_v1"} <= registry.BATCHED_TASKS
