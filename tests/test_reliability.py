"""Run folders as a trust boundary, run locks, exact resume, typed config parsing,
bounded configs, one-line CLI errors, the env lifecycle and orphan-free workers."""

from __future__ import annotations

import base64
import json
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from mjrescue.train.cli import main


def _params(zip_path):
    """Every tensor of an SB3 zip's parameter files (policy and optimizer)."""
    import io

    import torch

    out = {}
    with zipfile.ZipFile(zip_path) as z:
        for name in z.namelist():
            if name.endswith(".pth") and name != "pytorch_variables.pth":
                state = torch.load(io.BytesIO(z.read(name)), weights_only=True)
                flat = state.get("state", state) if name.endswith("optimizer.pth") else state
                if name.endswith("optimizer.pth"):
                    for k, d in state["state"].items():
                        for kk, v in d.items():
                            out[f"{name}/{k}/{kk}"] = v
                else:
                    for k, v in flat.items():
                        out[f"{name}/{k}"] = v
    return out


def _max_diff(a, b) -> float:
    import torch

    assert a.keys() == b.keys()
    return max(float(torch.max(torch.abs(a[k].double() - b[k].double())))
               if a[k].numel() else 0.0 for k in a)


# ------------------------------------------------------------------ exact resume
@pytest.mark.parametrize("algo,preset,normalize", [("ppo", "formation-smoke", True),
                                                   ("dqn", "formation-smoke-discrete", False)])
def test_resume_from_a_checkpoint_equals_the_uninterrupted_run(tmp_path, monkeypatch, algo,
                                                               preset, normalize):
    """Killed right after its first checkpoint and resumed, a run ends with exactly the
    parameters (and optimizer state) of the same run uninterrupted: max abs diff 0."""
    from mjrescue.train import trainer

    kw = dict(algo=algo, timesteps=768, seed=3, checkpoint_every=256, eval_every=384,
              eval_episodes=1, progress=False, normalize=normalize,
              env_overrides={"max_steps": 40},
              hp_overrides={"n_steps": 64} if algo == "ppo" else {"learning_starts": 50})
    trainer.train(trainer.resolve_config(preset, tmp_path / "whole", **kw))

    real = trainer.Run.checkpoint

    def dies_after_first(self, model):
        rec = real(self, model)
        raise KeyboardInterrupt  # the kill, right after the checkpoint landed

    monkeypatch.setattr(trainer.Run, "checkpoint", dies_after_first)
    with pytest.raises(KeyboardInterrupt, match="--resume --out"):
        trainer.train(trainer.resolve_config(preset, tmp_path / "cut", **kw))
    monkeypatch.setattr(trainer.Run, "checkpoint", real)
    latest = json.loads((tmp_path / "cut" / "checkpoints" / "latest.json").read_text())
    assert 0 < latest["timesteps"] < 768 and not (tmp_path / "cut" / "model.zip").exists()
    trainer.resume(tmp_path / "cut", progress=False)
    a, b = _params(tmp_path / "whole" / "model.zip"), _params(tmp_path / "cut" / "model.zip")
    assert _max_diff(a, b) == 0.0
    if normalize:
        with np.load(tmp_path / "whole" / "vecnormalize.npz") as x, \
                np.load(tmp_path / "cut" / "vecnormalize.npz") as y:
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k])


@pytest.mark.parametrize("algo,preset,normalize", [("ppo", "formation-smoke", True),
                                                   ("dqn", "formation-smoke-discrete", False)])
def test_checkpoints_do_not_change_what_is_learned(tmp_path, algo, preset, normalize):
    """A checkpoint before every rollout and none at all: the same parameters bit for
    bit, and the same training episodes (episodes run on through a checkpoint; each is
    about 40 env steps, longer than a rollout of 16 or 4 steps)."""
    from mjrescue.train import trainer

    kw = dict(algo=algo, timesteps=960, seed=4, eval_every=10**6, eval_episodes=1,
              progress=False, normalize=normalize, env_overrides={"max_steps": 40},
              hp_overrides={"n_steps": 16} if algo == "ppo" else {"learning_starts": 50})
    every = trainer.resolve_config(preset, tmp_path / "every", checkpoint_every=1,
                                   keep_checkpoints=1, **kw)
    never = trainer.resolve_config(preset, tmp_path / "never", checkpoint_every=10**6, **kw)
    m_every, m_never = trainer.train(every), trainer.train(never)
    assert _max_diff(_params(tmp_path / "every" / "model.zip"),
                     _params(tmp_path / "never" / "model.zip")) == 0.0
    assert m_every["train_episodes"] == m_never["train_episodes"] > 0
    assert m_every["train_ep_return_mean"] == m_never["train_ep_return_mean"]


