"""The formation env against the study's text: sector sensors (section 3.6.4,
Figure 3.5), the physics split against eq. 3.1, the world rules, and the failure
classes of FC's episodes."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from mjrescue.envs import formation_v0
from mjrescue.envs.formation.env import _segment_blocked
from mjrescue.envs.sensing import RaySensor

FAR = np.array([-500.0, -500.0])


def _scene(env, robots, circles=()):
    """Place the robots (the rest far apart) and circles (the rest far away)."""
    m, d, idx = env.model, env.data, env.index
    pos = np.array([FAR + [-20.0 * i, 0.0] for i in range(env.n)])
    pos[:len(robots)] = robots
    env.set_positions(pos)
    for j, mid in enumerate(idx.circle_mocap):
        d.mocap_pos[mid, :2] = circles[j] if j < len(circles) else FAR + [0.0, -20.0 * j]
    mujoco.mj_forward(m, d)
    return env.sensor.sense(d, env.active)


@pytest.fixture()
def env():
    e = formation_v0.parallel_env()
    e.reset(seed=0)
    return e


def _polar(r, deg):
    return r * np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg))])


def test_neighbour_between_two_ray_directions_lights_its_sector(env):
    p = np.array([5.0, 5.0])
    thin = formation_v0.parallel_env(sensor_model="ray")
    thin.reset(seed=0)
    # 12 deg: the neighbour (seen +-9.6 deg wide) lies wholly in sector 0, off its ray
    q = p + _polar(0.6, 12.0)
    pw = _scene(env, [p, q])
    # gap from the robot's surface to the neighbour's: 0.6 - 0.1 - 0.1
    assert pw[0, 0, 0] == pytest.approx(1.0 - 0.4, abs=1e-12)
    assert (pw[0, 1:, 0] == 0).all() and (pw[0, :, 1] == 0).all()
    assert (_scene(thin, [p, q])[0] == 0).all()  # the thin ray at 0 deg passes it by
    # 22.5 deg, halfway between sensors 0 and 1: both read it, the thin rays do not
    q = p + _polar(0.6, 22.5)
    pw = _scene(env, [p, q])[0, :, 0]
    assert pw[0] == pytest.approx(0.6, abs=1e-12) and pw[1] == pytest.approx(0.6, abs=1e-12)
    assert (pw[2:] == 0).all()
    assert (_scene(thin, [p, q])[0] == 0).all()


def test_close_neighbour_lights_adjacent_sectors_as_figure_3_5(env):
    p = np.array([5.0, 5.0])
    q = p + _polar(0.22, 0.0)  # the disc spans +-27 deg: sectors 7, 0, 1
    pw = _scene(env, [p, q])[0, :, 0]
    assert pw[0] == pytest.approx(1.0 - 0.02, abs=1e-12)
    # boundary ray at 22.5 deg: first hit of the disc |x - q| = 0.1
    u = _polar(1.0, 22.5)
    b = u @ (p - q)
    t = -b - math.sqrt(b * b - (0.22 ** 2 - 0.1 ** 2))
    assert pw[1] == pytest.approx(1.0 - (t - 0.1), abs=1e-12)
    assert pw[7] == pytest.approx(pw[1], abs=1e-12)
    assert (pw[2:7] == 0).all()


def test_wall_powers_follow_the_sector_geometry(env):
    L = env.config.arena_size
    p = np.array([L - 0.3, 5.0])  # 0.3 m from the east wall's face
    pw = _scene(env, [p])[0, :, 1]
    assert pw[0] == pytest.approx(1.0 - 0.2, abs=1e-12)
    for k, ang in ((1, 22.5), (7, 22.5), (2, 67.5), (6, 67.5)):
        t = 0.3 / math.cos(math.radians(ang))  # the sector's edge nearest the wall
        assert pw[k] == pytest.approx(1.0 - (t - 0.1), abs=1e-12), k
    assert (pw[3:6] == 0).all()


def test_obstacle_sector_nearest_point_matches_brute_force(env):
    """Nearest point of a disc within each 45 degree sector, against dense sampling."""
    rng = np.random.default_rng(1)
    p = np.array([5.0, 5.0])
    R_o, r = env.config.obstacle_radius, env.config.agent_radius
    ang = np.linspace(0, 2 * np.pi, 20001)
    rad = np.sqrt(np.linspace(0, 1, 60))[:, None] * R_o
    for _ in range(20):
        c = p + _polar(rng.uniform(0.62, 1.5), rng.uniform(0, 360))
        pw = _scene(env, [p], [c])[0, :, 1]
        pts = (c + np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)).reshape(-1, 2)
        rel = pts - p
        d = np.linalg.norm(rel, axis=1)
        sector = np.round(np.degrees(np.arctan2(rel[:, 1], rel[:, 0])) / 45.0).astype(int) % 8
        for k in range(8):
            dk = d[sector == k]
            want = 0.0 if not len(dk) else max(0.0, min(1.0, 1.0 - (dk.min() - r)))
            assert pw[k] == pytest.approx(want, abs=2e-3), (k, c)


def test_sector_kernel_equals_mujoco_calls_on_random_worlds():
    env = formation_v0.parallel_env(random_obstacles=True, random_start_goal=True)
    s = env.sensor
    ref = RaySensor(env.model, s.agent_body, s.directions, s.radius, s.sensor_range,
                    backend="mujoco", mode="sector", agent_geom=s.agent_geom)
    rng = np.random.default_rng(0)
    lit = 0
    for ep in range(8):
        env.reset(seed=ep)
        for _ in range(60):
            env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
            if not env.agents:
                break
            a = s.sense(env.data, env.active)
            b = ref.sense(env.data, env.active)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
            lit += int((a[..., 0] > 0).sum())
    assert lit > 0


def _physics_split():
    from mjrescue.train.bench import physics_split

    return physics_split


def test_default_physics_reproduces_eq_3_1_within_the_stated_tolerance(env):
    ps = _physics_split()
    c = env.config
    v_term = c.agent_gear / c.agent_damping
    assert env.frame_skip == 1 and env.timestep == pytest.approx(0.1)
    for name, sc in ps.scenarios(c.arena_size, c.obstacle_radius, c.agent_radius).items():
        ref = ps.reference(sc, c.arena_size, c.obstacle_radius, c.agent_radius,
                           c.agent_mass, v_term)
        got = ps.simulate(env, sc)
        err = np.linalg.norm(got - ref, axis=2).max()
        if name == "free_motion":  # one Euler step is eq. 3.1 itself
            assert err < 1e-9
        assert err <= ps.TOLERANCE_M, (name, err)
    # eq. 3.1's beta and terminal speed
    m = c.agent_mass
    assert 1.0 / (1.0 + 0.1 * c.agent_damping / m) == pytest.approx(0.75)
    assert v_term == pytest.approx(1.3 / 2.88)


def test_mujoco_default_contacts_miss_eq_3_1_in_contact():
    """The reason for contact_model='penalty': MuJoCo's stiff contacts stop a robot
    at the obstacle's surface where eq. 3.1's spring lets it sink in."""
    ps = _physics_split()
    e = formation_v0.parallel_env(contact_model="mujoco")
    e.reset(seed=0)
    c = e.config
    sc = ps.scenarios(c.arena_size, c.obstacle_radius, c.agent_radius)["obstacle_head_on"]
    ref = ps.reference(sc, c.arena_size, c.obstacle_radius, c.agent_radius, c.agent_mass,
                       c.agent_gear / c.agent_damping)
    assert np.linalg.norm(ps.simulate(e, sc) - ref, axis=2).max() > ps.TOLERANCE_M


def test_sensing_reads_the_state_after_the_step(env):
    env.reset(seed=0)
    env.step({a: np.ones(2, np.float32) for a in env.agents})
    np.testing.assert_array_equal(env.data.xpos[env.index.agent_body][:, :2], env.positions())


@pytest.mark.parametrize("world", ["fixed", "exp8", "exp9"])
def test_world_rules(world):
    kw = dict(exp8=dict(random_start_goal=True),
              exp9=dict(random_start_goal=True, random_obstacles=True)).get(world, {})
    env = formation_v0.parallel_env(**kw)
    c = env.config
    L, R, r = c.arena_size, c.obstacle_radius, c.agent_radius
    tight = 0
    for seed in range(40 if world != "fixed" else 1):
        env.reset(seed=seed)
        circ = env.circles
        assert len(circ) == c.n_obstacles == round(0.11 * L * L / (math.pi * R * R))  # rule 1
        gaps = np.linalg.norm(circ[:, None] - circ[None], axis=2) - 2 * R
        gaps = gaps[np.triu_indices(len(circ), 1)]
        assert gaps.min() >= c.obstacle_gap - 1e-9  # rule 3
        tight += int((gaps < 2 * r).sum())  # passages narrower than a robot
        assert (np.minimum(circ, L - circ) - R >= c.wall_gap - 1e-9).all()
        assert _segment_blocked(env.start_centre, env.goal, circ, R)  # rule 2
        slots = env.start_positions
        assert (np.linalg.norm(slots[:, None] - circ[None], axis=2) >= R + r - 1e-9).all()
        assert (np.linalg.norm(env.goal - circ, axis=1) >= R + c.goal_radius - 1e-9).all()
        if world != "fixed":  # rule 5
            assert np.linalg.norm(env.goal - env.start_centre) >= c.start_goal_distance * L
            assert ((slots >= r + 0.2) & (slots <= L - r - 0.2)).all()
    if world == "exp9":
        assert tight > 0  # traps between two obstacles can happen (Figure 4.4a)


def test_failure_kinds_on_hand_built_states():
    from mjrescue.train.formation_study import failure_kind

    c = formation_v0.parallel_env().config
    circ = np.array([[5.0, 5.0], [5.0, 6.15]])
    between = np.array([[5.0, 5.575], [3.0, 3.0], [2.0, 2.0]])  # in the 0.15 m gap's mouth
    assert failure_kind(between, circ, c) == "between_obstacles"
    assert failure_kind(np.array([[9.8, 3.0], [2, 2], [3, 2]]), circ, c) == "at_wall"
    assert failure_kind(np.array([[5.7, 5.0], [2, 2], [3, 2]]), circ, c) == "at_one_obstacle"
    assert failure_kind(np.array([[2.0, 2.0], [3, 2], [2, 3]]), circ, c) == "open_space"


def test_ddqn_presets_count_baselines_periods_in_steps_of_the_studys_env():
    """Baselines' deepq defaults are counted in steps of the study's one 3-robot env
    (one gradient step per step): the target network every 500 gradient steps is 1500
    agent-steps, learning starts after 1000 steps, 3000 agent-steps; one gradient step
    per copy-step keeps the 3 transitions per gradient step."""
    from mjrescue.train import registry
    import mjrescue.train.presets.formation  # noqa: F401

    for exp, algo in ((2, "ddqn"), (8, "ddqn"), (10, "ddqn")):
        kw = registry.get_preset(f"formation-exp{exp}").algo_kwargs[algo]
        assert kw["target_update_interval"] == 1500
        assert kw["learning_starts"] == 3000
        assert kw["exploration_fraction"] == 0.1 and kw["exploration_final_eps"] == 0.02
        assert kw["gradient_steps_per_copy"] == 1 and kw["train_freq"] == 1


def test_ppo_presets_run_the_studys_protocol_from_one_env():
    """The study's PPO (section 3.6.2) as the presets train it: one env whose 2048-step
    segments make one update of 6144 samples in 4 minibatches, K = 2, lambda = 1,
    eps = 0.15 for policy and value, c1 = 0.5, c2 = 0.1, one trunk, rewards scaled
    by the running std of the return (the protocol report's pick); the DQN family
    keeps its batched copies."""
    from mjrescue.train import registry, trainer
    import mjrescue.train.presets.formation  # noqa: F401

    for exp in range(1, 10):
        cfg = trainer.resolve_config(f"formation-exp{exp}", "/nonexistent/x", algo="ppo")
        kw = cfg.algo_kwargs
        assert cfg.n_copies == 1 and cfg.normalize == "reward"
        assert (kw["n_steps"], kw["n_minibatches"], kw["n_epochs"], kw["gae_lambda"]) == \
            (2048, 4, 2, 1.0)
        assert (kw["clip_range"], kw["clip_range_vf"], kw["vf_coef"], kw["ent_coef"]) == \
            (0.15, 0.15, 0.5, 0.1)
        assert kw["shared_trunk"] is True and kw["learning_rate"] == 5e-4
        assert cfg.env_kwargs == registry.get_preset(f"formation-exp{exp}").env_kwargs
        dq = trainer.resolve_config(f"formation-exp{exp}", "/nonexistent/x", algo="ddqn")
        assert dq.n_copies == 8 and dq.normalize is False
