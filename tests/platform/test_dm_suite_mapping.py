"""dm_suite after some robots have left: row ``i`` of the action, the observation, the
reward and ``active`` stay robot ``i``'s (the adapter maps rows by the env's
``possible_agents``, never by the shrinking list of live robots)."""

from __future__ import annotations

import numpy as np

from mjrescue.envs import dm_suite


def _send_into_danger(env, i: int) -> None:
    """Place robot ``i`` at the centre of a danger area: it dies on the next step."""
    par = env.par
    r = par._danger_rects()[0]
    pos = par.positions().copy()
    pos[i] = ((r[0] + r[2]) / 2, (r[1] + r[3]) / 2)
    par.set_positions(pos)


def test_rows_stay_with_their_robot_after_one_has_left():
    env = dm_suite.load("evacuation", "simple", seed=0, n_agents=3)
    env.reset()
    _send_into_danger(env, 0)
    ts = env.step(np.zeros((3, 2)))
    assert "agent_0" not in env.par.agents and ts.observation["active"].tolist() == [0, 1, 1]
    assert ts.reward[0] < 0  # its death, in its own row
    sent = {}
    real = env.par.step

    def spy(actions):
        sent.update(actions)
        return real(actions)

    env.par.step = spy
    action = np.array([[0.9, 0.9], [0.5, -0.25], [-0.75, 0.125]])
    ts = env.step(action)
    assert sorted(sent) == ["agent_1", "agent_2"]
    np.testing.assert_array_equal(sent["agent_1"], np.float32([0.5, -0.25]))
    np.testing.assert_array_equal(sent["agent_2"], np.float32([-0.75, 0.125]))
    assert ts.reward[0] == 0.0
    obs = ts.observation["observations"]
    np.testing.assert_array_equal(obs[0], 0.0)
    for i in (1, 2):
        np.testing.assert_allclose(obs[i], env.par._observe(i), rtol=0, atol=1e-6)
    # the robots' rewards of this step, each in its row
    assert ts.reward[1] != ts.reward[2]
    env.close()


def test_a_robot_that_left_second_keeps_the_others_rows():
    env = dm_suite.load("evacuation", "simple", seed=1, n_agents=3)
    env.reset()
    _send_into_danger(env, 1)
    ts = env.step(np.zeros((3, 2)))
    assert ts.observation["active"].tolist() == [1, 0, 1]
    assert ts.reward[1] < 0 and ts.reward[0] > ts.reward[1] and ts.reward[2] > ts.reward[1]
    sent = {}
    real = env.par.step
    env.par.step = lambda a: (sent.update(a), real(a))[1]
    env.step(np.array([[0.25, 0.5], [1.0, 1.0], [-0.5, 0.0]]))
    np.testing.assert_array_equal(sent["agent_0"], np.float32([0.25, 0.5]))
    np.testing.assert_array_equal(sent["agent_2"], np.float32([-0.5, 0.0]))
    assert "agent_1" not in sent
    env.close()


def test_specs_and_keyword_arguments():
    """Domain and task may be named; a discrete task's actions are 0..4; the discount
    spans [0, 1] (0 on an episode every robot ended); the physics view is built once per
    MuJoCo data, not on every read."""
    env = dm_suite.load(domain="evacuation", task="complex", seed=0)
    assert env.par.config.layout == "complex"
    d = env.discount_spec()
    assert (d.minimum, d.maximum, d.shape) == (0.0, 1.0, ())
    assert env.physics is env.physics
    env.close()
    disc = dm_suite.load("formation", discrete=True)
    a = disc.action_spec()
    assert (a.dtype, a.shape, int(a.minimum), int(a.maximum)) == (np.int64, (3,), 0, 4)
    disc.close()


def test_an_episode_every_robot_ended_has_discount_zero():
    env = dm_suite.load("evacuation", "simple", seed=0)
    env.reset()
    for i in range(2):
        _send_into_danger(env, i)
    ts = env.step(np.zeros((2, 2)))
    assert ts.last() and ts.discount == 0.0
    env.discount_spec().validate(ts.discount)
    env.close()