# --------------------------------------------------------------- trust boundary
class _Marker:
    """Unpickled, this creates the file ``path`` (stands in for any code a pickle runs)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _payload(marker) -> dict:
    return {":type:": "<class 'x'>",
            ":serialized:": base64.b64encode(pickle.dumps(_Marker(marker))).decode()}


def _rewrite_zip(src, dst, edit) -> None:
    """Copy an SB3 zip, passing its ``data`` JSON through ``edit``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == "data":
                d = json.loads(raw)
                edit(d)
                raw = json.dumps(d).encode()
            zout.writestr(item, raw)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small finished PPO run (normalized observations) written by the trainer."""
    from mjrescue.train import trainer

    out = tmp_path_factory.mktemp("run") / "ppo"
    trainer.train(trainer.resolve_config(
        "formation-smoke", out, timesteps=128, checkpoint_every=64, eval_every=128,
        eval_episodes=1, progress=False, normalize=True, env_overrides={"max_steps": 20},
        hp_overrides={"n_steps": 32}))
    return out


def _copy(run, dst):
    import shutil

    shutil.copytree(run, dst, ignore=shutil.ignore_patterns(".lock"))
    return dst


def test_trained_run_loads_without_unpickling_anything(trained, monkeypatch):
    """The trainer's own folder loads with every pickled zip entry rebuilt from its
    config: cloudpickle is never called."""
    import cloudpickle

    from mjrescue.train.factory import load_policy

    def boom(*a, **k):
        raise AssertionError("cloudpickle.loads called")

    monkeypatch.setattr(cloudpickle, "loads", boom)
    monkeypatch.setattr(pickle, "load", boom)
    policy = load_policy(trained)
    assert policy.vecnormalize is not None and policy.vecnormalize.obs_rms.count > 0
    assert (trained / "manifest.json").exists() and not list(trained.rglob("*.pkl"))
    sums = json.loads((trained / "manifest.json").read_text())["sha256"]
    assert {"model.zip", "config.json", "vecnormalize.npz"} <= set(sums)
    latest = json.loads((trained / "checkpoints" / "latest.json").read_text())
    assert latest["model"] in latest["sha256"] and latest["vecnormalize"] in latest["sha256"]


@pytest.mark.parametrize("key", ["observation_space", "policy_class", "lr_schedule"])
def test_crafted_model_zip_with_matching_checksums_runs_no_code(trained, tmp_path, key):
    """Even with checksums recomputed by whoever crafted it, a pickled payload in a
    known entry of model.zip is replaced, never unpickled: no marker file."""
    from mjrescue.train.factory import load_policy
    from mjrescue.train.runio import update_manifest

    run = _copy(trained, tmp_path / "run")
    marker = tmp_path / "marker"
    _rewrite_zip(trained / "model.zip", run / "model.zip", lambda d: d.update({key: _payload(marker)}))
    update_manifest(run, ["model.zip"])
    load_policy(run)
    assert not marker.exists()


def test_crafted_model_zip_unknown_pickle_refused(trained, tmp_path):
    from mjrescue.train.factory import load_policy
    from mjrescue.train.runio import RunError, update_manifest

    run = _copy(trained, tmp_path / "run")
    marker = tmp_path / "marker"
    _rewrite_zip(trained / "model.zip", run / "model.zip",
                 lambda d: d.update({"extra_object": _payload(marker)}))
    update_manifest(run, ["model.zip"])
    with pytest.raises(RunError, match="extra_object.*--trust"):
        load_policy(run)
    assert not marker.exists()


def test_changed_model_zip_fails_its_checksum(trained, tmp_path):
    from mjrescue.train.factory import load_policy
    from mjrescue.train.runio import RunError

    run = _copy(trained, tmp_path / "run")
    marker = tmp_path / "marker"
    _rewrite_zip(trained / "model.zip", run / "model.zip",
                 lambda d: d.update({"policy_class": _payload(marker)}))
    with pytest.raises(RunError, match="does not match its checksum"):
        load_policy(run)
    assert not marker.exists()


def test_foreign_model_zip_needs_trust(trained, tmp_path, capsys):
    """A bare zip (no manifest) is refused with the reason and the flag; --trust loads."""
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    marker = tmp_path / "marker"
    _rewrite_zip(trained / "model.zip", foreign / "model.zip",
                 lambda d: d.update({"extra_object": _payload(marker)}))
    rc = main(["evaluate", "formation-smoke", "--policy", str(foreign / "model.zip"),
               "--episodes", "1", "--set", "max_steps=5", "--out", str(tmp_path / "ev")])
    err = capsys.readouterr().err
    assert rc == 1 and "--trust" in err and "cloudpickle" in err and len(err.splitlines()) == 1
    assert not marker.exists()
    benign = tmp_path / "benign"
    benign.mkdir()
    (benign / "model.zip").write_bytes((trained / "model.zip").read_bytes())
    rc = main(["evaluate", "formation-smoke", "--policy", str(benign), "--trust", "--episodes",
               "1", "--set", "max_steps=5", "--out", str(tmp_path / "ev")])
    assert rc == 0


def test_pickled_normalization_file_is_never_read(trained, tmp_path):
    from mjrescue.train.factory import load_policy
    from mjrescue.train.runio import RunError

    run = _copy(trained, tmp_path / "run")
    marker = tmp_path / "marker"
    (run / "vecnormalize.npz").unlink()
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(_Marker(marker)))
    with pytest.raises(RunError, match="pickle"):
        load_policy(run, trust=True)
    assert not marker.exists()


def test_random_bytes_in_normalization_file_named(trained, tmp_path, capsys):
    from mjrescue.train.runio import update_manifest

    run = _copy(trained, tmp_path / "run")
    (run / "vecnormalize.npz").write_bytes(os.urandom(300))
    update_manifest(run, ["vecnormalize.npz"])
    rc = main(["evaluate", "formation-smoke", "--policy", str(run), "--episodes", "1",
               "--out", str(tmp_path / "ev")])
    err = capsys.readouterr().err
    assert rc == 1 and "vecnormalize.npz" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("entry", ["ABS", "../../evil.zip", "../config.json"])
def test_latest_json_paths_outside_the_folder_refused(trained, tmp_path, entry):
    """latest.json naming an absolute path or ../.. is refused before anything is read;
    the file it points at (a zip carrying a payload) is never opened."""
    from mjrescue.train import trainer
    from mjrescue.train.runio import RunError

    run = _copy(trained, tmp_path / "a" / "b" / "run")
    marker = tmp_path / "marker"
    evil = tmp_path / "a" / "evil.zip"
    _rewrite_zip(trained / "model.zip", evil, lambda d: d.update({"x": _payload(marker)}))
    latest_path = run / "checkpoints" / "latest.json"
    latest = json.loads(latest_path.read_text())
    latest["model"] = str(evil) if entry == "ABS" else entry
    latest["timesteps"] = 64
    latest_path.write_text(json.dumps(latest))
    with pytest.raises(RunError, match="outside the run folder"):
        trainer.resume(run, progress=False)
    assert not marker.exists()


def test_changed_algo_in_config_refused(trained, tmp_path, capsys):
    """config.json edited to another learner: its checksum fails; --algo differing from
    the run's is refused too."""
    run = _copy(trained, tmp_path / "run")
    cfg = json.loads((run / "config.json").read_text())
    cfg["train"]["algo"] = "a2c"
    (run / "config.json").write_text(json.dumps(cfg))
    rc = main(["train", "formation-smoke", "--resume", "--out", str(run), "--no-progress"])
    assert rc == 1 and "checksum" in capsys.readouterr().err
    run = _copy(trained, tmp_path / "run2")
    rc = main(["train", "formation-smoke", "--resume", "--algo", "a2c", "--out", str(run),
               "--no-progress"])
    assert rc == 2 and "never loaded into another learner" in capsys.readouterr().err
    rc = main(["train", "formation-smoke", "--resume", "--timesteps", "64", "--out", str(run),
               "--no-progress"])
    assert rc == 2 and "give at least" in capsys.readouterr().err


