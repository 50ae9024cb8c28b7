"""Formation control (formation study): behaviors, Algorithm 2, the env's rewards and
metrics, Double DQN's target, and a training smoke run."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch as th

from mjrescue.agents.controllers import get_controller, load_all
from mjrescue.agents.ddqn import DoubleDQN, double_q_target
from mjrescue.envs.formation.behaviors import (
    BBParams,
    avoid_neighbors,
    avoid_obstacles,
    clip_norm,
    combine_forces,
    formation_offsets,
    maintain_formation,
    move_to_goal,
    repulsion_magnitude,
    slot_positions,
)
from mjrescue.envs import formation_v0, formation_v1
from mjrescue.envs.formation.env import DISCRETE_FORCES

P = BBParams()


# ---------------------------------------------------------------- behaviors
def test_avoid_obstacle_zero_beyond_sphere_of_influence():
    r_agent, r_obs = 0.1, 0.5
    for gap in (P.obstacle_sphere + 1e-6, P.obstacle_sphere + 0.3, 5.0):
        pos = np.array([[0.0, 0.0]])
        circle = np.array([[r_agent + r_obs + gap, 0.0]])
        f = avoid_obstacles(pos, r_agent, circle, r_obs, None, P)
        np.testing.assert_array_equal(f, 0.0)


def test_avoid_obstacle_linear_inside_sphere_and_points_away():
    r_agent, r_obs = 0.1, 0.5
    s, m = P.obstacle_sphere, P.obstacle_margin
    for gap in (0.75 * s, 0.5 * s, 0.25 * s):
        circle = np.array([[0.0, r_agent + r_obs + gap]])  # obstacle straight above
        f = avoid_obstacles(np.zeros((1, 2)), r_agent, circle, r_obs, None, P)[0]
        expected = P.obstacle_gain * (s - gap) / (s - m)
        assert f[0] == pytest.approx(0.0, abs=1e-12)
        assert f[1] == pytest.approx(-expected)
    touching = repulsion_magnitude(np.array([-0.01]), s, m, 1.0, P.inside_gain)
    assert touching[0] == P.inside_gain


def test_walls_repel_only_within_sphere():
    p = BBParams()
    pos = np.array([[5.0, 5.0], [0.1 + 0.5 * p.obstacle_sphere, 5.0]])
    f = avoid_obstacles(pos, 0.1, np.zeros((0, 2)), 0.5, (10.0, 10.0), p)
    np.testing.assert_array_equal(f[0], 0.0)
    assert f[1, 0] > 0 and f[1, 1] == 0.0


def test_avoid_neighbor_symmetric_and_zero_far():
    pos = np.array([[0.0, 0.0], [0.3, 0.0], [5.0, 5.0]])
    f = avoid_neighbors(pos, 0.1, None, P)
    assert f[0, 0] < 0 and f[1, 0] > 0
    np.testing.assert_allclose(f[0], -f[1])
    np.testing.assert_array_equal(f[2], 0.0)


def test_move_to_goal_constant_magnitude():
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [9.0, 9.5]])
    f = move_to_goal(pos, np.array([10.0, 10.0]), P.goal_gain)
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), P.goal_gain)


def test_maintain_formation_zones():
    p = BBParams()
    pos = np.zeros((3, 2))
    slots = np.array([[0.5 * p.dead_zone, 0.0], [0.5 * (p.dead_zone + p.controlled_zone), 0],
                      [3 * p.controlled_zone, 0.0]])
    f = maintain_formation(pos, slots, np.ones(3, bool), p)
    assert np.all(f[0] == 0)  # dead zone
    assert f[1, 0] == pytest.approx(0.5 * p.formation_gain)  # controlled zone, linear
    assert f[2, 0] == pytest.approx(p.formation_gain)  # ballistic zone


@pytest.mark.parametrize("goal", [(10.0, 0.0), (3.0, 7.0), (-4.0, -1.0)])
def test_line_slots_orthogonal_to_goal_direction(goal):
    pos = np.array([[0.0, 0.0], [1.0, 0.5], [-0.5, 1.0]])
    goal = np.array(goal)
    off = formation_offsets("line", 3, 1.0)
    slots, keeps = slot_positions(pos, goal, off, "unit-center")
    centre = pos.mean(axis=0)
    heading = (goal - centre) / np.linalg.norm(goal - centre)
    line = slots[0] - slots[2]
    assert abs(np.dot(line, heading)) < 1e-9
    np.testing.assert_allclose(slots.mean(axis=0), centre)
    np.testing.assert_allclose(np.linalg.norm(slots[1:] - slots[:-1], axis=1), 1.0)
    assert keeps.all()


@pytest.mark.parametrize("kind", ["line", "column", "wedge", "diamond"])
@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_formation_offsets_zero_mean_distinct(kind, n):
    off = formation_offsets(kind, n, 1.0)
    np.testing.assert_allclose(off.mean(axis=0), 0.0, atol=1e-12)
    d = np.linalg.norm(off[:, None] - off[None], axis=2) + np.eye(n)
    assert d.min() > 0.3


def test_diamond_of_four_is_balch_arkin_diamond():
    off = formation_offsets("diamond", 4, 1.0)
    h = 1 / math.sqrt(2)
    np.testing.assert_allclose(off, [[h, 0], [0, -h], [-h, 0], [0, h]], atol=1e-12)


def test_leader_and_neighbor_references():
    pos = np.array([[0.0, 0.0], [0.0, -2.0], [0.0, -4.0]])
    off = formation_offsets("column", 3, 1.0)
    goal = np.array([10.0, 0.0])
    slots, keeps = slot_positions(pos, goal, off, "leader")
    assert not keeps[0] and keeps[1:].all()
    np.testing.assert_allclose(slots[1], [-1.0, 0.0])
    np.testing.assert_allclose(slots[2], [-2.0, 0.0])
    slots, keeps = slot_positions(pos, goal, off, "neighbor")
    assert not keeps[0]
    np.testing.assert_allclose(slots[1], [-1.0, 0.0])  # behind robot 0
    # robot 2 hangs behind robot 1, facing the goal from robot 1
    h = (goal - pos[1]) / np.linalg.norm(goal - pos[1])
    np.testing.assert_allclose(slots[2], pos[1] - h)


def test_hungarian_assignment_swaps_crossed_robots():
    off = formation_offsets("line", 2, 1.0)  # robot 0 left, robot 1 right of heading +x
    pos = np.array([[0.0, -0.5], [0.0, 0.5]])  # robot 0 stands right, robot 1 left
    goal = np.array([10.0, 0.0])
    fixed, _ = slot_positions(pos, goal, off, "unit-center")
    hung, _ = slot_positions(pos, goal, off, "unit-center", assignment="hungarian")
    assert np.linalg.norm(fixed - pos, axis=1).sum() == pytest.approx(2.0)
    np.testing.assert_allclose(hung, pos, atol=1e-12)


# -------------------------------------------------------------- Algorithm 2
def test_algorithm2_clipping():
    np.testing.assert_allclose(clip_norm(np.array([3.0, 4.0])), [0.6, 0.8])
    np.testing.assert_allclose(clip_norm(np.array([0.3, 0.4])), [0.3, 0.4])
    # F_bb clipped to norm 1 first, F_rl too, the sum clipped again
    out = combine_forces(np.array([[10.0, 0.0]]), np.array([[0.0, 0.5]]))
    np.testing.assert_allclose(out, [[1 / math.sqrt(1.25), 0.5 / math.sqrt(1.25)]])
    out = combine_forces(np.array([[0.2, 0.0]]), np.array([[0.3, 0.0]]))
    np.testing.assert_allclose(out, [[0.5, 0.0]])
    out = combine_forces(np.array([[1.0, 0.0]]), np.array([[-1.0, 0.0]]))
    np.testing.assert_allclose(out, [[0.0, 0.0]])
    rng = np.random.default_rng(0)
    f = combine_forces(rng.normal(0, 3, (200, 2)), rng.normal(0, 3, (200, 2)))
    assert np.linalg.norm(f, axis=1).max() <= 1 + 1e-12


def test_env_applies_algorithm2_to_the_residual():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    f_bb = env.behaviors["total"].copy()
    rl = np.array([0.7, -0.9], np.float32)
    env.step({a: rl for a in env.agents})
    np.testing.assert_allclose(env.f_control, combine_forces(f_bb, np.tile(rl, (3, 1))))
    env = formation_v0.parallel_env(discrete=True)
    env.reset(seed=0)
    f_bb = env.behaviors["total"].copy()
    env.step({a: 2 for a in env.agents})  # "up"
    np.testing.assert_allclose(env.f_control,
                               combine_forces(f_bb, np.tile(DISCRETE_FORCES[2], (3, 1))))


# --------------------------------------------------------------------- env
@pytest.mark.parametrize("module", [formation_v0, formation_v1])
def test_observation_layout_and_spaces(module):
    env = module.parallel_env(n_agents=4)
    obs, _ = env.reset(seed=1)
    v1 = module is formation_v1
    assert env.observation_space("agent_0").shape == ((26,) if v1 else (25,))
    lay = env.obs_layout
    assert list(lay) == ["move_to_goal", "maintain_formation", "avoid_obstacle",
                         "avoid_neighbor", "sensors", *(["goal_distance"] if v1 else []),
                         "robot_id"]
    o = obs["agent_2"]
    np.testing.assert_allclose(o[0:2], env.behaviors["move_to_goal"][2], rtol=1e-6)
    np.testing.assert_allclose(o[2:4], env.behaviors["maintain_formation"][2], rtol=1e-6)
    np.testing.assert_allclose(o[8:24], env.powers[2].reshape(-1), rtol=1e-6)
    assert o[lay["robot_id"]][0] == pytest.approx(2 / 3) and lay["robot_id"].stop == len(o)
    assert np.linalg.norm(o[0:2]) == pytest.approx(env.config.bb.goal_gain, rel=1e-6)
    assert module.parallel_env(discrete=True).action_space("agent_0").n == 5
    assert env.metadata["name"] == module.__name__.rsplit(".", 1)[-1]
    assert env.version == (1 if v1 else 0)


def test_v1_observes_the_goal_distance_at_reset_and_after_steps():
    """Slot 24 of v1 is the robot's centre-to-goal distance / arena_size: at reset the
    line formation stands across the diagonal from (1.5, 1.5) m to the goal at (8.5,
    8.5) m, so the middle robot is 7 sqrt(2) m from it; then every step, the distance of
    the robot's position (and the info's distance_to_goal) over 10 m."""
    env = formation_v1.parallel_env(k_oc=1.0)
    obs, _ = env.reset(seed=0)
    gd = env.obs_layout["goal_distance"]
    assert gd == slice(24, 25)
    assert obs["agent_1"][24] == np.float32(7 * math.sqrt(2) / 10)
    # the outer robots stand 1 m aside of the centre, across the line to the goal
    for a in ("agent_0", "agent_2"):
        assert obs[a][24] == np.float32(math.sqrt(98 + 1) / 10)
    rng = np.random.default_rng(3)
    for t in range(40):
        obs, _, _, _, info = env.step({a: rng.uniform(-1, 1, 2).astype(np.float32)
                                       for a in env.agents})
        p, g = env.positions(), env.goal
        for i, a in enumerate(env.possible_agents):
            d = math.hypot(p[i, 0] - g[0], p[i, 1] - g[1])
            assert obs[a][24] == pytest.approx(d / 10.0, rel=1e-6, abs=0)
            assert obs[a][24] == np.float32(info[a]["distance_to_goal"] / 10.0)
    v0 = formation_v0.parallel_env(k_oc=1.0)
    o0, _ = v0.reset(seed=0)
    assert o0["agent_1"].shape == (25,)
    np.testing.assert_array_equal(o0["agent_1"], np.delete(formation_v1.parallel_env(
        k_oc=1.0).reset(seed=0)[0]["agent_1"], 24))


def test_goal_distance_scales_with_the_arena():
    """The slot is the distance over the arena's side: a 4 m arena with the goal at
    (3.4, 3.4) m and the start centre at (0.6, 0.6) m gives 2.8 sqrt(2) / 4."""
    env = formation_v1.parallel_env(arena_size=4.0, formation_spacing=0.5)
    obs, _ = env.reset(seed=0)
    assert obs["agent_1"][24] == pytest.approx(2.8 * math.sqrt(2) / 4, rel=1e-6)


def test_each_version_refuses_the_other_observation():
    with pytest.raises(ValueError, match="formation_v1 fixes observe_goal_distance=True.*"
                                         "use formation_v0"):
        formation_v1.parallel_env(observe_goal_distance=False)
    with pytest.raises(ValueError, match="formation_v0 fixes observe_goal_distance=False.*"
                                         "use formation_v1"):
        formation_v0.parallel_env(observe_goal_distance=True)
    import gymnasium as gym
    import mjrescue.envs  # noqa: F401

    assert gym.make("mjrescue/Formation-v1").observation_space.shape == (26,)
    with pytest.warns(DeprecationWarning, match="out of date.*v1"):  # (Gymnasium's notice)
        assert gym.make("mjrescue/Formation-v0").observation_space.shape == (25,)


def test_config_errors_name_the_field():
    for kw, field in [(dict(n_agents=1), "n_agents"), (dict(n_agents=17), "n_agents"),
                      (dict(formation="blob"), "formation"),
                      (dict(reference="x"), "reference"), (dict(k_oc=-1.0), "k_oc"),
                      (dict(obstacle_coverage=0.6), "obstacle_coverage"),
                      (dict(assignment="hungarian", reference="leader"), "hungarian")]:
        with pytest.raises(ValueError, match=field):
            formation_v0.parallel_env(**kw)
    with pytest.raises(ValueError, match="obstacle_sphere"):
        BBParams(obstacle_sphere=0.0)


def test_obstacle_coverage_and_blocked_direct_path():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    c = env.config
    covered = len(env.circles) * math.pi * c.obstacle_radius**2 / c.arena_size**2
    assert abs(covered - 0.11) < 0.01
    a, b = env.start_centre, env.goal
    u = (b - a) / np.linalg.norm(b - a)
    dist_to_line = np.abs((env.circles - a) @ np.array([-u[1], u[0]]))
    assert dist_to_line.min() < c.obstacle_radius  # the straight path is blocked


def test_random_worlds_change_and_are_seeded():
    env = formation_v0.parallel_env(random_obstacles=True, random_start_goal=True)
    env.reset(seed=3)
    c1, g1 = env.circles.copy(), env.goal.copy()
    env.reset(seed=4)
    assert not np.allclose(c1, env.circles) and not np.allclose(g1, env.goal)
    env.reset(seed=3)
    np.testing.assert_array_equal(c1, env.circles)
    fixed = formation_v0.parallel_env(random_start_goal=True)
    fixed.reset(seed=3)
    c0 = fixed.circles.copy()
    fixed.reset(seed=9)
    np.testing.assert_array_equal(c0, fixed.circles)  # experiment 8: obstacles stay


def test_fc_baseline_reaches_goal_on_fixed_world_with_metrics_and_rewards():
    env = formation_v0.parallel_env(k_grg=100.0, k_oc=0.5, k_fd=0.5)
    obs, _ = env.reset(seed=0)
    act = get_controller("bb", env)
    total = dict.fromkeys(env.agents, 0.0)
    fd_sum = 0.0
    metrics = {}
    while env.agents:
        obs, rew, term, trunc, info = env.step(act(obs))
        fd_now = np.mean([i["formation_displacement"] for i in info.values()])
        fd_sum += fd_now
        for a, r in rew.items():
            inf = info[a]
            parts = inf["reward_arg"] + inf["reward_grg"] + inf["reward_oc"] + inf["reward_fd"]
            assert r == pytest.approx(parts)
            total[a] += r
            if "episode_metrics" in inf:
                metrics[a] = inf["episode_metrics"]
    assert all(term.values()) and len(metrics) == 3
    m = metrics["agent_1"]
    assert m["success"] == 1.0 and m["iterations_to_goal"] == env.steps
    assert m["obstacle_collision_frequency"] <= 0.05
    assert 1.0 <= m["path_ratio"] <= 1.25
    assert 400 <= env.steps <= 700  # calibrated to the study's 549
    # eq. 3.5: the FD penalty is paid once, at the end, on that iteration's mean slot
    # distance (no sum over time)
    assert info["agent_0"]["reward_fd"] == pytest.approx(-0.5 * fd_now, rel=1e-12)
    assert -0.5 * fd_now != pytest.approx(-0.5 * fd_sum / env.steps, rel=1e-3)
    assert m["mean_reward"] == pytest.approx(total["agent_1"] / env.steps)


def _controller_episode(name: str, **kw) -> tuple[int, float, bool]:
    env = formation_v0.parallel_env(k_grg=100.0, k_oc=0.5, k_fd=0.5, **kw)
    obs, _ = env.reset(seed=0)
    act = get_controller(name, env)
    metrics = {}
    while env.agents:
        obs, _, _, _, info = env.step(act(obs))
        metrics.update({a: i["episode_metrics"] for a, i in info.items()
                        if "episode_metrics" in i})
    m = metrics["agent_1"]
    return env.steps, m["mean_reward"], m["success"] == 1.0


def test_scripted_residuals_show_the_headroom_of_the_fixed_world():
    """A residual along FC's own direction at full force reaches the goal of the fixed
    world (exp. 2) in well under FC's iterations and at more than 1.5x its mean reward:
    the task leaves room for a learner; the do-nothing-near-obstacles variant keeps
    most of its steps at do-nothing and is slower."""
    fc_steps, fc_reward, ok = _controller_episode("bb")
    assert ok
    steps, reward, ok = _controller_episode("bb-full")
    assert ok and steps <= 0.75 * fc_steps and reward >= 1.5 * fc_reward
    steps_d, _, ok = _controller_episode("bb-full", discrete=True)
    assert ok and steps_d <= 0.75 * fc_steps
    steps_c, _, ok = _controller_episode("bb-full-cautious", discrete=True)
    assert ok and steps_d < steps_c < fc_steps
    steps_q, _, ok = _controller_episode("goal-quarter")
    assert ok and steps < steps_q < fc_steps
    with pytest.raises(ValueError, match="residual=True"):
        get_controller("bb-full", formation_v0.parallel_env(residual=False))


def test_bb_controller_registered_and_non_residual_mode():
    assert "bb" in load_all()
    env = formation_v0.parallel_env(residual=False, max_steps=50)
    obs, _ = env.reset(seed=0)
    act = get_controller("bb", env)
    f_bb = env.behaviors["total"].copy()
    acts = act(obs)
    env.step(acts)
    np.testing.assert_allclose(env.f_control, clip_norm(f_bb), rtol=1e-6)


# ------------------------------------------------------------- Double DQN
class _FixedQ(th.nn.Module):
    def __init__(self, table):
        super().__init__()
        self.table = th.tensor(table, dtype=th.float32)

    def forward(self, obs):
        return self.table[obs[:, 0].long()]


def test_double_dqn_target_on_crafted_batch():
    # next states 0 and 1; the online net picks the action, the target net values it
    online = _FixedQ([[1.0, 5.0, 0.0], [2.0, 0.0, 3.0]])
    target = _FixedQ([[10.0, 20.0, 30.0], [40.0, 50.0, 60.0]])
    batch = SimpleNamespace(
        next_observations=th.tensor([[0.0], [1.0], [0.0]]),
        rewards=th.tensor([[1.0], [2.0], [3.0]]),
        dones=th.tensor([[0.0], [0.0], [1.0]]),
        discounts=th.tensor([[0.5], [0.25], [0.5]]),
    )
    y = double_q_target(online, target, batch, gamma=0.99)
    # online argmax: state 0 -> action 1 (target 20), state 1 -> action 2 (target 60)
    np.testing.assert_allclose(y.numpy().ravel(), [1 + 0.5 * 20, 2 + 0.25 * 60, 3.0])
    # without n-step discounts the gamma is used; plain DQN would take max = 30 / 60
    batch.discounts = None
    y = double_q_target(online, target, batch, gamma=0.9)
    np.testing.assert_allclose(y.numpy().ravel(), [1 + 0.9 * 20, 2 + 0.9 * 60, 3.0],
                               rtol=1e-6)


def test_double_dqn_explores_one_coin_per_robot():
    """Epsilon-greedy per observation row (Baselines' deepq): at epsilon 0.5 about half
    the rows of one batch act at random, not all rows or none (SB3's one coin)."""
    import gymnasium

    env = gymnasium.make("CartPole-v1")
    model = DoubleDQN("MlpPolicy", env, seed=0, device="cpu", learning_starts=0)
    model.exploration_rate = 0.5
    obs = np.zeros((2000, 4), dtype=np.float32)
    greedy, _ = model.predict(obs, deterministic=True)
    np.random.seed(1)
    model.action_space.seed(1)
    acted, _ = model.predict(obs)
    changed = float(np.mean(acted != greedy))  # a random action differs half the time
    assert 0.2 < changed < 0.3, changed
    model.exploration_rate = 0.0
    assert np.array_equal(model.predict(obs)[0], greedy)
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == ()


def test_shared_trunk_ppo_has_one_trunk_and_two_output_layers():
    """The study's PPO network: policy and value "only had different output layers"
    (Baselines' PPO2 mlp, value_network='shared'): one trunk, a linear head each, and
    the value loss moves the trunk."""
    import gymnasium
    from stable_baselines3 import PPO

    from mjrescue.agents.shared_trunk import SharedTrunk, shared_trunk_kwargs

    env = gymnasium.make("Pendulum-v1")
    model = PPO("MlpPolicy", env, seed=0, device="cpu", n_steps=64, batch_size=64,
                n_epochs=1, policy_kwargs=shared_trunk_kwargs([64, 64]))
    pol = model.policy
    assert isinstance(pol.features_extractor, SharedTrunk)
    assert pol.pi_features_extractor is pol.vf_features_extractor
    assert isinstance(pol.action_net, th.nn.Linear) and pol.action_net.in_features == 64
    assert isinstance(pol.value_net, th.nn.Linear) and pol.value_net.in_features == 64
    assert not any(p.numel() for p in pol.mlp_extractor.parameters())
    trunk = [p for p in pol.features_extractor.parameters()]
    assert [tuple(p.shape) for p in trunk] == [(64, 3), (64,), (64, 64), (64,)]
    obs = th.linspace(-1.0, 1.0, 12).reshape(4, 3)
    pol.predict_values(obs).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in trunk)
    with pytest.raises(ValueError, match="at least one hidden layer"):
        SharedTrunk(env.observation_space, hidden=())


# ---------------------------------------------------------------- training
def test_training_smoke_ppo_and_ddqn(tmp_path):
    """The study's learners train through the project trainer on a formation preset."""
    from mjrescue.train import trainer
    from mjrescue.train.factory import load_policy
    from mjrescue.train.formation_study import evaluate_formation
    from mjrescue.train.reports.formation_grid import train_run

    info = train_run(2, "ppo", 192, 0, tmp_path / "ppo", hp={"n_steps": 8},
                     eval_every=96, eval_episodes=1, env_overrides={"max_steps": 30})
    assert info["timesteps"] >= 192 and info["agent_steps_per_s"] > 0
    cfg = trainer.load_run_config(tmp_path / "ppo")
    assert cfg.algo_kwargs["n_steps"] == 8 and cfg.algo_kwargs["ent_coef"] == 0.1
    info = train_run(7, "ddqn", 150, 0, tmp_path / "ddqn", hp={"learning_starts": 30},
                     eval_every=150, eval_episodes=1, env_overrides={"max_steps": 30})
    policy = load_policy(tmp_path / "ddqn")
    assert isinstance(policy.model, DoubleDQN)
    # the study's presets train on formation_v1: the goal distance observed
    assert policy.run_env_id == "pz:formation_v1"
    assert policy.model.observation_space.shape == (26,)
    res = evaluate_formation(dict(max_steps=30, discrete=True), policy, episodes=1, seed=0)
    for k in ("success_rate", "path_ratio", "obstacle_collision_frequency",
              "avg_formation_displacement", "iterations_to_goal", "mean_reward",
              "mean_reward_change"):
        assert k in res
    assert res["success_rate"] == 0.0 and math.isnan(res["iterations_to_goal"])


def test_a_trained_model_gets_the_env_version_of_its_observation():
    """The study's evaluation builds the env a model's spaces fit: a v0 model (25
    numbers) keeps v0, a v1 model v1, a DQN-family model the discrete residual; a
    controller the version asked for; keys the caller sets win."""
    import gymnasium

    from mjrescue.train.formation_study import fitting_env_kwargs

    def policy(n, discrete=False):
        act = gymnasium.spaces.Discrete(5) if discrete else gymnasium.spaces.Box(-1, 1, (2,))
        obs = gymnasium.spaces.Box(-10, 10, (n,))
        return SimpleNamespace(model=SimpleNamespace(observation_space=obs, action_space=act))

    assert fitting_env_kwargs({"k_oc": 1.0}, policy(25)) == {
        "k_oc": 1.0, "discrete": False, "observe_goal_distance": False}
    assert fitting_env_kwargs({}, policy(26, discrete=True)) == {
        "discrete": True, "observe_goal_distance": True}
    assert fitting_env_kwargs({}, object()) == {"observe_goal_distance": True}
    assert fitting_env_kwargs({}, object(), version=0) == {"observe_goal_distance": False}
    assert fitting_env_kwargs({"observe_goal_distance": False, "discrete": True},
                              policy(26)) == {"observe_goal_distance": False, "discrete": True}


def test_a_committed_v0_run_loads_and_replays_its_recorded_result():
    """A run folder committed before the presets moved to formation_v1 loads (its
    reference model on the v0 env its config.json records) and its greedy episode in
    the fixed world of experiment 2 is the one docs/results/formation/results.csv holds
    (531 iterations; mean reward 0.18832391713747645): v0 is unchanged."""
    from pathlib import Path

    from mjrescue.train.factory import load_policy
    from mjrescue.train.formation_study import evaluate_formation, experiment_env_kwargs

    run = Path(__file__).parents[2] / "docs/results/formation/models/exp2-ppo-s0-t600000"
    policy = load_policy(run)
    assert policy.run_env_id == "pz:formation_v0"
    assert policy.model.observation_space.shape == (25,)
    res = evaluate_formation(experiment_env_kwargs(2), policy, 1, 0, compare_fc=False)
    assert res["iterations_to_goal"] == 531.0
    assert res["mean_reward"] == 0.18832391713747645


def test_presets_are_the_study_tables():
    from mjrescue.train import registry

    registry.load_all()
    p7 = registry.get_preset("formation-exp7").env_kwargs
    assert (p7["k_grg"], p7["k_oc"], p7["k_fd"], p7["random_obstacles"]) == (100, 0.5, 0.5,
                                                                              False)
    assert registry.get_preset("formation-exp1").env_kwargs["k_arg"] == 100
    assert registry.get_preset("formation-exp8").env_kwargs["random_start_goal"] is True
    assert registry.get_preset("formation-exp9").env_kwargs["random_obstacles"] is True
    p10 = registry.get_preset("formation-exp10")
    assert p10.env_kwargs["discrete"] and p10.algo_kwargs["ddqn"]["policy_kwargs"] == {
        "net_arch": []}
    ppo = registry.get_preset("formation-exp2").algo_kwargs["ppo"]
    # l = 2048 env steps per update: whole 2048-step segments of the one env PPO trains on
    assert (ppo["n_steps"] * registry.get_preset("formation-exp2").algo_n_copies["ppo"],
            ppo["n_epochs"],
            ppo["gae_lambda"], ppo["clip_range"], ppo["ent_coef"]) == (2048, 2, 1.0, 0.15, 0.1)
    assert "formation" in registry.REPORTS
    assert all(registry.get_preset(f"formation-exp{e}").env_id == "pz:formation_v1"
               for e in range(1, 12))


@pytest.mark.slow
def test_fc_exp7_fifty_episodes_done_when():
    from mjrescue.train.formation_study import evaluate_formation, experiment_env_kwargs

    res = evaluate_formation(experiment_env_kwargs(7), "bb", episodes=50, seed=0)
    assert res["success_rate"] >= 0.95
    assert res["path_ratio"] <= 1.25
    assert res["obstacle_collision_frequency"] <= 0.05


@pytest.mark.slow
def test_report_quick(tmp_path, monkeypatch):
    from mjrescue.train import trainer
    from mjrescue.train import formation_study
    from mjrescue.train.reports import formation_figures
    from mjrescue.train.reports.formation import run_report

    m = run_report(tmp_path, quick=True, seed=0, episodes=1, fc_experiments=(7,))
    assert (tmp_path / "report.md").exists()
    header = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    assert header[:8] == ["experiment", "algorithm", "success_rate", "path_ratio",
                          "obstacle_collision_frequency", "avg_formation_displacement",
                          "iterations_to_goal", "mean_reward"]
    tag = "exp2-ppo-s0-t1536-lr_schedulelinear-n_steps256"
    assert (tmp_path / "figures" / "traj_exp7_fc.png").exists()
    assert (tmp_path / "figures" / f"{tag}.mp4").exists()
    assert (tmp_path / "figures" / f"traj_{tag}.png").exists()
    assert (tmp_path / "figures" / "ppo_exp2_curves.png").exists()
    assert "exp7_ddqn_success_rate" in m
    assert m["exp2_ppo_rule_runs"] == 1.0 and "exp2_ppo_rule_met" in m
    md = (tmp_path / "report.md").read_text()
    assert "## Checks fixed before the runs" in md and "PPO on experiment 2" in md
    assert "## Calibration" in md and "`layout_seed`" in md and "R_FD's readings" in md
    assert m["sensitivity_fixed_agent_gear_0.8_iterations_to_goal"] > \
        m["sensitivity_fixed_agent_gear_1.2_iterations_to_goal"]  # slower robots take longer
    assert (tmp_path / "sensitivity.csv").exists()
    assert (tmp_path / "models" / tag / "metrics.csv").exists()  # the trainer's run folder
    assert f"{tag}_iterations_to_goal" in m
    assert "## The study's findings, tested" in md and "## Every run" in md
    summary = (tmp_path / "summary.csv").read_text().splitlines()
    assert summary[0].startswith("experiment,algorithm,budget,overrides,seeds")

    # a second run (as after an interruption) redoes no training and no evaluation
    def boom(*a, **k):
        raise AssertionError("redone")

    monkeypatch.setattr(trainer, "train", boom)
    monkeypatch.setattr(trainer, "resume", boom)
    monkeypatch.setattr(formation_study, "evaluate_formation", boom)
    monkeypatch.setattr(formation_figures, "record_episode", boom)
    m2 = run_report(tmp_path, quick=True, seed=0, episodes=1, fc_experiments=(7,))
    assert m2.keys() == m.keys()
    for k, v in m.items():
        assert k == "wall_time_s" or v == m2[k] or (math.isnan(v) and math.isnan(m2[k])), k


def test_interrupted_training_continues_from_its_checkpoint(tmp_path, monkeypatch):
    """A report's training killed mid-run continues from its checkpoint through the
    trainer, with the evaluations and the best model as they stood."""
    from stable_baselines3 import PPO

    from mjrescue.train.reports.formation_grid import train_run

    # the preset's batched VecEnv: 8 copies x 3 robots x 4 steps = 96 per rollout
    kw = dict(hp={"n_steps": 4, "lr_schedule": "linear"}, checkpoint_every=96, n_copies=8,
              eval_every=96, eval_episodes=1, best_metric="mean_reward",
              env_overrides={"max_steps": 30})
    calls = {"n": 0}
    real_train = PPO.train

    def train_then_die(self):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # killed during the second update
        return real_train(self)

    monkeypatch.setattr(PPO, "train", train_then_die)
    with pytest.raises(KeyboardInterrupt):
        train_run(2, "ppo", 192, 0, tmp_path, **kw)
    assert not (tmp_path / "model.zip").exists()
    latest = json.loads((tmp_path / "checkpoints" / "latest.json").read_text())
    assert latest["timesteps"] == 96
    monkeypatch.setattr(PPO, "train", real_train)
    info = train_run(2, "ppo", 192, 0, tmp_path, **kw)
    assert info["timesteps"] == 192
    assert info["best"]["timesteps"] in (96, 192)
    evals = (tmp_path / "metrics.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in evals[1:]] == [96, 192]
    assert (tmp_path / "best_model.zip").exists() and (tmp_path / "model.zip").exists()
    assert json.loads((tmp_path / "config.json").read_text())["num_envs"] == 24


@pytest.mark.parametrize("reduction", ["final", "mean", "sum"])
def test_r_fd_per_eq_3_5_and_its_other_readings(reduction):
    """R_FD = -k_FD / N * sum_i |x_i,desired - x_i| on the last iteration (eq. 3.5);
    'mean' and 'sum' reduce that over the episode's iterations; 0 before the end."""
    env = formation_v0.parallel_env(k_fd=0.7, fd_reduction=reduction, max_steps=40)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    per_step = []
    while env.agents:
        acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        d = np.linalg.norm(env.behaviors["slots"] - env.positions(), axis=1) \
            if env.agents else None
        fds = [info[a]["formation_displacement"] for a in info]
        if d is not None:
            np.testing.assert_allclose(fds, d, rtol=0, atol=1e-12)
        per_step.append(np.mean(fds))
        if env.agents:
            assert all(info[a]["reward_fd"] == 0.0 for a in info)
    want = {"final": per_step[-1], "mean": np.mean(per_step), "sum": np.sum(per_step)}
    for a in info:
        assert info[a]["reward_fd"] == pytest.approx(-0.7 * want[reduction], rel=1e-9)


def _row(exp, algo, seed, **m):
    from mjrescue.train.reports.formation_grid import GRID_BUDGET

    base = dict(success_rate=1.0, path_ratio=1.1, obstacle_collision_frequency=0.0,
                avg_formation_displacement=0.2, iterations_to_goal=500.0,
                mean_reward=0.2, mean_reward_change=0.0, iterations_to_goal_change=0.0,
                action_power=0.5, do_nothing_share=0.1, episodes=100,
                failures_between_obstacles=0.0)
    base.update(m)
    return {"experiment": exp, "algorithm": algo, "train_seed": seed, "hp": None,
            "budget": GRID_BUDGET.get(algo, 0), "run": f"exp{exp}-{algo}-s{seed}", **base}


def test_seed_summary_is_mean_and_sd_over_seeds_beside_the_paper():
    from mjrescue.train.reports.formation_findings import summarize_seeds

    rows = [_row(9, "ppo", s, success_rate=v, iterations_to_goal=it)
            for s, v, it in ((0, 0.8, 300.0), (1, 0.9, float("nan")), (2, 1.0, 400.0))]
    (r,) = summarize_seeds(rows)
    assert r["seeds"] == 3 and r["seeds_reaching_goal"] == 2
    assert r["success_rate_mean"] == pytest.approx(0.9)
    assert r["success_rate_sd"] == pytest.approx(0.1)
    assert r["iterations_to_goal_mean"] == pytest.approx(350.0)  # the seeds that arrived
    assert r["paper_success_rate"] == pytest.approx(0.89)  # Table 4.4, PPO
    (lin,) = summarize_seeds([_row(11, "ddqn", 0)])
    assert lin["algorithm"] == "ddqn (no hidden layer)"
    assert lin["paper_success_rate"] == pytest.approx(0.50)  # Table 4.5


def test_action_use_counts_power_after_the_first_clip_and_do_nothing():
    from mjrescue.train.formation_study import _action_use

    p, n = 0.0, 0
    for a in (np.array([0.0, 0.0]), np.array([0.6, 0.8]), np.array([1.0, 1.0])):
        p, n = _action_use(a, p, n)
    assert p == pytest.approx(0.0 + 1.0 + 1.0) and n == 1  # the norm is clipped to 1
    p, n = 0.0, 0
    for a in (0, 0, 3, np.int64(0)):
        p, n = _action_use(a, p, n)
    assert (p, n) == (1.0, 3)


def test_iqm_ci_is_a_stratified_bootstrap_around_the_interquartile_mean():
    from mjrescue.train.reports.stats import iqm_stratified_ci as iqm_ci

    x = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0], [100.0, 13.0]])
    m, lo, hi = iqm_ci(x, reps=500, seed=0)
    from scipy import stats

    assert m == pytest.approx(stats.trim_mean(x.reshape(-1), 0.25))
    assert lo <= m <= hi
    same = np.tile([[0.5, 0.7]], (5, 1))
    assert iqm_ci(same, reps=50) == pytest.approx((0.6, 0.6, 0.6))


