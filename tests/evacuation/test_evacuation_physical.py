"""Physical evacuation scene: same layout as the grid, danger, exit, metrics, controllers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import mjrescue.envs  # noqa: F401
from mjrescue.agents.controllers import get_controller
from mjrescue.agents.evacuation.controllers import QTableWaypointPolicy
from mjrescue.agents.evacuation.tabular import QConfig, train
from mjrescue.envs.evacuation.physical import EvacuationParallelEnv
from mjrescue.envs.evacuation.grid import EvacuationGridConfig, make_task
from mjrescue.models.builder import unnamed_elements


def _run(env, policy, seed=0):
    obs, _ = env.reset(seed=seed)
    last = {}
    while env.agents:
        obs, rew, term, trunc, infos = env.step(policy(obs))
        for a, info in infos.items():
            if "episode_metrics" in info:
                last[a] = info["episode_metrics"]
    return env.episode_summary(), last


def test_scene_matches_grid_and_names():
    env = EvacuationParallelEnv(layout="airport_satellite")
    env.reset(seed=0)
    assert unnamed_elements(env.model) == []
    g = env.grid
    assert (g.nx, g.ny) == (32, 20)
    # every blocked cell centre is inside an obstacle geom of the model: a ray cast
    # straight down from above the centre hits a group-2 geom
    import mujoco

    geomgroup = np.array([0, 0, 1, 0, 0, 0], dtype=np.uint8)
    gid = np.array([-1], dtype=np.int32)
    for y, x in np.argwhere(g.blocked)[::7]:
        d = mujoco.mj_ray(env.model, env.data, np.array([x + 0.5, y + 0.5, 5.0]),
                          np.array([0.0, 0.0, -1.0]), geomgroup, 1, -1, gid)
        assert d > 0 and gid[0] >= 0, (x, y)


def test_guide_controller_evacuates_static_rooms():
    for layout in ("simple", "complex"):
        env = EvacuationParallelEnv(layout=layout)
        summary, last = _run(env, get_controller("evac_guide", env))
        assert summary["evacuated_fraction"] == 1.0 and summary["deaths"] == 0
        assert 0 < summary["evacuation_time_s"] < 40
        assert set(last) == set(env.possible_agents)
        assert all(m["evacuated"] == 1.0 for m in last.values())


def test_unguided_robots_sense_the_exit_bearing_and_earn_straight_line_progress():
    guided = EvacuationParallelEnv(layout="simple", start_jitter=0.0)
    blind = EvacuationParallelEnv(layout="simple", start_jitter=0.0, guidance=False)
    og, _ = guided.reset(seed=3)
    ob, _ = blind.reset(seed=3)
    exit_xy = np.array([9.5, 9.5])
    p = blind.positions()[0]
    bearing = (exit_xy - p) / np.linalg.norm(exit_xy - p)
    np.testing.assert_allclose(ob["agent_0"][0:2], bearing, atol=1e-6)
    assert ob["agent_0"][2] == pytest.approx(np.linalg.norm(exit_xy - p) / 20, abs=1e-6)
    np.testing.assert_array_equal(ob["agent_0"][3:], og["agent_0"][3:])  # same sensors
    act = {a: np.array([1.0, 0.0], np.float32) for a in blind.agents}
    for _ in range(30):
        p = blind.positions()[0]
        ob, _, _, _, info = blind.step(act)
        og, *_ = guided.step(act)
    q = blind.positions()[0]
    straight = np.linalg.norm(exit_xy - p) - np.linalg.norm(exit_xy - q)
    assert info["agent_0"]["reward_progress"] == pytest.approx(straight, abs=1e-9)
    # the route differs from the bearing here (the threat stands in the straight line)
    assert not np.allclose(og["agent_0"][0:2], ob["agent_0"][0:2], atol=1e-2)
    with pytest.raises(ValueError, match="guidance"):
        get_controller("evac_guide", blind)
    with pytest.raises(ValueError, match="guidance must be"):
        EvacuationParallelEnv(guidance=1)


def test_danger_is_a_death_and_penalty_rule_keeps_going():
    env = EvacuationParallelEnv(layout="simple", start_jitter=0.0)
    env.reset(seed=0)
    x0, y0, x1, y1 = env._static_danger[0]
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    env.set_positions(np.stack([centre, centre + [0.0, 0.4]]))
    import mujoco

    mujoco.mj_forward(env.model, env.data)
    obs, rew, term, trunc, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert all(term.values()) and all(i["died"] for i in infos.values())
    assert env.episode_summary()["deaths"] == 2
    assert rew["agent_0"] == pytest.approx(env.config.k_death + env.config.k_step)

    env = EvacuationParallelEnv(layout="simple", danger_rule="penalty", start_jitter=0.0)
    env.reset(seed=0)
    env.set_positions(np.stack([centre, centre + [0.0, 0.4]]))
    mujoco.mj_forward(env.model, env.data)
    for _ in range(5):
        obs, rew, term, trunc, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert not any(term.values()) and env.agents
    assert env.episode_summary()["time_in_danger_s"] == pytest.approx(2 * 5 * env.dt)


def test_moving_threat_moves_one_cell_per_second():
    env = EvacuationParallelEnv(layout="study2")
    env.reset(seed=0)
    k = env.index.threat_mocap[0]
    p0 = env.data.mocap_pos[k, :2].copy()
    zero = {a: np.zeros(2, np.float32) for a in env.agents}
    for _ in range(9):
        env.step(zero)
    np.testing.assert_allclose(env.data.mocap_pos[k, :2], p0)
    env.step(zero)
    assert np.abs(env.data.mocap_pos[k, :2] - p0).max() == pytest.approx(1.0)


def test_gym_view_and_config_errors():
    env = gym.make("mjrescue/Evacuation-v0", layout="complex")
    obs, _ = env.reset(seed=1)
    assert obs.shape == (26,) and obs.dtype == np.float32
    with pytest.raises(ValueError, match="danger_rule"):
        EvacuationParallelEnv(danger_rule="ignore")
    with pytest.raises(ValueError, match="valid keys"):
        EvacuationParallelEnv(layuot="simple")


def test_qtable_waypoints_drive_the_robots():
    task = make_task(EvacuationGridConfig(layout="simple"))
    res = train(task, 3000, sharing="shared", seed=0, config=QConfig(alpha=0.1, gamma=0.99))
    env = EvacuationParallelEnv(layout="simple")
    pol = QTableWaypointPolicy(env, task, res.learner)
    summary, _ = _run(env, pol, seed=3)
    assert summary["evacuated_fraction"] == 1.0
    assert pol.moves.min() >= 10  # cell-to-cell, at least the BFS length


def test_jupedsim_sqlite_trajectories_read_by_pedpy(tmp_path):
    pedpy = pytest.importorskip("pedpy")
    import mjrescue.agents.evacuation.controllers  # noqa: F401  (registers evac_guide)
    from mjrescue.envs.trajectory_io import record_episode

    class Guide:
        def reset(self, env):
            self.act = get_controller("evac_guide", env)

        def __call__(self, obs):
            return self.act(obs)

    env = EvacuationParallelEnv(layout="simple", n_agents=3)
    path = tmp_path / "evac.sqlite"
    pos = record_episode(env, Guide(), seed=0, path=path)
    assert env.episode_summary()["evacuated_fraction"] == 1.0
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    area = pedpy.load_walkable_area_from_jupedsim_sqlite(trajectory_file=path)
    assert traj.frame_rate == pytest.approx(1.0 / env.dt)
    assert len(traj.data) == int(np.isfinite(pos[..., 0]).sum())
    assert area.polygon.area == pytest.approx(100.0 - 6.0)  # the room minus the threat core
    # N-t curve through a line across the way to the exit: every robot crosses it once
    line = pedpy.MeasurementLine([(7.0, 10.0), (10.0, 7.0)])
    nt, crossing = pedpy.compute_n_t(traj_data=traj, measurement_line=line)
    assert int(nt["cumulative_pedestrians"].iloc[-1]) == 3
    assert sorted(crossing["id"]) == [0, 1, 2]


@pytest.mark.parametrize("layout,n", [("simple", 16), ("airport_pier", 16), ("complex", 64),
                                      ("simple", 3)])
def test_crowds_spawn_apart_on_free_safe_cells(layout, n):
    from mjrescue.envs.evacuation.physical import crowd_start_cells

    env = EvacuationParallelEnv(layout=layout, n_agents=n)
    env.reset(seed=1)
    p = env.positions()
    assert p.shape == (n, 2) and len(env.agents) == n
    gap = np.linalg.norm(p[:, None] - p[None], axis=-1) + 1e9 * np.eye(n)
    assert gap.min() >= 2 * env.config.agent_radius - 1e-9
    g = env.grid
    for x, y in p:
        cx, cy = g.cell_of(float(x), float(y))
        assert not g.blocked[cy, cx] and not g.danger[cy, cx] and not g.exits[cy, cx]
    cells = crowd_start_cells(g, -(-n // 4))
    assert cells[0] == tuple(int(v) for v in g.starts[0]) and len(set(cells)) == len(cells)
    # a few steps run, every robot senses and moves
    for _ in range(3):
        obs, *_ = env.step({a: np.ones(2, np.float32) for a in env.agents})
    assert all(np.isfinite(o).all() for o in obs.values())


def test_crowd_feasibility_is_checked():
    from mjrescue.envs.evacuation.physical import crowd_start_cells
    from mjrescue.models.evacuation.grid import rasterize
    from mjrescue.models.evacuation.layouts import get_layout

    with pytest.raises(ValueError, match="n_agents"):
        EvacuationParallelEnv(layout="simple", n_agents=65)
    # robots of the largest radius in a crowd start 0.5 m apart; the start jitter shrinks
    # for a draw that would make two overlap
    env = EvacuationParallelEnv(layout="simple", n_agents=16, agent_radius=0.2)
    for seed in range(10):
        env.reset(seed=seed)
        p = env.positions()
        d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
        assert d[~np.eye(16, dtype=bool)].min() > 0.4
    EvacuationParallelEnv(layout="simple", n_agents=2, agent_radius=0.2)  # two fit as before
    with pytest.raises(ValueError, match="free safe cells"):
        crowd_start_cells(rasterize(get_layout("simple")), 200)