def test_resume_with_timesteps_extends_the_budget(trained, tmp_path):
    from mjrescue.train import trainer

    run = _copy(trained, tmp_path / "run")
    m = trainer.resume(run, progress=False, timesteps=256)
    assert m["timesteps"] >= 256
    assert json.loads((run / "config.json").read_text())["train"]["timesteps"] == 256


@pytest.mark.parametrize("damage,match", [("no_actions", "no actions file"),
                                          ("short_log", "do not make the checkpoint's"),
                                          ("bad_rng", "generators' state is malformed")])
def test_a_checkpoint_that_cannot_resume_exactly_says_so_in_one_line(trained, tmp_path,
                                                                       capsys, damage, match):
    """An older checkpoint without the action log, a log of the wrong length and a
    malformed generator state (checksums rewritten to match): one line each."""
    from mjrescue.train.runio import sha256_file

    run = _copy(trained, tmp_path / "run")
    ck = run / "checkpoints"
    latest = json.loads((ck / "latest.json").read_text())
    if damage == "no_actions":
        del latest["sha256"][latest.pop("actions")]
    elif damage == "short_log":
        log = np.load(ck / latest["actions"])
        np.save(ck / latest["actions"], log[:-1])
    else:
        (ck / latest["rng"]).write_text(json.dumps({"python": {"version": 3, "state": []}}))
    for name in latest["sha256"]:
        latest["sha256"][name] = sha256_file(ck / name)
    (ck / "latest.json").write_text(json.dumps(latest))
    rc = main(["train", "formation-smoke", "--resume", "--timesteps", "256", "--out", str(run),
               "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and match in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize("content,match", [('"just a string"', "not a training run"),
                                           ("MISSING_SEED", "train.seed is missing"),
                                           ("RANDOM", "not valid JSON")])