def test_findings_follow_their_rules():
    from mjrescue.train.reports.formation_findings import finding_results

    fc = [{"experiment": e, "algorithm": "fc", "success_rate": 0.91, "mean_reward": 0.1,
           "iterations_to_goal": 549.0, "episodes": 200, "failures_between_obstacles": 8.0}
          for e in range(1, 12)]
    rows = fc + [_row(1, a, s, success_rate=0.0) for a in ("ppo", "ddqn") for s in range(3)]
    rows += [_row(4, "ppo", s, success_rate=0.0 if s else 1.0, path_ratio=0.3)
             for s in range(3)]
    rows += [_row(9, "ppo", s, action_power=0.1, success_rate=0.9) for s in range(3)]
    rows += [_row(9, "ddqn", s, do_nothing_share=0.5, success_rate=0.9) for s in range(3)]
    rows += [_row(8, "ddqn", s, success_rate=0.95, failures_between_obstacles=2.0,
                  obstacle_collision_frequency=0.0) for s in range(3)]
    res = finding_results(rows, [])
    assert res["exp1"][1] is True
    assert res["exp4_ppo"][1] is True  # 2 of 3 seeds fail, PR 0.3 < 0.5
    assert res["exp9_ppo"][1] is True and res["exp9_ddqn"][1] is False  # 50 % < 60 %
    assert res["exp9_both"][1] is True
    assert res["exp8_ddqn"][1] is True  # 2 < 8 * 100 / 200 = 4 between-obstacle failures
    rows[len(fc)]["success_rate"] = 1.0  # one exp-1 seed reaches the goal
    assert finding_results(rows, [])["exp1"][1] is False
    assert "exp10_11" not in res  # not run: no verdict


