"""Surfaces a user reaches with bad input: links and endless files in run folders,
video and trajectory writes, the PettingZoo AEC wrappers after a bad action, the
dm_env tasks' action checks, the README's promised ranges, misleading messages."""

from __future__ import annotations

import json
import os
import shutil
import threading

import numpy as np
import pytest
from mjrescue.train.cli import main


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small finished PPO run written by the trainer (two checkpoints)."""
    from mjrescue.train import trainer

    out = tmp_path_factory.mktemp("surfaces") / "ppo"
    trainer.train(trainer.resolve_config(
        "formation-smoke", out, timesteps=128, checkpoint_every=64, eval_every=128,
        eval_episodes=1, progress=False, env_overrides={"max_steps": 20},
        hp_overrides={"n_steps": 32}))
    return out


def _copy(run, dst):
    shutil.copytree(run, dst, ignore=shutil.ignore_patterns(".lock"), symlinks=True)
    return dst


def _bounded(fn, seconds: float = 60.0):
    """``fn()`` in a thread; its result or exception. The guard only keeps an endless
    read from hanging the suite (no timing is asserted)."""
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as err:  # noqa: BLE001 - handed to the test
            box["error"] = err

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), "the read did not end (an endless file was read)"
    return box


# ------------------------------------------------------------ links in run folders
@pytest.mark.parametrize("where", ["empty_out", "run_folder"])
def test_planted_lock_link_leaves_its_target_untouched(tmp_path, trained, capsys, where):
    victim = tmp_path / "precious.txt"
    victim.write_bytes(b"the user's own data\n" * 50)
    before = victim.read_bytes()
    out = tmp_path / "out"
    if where == "empty_out":
        out.mkdir()
        args = ["train", "formation-smoke", "--timesteps", "64", "--out", str(out),
                "--no-progress"]
    else:
        _copy(trained, out)
        args = ["train", "formation-smoke", "--resume", "--out", str(out), "--no-progress"]
    (out / ".lock").symlink_to(victim)
    rc = main(args)
    err = _one_line(capsys)
    assert rc == 1 and ".lock" in err and "symbolic link" in err
    assert victim.read_bytes() == before


def test_lock_that_is_a_hard_link_or_a_fifo_is_refused(tmp_path):
    from mjrescue.train.runio import RunError, RunLock

    victim = tmp_path / "precious.txt"
    victim.write_text("keep me\n")
    out = tmp_path / "out"
    out.mkdir()
    os.link(victim, out / ".lock")
    with pytest.raises(RunError, match="hard link"):
        RunLock(out).acquire()
    assert victim.read_text() == "keep me\n"
    (out / ".lock").unlink()
    os.mkfifo(out / ".lock")
    with pytest.raises(RunError, match="not a regular file"):
        RunLock(out).acquire()


def test_checkpoints_folder_linked_out_of_the_run_is_refused(tmp_path, trained, capsys):
    run = _copy(trained, tmp_path / "run")
    elsewhere = tmp_path / "elsewhere"
    shutil.move(str(run / "checkpoints"), elsewhere)
    (run / "checkpoints").symlink_to(elsewhere, target_is_directory=True)
    listing = sorted(p.name for p in elsewhere.iterdir())
    rc = main(["train", "formation-smoke", "--resume", "--timesteps", "256", "--out",
               str(run), "--no-progress"])
    err = _one_line(capsys)
    assert rc == 1 and "checkpoints" in err and "outside the run folder" in err
    assert sorted(p.name for p in elsewhere.iterdir()) == listing


# ------------------------------------------------------------ endless or huge files
def test_endless_latest_json_is_refused_promptly(tmp_path, trained, capsys):
    run = _copy(trained, tmp_path / "run")
    (run / "checkpoints" / "latest.json").unlink()
    (run / "checkpoints" / "latest.json").symlink_to("/dev/zero")
    box = _bounded(lambda: main(["train", "formation-smoke", "--resume", "--out", str(run),
                                 "--no-progress"]))
    assert box.get("value") == 1, box
    err = _one_line(capsys)
    assert "latest.json" in err and "symbolic link" in err


@pytest.mark.parametrize("name", ["manifest.json", "config.json",
                                  "checkpoints/latest.json"])
def test_run_folder_json_that_is_a_device_fifo_or_huge_is_refused(tmp_path, trained, name):
    from mjrescue.train.runio import READ_LIMIT, RunError
    from mjrescue.train.trainer import load_run_config, resume

    def load():
        return load_run_config(run) if name != "checkpoints/latest.json" else \
            resume(run, progress=False)

    run = _copy(trained, tmp_path / "run")
    (run / name).unlink()
    os.mkfifo(run / name)  # a FIFO: an open of it would wait for a writer
    box = _bounded(load)
    assert isinstance(box.get("error"), RunError) and "FIFO" in str(box["error"])
    assert name.rsplit("/", 1)[-1] in str(box["error"])
    (run / name).unlink()
    with open(run / name, "wb") as f:  # sparse: huge on paper, no disk used
        f.truncate(READ_LIMIT + 1)
    box = _bounded(load)
    assert isinstance(box.get("error"), RunError) and "limit" in str(box["error"])


def test_a_link_to_a_checkpoint_file_is_not_followed(tmp_path, trained):
    from mjrescue.train.runio import RunError
    from mjrescue.train.trainer import resume

    run = _copy(trained, tmp_path / "run")
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    model = run / "checkpoints" / latest["model"]
    moved = model.with_name("moved.zip")  # a link that stays inside the folder
    shutil.move(str(model), moved)
    model.symlink_to(moved.name)  # same bytes, same checksum, but through a link
    with pytest.raises(RunError, match="symbolic link"):
        resume(run, progress=False)


def test_latest_json_with_a_negative_step_count_is_refused(tmp_path, trained, capsys):
    run = _copy(trained, tmp_path / "run")
    path = run / "checkpoints" / "latest.json"
    data = json.loads(path.read_text())
    data["timesteps"] = -5
    path.write_text(json.dumps(data))
    rc = main(["train", "formation-smoke", "--resume", "--out", str(run), "--no-progress"])
    err = _one_line(capsys)
    assert rc == 1 and "latest.json" in err and "negative" in err


# ------------------------------------------------------------ videos and trajectories
def test_video_fps_out_of_range_is_refused_up_front(tmp_path, capsys, monkeypatch):
    from mjrescue.train import evaluation

    def no_policy(*a, **k):  # the check runs before any policy or env is built
        raise AssertionError("the fps was not checked up front")

    monkeypatch.setattr(evaluation, "make_policy", no_policy)
    for fps in ("1e-6", "0", "-3", "nan", "1e9"):
        rc = main(["video", "formation-smoke", "--controller", "zero", "--fps", fps,
                   "--out", str(tmp_path / "a.mp4"), "--no-progress"])
        err = _one_line(capsys)
        assert rc == 2 and "--fps" in err and "frames per second" in err, (fps, err)
    assert not list(tmp_path.iterdir())


@pytest.fixture
def failing_ffmpeg(tmp_path, monkeypatch):
    """An encoder that reads the frames and exits 1 without writing a video."""
    import imageio_ffmpeg._io as ffio

    exe = tmp_path / "bin" / "ffmpeg"
    exe.parent.mkdir()
    exe.write_text("#!/bin/sh\ncat >/dev/null\necho 'encoder broke' >&2\nexit 1\n")
    exe.chmod(0o755)
    monkeypatch.setattr(ffio, "get_ffmpeg_exe", lambda: str(exe))
    return exe


def test_video_encoder_failure_exits_nonzero_and_keeps_the_previous_file(
        tmp_path, capsys, failing_ffmpeg):
    out = tmp_path / "ep.mp4"
    out.write_bytes(b"the previous video")
    rc = main(["video", "formation-smoke", "--controller", "zero", "--max-steps", "3",
               "--out", str(out), "--no-progress"])
    err = _one_line(capsys)
    assert rc == 1 and "encoder" in err and str(out) in err
    assert out.read_bytes() == b"the previous video"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bin", "ep.mp4"]


def test_video_frames_stream_to_the_encoder(tmp_path, monkeypatch):
    """Each frame reaches imageio's writer (append_data) before the next is rendered:
    no list of the episode's frames is built."""
    import imageio.v2 as imageio
    from mjrescue.train.evaluation import record_video

    events = []
    real = imageio.get_writer

    def get_writer(*a, **k):
        w = real(*a, **k)
        orig = w.append_data

        def append(f):
            events.append("append")
            orig(f)

        w.append_data = append
        return w

    from mjrescue.envs.formation.env import FormationParallelEnv

    real_render = FormationParallelEnv.render

    def render(self):
        events.append("render")
        return real_render(self)

    monkeypatch.setattr(imageio, "get_writer", get_writer)
    monkeypatch.setattr(FormationParallelEnv, "render", render)
    path, m = record_video("formation-smoke", tmp_path / "a.mp4", controller="zero",
                           max_steps=4, size=(64, 48), hud=False)
    assert m["frames"] == 5 and path.stat().st_size > 0
    assert events == ["render", "append"] * 5