def test_damaged_config_json_one_line(trained, tmp_path, capsys, content, match):
    run = _copy(trained, tmp_path / "run")
    (run / "manifest.json").unlink()  # a folder of an older trainer: no checksums to fail
    if content == "MISSING_SEED":
        cfg = json.loads((run / "config.json").read_text())
        del cfg["train"]["seed"]
        (run / "config.json").write_text(json.dumps(cfg))
    elif content == "RANDOM":
        (run / "config.json").write_bytes(os.urandom(200))
    else:
        (run / "config.json").write_text(content)
    rc = main(["train", "formation-smoke", "--resume", "--out", str(run), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and match in err and "config.json" in err and len(err.splitlines()) == 1


def test_sweep_cache_record_of_another_trial_is_ignored(tmp_path):
    """A cache file whose key, seed or parameters are not the trial's is not used, and
    temporary files of cut writes are removed at the next start."""
    from mjrescue.train.sweep import cache_path, episode_trial, make_trials, run_trials
    from mjrescue.train.runio import dumps_strict

    trials = make_trials([{"controller": "zero", "max_steps": 5}], seed=0)
    path = cache_path(tmp_path, episode_trial, trials[0])
    tmp_path.mkdir(exist_ok=True)
    path.write_text(dumps_strict({"key": "other", "seed": trials[0].seed,
                                  "params": trials[0].params, "result": {"planted": 1},
                                  "function": "x"}, exact=True))
    (tmp_path / ".trial.abc.tmp.json").write_text("{")
    rows = run_trials(episode_trial, trials, workers=0, cache_dir=tmp_path, progress=False)
    assert "planted" not in rows[0]
    assert not list(tmp_path.glob(".*.tmp*"))


# ------------------------------------------------------------------ run lock
def test_second_writer_of_a_run_folder_gets_the_holder_pid(tmp_path, capsys):
    from mjrescue.train.runio import RunLock

    out = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\n"
         "from mjrescue.train.runio import RunLock\n"
         f"RunLock({str(out)!r}).acquire()\nprint('held', flush=True)\ntime.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        rc = main(["train", "formation-smoke", "--timesteps", "64", "--out", str(out),
                   "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 1 and f"in use by process {holder.pid}" in err
        assert len(err.splitlines()) == 1 and not (out / "config.json").exists()
    finally:
        holder.kill()  # a kill -9: the kernel drops the lock
        holder.wait()
    with RunLock(out):
        pass


# ---------------------------------------------------------------- CLI errors
@pytest.mark.parametrize("argv,code,needle", [
    (["train", "formation-smoke", "--set", "obstacle_coverage=abc"], 2, "obstacle_coverage"),
    (["train", "formation-smoke", "--set", "discrete=perhaps"], 2, "true or false"),
    (["train", "evacuation-ppo", "--set", "layout=[1]"], 2, "layout"),
    (["train", "formation-smoke", "--hp", "nonsense=1"], 2, "not a hyper-parameter"),
    (["train", "formation-smoke", "--hp", "n_steps=0"], 2, "n_steps"),
    (["train", "formation-smoke", "--set", "render_size=1,2,3"], 2, "render_size"),
    (["video", "formation-smoke", "--controller", "zero", "--out", "OUT/v.txt"], 2, ".mp4"),
    (["video", "formation-smoke", "--controller", "zero", "--out", "OUT"], 2, "a folder"),
    (["train", "formation-smoke", "--out", "FILE"], 2, "is a file"),
    (["train", "formation-smoke", "--out", "FILE/sub"], 2, "cannot create"),
    (["sweep", "formation-smoke", "--backend", "ray", "--address", "127.0.0.1:1",
      "--seeds", "1", "--timesteps", "64"], 1, "no Ray cluster"),
])
def test_cli_errors_are_one_line(tmp_path, capsys, argv, code, needle):
    (tmp_path / "FILE").write_text("x")
    argv = [a.replace("OUT", str(tmp_path)).replace("FILE", str(tmp_path / "FILE"))
            for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "run")]
    import time

    t0 = time.time()
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == code and len(err) == 1 and needle in err[0], err
    assert "Traceback" not in err[0] and time.time() - t0 < 30


def test_set_discrete_false_is_a_bool(tmp_path):
    from mjrescue.train import trainer

    for text, want in (("False", False), ("no", False), ("0", False), ("TRUE", True),
                       ("yes", True), ("1", True)):
        cfg = trainer.resolve_config("formation-smoke", tmp_path, env_overrides={"discrete": text})
        assert cfg.env_kwargs["discrete"] is want
    cfg = trainer.resolve_config("formation-smoke", tmp_path,
                                 env_overrides={"render_size": "(64, 48)", "max_steps": "1e2",
                                                "arena_size": "8"},
                                 hp_overrides={"n_steps": "64", "gamma": "0.9",
                                               "normalize_advantage": "false"})
    assert cfg.env_kwargs["render_size"] == (64, 48) and cfg.env_kwargs["max_steps"] == 100
    assert cfg.env_kwargs["arena_size"] == 8.0 and cfg.algo_kwargs["n_steps"] == 64
    assert cfg.algo_kwargs["normalize_advantage"] is False


def test_make_config_refuses_wrong_types():
    from mjrescue.envs.formation_v0 import parallel_env

    with pytest.raises(ValueError, match="discrete must be true or false, got 'False'"):
        parallel_env(discrete="False")
    with pytest.raises(ValueError, match="n_agents must be an integer"):
        parallel_env(n_agents=3.5)
    assert parallel_env(render_size=[64, 48]).config.render_size == (64, 48)


def test_debug_shows_the_traceback(tmp_path):
    with pytest.raises(ValueError, match="obstacle_coverage"):
        main(["--debug", "train", "formation-smoke", "--set", "obstacle_coverage=abc",
              "--out", str(tmp_path)])


# ------------------------------------------------------------------ lifecycle
def _short(name: str) -> dict:
    return {"rescue_city_v0": {}, "RescueCity-v0": {}}.get(name, {"max_steps": 6})


def _gym_ids():
    import mjrescue.envs as menvs

    return sorted(menvs.GYM_IDS)


def _pz_names():
    import mjrescue.envs as menvs

    return sorted(menvs.PARALLEL_ENVS)


@pytest.mark.parametrize("name", _pz_names())
def test_parallel_env_lifecycle(name):
    """PettingZoo parallel envs: step before reset raises, an empty step of a live
    episode raises (it would advance time), step after the end raises."""
    import mjrescue.envs as menvs

    env = menvs.PARALLEL_ENVS[name].parallel_env(**_short(name.replace("_v0", "") and name))
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: env.action_space(a).sample() for a in env.possible_agents})
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step({})
    for _ in range(100_000):
        if not env.agents:
            break
        env.step({a: env.action_space(a).sample() for a in env.agents})
    assert not env.agents
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=1)
    assert env.agents
    env.close()


