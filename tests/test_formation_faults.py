"""Physics faults are one contract on every step path (envs/base.py, FAULT_*).

A robot outside the walled world (:func:`mjrescue.envs.base.world_bounds`) truncates
the episode of every robot with ``info["physics_error"]`` naming it, on the numpy
hooks, the compiled single step (dict and one-robot), the batched C step (compiled
and hooks) and the Warp step on Warp's CPU device; and the tunnelling guard of
:class:`~mjrescue.envs.formation.env.FormationConfig` reads the env's own 0.1 s step.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from mjrescue.envs import formation_v0
from mjrescue.envs.base import world_bounds
from mjrescue.envs.batched import BatchedVecEnv
from mjrescue.envs.formation.env import PHYSICS_STEP, FormationConfig, FormationParallelEnv

OUT = (-5.0, 3.0)  # far beyond the left wall
NEEDLE = "robot agent_1 left the world at (-5, 3) m"


class _NumpyHooks(FormationParallelEnv):
    """Hooks of its own: the base's step and the numpy ``_sense`` / ``_evaluate``."""

    def _before_physics(self):
        super()._before_physics()

    def _evaluate(self):
        return super()._evaluate()


class _Hooked(FormationParallelEnv):
    """The base's step with the compiled ``_finish_step``."""

    def _before_physics(self):
        super()._before_physics()


def _teleport(env) -> None:
    env.data.qpos[env.index.agent_qpos[1]] = OUT
    env.data.qvel[env.index.agent_qvel[1]] = 0.0


@pytest.mark.parametrize("cls", [_NumpyHooks, _Hooked, FormationParallelEnv])
def test_a_robot_that_left_the_world_truncates_every_single_env_path(cls):
    env = cls()
    env.reset(seed=0)
    if cls is FormationParallelEnv:
        assert env._fast().fused
    _teleport(env)
    with pytest.warns(RuntimeWarning, match="left the world"):
        obs, rew, term, trunc, info = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert all(trunc.values()) and not any(term.values())
    assert all(NEEDLE in info[a]["physics_error"] for a in env.possible_agents)
    assert all(r == 0.0 for r in rew.values())
    assert all((o == 0).all() for o in obs.values())
    assert env.agents == []


def test_the_one_robot_step_reports_the_same_fault():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    _teleport(env)
    with pytest.warns(RuntimeWarning, match="left the world"):
        obs, r, term, trunc, info = env._step_agent("agent_0", np.zeros(2, np.float32))
    assert trunc and not term and r == 0.0 and NEEDLE in info["physics_error"]
    assert env.agents == []


@pytest.mark.parametrize("vectorized", [True, False])
def test_the_batched_c_step_reports_the_fault_for_that_copy_alone(vectorized):
    venv = BatchedVecEnv(formation_v0.parallel_env, 2, vectorized=vectorized)
    assert venv.vectorized == vectorized
    venv.reset()
    n, nq = venv.n_agents, venv.model.nq
    adr = venv.envs[1].index.agent_qpos[1]
    if vectorized:  # the batch's state rows: time, qpos, qvel, ...
        venv._state0[1, 1 + np.asarray(adr)] = OUT
    else:
        _teleport(venv.envs[1])
    with pytest.warns(RuntimeWarning, match="left the world"):
        obs, rew, done, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
    assert done[n:].all() and not done[:n].any()
    assert all(NEEDLE in infos[s]["physics_error"] and infos[s]["TimeLimit.truncated"]
               for s in range(n, 2 * n))
    assert (rew[n:] == 0).all() and not any("physics_error" in infos[s] for s in range(n))
    assert nq > 0 and np.isfinite(obs).all()


@pytest.mark.slow
def test_the_warp_step_reports_the_fault_for_that_copy_alone():
    pytest.importorskip("mujoco_warp", reason="the warp extra: pip install 'mjrescue[warp]'")
    venv = BatchedVecEnv(formation_v0.parallel_env, 2, backend="warp", device="cpu")
    venv.reset()
    n = venv.n_agents
    q = venv.batch.d.qpos.numpy()
    q[1, np.asarray(venv.template.index.agent_qpos[1])] = OUT
    venv.batch.d.qpos.assign(q)
    with pytest.warns(RuntimeWarning, match="left the world"):
        obs, rew, done, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
    assert done[n:].all() and not done[:n].any()
    assert all(NEEDLE in infos[s]["physics_error"] for s in range(n, 2 * n))
    assert (rew[n:] == 0).all() and not any("physics_error" in infos[s] for s in range(n))


def test_world_bounds_are_the_arena_and_its_walls():
    env = formation_v0.parallel_env(arena_size=6.0)
    np.testing.assert_array_equal(world_bounds(env.scene.arena), [-0.1, -0.1, 6.1, 6.1])


# ------------------------------------------------------------ the tunnelling guard
def _largest_gear(c: FormationConfig) -> float:
    return 0.999 * c.agent_radius / PHYSICS_STEP * c.agent_damping


def test_the_tunnelling_guard_reads_the_envs_step():
    assert PHYSICS_STEP == FormationParallelEnv.timestep * FormationParallelEnv.frame_skip
    c = FormationConfig()
    # 15 N: 4.5 m/s, 0.45 m a 0.1 s step (a 0.01 s step would have let it through)
    with pytest.raises(ValueError, match=r"0\.45 m per physics step \(0\.1 s\).*pass through"):
        FormationConfig(agent_gear=15.0)
    with pytest.raises(ValueError, match="pass through walls"):
        FormationConfig(agent_gear=1.002 * _largest_gear(c) / 0.999)
    FormationConfig(agent_gear=1.2 * c.agent_gear)  # the report's sensitivity
    FormationConfig(agent_gear=_largest_gear(c))


def test_at_the_largest_gear_the_guard_allows_a_robot_stays_out_of_the_wall():
    c = FormationConfig()
    env = formation_v0.parallel_env(agent_gear=_largest_gear(c), residual=False,
                                    max_steps=80)
    env.reset(seed=0)
    lowest = np.inf
    push = np.array([-1.0, 0.0], np.float32)
    for _ in range(60):
        _, _, _, trunc, info = env.step({a: push for a in env.agents})
        assert not any("physics_error" in v for v in info.values())
        lowest = min(lowest, float(env.positions()[:, 0].min()))
    # pressed against the wall at x = 0: the centre never gets past the wall's surface
    assert 0.0 <= lowest < c.agent_radius
