"""Exact resume: checkpoints that never change the training, a kill and a resume equal to the uninterrupted run, the model a Baselines-style rule keeps."""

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

from run_helpers import _copy, _Marker, _max_diff, _params, _payload, _rewrite_zip  # noqa: F401,E402


@pytest.mark.parametrize("algo,preset,normalize", [("ppo", "formation-smoke", True),
                                                   ("ppo", "formation-smoke", "reward"),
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


def test_reward_scaling_alone_scales_the_rewards_and_leaves_observations(tmp_path):
    """``normalize="reward"``: VecNormalize divides the rewards by the running std of the
    discounted return (the learner's rollout holds scaled rewards) and hands the
    observations on as the env made them; the saved statistics say so and load back."""
    from mjrescue.train import trainer
    from mjrescue.train.factory import find_vecnormalize, load_vecnormalize

    cfg = trainer.resolve_config("formation-smoke", tmp_path / "r", algo="ppo", timesteps=128,
                                 seed=1, checkpoint_every=64, eval_every=10**6,
                                 eval_episodes=1, progress=False, normalize="reward",
                                 env_overrides={"max_steps": 40}, hp_overrides={"n_steps": 32})
    trainer.train(cfg)
    vn = load_vecnormalize(tmp_path / "r" / "vecnormalize.npz")
    assert (vn.norm_obs, vn.norm_reward) == (False, True)
    assert vn.ret_rms.count > 1 and vn.ret_rms.var > 0
    obs = np.arange(12, dtype=np.float32).reshape(2, 6)
    np.testing.assert_array_equal(vn.normalize_obs(obs), obs)
    r = np.array([1.0, -2.0])
    np.testing.assert_allclose(vn.normalize_reward(r),
                               np.clip(r / np.sqrt(vn.ret_rms.var + vn.epsilon),
                                       -vn.clip_reward, vn.clip_reward), rtol=1e-6)
    with pytest.raises(ValueError, match="normalize must be"):
        trainer.resolve_config("formation-smoke", tmp_path / "x", normalize="rewards")
    assert find_vecnormalize(None) is None