@pytest.mark.parametrize("env_id", _gym_ids())
def test_gym_env_lifecycle(env_id):
    """Gymnasium envs: step before reset raises, step after termination/truncation raises."""
    import gymnasium

    env = gymnasium.make(env_id, **_short(env_id.split("/")[-1])).unwrapped
    env.action_space.seed(0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())
    env.reset(seed=0)
    for _ in range(100_000):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            break
    assert term or trunc
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())
    env.reset(seed=1)
    env.step(env.action_space.sample())
    env.close()


def _self_checked_ids():
    import mjrescue.envs as menvs

    return sorted(menvs.SELF_CHECKED_IDS)


@pytest.mark.parametrize("env_id", _self_checked_ids())
def test_self_checked_ids_keep_the_wrappers_guarantees(env_id):
    """The ids registered without Gymnasium's OrderEnforcing and PassiveEnvChecker keep
    what those wrappers gave, on what ``gym.make`` returns: ``ResetNeeded`` for a step
    or render before reset (and for a step after the episode ended), the step limit
    ended by the env itself (no TimeLimit), the spec, and Gymnasium's env checker."""
    import warnings

    import gymnasium
    from gymnasium.error import ResetNeeded
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(env_id, max_steps=6, render_mode="rgb_array")
    assert not isinstance(env, gymnasium.Wrapper)  # nothing between the caller and the env
    assert env.spec.id == env_id and env.spec.max_episode_steps is None
    assert env.spec.kwargs["max_steps"] == 6
    env.action_space.seed(0)
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(env.action_space.sample())
    with pytest.raises(ResetNeeded, match="reset"):
        env.render()
    env.reset(seed=0)
    assert env.render().ndim == 3
    zero = np.zeros(env.action_space.shape, env.action_space.dtype)
    for t in range(1, 7):
        _, _, term, trunc, _ = env.step(zero)  # standing still: no goal reached
        assert not term and trunc == (t == 6)
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(zero)
    env.close()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        check_env(gymnasium.make(env_id), skip_render_check=True)
    checked = gymnasium.make(env_id, disable_env_checker=False)  # the checker on request
    assert isinstance(checked, gymnasium.wrappers.PassiveEnvChecker)
    checked.reset(seed=0)
    checked.step(checked.action_space.sample())


