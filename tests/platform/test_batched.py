"""The batched VecEnv and the compiled ray kernel: same results as the single env."""

import mujoco
import numpy as np
import pytest
from stable_baselines3 import PPO

from mjrescue.envs import formation_v0
from mjrescue.envs.batched import BatchedVecEnv
from mjrescue.envs.formation.env import FormationParallelEnv
from mjrescue.envs.sensing import RaySensor
from mjrescue.envs.vec import ParallelVecEnv
from mjrescue.models.builder import AgentSpec, build_scene
from mjrescue.models.scene import (AgentStart, Arena, BoxObstacle, CircleObstacle, Scene,
                                   Wall)


def _sensors(model, idx, spec):
    return [RaySensor(model, idx.agent_body, spec.ray_directions(), spec.radius, 1.0,
                      backend=b) for b in ("mujoco", "numba")]


def test_ray_kernel_matches_mj_multiray_on_random_states():
    env = formation_v0.parallel_env(random_obstacles=True)
    rng = np.random.default_rng(0)
    hits = 0
    for ep in range(4):
        env.reset(seed=ep)
        s_mj, s_nb = _sensors(env.model, env.index, env.agent_spec)
        for _ in range(25):
            env.data.qpos[:] = rng.uniform(0, env.config.arena_size, env.model.nq)
            mujoco.mj_kinematics(env.model, env.data)
            active = rng.random(env.n) > 0.2
            p_mj, p_nb = s_mj.sense(env.data, active), s_nb.sense(env.data, active)
            np.testing.assert_allclose(p_nb, p_mj, atol=1e-12)
            np.testing.assert_allclose(s_nb.dist, s_mj.dist, atol=1e-12)
            np.testing.assert_array_equal(s_nb.geomid, s_mj.geomid)
            hits += int((s_mj.dist >= 0).sum())
    assert hits > 100  # the states exercise real hits, not only misses


def test_ray_kernel_on_rotated_boxes_walls_and_neighbours():
    spec = AgentSpec()
    rng = np.random.default_rng(1)
    boxes = tuple(BoxObstacle(f"box_{k}", *rng.uniform(1, 7, 2), *rng.uniform(0.1, 0.6, 2),
                              yaw=float(rng.uniform(0, np.pi))) for k in range(6))
    scene = Scene("boxes", Arena(8, 8), boxes=boxes,
                  walls=(Wall("wall_a", 2.0, 1.0, 2.0, 6.0, 0.1),),
                  circles=(CircleObstacle("obstacle_0", 5.0, 5.0, 0.4),),
                  agents=tuple(AgentStart(f"agent_{i}", 1.0 + i, 1.0) for i in range(4)))
    model, idx = build_scene(scene, spec)
    data = mujoco.MjData(model)
    s_mj, s_nb = _sensors(model, idx, spec)
    assert s_nb.backend == "numba"
    for _ in range(60):
        data.qpos[:] = rng.uniform(0.2, 7.8, model.nq)
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(s_nb.sense(data), s_mj.sense(data), atol=1e-12)
        np.testing.assert_array_equal(s_nb.geomid, s_mj.geomid)


def _pair(n_copies, vectorized=True, **kw):
    def make():
        return formation_v0.parallel_env(**kw)
    batched = BatchedVecEnv(make, n_copies, vectorized=vectorized)
    assert batched.vectorized == vectorized
    return ParallelVecEnv([make] * n_copies), batched


def _same_info(a: dict, b: dict, atol: float = 1e-6) -> None:
    assert a.keys() == b.keys()
    for k, va in a.items():
        vb = b[k]
        if k in ("episode", "episode_metrics"):
            assert va.keys() == vb.keys()
            for kk in va:
                if kk != "t":  # wall-clock time
                    assert abs(va[kk] - vb[kk]) <= atol, (k, kk)
        elif k == "reset_info":
            assert va == vb
        elif atol == 0:
            np.testing.assert_array_equal(vb, va, err_msg=k)
        else:
            np.testing.assert_allclose(vb, va, atol=atol, err_msg=k)


