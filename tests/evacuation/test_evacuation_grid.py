"""Evacuation grid layer: layouts, rasterization, BFS oracle, env rules, tabular learners."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import mjrescue.envs  # noqa: F401  (registers the ids)
from mjrescue.agents.evacuation.oracle import optimal_actions, shortest_length, shortest_safe_path
from mjrescue.models.evacuation.grid import distance_map
from mjrescue.agents.evacuation.tabular import QConfig, TabularQ, greedy_rollout, train
from mjrescue.envs.evacuation.grid import (
    EvacuationGridConfig,
    EvacuationGridEnv,
    make_task,
    parallel_env,
)
from mjrescue.models.builder import build_scene, unnamed_elements
from mjrescue.models.evacuation.layouts import AIRPORTS, LAYOUTS, get_layout
from mjrescue.models.evacuation.grid import DX, DY, rasterize, try_move
from mjrescue.models.scene import Arena, BoxObstacle, Exit, Scene, Threat, Wall, AgentStart


# ------------------------------------------------------------------ layouts and grid
@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_layout_gives_grid_and_mjcf_from_one_scene(name):
    scene = get_layout(name)
    grid = rasterize(scene)
    assert grid.nx == int(scene.arena.width) and grid.ny == int(scene.arena.height)
    assert grid.exits.any()
    assert not grid.blocked[tuple(grid.starts[0][::-1])]
    model, index = build_scene(scene)
    assert unnamed_elements(model) == []
    assert len(index.agent_names) == 2
    assert len(index.threat_mocap) == len(scene.threats)
    # a safe path exists from the start on the static grid
    assert shortest_length(grid) > 0


def test_study1_rooms_match_the_study():
    for name, (w, h), n in (("simple", (10, 10), 1), ("complex", (20, 10), 3)):
        grid = rasterize(get_layout(name))
        assert (grid.nx, grid.ny) == (w, h)
        assert grid.core.sum() == 6 * n  # 2 x 3 threats (non-overlapping cores)
        assert tuple(grid.starts[0]) == (0, 0)  # lower-left corner
        assert grid.exits[h - 1, w - 1]
    g = rasterize(get_layout("simple"))
    # one-cell ring: the danger area of one 2 x 3 threat is 4 x 5 cells
    assert g.danger.sum() == 20


def test_threat_placement_is_seeded():
    a, b = get_layout("complex", seed=3), get_layout("complex", seed=3)
    c = get_layout("complex", seed=4)
    assert a == b
    assert a.threats != c.threats


def test_study2_distances_state_is_the_studys_two_distances():
    """study 2's state: (distance to the target, distance to the obstacle), Chebyshev."""
    env = EvacuationGridEnv(layout="study2")
    assert env.config.resolved_obs == "distances"
    g = env.task.grid
    D = max(g.nx, g.ny)
    assert env.observation_space.n == D * (D + 1) and g.target == (9, 9)
    obs, _ = env.reset(seed=0)
    ox, oy = env._sim.mv_pos[0]
    assert divmod(int(obs), D + 1) == (9, max(ox, oy))
    for _ in range(3):
        obs, *_ , info = env.step(1)  # NE along the diagonal
        x, y = info["cell"]
        ox, oy = env._sim.mv_pos[0]
        assert divmod(int(obs), D + 1) == (max(9 - x, 9 - y), max(abs(ox - x), abs(oy - y)))
    # no moving threat: the threat distance is D everywhere
    plain = EvacuationGridEnv(layout="simple", obs="distances")
    obs, _ = plain.reset(seed=0)
    assert divmod(int(obs), D + 1) == (9, D)


def test_study2_obstacle_path_is_a_closed_9x9_square():
    grid = rasterize(get_layout("study2"))
    (m,) = grid.moving
    assert m.kind == "path" and (m.w, m.h, m.margin) == (1, 1, 0)
    cells = {tuple(c) for c in m.path}
    xs = [c[0] for c in cells]
    ys = [c[1] for c in cells]
    assert max(xs) - min(xs) + 1 == 9 and max(ys) - min(ys) + 1 == 9
    assert len(m.path) == len(cells) == 32
    steps = np.abs(np.diff(np.vstack([m.path, m.path[:1]]), axis=0)).max(axis=1)
    assert np.all(steps == 1)  # one cell per step, closed