# --------------------------------------------------------- bounds and physics
@pytest.mark.parametrize("module,kw,needle", [
    ("formation_v0", {"formation_spacing": 0.15, "agent_radius": 0.6}, "cannot start"),
    ("formation_v0", {"formation": "diamond", "n_agents": 16, "formation_spacing": 0.1},
     "cannot start"),
    ("formation_v0", {"agent_gear": 1000.0}, "pass through walls"),
    ("formation_v0", {"arena_size": 1e6}, "arena_size must be <="),
    ("formation_v0", {"arena_size": 200.0}, "arena_size must be <="),
    ("formation_v0", {"render_size": (100_000, 10)}, "render_size"),
    ("formation_v0", {"max_steps": 10**9}, "max_steps must be <="),
    ("evacuation_v0", {"max_speed": 30.0}, "pass through walls"),
    ("evacuation_grid_v0", {"n_agents": 10**6}, "n_agents must be <="),
    ("evacuation_grid_v0", {"render_cell_px": 100_000}, "render_cell_px must be <="),
    ("rescue_city_v0", {"n_refuges": 10_000}, "n_refuges must be <="),
    ("rescue_city_v0", {"n_buildings": 10**6}, "n_buildings must be <="),
    ("rescue_city_v0", {"n_brigades": 1000}, "n_brigades must be <="),
])
def test_configs_are_bounded_and_physically_valid(module, kw, needle):
    """Sizes that would spin, exhaust memory or crash MuJoCo, overlapping spawns and
    speeds that tunnel through walls: a ValueError naming the field, at once."""
    import time

    import mjrescue.envs as menvs

    t0 = time.time()
    with pytest.raises(ValueError, match=needle):
        menvs.PARALLEL_ENVS[module].parallel_env(**kw)
    assert time.time() - t0 < 5