def test_formation_episode_runs_on_the_shared_loop():
    """A formation episode is :func:`mjrescue.train.evaluation.run_episode` with a watch:
    the watch sees the reset and both sides of every step, a frame callback returning
    None skips that step, and the episode's metrics are the robots' means of the env's
    episode metrics (FC, the zero residual: no action power, all do-nothing)."""
    from mjrescue.envs.formation.env import FormationParallelEnv
    from mjrescue.train.evaluation import run_episode
    from mjrescue.train.factory import ControllerPolicy
    from mjrescue.train.formation_study import run_formation_episode

    env = FormationParallelEnv(max_steps=25)
    calls = []

    class Watch:
        def begin(self, e):
            calls.append(("begin", e.steps))

        def before(self, e, acts):
            calls.append(("before", e.steps, len(acts)))

        def after(self, e):
            calls.append(("after", e.steps))

    frames: list = []
    m = run_episode(env, ControllerPolicy("bb"), 3, frames=frames, watch=Watch(),
                    frame=lambda e, step, _ret: step if step % 10 == 0 else None)
    n = int(m["mean_episode_len"])
    assert n == 25 and calls[0] == ("begin", 0) and len(calls) == 1 + 2 * n
    assert calls[1] == ("before", 0, 3) and calls[2] == ("after", 1) and calls[-1] == ("after", n)
    assert frames == [0, 10, 20]
    ep = run_formation_episode(env, ControllerPolicy("bb"), 3, record=True)
    env.close()
    assert ep["episode_length"] == n and ep["trajectory"].shape == (n, 3, 2)
    for k in ("success", "path_ratio", "obstacle_collision_frequency",
              "avg_formation_displacement", "mean_reward"):
        assert ep[k] == m[k], k
    assert (ep["action_power"], ep["do_nothing_share"]) == (0.0, 1.0)
    assert ep["failure"] in ("between_obstacles", "at_wall", "at_one_obstacle", "open_space")


def test_the_shared_trunk_hyper_parameter_builds_one_trunk_and_resumes(tmp_path):
    """``--hp shared_trunk=true``: the preset's 2x64 tanh layers become one trunk under
    the two heads, in a run that trains, checkpoints and loads back from its folder."""
    from mjrescue.agents.shared_trunk import SharedTrunk
    from mjrescue.train import trainer
    from mjrescue.train.factory import load_policy

    cfg = trainer.resolve_config("formation-smoke", tmp_path / "r", timesteps=192, seed=1,
                                 eval_every=192, eval_episodes=1, progress=False,
                                 env_overrides={"max_steps": 20},
                                 hp_overrides={"shared_trunk": "true", "n_steps": "32"})
    trainer.train(cfg)
    pol = load_policy(tmp_path / "r").model.policy
    assert isinstance(pol.features_extractor, SharedTrunk)
    assert pol.action_net.in_features == pol.value_net.in_features