@pytest.mark.parametrize("name", AIRPORTS)
def test_airports_have_walls_exit_upper_right_and_random_threat(name):
    scene = get_layout(name)
    grid = rasterize(scene)
    assert len(scene.walls) >= 8 and len(scene.boxes) >= 4
    assert grid.exits[grid.ny - 1, grid.nx - 1]
    assert [m.kind for m in grid.moving] == ["random"]
    assert 0.1 < grid.blocked.mean() < 0.4


def test_rasterize_rules():
    scene = Scene(
        "t", Arena(6.0, 4.0),
        walls=(Wall("w", 0.0, 2.5, 3.0, 2.5, thickness=1.0),),
        boxes=(BoxObstacle("b", 4.5, 0.5, 0.5, 0.5),),
        threats=(Threat("th", 2.5, 0.5, 0.5, 0.5, danger_margin=1.0),),
        exits=(Exit("e", 5.5, 3.5),),
        agents=(AgentStart("agent_0", 0.2, 0.7),),
    )
    g = rasterize(scene)
    assert g.blocked[2, :3].all() and not g.blocked[2, 3:].any()
    assert g.blocked[0, 4] and g.blocked.sum() == 4
    assert g.core[0, 2] and g.core.sum() == 1
    assert g.danger[0:2, 1:4].all() and g.danger.sum() == 6
    assert g.exits[3, 5] and g.exits.sum() == 1
    assert tuple(g.starts[0]) == (0, 0)
    with pytest.raises(ValueError, match="whole number"):
        rasterize(scene.replace(arena=Arena(6.5, 4.0)))


def test_try_move_edges_and_corner_cutting():
    blocked = np.zeros((3, 3), dtype=bool)
    blocked[1, 1] = True
    assert try_move(blocked, 0, 0, 5) == (0, 0)  # SW off the grid
    assert try_move(blocked, 0, 0, 1) == (0, 0)  # NE into the wall
    assert try_move(blocked, 1, 0, 1) == (1, 0)  # NE would cut the wall's corner
    assert try_move(blocked, 0, 0, 0) == (1, 0)
    assert len(DX) == len(DY) == 8


# ------------------------------------------------------------------ BFS oracle
def test_bfs_on_an_empty_room_is_chebyshev():
    scene = Scene("e", Arena(7.0, 5.0), exits=(Exit("x", 6.5, 4.5),),
                  agents=(AgentStart("agent_0", 0.5, 0.5),))
    g = rasterize(scene)
    d = distance_map(g)
    ys, xs = np.mgrid[0:5, 0:7]
    np.testing.assert_array_equal(d, np.maximum(6 - xs, 4 - ys))
    path = shortest_safe_path(g)
    assert len(path) == 7 and path[0] == (0, 0) and path[-1] == (6, 4)


def test_bfs_avoids_danger_and_respects_walls():
    g = rasterize(get_layout("simple"))
    path = shortest_safe_path(g)
    assert len(path) - 1 == shortest_length(g)
    assert not any(g.danger[y, x] or g.blocked[y, x] for x, y in path)
    assert shortest_length(g, avoid_danger=False) == 9  # the plain diagonal
    assert shortest_length(g) > 9
    # every step of the path is a legal move
    for (x, y), (x2, y2) in zip(path[:-1], path[1:]):
        assert any(try_move(g.blocked, x, y, a) == (x2, y2) for a in range(8))
    opt = optimal_actions(g)
    sx, sy = g.starts[0]
    assert opt[sy, sx].any()


# ------------------------------------------------------------------ env rules
def _walk(env, actions):
    out = []
    for a in actions:
        out.append(env.step(a))
        if out[-1][2] or out[-1][3]:
            break
    return out


