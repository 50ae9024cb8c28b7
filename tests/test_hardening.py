"""Bad input gets a clear error; physics faults are contained; random layouts
never hang. Parametrized over every registered env, like the conformance suite."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mjrescue.envs as menvs

PZ_MODULES = sorted(menvs.PARALLEL_ENVS)
GYM_IDS = sorted(menvs.GYM_IDS)
EXAMPLES = int(os.environ.get("MJRESCUE_HYPOTHESIS_EXAMPLES", "8"))


def _pz(name, **kw):
    return menvs.PARALLEL_ENVS[name].parallel_env(**kw)


def _a_valid_action(env, agent):
    sp = env.action_space(agent)
    sp.seed(0)
    return sp.sample()


# ------------------------------------------------------------------ actions
@pytest.mark.parametrize("name", PZ_MODULES)
def test_bad_actions_raise_value_error_naming_agent(name):
    env = _pz(name)
    env.reset(seed=0)
    agent = env.agents[0]
    sp = env.action_space(agent)
    good = {a: _a_valid_action(env, a) for a in env.agents}
    bad_values = []
    if isinstance(sp, gym.spaces.Box):
        bad_values = [np.full(sp.shape, np.nan), np.full(sp.shape, np.inf),
                      np.zeros((sp.shape[0] + 1,)), np.array(["a"] * sp.shape[0])]
    elif isinstance(sp, gym.spaces.Discrete):
        bad_values = [sp.start + sp.n, -1 + sp.start, 1.5, "x", np.nan]
    for bad in bad_values:
        acts = dict(good)
        acts[agent] = bad
        with pytest.raises(ValueError, match=agent):
            env.step(acts)
    with pytest.raises(ValueError, match="missing action"):
        env.step({a: v for a, v in good.items() if a != agent})
    with pytest.raises(ValueError):
        env.step({**good, "nobody": good[agent]})
    env.close()


@pytest.mark.parametrize("name", PZ_MODULES)
def test_box_actions_outside_bounds_are_clipped(name):
    env = _pz(name)
    sp = env.action_space(env.possible_agents[0])
    if not isinstance(sp, gym.spaces.Box):
        pytest.skip("discrete actions")

    def run(scale):
        env.reset(seed=1)
        out = []
        for _ in range(5):
            if not env.agents:
                break
            obs, *_ = env.step({a: np.ones(sp.shape, sp.dtype) * scale for a in env.agents})
            out.append(np.concatenate([obs[a] for a in sorted(obs)]))
        return out

    for x, y in zip(run(1.0), run(50.0)):
        np.testing.assert_array_equal(x, y)


# ------------------------------------------------------------------ configs
@pytest.mark.parametrize("env_id", GYM_IDS)
def test_gym_make_unknown_key_lists_valid_keys(env_id):
    with pytest.raises(ValueError, match="valid keys"):
        gym.make(env_id, definitely_not_a_key=3)


@pytest.mark.parametrize("name", PZ_MODULES)
def test_config_is_frozen_dataclass(name):
    env = _pz(name)
    cfg = env.config
    assert dataclasses.is_dataclass(cfg)
    f = dataclasses.fields(cfg)[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(cfg, f.name, getattr(cfg, f.name))
    env.close()


def _field_strategy(f: dataclasses.Field, default):
    if isinstance(default, bool):
        return st.booleans()
    if isinstance(default, int):
        lo, hi = min(default - 3, default // 2), max(default + 3, default + default // 2)
        return st.integers(lo, hi)
    if isinstance(default, float):
        if default == 0.0:
            return st.floats(-0.5, 1.0, allow_nan=False)
        lo, hi = sorted((default * 0.3, default * 1.7))
        return st.one_of(st.floats(lo, hi, allow_nan=False), st.just(-abs(default)),
                         st.just(0.0))
    return st.just(default)


def _config_strategy(cfg_cls):
    base = cfg_cls()
    skip = set(getattr(cfg_cls, "hypothesis_skip", ()))
    draws = {}
    for f in dataclasses.fields(cfg_cls):
        if not f.init or f.name in skip or f.name.startswith("render"):
            continue
        draws[f.name] = _field_strategy(f, getattr(base, f.name))
    return st.fixed_dictionaries({}, optional=draws)


@pytest.mark.parametrize("name", PZ_MODULES)
def test_config_space_property(name):
    """Over random configs: either a ValueError naming a field, or an env that
    builds, resets, takes 50 random steps with finite in-space observations,
    never spawns robots overlapping and holds its own invariants."""
    probe = _pz(name)
    cfg_cls = type(probe.config)
    field_names = [f.name for f in dataclasses.fields(cfg_cls)]
    probe.close()

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(_config_strategy(cfg_cls), st.integers(0, 2**16))
    def check(kwargs, seed):
        try:
            env = _pz(name, **kwargs)
        except ValueError as err:
            assert any(fn in str(err) for fn in field_names), f"error names no field: {err}"
            return
        obs, _ = env.reset(seed=seed)
        _spawn_ok(env)
        inv = getattr(env, "invariants", None)
        if inv is not None:
            assert inv() == [], inv()
        for a in env.possible_agents:
            env.action_space(a).seed(seed)
        for _ in range(50):
            if not env.agents:
                env.reset(seed=seed + 1)
                continue
            obs, rew, term, trunc, info = env.step(
                {a: env.action_space(a).sample() for a in env.agents})
            for a, o in obs.items():
                assert np.all(np.isfinite(o))
                assert env.observation_space(a).contains(o)
        env.close()

    check()


def _spawn_ok(env):
    if not (hasattr(env, "positions") and hasattr(env, "agent_spec")):
        return
    p = env.positions()
    r = env.agent_spec.radius
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9
    assert d.min() >= 2 * r, "robots spawned overlapping"


# ------------------------------------------------------------------ physics
@pytest.mark.parametrize("name", PZ_MODULES)
def test_physics_fault_is_contained(name):
    env = _pz(name)
    if not hasattr(env, "data") or not hasattr(env, "_physics_error"):
        pytest.skip("no MuJoCo physics in this env")
    env.reset(seed=0)
    env.data.qvel[:] = np.nan
    acts = {a: _a_valid_action(env, a) for a in env.agents}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obs, rew, term, trunc, info = env.step(acts)
    assert any("physics error" in str(w.message) for w in caught)
    for a in acts:
        assert trunc[a] and not term[a]
        assert "physics_error" in info[a]
        assert np.all(np.isfinite(obs[a]))
        assert np.isfinite(rew[a])
    assert env.agents == []
    env.reset(seed=1)  # and the env is usable again
    env.close()


# ---------------------------------------------------------------- rendering
def test_missing_gl_backend_names_the_choices():
    code = (
        "import os; os.environ['MUJOCO_GL']='glfw'; os.environ.pop('DISPLAY', None)\n"
        "from mjrescue.envs import formation_v0\n"
        "env = formation_v0.parallel_env(render_mode='rgb_array'); env.reset(seed=0)\n"
        "try:\n    env.render()\nexcept RuntimeError as e:\n    print('ERR', e)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env=env)
    text = out.stdout + out.stderr
    assert "MUJOCO_GL=egl" in text and "libegl1" in text and "osmesa" in text, text


# ---------------------------------------------------------------- invariants
def test_city_invariants_catch_a_cut_road_graph():
    import copy

    import scipy.sparse as sp

    from mjrescue.models.city import CityConfig, generate_city

    city = generate_city(CityConfig(n_buildings=40), seed=0)
    assert city.invariants() == []
    cut = copy.copy(city)
    cut.graph = sp.csr_matrix(city.graph.shape)
    cut.node_dist = np.where(np.eye(len(city.node_xy), dtype=bool), 0.0, np.inf)
    problems = cut.invariants()
    assert any("separate parts" in p for p in problems)
    assert any("no road to a refuge" in p for p in problems)


def test_evacuation_invariants_catch_a_sealed_exit():
    import dataclasses

    from mjrescue.envs import evacuation_grid_v0

    env = evacuation_grid_v0.parallel_env(layout="simple")
    assert env.invariants() == []
    grid = env.task.grid
    sealed = dataclasses.replace(grid, blocked=grid.blocked | grid.exits) if \
        dataclasses.is_dataclass(grid) else None
    if sealed is None:
        pytest.skip("grid is not a dataclass")
    env.task = dataclasses.replace(env.task, grid=sealed) if dataclasses.is_dataclass(
        env.task) else env.task
    assert env.invariants() != []