def test_evacuation_starts_never_overlap():
    """Start jitter never makes two robots overlap (it shrinks for such a draw)."""
    from mjrescue.envs import evacuation_v0

    env = evacuation_v0.parallel_env(n_agents=4, agent_radius=0.18)
    for seed in range(40):
        env.reset(seed=seed)
        p = env.positions()
        d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
        assert d[~np.eye(4, dtype=bool)].min() > 2 * 0.18


def test_robot_leaving_the_world_is_a_physics_error():
    from mjrescue.envs import evacuation_v0

    env = evacuation_v0.parallel_env(n_agents=2)
    env.reset(seed=0)
    env.data.qpos[env.index.agent_qpos[1]] = (-5.0, 3.0)  # as if it tunnelled out
    with pytest.warns(RuntimeWarning, match="left the world"):
        _, _, _, trunc, info = env.step({a: np.zeros(2) for a in env.agents})
    assert all(trunc.values()) and "left the world" in info["agent_0"]["physics_error"]


# ------------------------------------------------------------------ Ctrl-C
def test_ctrl_c_in_train_says_where_it_stands(tmp_path, monkeypatch, capsys):
    from mjrescue.train import trainer

    real = trainer.Run.checkpoint

    def interrupted(self, model):
        real(self, model)
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer.Run, "checkpoint", interrupted)
    out = tmp_path / "run"
    rc = main(["train", "formation-smoke", "--timesteps", "256", "--checkpoint-every", "64",
               "--hp", "n_steps=32", "--set", "max_steps=20", "--no-progress", "--out",
               str(out)])
    lines = capsys.readouterr().err.strip().splitlines()
    # the start's notes on how the frequencies fall on rollouts, then the Ctrl-C line
    notes = [s for s in lines if " is not a multiple of the rollout " in s]
    err = [s for s in lines if s not in notes]
    assert len(notes) == 2 and all(s.startswith("train: --") for s in notes)
    assert rc == 130 and len(err) == 1
    assert "newest checkpoint is at 96 of 256" in err[0] and f"--resume --out {out}" in err[0]
    monkeypatch.setattr(trainer.Run, "checkpoint", real)
    assert main(["train", "formation-smoke", "--resume", "--no-progress", "--out",
                 str(out)]) == 0


@pytest.mark.parametrize("argv", [["sweep", "formation-smoke", "--seeds", "1"],
                                  ["reproduce", "rescue-qlearning", "--quick"]])