def test_gym_make_and_spaces():
    env = gym.make("mjrescue/EvacuationGrid-v0", layout="complex")
    obs, info = env.reset(seed=0)
    assert env.observation_space.n == 200 and env.action_space.n == 8
    assert obs == 0 and info["cell"] == (0, 0)
    with pytest.raises(ValueError, match="valid keys"):
        EvacuationGridEnv(lay_out="simple")
    with pytest.raises(ValueError, match="layout"):
        EvacuationGridEnv(layout="nowhere")
    with pytest.raises(ValueError, match="max_steps"):
        EvacuationGridEnv(max_steps=0)


def test_study1_death_ends_episode_and_exit_rewards():
    env = EvacuationGridEnv(layout="simple", rules="end")
    assert EvacuationGridEnv(layout="simple", rules="study1").task.iparams[0] == 0  # old name
    env.reset(seed=0)
    g = env.task.grid
    # walk NE until a death: the diagonal crosses the threat's danger ring
    steps = _walk(env, [1] * 20)
    obs, r, term, trunc, info = steps[-1]
    assert term and info["died"] and info["deaths"] == 1
    x, y = info["cell"]
    assert g.danger[y, x]
    assert r == env.config.step_reward + env.config.death_reward
    assert all(s[1] == env.config.step_reward for s in steps[:-1])
    with pytest.raises(RuntimeError):
        env.step(0)
    # follow the BFS path: exit, reward, time = path length in seconds
    env.reset(seed=0)
    path = shortest_safe_path(g)
    acts = []
    for (x, y), (x2, y2) in zip(path[:-1], path[1:]):
        acts.append(next(a for a in range(8) if try_move(g.blocked, x, y, a) == (x2, y2)))
    steps = _walk(env, acts)
    obs, r, term, trunc, info = steps[-1]
    assert term and info["exited"] and info["time_s"] == len(path) - 1
    assert r == env.config.step_reward + env.config.exit_reward


def test_study1_default_death_restarts_and_episode_goes_on():
    """The default rule in the study-1 rooms: a death sends the agent back to its start
    and the episode goes on (the study's Table 2 has 2.466 deaths per episode)."""
    env = EvacuationGridEnv(layout="simple")
    assert env.task.config.resolved_rules == "restart" and env.task.iparams[0] == 1
    env.reset(seed=0)
    g = env.task.grid
    steps = _walk(env, [1] * 20)  # NE into the danger ring, then on from the start
    died = [i for i, s in enumerate(steps) if s[4]["died"]]
    assert died and not any(s[2] for s in steps[: died[0] + 1])
    obs, r, term, trunc, info = steps[died[0]]
    assert info["cell"] == tuple(g.starts[0]) and obs == 0 and info["deaths"] == 1
    assert r == env.config.step_reward + env.config.death_reward
    assert len(steps) > died[0] + 1  # the episode went on
    assert steps[-1][4]["deaths"] == sum(s[4]["died"] for s in steps) >= 2
    # many deaths per episode are possible (under "end" at most one)
    res = train(env.task, 300, sharing="independent", seed=1)
    assert res.deaths.max() >= 2 and res.exited.mean() > 0.9
    end = train(make_task(EvacuationGridConfig(layout="simple", rules="end")), 300,
                sharing="independent", seed=1)
    assert end.deaths.max() == 1


def test_blocked_move_stays_and_truncation():
    env = EvacuationGridEnv(layout="simple", max_steps=5)
    env.reset(seed=0)
    steps = _walk(env, [4] * 10)  # west from the corner: stays put
    assert [s[4]["cell"] for s in steps] == [(0, 0)] * 5
    assert steps[-1][3] and not steps[-1][2]


