"""The world the fault contract checks, and the tunnelling guard that keeps robots in it.

A robot outside the walled world (:func:`mjrescue.envs.base.world_bounds`) is a
physics fault on every engine (``tests/formation/test_formation_engines.py`` replays it on
each); the tunnelling guard of :class:`~mjrescue.envs.formation.config.FormationConfig`
reads the env's own 0.1 s step.
"""

from __future__ import annotations

import numpy as np
import pytest

from mjrescue.envs import formation_v0
from mjrescue.envs.base import world_bounds
from mjrescue.envs.formation.env import PHYSICS_STEP, FormationConfig, FormationParallelEnv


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


def _single_wall_run(cls, gear: float) -> float:
    env = cls(agent_gear=gear, residual=False, max_steps=80)
    env.reset(seed=0)
    lowest = np.inf
    push = np.array([-1.0, 0.0], np.float32)
    for _ in range(60):
        _, _, _, trunc, info = env.step({a: push for a in env.agents})
        assert not any("physics_error" in v for v in info.values())
        lowest = min(lowest, float(env.positions()[:, 0].min()))
    return lowest


def _batched_wall_run(gear: float, vectorized: bool) -> float:
    from mjrescue.envs.batched import BatchedVecEnv

    venv = BatchedVecEnv(lambda: formation_v0.parallel_env(agent_gear=gear, residual=False,
                                                           max_steps=80), 2,
                         vectorized=vectorized)
    venv.seed(0)
    venv.reset()
    env0 = venv.envs[0]
    qx = np.asarray(env0.index.agent_qpos)[:, 0]
    lowest = np.inf
    push = np.tile(np.array([-1.0, 0.0], np.float32), (venv.num_envs, 1))
    for _ in range(60):
        _, _, _, infos = venv.step(push)
        assert not any("physics_error" in i for i in infos)
        lowest = min(lowest, float(np.min(env0.data.qpos[qx])))
    venv.close()
    return lowest


def _paths():
    from formation_cases import HookedEnv, NumpyEnv

    from mjrescue.envs.formation.env import FormationTask

    return {"reference": lambda g: _single_wall_run(FormationTask, g),
            "numpy_hooks": lambda g: _single_wall_run(NumpyEnv, g),
            "compiled_finish": lambda g: _single_wall_run(HookedEnv, g),
            "fused": lambda g: _single_wall_run(FormationParallelEnv, g),
            "batched_c": lambda g: _batched_wall_run(g, True),
            "batched_hooks": lambda g: _batched_wall_run(g, False)}


@pytest.mark.parametrize("path", ["reference", "numpy_hooks", "compiled_finish", "fused",
                                  "batched_c", "batched_hooks"])
def test_at_the_largest_gear_the_guard_allows_a_robot_stays_out_of_the_wall(path):
    """On every C step path: pressed against the wall at x = 0 at the largest gear the
    guard allows, a robot's centre never gets past the wall's surface."""
    lowest = _paths()[path](_largest_gear(FormationConfig()))
    assert 0.0 <= lowest < FormationConfig().agent_radius