def test_ctrl_c_in_sweep_and_reproduce_one_line(tmp_path, monkeypatch, capsys, argv):
    from mjrescue.train import registry, sweep

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "_run_local", interrupted)
    monkeypatch.setattr(sweep, "call_trial", interrupted)
    registry.load_all()
    if argv[0] == "reproduce" and argv[1] not in registry.REPORTS:
        argv[1] = sorted(registry.REPORTS)[0]
    rc = main(argv + ["--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 130 and len(err) == 1 and "interrupted" in err[0], err
    assert "same command" in err[0]


# ------------------------------------------------------------ orphan workers
_ORPHAN_SCRIPT = r"""
import os, sys, time
from mjrescue.train.sweep import make_trials, run_trials
D = sys.argv[1]
def slow(params, seed):
    open(os.path.join(D, f"worker_{os.getpid()}"), "w").close()
    time.sleep(120)
    return {}
run_trials(slow, make_trials([{"i": i} for i in range(2)], 0), workers=2, progress=False)
"""


def test_pool_workers_die_with_their_parent(tmp_path):
    """kill -9 of the sweep's process: its pool workers end too (PR_SET_PDEATHSIG)."""
    import signal
    import time

    parent = subprocess.Popen([sys.executable, "-c", _ORPHAN_SCRIPT, str(tmp_path)])
    try:
        deadline = time.time() + 60
        while len(list(tmp_path.glob("worker_*"))) < 2 and time.time() < deadline:
            time.sleep(0.1)
        pids = [int(p.name.split("_")[1]) for p in tmp_path.glob("worker_*")]
        assert len(pids) == 2
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()

    def alive(pid):
        try:
            state = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            return False
        return "\nState:\tZ" not in state

    deadline = time.time() + 10
    while any(alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in pids)


def test_random_bytes_in_metrics_csv_named(trained, tmp_path, capsys):
    run = _copy(trained, tmp_path / "run")
    (run / "metrics.csv").write_bytes(b"\xff\xfe" + os.urandom(200))
    rc = main(["train", "formation-smoke", "--resume", "--out", str(run), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "metrics.csv is corrupt" in err[0]


def test_sweep_grid_value_checked_before_any_trial(tmp_path, capsys):
    rc = main(["sweep", "formation-smoke", "--seeds", "1", "--grid", "env.discrete=maybe",
               "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "discrete" in err[0]
    assert not (tmp_path / "s" / "runs").exists()


@pytest.mark.slow
def test_kill_9_then_resume_equals_the_uninterrupted_run(tmp_path):
    """A real ``kill -9`` at whatever moment after the first checkpoint, then
    ``--resume``: the parameters of the uninterrupted run (max abs diff 0, CPU)."""
    import signal
    import time

    args = ["formation-smoke", "--timesteps", "1536", "--seed", "5", "--checkpoint-every",
            "256", "--eval-every", "768", "--eval-episodes", "1", "--hp", "n_steps=64",
            "--set", "max_steps=40", "--no-progress"]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    cmd = [sys.executable, "-m", "mjrescue.train", "train", *args]
    subprocess.run(cmd + ["--out", str(tmp_path / "whole")], check=True, env=env,
                   capture_output=True)
    cut = tmp_path / "cut"
    p = subprocess.Popen(cmd + ["--out", str(cut)], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (cut / "checkpoints" / "latest.json").exists() and time.time() < deadline:
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not (cut / "model.zip").exists(), "the run finished before the kill"
    r = subprocess.run([sys.executable, "-m", "mjrescue.train", "train", "formation-smoke",
                        "--resume", "--no-progress", "--out", str(cut)], env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    a, b = _params(tmp_path / "whole" / "model.zip"), _params(cut / "model.zip")
    assert _max_diff(a, b) == 0.0


def test_the_baselines_rule_keeps_the_model_deepq_learn_would_return(tmp_path):
    """Baselines' ``deepq.learn``: after ``learning_starts``, with more than 100 finished
    episodes, the mean return of the last 100 rounded to 0.1 must beat the best so far
    (a tie after rounding keeps the earlier model)."""
    from collections import deque

    from mjrescue.train import trainer

    cfg = trainer.resolve_config("formation-smoke-discrete", tmp_path, algo="ddqn",
                                 best_rule="baselines", progress=False)
    run = trainer.Run(cfg)
    tmp_path.mkdir(exist_ok=True)

    class Model:
        learning_starts = 1000
        num_timesteps = 500
        ep_info_buffer = deque(maxlen=100)
        saves = 0

        def save(self, f):
            Model.saves += 1
            f.write(b"model")

    m = Model()
    m.ep_info_buffer.extend({"r": 10.0} for _ in range(100))
    run.train_episodes = 100
    run.baselines_check(m)
    assert run.best is None  # before learning_starts
    m.num_timesteps, run.train_episodes = 20_000, 99
    run.baselines_check(m)
    assert run.best is None  # 100 finished episodes are needed
    run.train_episodes = 150
    run.baselines_check(m)
    assert run.best == {"timesteps": 20_000, "value": 10.0} and Model.saves == 1
    m.ep_info_buffer.extend({"r": 10.04} for _ in range(100))
    m.num_timesteps = 30_000
    run.baselines_check(m)
    assert run.best["timesteps"] == 20_000  # 10.04 rounds to 10.0: no gain
    m.ep_info_buffer.extend([{"r": 10.0}] * 50 + [{"r": 10.2}] * 50)
    m.num_timesteps = 40_000
    run.baselines_check(m)
    assert run.best == {"timesteps": 40_000, "value": 10.1} and Model.saves == 2
    assert (tmp_path / "best_model.zip").read_bytes() == b"model"
    with pytest.raises(ValueError, match="give one of the two"):
        trainer.resolve_config("formation-smoke", tmp_path, best_rule="baselines",
                               best_metric="mean_reward")
    with pytest.raises(ValueError, match="best_rule must be one of"):
        trainer.resolve_config("formation-smoke", tmp_path, best_rule="last")