def test_study2_collision_sends_agent_back_to_start():
    env = EvacuationGridEnv(layout="study2")
    assert env.task.config.resolved_rules == "restart"
    env.reset(seed=0)
    sim = env._sim
    # stand two cells ahead of the obstacle on its track and step back towards it:
    # the obstacle moves into the same cell
    p = env.task.mv_path[0]
    sim.pos[0] = p[2]
    a = next(a for a in range(8) if try_move(env.task.blocked, *p[2], a) == tuple(p[1]))
    obs, r, term, trunc, info = env.step(a)
    assert info["died"] and not term and info["deaths"] == 1
    assert info["cell"] == (0, 0)
    assert r == env.config.step_reward + env.config.death_reward
    # the collision is a death in the kernel's records too, and episodes go on
    res = train(env.task, 200, sharing="independent", seed=0)
    assert res.deaths.max() >= 1 and res.exited[-50:].any()


def test_distance_state_encodes_target_offset_and_threat_window():
    env = EvacuationGridEnv(layout="study2_centre", obs="distance", obs_radius=2)
    g = env.task.grid
    nb = 26
    assert env.observation_space.n == (2 * g.nx - 1) * (2 * g.ny - 1) * nb
    obs, _ = env.reset(seed=0)
    tx, ty = g.target
    i_target, bucket = divmod(int(obs), nb)
    assert i_target == (tx - 0 + g.nx - 1) * (2 * g.ny - 1) + (ty - 0 + g.ny - 1)
    ox, oy = env.task.mv_path[0, 0]
    far = max(ox, oy) > 2
    assert (bucket == nb - 1) == far


def test_random_threat_is_seeded_by_env_generator():
    def positions(seed):
        env = EvacuationGridEnv(layout="airport_pier")
        env.reset(seed=seed)
        out = [env._sim.mv_pos.copy()]
        for _ in range(10):
            env.step(2)
            out.append(env._sim.mv_pos.copy())
        return np.array(out)

    np.testing.assert_array_equal(positions(1), positions(1))
    assert not np.array_equal(positions(1), positions(2))


def test_parallel_env_agents_leave_on_exit():
    env = parallel_env(layout="simple", n_agents=2)
    obs, infos = env.reset(seed=0)
    assert env.agents == ["agent_0", "agent_1"]
    g = env.task.grid
    path = shortest_safe_path(g)
    for (x, y), (x2, y2) in zip(path[:-1], path[1:]):
        a = next(a for a in range(8) if try_move(g.blocked, x, y, a) == (x2, y2))
        obs, rew, term, trunc, infos = env.step({"agent_0": a, "agent_1": 4})
    assert term["agent_0"] and infos["agent_0"]["exited"]
    assert env.agents == ["agent_1"]
    frame = env.render() if env.render_mode else parallel_env(render_mode="rgb_array").render()
    assert frame is None or frame.ndim == 3


def test_render_draws_the_layout():
    env = EvacuationGridEnv(layout="airport_linear", render_mode="rgb_array", render_cell_px=8)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (20 * 8, 32 * 8, 3) and frame.dtype == np.uint8
    assert frame.std() > 20


# ------------------------------------------------------------------ learners
def test_independent_tables_are_distinct_and_shared_is_one_object():
    ind = TabularQ(10, 8, 3, "independent")
    assert len(ind.tables) == 3
    assert ind.table(0) is not ind.table(1)
    assert not np.shares_memory(ind.table(0), ind.table(1))
    ind.update(0, 1, 2, -1.0, 3, False)
    assert ind.table(0)[1, 2] != 0 and ind.table(1)[1, 2] == 0
    sh = TabularQ(10, 8, 3, "shared")
    assert len(sh.tables) == 1
    assert sh.table(0) is sh.table(1) is sh.table(2)
    sh.update(2, 1, 2, -1.0, 3, False)
    assert sh.table(0)[1, 2] == pytest.approx(-0.1)
    with pytest.raises(ValueError, match="sharing"):
        TabularQ(10, 8, 2, "pooled")


