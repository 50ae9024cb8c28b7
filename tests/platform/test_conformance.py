"""Conformance suite over every registered Gymnasium id and PettingZoo module.

New envs plug in by registering (``mjrescue.envs.GYM_IDS`` / ``PARALLEL_ENVS``);
no new test code is needed.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import mjrescue.envs as menvs
from mjrescue.models.builder import unnamed_elements

GYM_IDS = sorted(menvs.GYM_IDS)
PZ_MODULES = sorted(menvs.PARALLEL_ENVS)


def _pz(name, **kw):
    return menvs.PARALLEL_ENVS[name].parallel_env(**kw)


def _rollout_digest(name: str, seed: int, steps: int = 30) -> str:
    env = _pz(name)
    obs, infos = env.reset(seed=seed)
    h = hashlib.sha256()
    for a in sorted(obs):
        h.update(np.ascontiguousarray(obs[a]).tobytes())
    for a in env.possible_agents:
        env.action_space(a).seed(seed)
    for _ in range(steps):
        if not env.agents:
            break
        acts = {a: env.action_space(a).sample() for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        for a in sorted(obs):
            h.update(np.ascontiguousarray(obs[a]).tobytes())
            h.update(np.float64(rew[a]).tobytes())
    env.close()
    return h.hexdigest()


def test_registry_not_empty():
    assert {"mjrescue/Formation-v0", "mjrescue/Formation-v1"} <= set(GYM_IDS)
    assert {"formation_v0", "formation_v1"} <= set(PZ_MODULES)
    assert {"mjrescue/Formation-v0", "mjrescue/Formation-v1"} <= menvs.SELF_CHECKED_IDS
    assert menvs.PETTINGZOO_IDS["mjrescue/formation-v1"] == "formation_v1"
    for name, mod in menvs.PARALLEL_ENVS.items():
        assert callable(getattr(mod, "parallel_env", None)), name


# ----------------------------------------------------------------- Gymnasium
@pytest.mark.parametrize("env_id", GYM_IDS)
def test_gym_check_env(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_gym_obs_finite_in_space_and_fresh(env_id):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=3)
    env.action_space.seed(3)
    prev = obs
    for _ in range(40):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs))
        assert env.observation_space.contains(obs), (env_id, obs)
        assert np.isfinite(r)
        assert obs is not prev and not np.shares_memory(obs, prev)
        prev = obs
        if term or trunc:
            obs, _ = env.reset()
            prev = obs
    env.close()


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_gym_seeded_determinism(env_id):
    def run():
        env = gym.make(env_id)
        obs, info = env.reset(seed=11)
        env.action_space.seed(11)
        out = [obs.copy()]
        for _ in range(20):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            out.append(np.append(obs, r))
            if term or trunc:
                break
        env.close()
        return out

    a, b = run(), run()
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_gym_render_frame(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 5.0, "blank frame"
    env.close()


# ----------------------------------------------------------------- PettingZoo
@pytest.mark.parametrize("name", PZ_MODULES)
def test_parallel_api(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        parallel_api_test(_pz(name), num_cycles=60)


@pytest.mark.parametrize("name", PZ_MODULES)
def test_parallel_seed(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        parallel_seed_test(lambda: _pz(name))


@pytest.mark.parametrize("name", PZ_MODULES)
def test_parallel_obs_finite_in_space_and_fresh(name):
    env = _pz(name)
    obs, _ = env.reset(seed=5)
    for a in env.possible_agents:
        env.action_space(a).seed(5)
    for _ in range(50):
        if not env.agents:
            obs, _ = env.reset()
        acts = {a: env.action_space(a).sample() for a in env.agents}
        new, rew, term, trunc, infos = env.step(acts)
        for a, o in new.items():
            assert np.all(np.isfinite(o)), (name, a)
            assert env.observation_space(a).contains(o), (name, a, o)
            if a in obs:
                assert not np.shares_memory(o, obs[a]), "observation array reused"
            assert np.isfinite(rew[a])
        obs = new
    env.close()


@pytest.mark.parametrize("name", PZ_MODULES)
def test_parallel_determinism_across_processes(name):
    here = _rollout_digest(name, seed=7)
    code = (
        "import sys; sys.path.insert(0, %r); import test_conformance as t; "
        "print(t._rollout_digest(%r, seed=7))" % (str(__import__("pathlib").Path(__file__).parent), name)
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=300)
    assert out.stdout.strip().splitlines()[-1] == here


@pytest.mark.parametrize("name", PZ_MODULES)
def test_parallel_render_and_names(name):
    env = _pz(name, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 5.0, "blank frame"
    model = getattr(env, "model", None)
    if model is not None:
        assert unnamed_elements(model) == []
    env.close()


@pytest.mark.parametrize("name", PZ_MODULES)
def test_unknown_config_key_lists_valid(name):
    with pytest.raises(ValueError, match="valid"):
        _pz(name, no_such_key=1)


def test_digest_is_json_safe():
    json.dumps(_rollout_digest("formation_v0", seed=1, steps=2))


# ------------------------------------------------------ PettingZoo AEC and state
@pytest.mark.parametrize("name", PZ_MODULES)
def test_aec_api(name):
    """Every module's ``env()`` passes PettingZoo's AEC api_test (the AEC form made by
    PettingZoo's own conversion, order enforced)."""
    from pettingzoo.test import api_test

    mod = menvs.PARALLEL_ENVS[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        api_test(mod.env(), num_cycles=40)
    from pettingzoo.utils.wrappers import OrderEnforcingWrapper

    assert not isinstance(mod.raw_env(), OrderEnforcingWrapper)  # the AEC env itself
    assert isinstance(mod.env(), OrderEnforcingWrapper)
    with pytest.raises(Exception):
        mod.env().step(0)  # OrderEnforcingWrapper: step before reset


@pytest.mark.parametrize("name", PZ_MODULES)
def test_state_in_state_space(name):
    """``state()`` lies in ``state_space`` through an episode (PettingZoo's state_test),
    and it is the whole state: it changes when the env moves."""
    from pettingzoo.test import state_test

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        state_test(menvs.PARALLEL_ENVS[name].env(), _pz(name), num_cycles=30)
    par = _pz(name)
    par.reset(seed=1)
    s0 = par.state().copy()
    for a in par.possible_agents:
        par.action_space(a).seed(1)
    for _ in range(5):
        if par.agents:
            par.step({a: par.action_space(a).sample() for a in par.agents})
    assert par.state_space.contains(par.state())
    assert not np.array_equal(s0, par.state())


@pytest.mark.parametrize("name", PZ_MODULES)
def test_pettingzoo_registry(name):
    import pettingzoo

    pid = next(i for i, m in menvs.PETTINGZOO_IDS.items() if m == name)
    aec = pettingzoo.make("aec", pid)
    aec.reset(seed=0)
    assert aec.agents == aec.possible_agents
    par = pettingzoo.make("parallel", pid)
    assert type(par) is type(_pz(name))