def _lockstep(single, batched, actions, atol: float, infos: bool = True) -> list:
    """Reset both with the same seeds already set, then step both with each action
    array: equal resets and dones, observations and rewards to ``atol`` (0: equal to
    the bit), infos too when ``infos``. Returns each step's ``(single infos, batched
    infos, dones)``."""
    np.testing.assert_array_equal(single.reset(), batched.reset())
    out = []
    for act in actions:
        o1, r1, d1, i1 = single.step(act)
        o2, r2, d2, i2 = batched.step(act)
        np.testing.assert_array_equal(d2, d1)
        np.testing.assert_allclose(o2, o1, atol=atol, rtol=0)
        np.testing.assert_allclose(r2, r1, atol=atol, rtol=0)
        if infos:
            for a, b in zip(i1, i2):
                _same_info(a, b, atol)
        out.append((i1, i2, d1))
    return out


def _uniform_actions(n_slots: int, steps: int, seed: int):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, (n_slots, 2)).astype(np.float32) for _ in range(steps)]


_RANDOM_WORLD = dict(max_steps=30, random_start_goal=True, random_obstacles=True)
# raw forces towards the goal: the robots run into the obstacle on the diagonal
_COLLIDING = dict(max_steps=70, residual=False, arena_size=4.0, obstacle_radius=0.3,
                  formation_spacing=0.5, k_oc=1.0, k_fd=0.1, k_arg=5.0)


@pytest.mark.parametrize("kw,vectorized,steps,parallel", [
    (_RANDOM_WORLD, True, 45, False),
    (_RANDOM_WORLD, True, 45, True),
    (_RANDOM_WORLD, False, 45, None),
    (_COLLIDING, True, 80, False),
    (_COLLIDING, True, 80, True),
    pytest.param(_COLLIDING, False, 80, None, marks=pytest.mark.slow),
    (dict(max_steps=20, discrete=True, k_fd=0.5, fd_reduction="mean"), True, 30, True),
])
def test_batched_trajectories_match_single_envs(kw, vectorized, steps, parallel):
    single, batched = _pair(3, vectorized, **kw)
    if parallel is not None:  # the compiled step in chunks on threads, or in one call
        batched._fast.parallel = parallel
        batched._fast.nthread = 2
    single.seed(11)
    batched.seed(11)
    rng = np.random.default_rng(2)
    # the compiled step runs the single env's kernels on the same poses: equal to the
    # bit, except that with contacts the rollout's cold-started solver agrees to its
    # tolerance (see envs/batched.py)
    colliding = kw.get("residual") is False
    atol = 1e-9 if colliding else 0.0
    if not vectorized:
        atol = 1e-6
    if kw.get("discrete"):
        acts = [rng.integers(0, 5, single.num_envs) for _ in range(steps)]
    else:
        acts = [(0.7 + 0.3 * rng.uniform(-1, 1, (single.num_envs, 2))).astype(np.float32)
                for _ in range(steps)]
    run = _lockstep(single, batched, acts, atol)
    assert sum(int(d.sum()) for _, _, d in run) > 0
    if colliding:
        assert sum(bool(a.get("collision")) for i1, _, _ in run for a in i1) > 0
    for e1, e2 in zip(single.envs, batched.envs):  # the copies' MjData follow too
        np.testing.assert_allclose(e2.data.qpos, e1.data.qpos, atol=1e-9)
        assert e2.data.time == e1.data.time


class _OneSubstep(FormationParallelEnv):
    """One physics step of 0.1 s per env step: the rollout's lag state is the start state."""

    frame_skip = 1
    timestep = 0.1


@pytest.mark.parametrize("n_copies,make", [
    (1, lambda: formation_v0.parallel_env(**_RANDOM_WORLD)),
    (2, lambda: _OneSubstep(**_RANDOM_WORLD)),
])
def test_batched_one_copy_and_one_substep_match_single_envs_and_keep_their_infos(n_copies,
                                                                                 make):
    batched = BatchedVecEnv(make, n_copies, nthread=1)
    assert batched.vectorized
    single = ParallelVecEnv([make] * n_copies)
    single.seed(7)
    batched.seed(7)
    run = _lockstep(single, batched, _uniform_actions(single.num_envs, 40, 8), 0.0)
    # the infos of a step are the step's: after all the later steps, the first steps'
    # batched infos still equal the single envs' (whose arrays are fresh every step)
    for i1, i2, _ in run[:3]:
        for a, b in zip(i1, i2):
            for k in ("f_bb", "f_control", "distance_to_goal"):
                np.testing.assert_array_equal(np.asarray(b[k]), np.asarray(a[k]), err_msg=k)