def test_summary_table_is_the_mean_and_agents_act_on_it():
    rng = np.random.default_rng(0)
    lr = TabularQ(5, 8, 2, "summary")
    lr.table(0)[:] = rng.normal(size=(5, 8))
    lr.table(1)[:] = rng.normal(size=(5, 8))
    np.testing.assert_allclose(lr.summary_table, (lr.table(0) + lr.table(1)) / 2)
    np.testing.assert_allclose(lr.acting_table(0), lr.acting_table(1))
    for s in range(5):
        assert lr.act(0, s, 0.0, rng) == int(np.argmax(lr.summary_table[s]))
    # each agent updates only its own table
    before = lr.table(1).copy()
    lr.update(0, 0, 0, 1.0, 1, True)
    np.testing.assert_array_equal(lr.table(1), before)


def test_epsilon_schedule_and_config_validation():
    c = QConfig()
    assert c.epsilon(0) == 0.5
    assert c.epsilon(5000) == pytest.approx(0.5 * 0.9999**5000)
    with pytest.raises(ValueError, match="alpha"):
        QConfig(alpha=2.0)


def test_kernel_learns_bfs_optimal_path_in_simple_room():
    task = make_task(EvacuationGridConfig(layout="simple"))
    res = train(task, 3000, sharing="shared", seed=0)
    assert res.time_s.shape == (3000, 2)
    ro = greedy_rollout(task, res.learner)
    assert ro.exited and ro.steps == shortest_length(task.grid)
    # learning helps: late episodes are shorter than early ones
    assert res.time_s[-500:].mean() < res.time_s[:100].mean()
    # the kernel is deterministic under a seed
    res2 = train(task, 3000, sharing="shared", seed=0)
    np.testing.assert_array_equal(res.time_s, res2.time_s)
    np.testing.assert_array_equal(res.learner.q, res2.learner.q)


def test_kernel_and_env_agree_on_the_greedy_path():
    task = make_task(EvacuationGridConfig(layout="complex", rules="end"))
    res = train(task, 2000, sharing="independent", seed=1)
    ro = greedy_rollout(task, res.learner, agent=0)
    env = EvacuationGridEnv(layout="complex", rules="end")
    obs, info = env.reset(seed=0)
    cells = [info["cell"]]
    q = res.learner.table(0)
    for _ in range(ro.steps):
        obs, r, term, trunc, info = env.step(int(np.argmax(q[int(obs)])))
        cells.append(info["cell"])
        if term or trunc:
            break
    assert cells == [tuple(c) for c in ro.path]


def test_kernel_and_env_agree_on_the_greedy_path_under_restart():
    """Under the default rule: every move of the kernel's greedy path is a greedy action
    of the table (ties broken at random), and the env walks the same cells with them."""
    task = make_task(EvacuationGridConfig(layout="complex"))
    res = train(task, 2000, sharing="independent", seed=1)
    ro = greedy_rollout(task, res.learner, agent=0)
    assert ro.exited
    env = EvacuationGridEnv(layout="complex")
    obs, info = env.reset(seed=0)
    cells = [info["cell"]]
    q = res.learner.table(0)
    for (x, y), (x2, y2) in zip(ro.path[:-1], ro.path[1:]):
        acts = [a for a in range(8) if try_move(task.blocked, int(x), int(y), a) == (x2, y2)]
        row = q[int(obs)]
        greedy = [a for a in acts if row[a] >= row.max() - 1e-12]
        assert greedy, "the kernel took a non-greedy move"
        obs, r, term, trunc, info = env.step(greedy[0])
        cells.append(info["cell"])
    assert cells == [tuple(int(v) for v in c) for c in ro.path] and term and info["exited"]


@pytest.mark.parametrize("sharing", ["independent", "shared", "summary"])
def test_kernel_runs_moving_threat_layouts(sharing):
    for layout in ("study2", "airport_satellite"):
        task = make_task(EvacuationGridConfig(layout=layout, max_steps=300))
        res = train(task, 50, sharing=sharing, seed=0)
        assert np.isfinite(res.reward).all()
        assert res.visits.sum() >= res.time_s.sum()
