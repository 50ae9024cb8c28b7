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