def test_batched_parallel_step_equals_serial_step_on_many_copies():
    from mjrescue.envs.formation.engines.batch import PARALLEL_FROM

    K = PARALLEL_FROM + 3
    runs = []
    for parallel in (True, False):
        venv = BatchedVecEnv(lambda: formation_v0.parallel_env(**_RANDOM_WORLD), K, nthread=2)
        assert venv._fast.parallel  # many copies, several threads: chunks on threads
        venv._fast.parallel = parallel
        venv.seed(3)
        out = [venv.reset()]
        rng = np.random.default_rng(4)
        for _ in range(40):
            act = rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32)
            o, r, d, infos = venv.step(act)
            out += [o, r, d] + [np.array([inf["f_bb"], inf["f_control"]]) for inf in infos]
            out.append(np.array([[inf["reward_arg"], inf["reward_oc"], inf["reward_fd"],
                                  inf["distance_to_goal"], inf["formation_displacement"]]
                                 for inf in infos]))
        venv.close()
        runs.append(out)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


def test_batched_bad_actions_raise_and_leave_the_state_alone():
    venv = BatchedVecEnv(lambda: formation_v0.parallel_env(), 2)
    venv.reset()
    state = venv._state0.copy()
    act = np.zeros((venv.num_envs, 2), np.float32)
    act[4, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite.*copy 1, agent 'agent_1'"):
        venv.step(act)
    with pytest.raises(ValueError, match="2 components"):
        venv.step(np.zeros((venv.num_envs, 3), np.float32))
    np.testing.assert_array_equal(venv._state0, state)
    venv.step(np.zeros((venv.num_envs, 2), np.float32))  # still usable
    disc = BatchedVecEnv(lambda: formation_v0.parallel_env(discrete=True), 1)
    disc.reset()
    with pytest.raises(ValueError, match=r"integers in \[0, 4\]"):
        disc.step(np.array([0, 5, 1]))


def test_batched_physics_fault_truncates_only_that_copy():
    venv = BatchedVecEnv(lambda: formation_v0.parallel_env(), 3)
    venv.reset()
    n = venv.n_agents
    venv._state0[1, 1 + venv.model.nq] = np.nan  # copy 1's first qvel
    with pytest.warns(RuntimeWarning, match="physics error"):
        obs, rew, done, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
    assert done[n:2 * n].all() and not done[:n].any() and not done[2 * n:].any()
    assert all("physics_error" in infos[s] and infos[s]["TimeLimit.truncated"]
               for s in range(n, 2 * n))
    assert (rew[n:2 * n] == 0).all()
    assert all((infos[s]["terminal_observation"] == 0).all() for s in range(n, 2 * n))
    assert infos[n]["episode"]["l"] == 1 and infos[n]["episode"]["r"] == 0.0
    assert np.isfinite(obs).all() and np.isfinite(venv._state0).all()  # copy 1 was reset
    venv.step(np.zeros((venv.num_envs, 2), np.float32))


def test_batched_falls_back_to_the_copies_hooks_where_not_vectorized():
    venv = BatchedVecEnv(lambda: formation_v0.parallel_env(reference="leader"), 2)
    assert not venv.vectorized
    venv.reset()
    obs, *_ = venv.step(np.zeros((venv.num_envs, 2), np.float32))
    assert np.isfinite(obs).all()


def test_batched_copies_are_independent_and_share_one_model():
    venv = BatchedVecEnv(lambda: formation_v0.parallel_env(random_start_goal=True), 3)
    assert all(e.model is venv.model for e in venv.envs)
    assert len({id(e.data) for e in venv.envs}) == 3
    venv.seed(0)
    obs = venv.reset()
    n = venv.n_agents
    assert not np.allclose(obs[:n], obs[n:2 * n])  # different seeds, different episodes


def test_sb3_ppo_trains_through_batched_env():
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny nets: threads only wait on each other on a busy machine
    try:
        _ppo_smoke()
    finally:
        torch.set_num_threads(threads)


def _ppo_smoke():
    venv = BatchedVecEnv(lambda: formation_v0.parallel_env(max_steps=10), 2)
    model = PPO("MlpPolicy", venv, n_steps=12, batch_size=36, n_epochs=1, seed=0, device="cpu",
                policy_kwargs=dict(net_arch=[16]))
    model.learn(total_timesteps=12 * venv.num_envs)  # one rollout (an episode end) + update
    assert model.num_timesteps >= 12 * venv.num_envs
    venv.close()


def test_batched_evacuation_matches_single_envs():
    """The physical evacuation scene (moving mocap threats): the per-copy hooks path."""
    from mjrescue.envs import evacuation_v0

    def make():
        return evacuation_v0.parallel_env(max_steps=30)
    single, batched = ParallelVecEnv([make] * 2), BatchedVecEnv(make, 2)
    assert not batched.vectorized
    single.seed(5)
    batched.seed(5)
    run = _lockstep(single, batched, _uniform_actions(single.num_envs, 70, 0), 1e-6,
                    infos=False)
    assert sum(int(d.sum()) for _, _, d in run) > 0


def test_compiled_behavior_vectors_match_numpy_original():
    from mjrescue.envs.formation.behaviors import BBParams, behavior_vectors, formation_offsets
    from mjrescue.envs.formation.engines.kernels import fast_behavior_vectors

    rng = np.random.default_rng(0)
    p = BBParams()
    for t in range(300):
        n = int(rng.integers(2, 7))
        off = formation_offsets(("line", "wedge", "diamond", "column")[t % 4], n, 1.0)
        pos = rng.uniform(0, 10, (n, 2))
        if t % 5 == 0:
            pos[1] = pos[0] + 1e-12  # coincident robots: no direction
        kw = dict(radius=0.1, circles=rng.uniform(0, 10, (int(rng.integers(0, 20)), 2)),
                  circle_radius=0.5, arena=(10.0, 10.0), offsets=off, params=p,
                  active=rng.random(n) > 0.3 if t % 3 == 0 else None)
        goal = rng.uniform(0, 10, 2)
        ref = behavior_vectors(pos, goal, **kw)
        got = fast_behavior_vectors(pos, goal, **kw)
        assert ref.keys() == got.keys()
        for k in ref:
            np.testing.assert_allclose(np.asarray(got[k], float), np.asarray(ref[k], float),
                                       atol=1e-12, err_msg=k)


class _TwoSubsteps(FormationParallelEnv):
    """VMAS's physics split (2 steps of 0.05 s per 0.1 s env step), as the bench's extra row."""

    frame_skip = 2
    timestep = 0.05


def test_batched_other_physics_split_stays_vectorized_and_matches_single_envs():
    def make():
        return _TwoSubsteps(**_RANDOM_WORLD)
    batched = BatchedVecEnv(make, 2)
    assert batched.vectorized and batched.frame_skip == 2
    single = ParallelVecEnv([make] * 2)
    single.seed(5)
    batched.seed(5)
    _lockstep(single, batched, _uniform_actions(single.num_envs, 35, 0), 1e-6, infos=False)

    class Changed(_TwoSubsteps):
        def _evaluate(self, *a, **k):  # a task change: the copies' own hooks must run
            return super()._evaluate(*a, **k)
    assert not BatchedVecEnv(lambda: Changed(), 1).vectorized


# ------------------------------------------------------- training through it
def test_formation_presets_train_on_the_batched_vecenv():
    """The formation presets name the batched VecEnv; other presets keep ParallelVecEnv;
    a preset that names it for a task it cannot step is refused."""
    import dataclasses

    from mjrescue.train import registry
    from mjrescue.train.factory import make_train_vec

    registry.load_all()
    for exp in range(1, 12):
        assert registry.get_preset(f"formation-exp{exp}").vec == "batched"
    p = registry.get_preset("formation-exp2")
    venv = make_train_vec(p, p.n_copies, {"max_steps": 20})
    try:
        assert isinstance(venv, BatchedVecEnv) and venv.vectorized
        assert venv.n_copies == 8 and venv.num_envs == 24
    finally:
        venv.close()
    smoke = registry.get_preset("formation-smoke")
    venv = make_train_vec(smoke, 1)
    assert type(venv) is ParallelVecEnv
    venv.close()
    bad = dataclasses.replace(smoke, name="x", vec="batched", env_id="mjrescue/Formation-v0")
    with pytest.raises(ValueError, match="batched"):
        make_train_vec(bad, 1)
    with pytest.raises(ValueError, match="vec must be one of"):
        dataclasses.replace(smoke, vec="threads")


def test_batched_presets_keep_the_study_update_sizes():
    """PPO: 2048 env steps (6144 agent-samples) per update, minibatch a quarter;
    DDQN: one gradient step per VecEnv step and copy (one per 3 transitions)."""
    from mjrescue.train import registry
    from mjrescue.train.factory import make_train_vec, new_model

    registry.load_all()
    p = registry.get_preset("formation-exp7")
    venv = make_train_vec(p, p.algo_n_copies["ppo"], {"max_steps": 20})
    try:
        ppo = new_model("ppo", p.algo_kwargs["ppo"], venv, 0)
        assert ppo.n_steps * ppo.n_envs == 2048 * 3 and ppo.batch_size == 2048 * 3 // 4
    finally:
        venv.close()
    for n_copies in (1, p.n_copies):
        venv = make_train_vec(p, n_copies, {"max_steps": 20, "discrete": True})
        try:
            dq = new_model("ddqn", p.algo_kwargs["ddqn"], venv, 0)
            assert dq.train_freq.frequency == 1 and dq.gradient_steps == n_copies
            assert dq.n_envs == 3 * n_copies
            over = new_model("ddqn", {**p.algo_kwargs["ddqn"], "gradient_steps": 2}, venv, 0)
            assert over.gradient_steps == 2
        finally:
            venv.close()


@pytest.mark.parametrize("threads", [1, 2])
def test_without_step_infos_only_the_per_step_infos_go(threads):
    """``step_infos=False`` (the trainer's): the same observations, rewards, dones and
    episode-end infos as with them, threads or not; the per-step reward terms gone."""
    kw = dict(max_steps=12, random_obstacles=True, random_start_goal=True)

    def make():
        return formation_v0.parallel_env(**kw)

    full = BatchedVecEnv(make, 3, nthread=threads)
    lean = BatchedVecEnv(make, 3, nthread=threads, step_infos=False)
    for v in (full, lean):
        v._fast.parallel = threads > 1
        v.seed(4)
    np.testing.assert_array_equal(full.reset(), lean.reset())
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(30):
        act = rng.uniform(-1, 1, (full.num_envs, 2)).astype(np.float32)
        o1, r1, d1, i1 = full.step(act)
        o2, r2, d2, i2 = lean.step(act)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for a, b in zip(i1, i2):
            assert "reward_grg" in a and "reward_grg" not in b
            if "terminal_observation" in a:
                ends += 1
                for k in ("terminal_observation", "TimeLimit.truncated", "episode_metrics",
                          "reset_info"):
                    assert k in b
                np.testing.assert_array_equal(a["terminal_observation"],
                                              b["terminal_observation"])
                assert a["episode_metrics"] == b["episode_metrics"]
            else:
                assert b == {}
            assert ("episode" in a) == ("episode" in b)
        for e1, e2 in zip(full.envs, lean.envs):  # each copy's MjData follows either way
            np.testing.assert_array_equal(e1.data.qpos, e2.data.qpos)
            np.testing.assert_array_equal(e1.data.qvel, e2.data.qvel)
            assert e1.data.time == e2.data.time and e1.steps == e2.steps
    assert ends >= 6
