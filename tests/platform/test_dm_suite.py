"""The dm_control suite view of the physical tasks: dm_env conformance, named access
over the task's own data, episode ends, and dm_control's own naming."""

from __future__ import annotations

import unittest
from pathlib import Path

import dm_env
import mujoco
import numpy as np
import pytest
from dm_env import test_utils
from mjrescue.envs import dm_suite


class FormationConformance(test_utils.EnvironmentTestMixin):
    def make_object_under_test(self):
        return dm_suite.load("formation", seed=0, max_steps=15)

    def make_action_sequence(self):  # long enough to cross an episode end
        for _ in range(40):
            yield self.make_action()


class FormationV1Conformance(FormationConformance):
    def make_object_under_test(self):
        return dm_suite.load("formation_v1", seed=0, max_steps=15)


class EvacuationConformance(test_utils.EnvironmentTestMixin):
    def make_object_under_test(self):
        return dm_suite.load("evacuation", "complex", seed=0, max_steps=10)

    def make_action_sequence(self):
        for _ in range(30):
            yield self.make_action()


class TestFormationConformance(FormationConformance, unittest.TestCase):
    pass


class TestFormationV1Conformance(FormationV1Conformance, unittest.TestCase):
    pass


class TestEvacuationConformance(EvacuationConformance, unittest.TestCase):
    pass


def test_both_formation_versions_are_domains():
    """``formation`` is v0's observation, ``formation_v1`` the one with the goal distance;
    the same tasks, the same worlds."""
    assert {t for d, t in dm_suite.ALL_TASKS if d == "formation_v1"} == \
        {t for d, t in dm_suite.ALL_TASKS if d == "formation"}
    v0, v1 = dm_suite.load("formation", seed=0), dm_suite.load("formation_v1", seed=0)
    assert v0.observation_spec()["observations"].shape == (3, 25)
    assert v1.observation_spec()["observations"].shape == (3, 26)
    o0, o1 = v0.reset().observation["observations"], v1.reset().observation["observations"]
    np.testing.assert_array_equal(np.delete(o1, v1.par.obs_layout["goal_distance"], axis=1), o0)
    assert v1.par.version == 1 and v0.par.version == 0


def test_every_task_loads_and_the_default_is_the_first():
    assert ("formation", "fixed") in dm_suite.ALL_TASKS
    assert ("evacuation", "simple") in dm_suite.ALL_TASKS
    assert dm_suite.load("formation").par.config.random_obstacles is False
    with pytest.raises(ValueError, match="valid tasks"):
        dm_suite.load("formation", "nope")
    with pytest.raises(ValueError, match="valid domains"):
        dm_suite.load("cartpole")


def test_random_policy_loop_and_named_access_follow_the_task():
    env = dm_suite.load("formation", "random_obstacles", seed=3, max_steps=25)
    rng = np.random.default_rng(0)
    spec = env.action_spec()
    ts = env.reset()
    assert ts.first()
    steps, total = 0, np.zeros(3)
    while not ts.last():
        ts = env.step(rng.uniform(spec.minimum, spec.maximum, spec.shape))
        steps += 1
        total += ts.reward
        # physics is the task's own MjData: named access reads the robots' positions
        named = [[env.physics.named.data.qpos[f"agent_{i}/slide_{c}"][0] for c in "xy"]
                 for i in range(3)]
        np.testing.assert_array_equal(np.array(named), env.par.positions())
    assert steps == 25 and ts.step_type == dm_env.StepType.LAST
    assert ts.discount == 1.0  # a truncated episode keeps its discount
    assert np.all(np.isfinite(total))
    assert env.step(np.zeros(spec.shape)).first()  # the next step starts an episode
    with pytest.raises(ValueError, match="one row per robot"):
        env.step(np.zeros(2))


def test_same_seed_same_episode():
    def run():
        env = dm_suite.load("evacuation", "simple", seed=5, max_steps=20)
        env.reset()
        out = [env.step(np.full(env.action_spec().shape, 0.3)).observation["observations"]
               for _ in range(10)]
        env.close()
        return np.array(out)

    np.testing.assert_array_equal(run(), run())


def test_names_are_dm_control_mjcf_scoping():
    """Attaching the robot model with dm_control's own mjcf gives the names the scene
    builder gives (``agent_0/slide_x``), so one naming scheme serves both."""
    import mjrescue.models as models
    from dm_control import mjcf

    robot = mjcf.from_path(str(Path(models.__file__).parent / "assets" / "point_mass.xml"))
    robot.model = "agent_0"
    arena = mjcf.RootElement(model="arena")
    arena.attach(robot)
    m = mjcf.Physics.from_mjcf_model(arena).model.ptr
    theirs = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m.njnt)}
    env = dm_suite.load("formation")
    ours = env.physics.named.data.qpos.axes.row.names
    assert theirs <= set(ours) and "agent_0/slide_x" in theirs