def test_write_mp4_takes_a_generator_and_refuses_none(tmp_path):
    from mjrescue.envs import rendering

    frames = (np.full((48, 64, 3), 40 * k, np.uint8) for k in range(3))
    path = rendering.write_mp4(frames, tmp_path / "g.mp4", fps=5)
    import imageio_ffmpeg

    assert imageio_ffmpeg.count_frames_and_secs(str(path))[0] == 3
    with pytest.raises(ValueError, match="no frames"):
        rendering.write_mp4(iter(()), tmp_path / "none.mp4", fps=5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.mp4"]


def test_export_trajectories_refuses_to_overwrite_without_force(tmp_path, capsys):
    out = tmp_path / "traj"
    args = ["export-trajectories", "formation-smoke", "--controller", "zero",
            "--set", "max_steps=3", "--out", str(out)]
    assert main(args) == 0
    capsys.readouterr()
    (out / "episode_0.sqlite").write_bytes(b"the user's earlier export")
    rc = main(args)
    err = _one_line(capsys)
    assert rc == 2 and "episode_0.sqlite" in err and "--force" in err
    assert (out / "episode_0.sqlite").read_bytes() == b"the user's earlier export"
    assert main(args + ["--force"]) == 0
    assert (out / "episode_0.sqlite").read_bytes() != b"the user's earlier export"


def test_export_trajectories_interrupt_says_what_was_kept(tmp_path, capsys, monkeypatch):
    import mjrescue.envs.trajectory_io as tio

    real = tio.record_episode
    calls = []

    def record(env, policy, seed, path=None):
        calls.append(seed)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(env, policy, seed, path)

    monkeypatch.setattr(tio, "record_episode", record)
    out = tmp_path / "traj"
    args = ["export-trajectories", "formation-smoke", "--controller", "zero", "--episodes",
            "3", "--set", "max_steps=3", "--out", str(out)]
    rc = main(args)
    err = _one_line(capsys)
    assert rc == 130 and "1 of 3 episodes" in err and "episode_0.sqlite" in err
    assert "--force" in err and "run the same command again to continue" not in err
    assert sorted(p.name for p in out.iterdir()) == ["episode_0.sqlite"]
    monkeypatch.setattr(tio, "record_episode", real)
    assert main(args + ["--force"]) == 0  # what the message says does what it says
    assert sorted(p.name for p in out.iterdir()) == [f"episode_{k}.sqlite" for k in range(3)]


# ------------------------------------------------------------ promised ranges
@pytest.mark.parametrize("argv,key", [
    (["--hp", "clip_range=-1"], "clip_range"),
    (["--hp", "clip_range=0"], "clip_range"),
    (["--hp", "target_kl=-1"], "target_kl"),
    (["--hp", "target_kl=0"], "target_kl"),
    (["--hp", "clip_range_vf=0"], "clip_range_vf"),
    (["--hp", "batch_size=1"], "batch_size"),
    (["--algo", "a2c", "--hp", "rms_prop_eps=0"], "rms_prop_eps"),
    (["--algo", "dqn", "--hp", "train_freq=0"], "train_freq"),
    (["--checkpoint-every", "0"], "checkpoint_every"),
    (["--eval-every", "0"], "eval_every"),
    (["--n-copies", "0"], "n_copies"),
    (["--eval-episodes", "0"], "eval_episodes"),
])
def test_out_of_range_training_settings_are_refused(tmp_path, capsys, argv, key):
    out = tmp_path / "run"
    rc = main(["train", "formation-smoke", *argv, "--out", str(out), "--no-progress"])
    err = _one_line(capsys)
    assert rc == 2 and key in err, err
    assert not (out / "config.json").exists()


def test_sweep_eval_episodes_zero_is_refused_before_any_trial(tmp_path, capsys):
    rc = main(["sweep", "formation-smoke", "--eval-episodes", "0", "--seeds", "1",
               "--out", str(tmp_path / "sw")])
    err = _one_line(capsys)
    assert rc == 2 and "eval_episodes" in err and "trial" not in err
    assert not (tmp_path / "sw" / ".trials").exists()


@pytest.mark.parametrize("cmd", ["evaluate", "export-trajectories"])
def test_negative_episode_seed_is_refused(tmp_path, capsys, cmd):
    rc = main([cmd, "formation-smoke", "--controller", "zero", "--seed", "-1",
               "--out", str(tmp_path / "o")])
    err = _one_line(capsys)
    assert rc == 2 and "seed" in err and "integer >= 0" in err


def test_nested_config_value_is_parsed_into_its_dataclass_and_written(tmp_path, capsys):
    from mjrescue.envs.formation.behaviors import BBParams
    from mjrescue.train.factory import parse_env_overrides
    from mjrescue.train.registry import get_preset

    got = parse_env_overrides(get_preset("formation-smoke"), {"bb": '{"goal_gain": 2}'})
    assert got == {"bb": BBParams(goal_gain=2.0)}
    out = tmp_path / "ev"
    rc = main(["evaluate", "formation-smoke", "--controller", "bb", "--episodes", "1",
               "--set", "max_steps=3", "--set", 'bb={"goal_gain": 2}', "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env_kwargs"]["bb"]["goal_gain"] == 2.0
    assert BBParams(**cfg["env_kwargs"]["bb"]) == BBParams(goal_gain=2.0)
    rc = main(["evaluate", "formation-smoke", "--controller", "bb", "--episodes", "1",
               "--set", 'bb={"goal_gain": -2}', "--out", str(out)])
    err = _one_line(capsys)
    assert rc == 2 and "goal_gain" in err


# ------------------------------------------------------------ PettingZoo AEC wrappers
_AEC = [("formation_v0", {"max_steps": 3}), ("evacuation_grid_v0", {"max_steps": 3}),
        ("evacuation_v0", {"max_steps": 3}), ("rescue_city_v0", {})]


def _aec_module(name):
    import importlib

    return importlib.import_module(f"mjrescue.envs.{name}")


def _bad_actions(space):
    if space.shape:  # a Box
        return [np.full(space.shape, np.nan, np.float32), None,
                np.zeros(space.shape[0] + 3, np.float32)]
    return [float("nan"), None, space.n + 5, 2.7]


@pytest.mark.parametrize("name,kw", _AEC, ids=[n for n, _ in _AEC])
def test_aec_env_recovers_after_a_bad_action(name, kw):
    """A bad action raises for the acting agent (named, with what to do) and changes
    nothing: the episode then runs as one with only good actions, step for step."""
    mod = _aec_module(name)
    env, ref = mod.env(**kw), mod.env(**kw)
    env.reset(seed=3)
    ref.reset(seed=3)
    rng = np.random.default_rng(0)
    for n, agent in enumerate(ref.agent_iter(200)):
        assert env.agent_selection == agent
        obs, r, term, trunc, _ = ref.last()
        got = env.last()
        np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(obs))
        assert (got[1], got[2], got[3]) == (r, term, trunc)
        if term or trunc:
            action = None
        else:
            space = ref.action_space(agent)
            action = (rng.uniform(-1, 1, space.shape).astype(np.float32) if space.shape
                      else int(rng.integers(space.n)))
            if n < 4:  # every kind of bad action, in the first turns
                for bad in _bad_actions(space):
                    with pytest.raises(ValueError) as info:
                        env.step(bad)
                    assert repr(agent) in str(info.value) and (
                        "step() again" in str(info.value) or "nothing was stepped"
                        in str(info.value)), str(info.value)
                    assert env.agent_selection == agent
        env.step(action)
        ref.step(action)
    assert not env.agents and not ref.agents


@pytest.mark.parametrize("name,kw", _AEC, ids=[n for n, _ in _AEC])
def test_aec_env_messages_after_the_end_for_dead_agents_and_before_reset(name, kw):
    mod = _aec_module(name)
    with pytest.raises(RuntimeError, match=r"call reset\(\)"):
        mod.raw_env(**kw).step(None)
    env = mod.env(**kw)
    env.reset(seed=0)
    told = False
    for agent in env.agent_iter(10_000):
        _, _, term, trunc, _ = env.last()
        space = env.action_space(agent)
        if (term or trunc) and not told:
            with pytest.raises(ValueError, match=rf"'{agent}' is (terminated|truncated): "
                                                 "its only valid action is None"):
                env.step(space.sample())
            told = True
        env.step(None if term or trunc else space.sample())
    assert told and not env.agents
    with pytest.raises(RuntimeError, match=r"episode is over.*call reset\(\)"):
        env.last()
    raw = mod.raw_env(**kw)
    raw.reset(seed=0)
    for agent in raw.agent_iter(10_000):
        _, _, term, trunc, _ = raw.last()
        raw.step(None if term or trunc else raw.action_space(agent).sample())
    with pytest.raises(RuntimeError, match=r"episode is over.*call reset\(\)"):
        raw.step(None)
    raw.reset(seed=1)  # and it starts again
    assert raw.agents


# ------------------------------------------------------------ dm_env tasks
@pytest.mark.parametrize("value,match", [
    (2.7, "must be an integer"), (np.inf, "must be an integer"),
    (1 + 2j, "must be an integer"), (1e39, r"1e\+39 outside \[0, 4\]"),
    (99, "99 outside"), (-1, "-1 outside"),
])
def test_dm_discrete_action_is_typed_and_range_checked(value, match):
    from mjrescue.envs import dm_suite

    env = dm_suite.load("formation", seed=0, max_steps=5, discrete=True)
    env.reset()
    spec = env.action_spec()
    good = np.zeros(spec.shape, spec.dtype)
    bad = np.zeros(spec.shape, complex if isinstance(value, complex) else float)
    bad[1] = value
    with pytest.raises(ValueError, match=match) as info:
        env.step(bad)
    assert "action row" in str(info.value)
    assert env.step(good).mid()  # refused whole: the next step is the first transition
    env.close()


def test_dm_continuous_action_checks():
    from mjrescue.envs import dm_suite

    env = dm_suite.load("formation", seed=0, max_steps=5)
    env.reset()
    spec = env.action_spec()
    big = np.zeros(spec.shape)
    big[1] = 1e39  # finite: clipped to the bounds in float64, as the Gymnasium envs do
    ref = dm_suite.load("formation", seed=0, max_steps=5)
    ref.reset()
    clipped = big.copy()
    clipped[1] = 1.0
    np.testing.assert_array_equal(env.step(big).observation["observations"],
                                  ref.step(clipped).observation["observations"])
    for value, match in ((np.nan, "NaN or infinite"), (np.inf, "NaN or infinite"),
                         (1 + 2j, "complex")):
        a = np.zeros(spec.shape, complex if isinstance(value, complex) else float)
        a[1] = value
        with pytest.raises(ValueError, match=match):
            env.step(a)
    env.close()
    ref.close()


@pytest.mark.parametrize("args,match", [
    ((3,), "domain must be a domain name"), ((["x"],), "domain must be a domain name"),
    (("formation", 3), "task must be a task name of domain 'formation'.*got 3"),
    (("evacuation", ["simple"]), "task must be a task name of domain 'evacuation'"),
])
def test_dm_load_with_a_task_of_the_wrong_type_names_it(args, match):
    from mjrescue.envs import dm_suite

    with pytest.raises(TypeError, match=match):
        dm_suite.load(*args)


# ------------------------------------------------------------ misleading messages
@pytest.mark.parametrize("cmd,other", [("evaluate", "evacuation-ppo"),
                                       ("evaluate", "formation-smoke-discrete"),
                                       ("video", "evacuation-ppo"),
                                       ("export-trajectories", "evacuation-ppo")])
def test_policy_of_another_preset_names_both_presets(tmp_path, trained, capsys, cmd, other):
    out = tmp_path / ("v.mp4" if cmd == "video" else "o")
    extra = ["--no-progress"] if cmd == "video" else ["--episodes", "1"]
    rc = main([cmd, other, "--policy", str(trained), "--out", str(out), *extra])
    err = _one_line(capsys)
    assert rc == 2 and "'formation-smoke'" in err and f"'{other}'" in err, err
    assert "observations" in err and "actions" in err
    assert not out.exists() or not any(out.iterdir())


def test_policy_on_a_preset_with_the_same_spaces_still_evaluates(tmp_path, trained, capsys):
    rc = main(["evaluate", "formation-smoke", "--policy", str(trained), "--episodes", "1",
               "--set", "max_steps=3", "--out", str(tmp_path / "o")])
    assert rc == 0, capsys.readouterr().err


def test_a_link_at_a_temporary_name_is_never_written_through(tmp_path):
    """The trainer's temporary files (``.model.zip.<pid>.tmp``) are created afresh: a
    link planted at that name is replaced, its target untouched."""
    from mjrescue.train import trainer

    victim = tmp_path / "precious.txt"
    victim.write_text("keep me\n")
    out = tmp_path / "run"
    out.mkdir()
    for name in ("model.zip", "best_model.zip"):
        (out / f".{name}.{os.getpid()}.tmp").symlink_to(victim)
    trainer.train(trainer.resolve_config(
        "formation-smoke", out, timesteps=96, eval_episodes=1, progress=False,
        env_overrides={"max_steps": 10}, hp_overrides={"n_steps": 32},
        best_metric="mean_reward"))
    assert victim.read_text() == "keep me\n"
    assert (out / "model.zip").stat().st_size > 0 and not (out / "model.zip").is_symlink()


def test_video_interrupt_says_nothing_was_written(tmp_path, capsys, monkeypatch):
    from mjrescue.train import evaluation

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluation, "run_episode", interrupted)
    out = tmp_path / "ep.mp4"
    out.write_bytes(b"the previous video")
    rc = main(["video", "formation-smoke", "--controller", "zero", "--out", str(out),
               "--no-progress"])
    err = _one_line(capsys)
    assert rc == 130 and "was not written" in err and "continue" not in err
    assert out.read_bytes() == b"the previous video"
    assert [p.name for p in tmp_path.iterdir()] == ["ep.mp4"]
