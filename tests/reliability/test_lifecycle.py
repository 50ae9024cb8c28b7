"""The env lifecycle across every registered env: create, step, close, reset, determinism."""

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
