"""``BatchedVecEnv(..., backend="warp")`` on Warp's CPU device against the C backend.

The Warp kernels compile on first use (MuJoCo Warp's and the task's: a minute or two
on two cores, then cached by Warp in ``~/.cache/warp``), so the trajectory tests are
marked slow; ``make test`` runs them.
"""

import functools

import numpy as np
import pytest

from mjrescue.envs import formation_v0
from mjrescue.envs.batched import BatchedVecEnv, WarpBatchedVecEnv
from mjrescue.envs.formation.env import make_version

pytest.importorskip("mujoco_warp", reason="the warp extra: pip install 'mjrescue[warp]'")


def _pair(n_copies: int, version: int = 0, **kw):
    make = functools.partial(make_version, version, **kw)
    c = BatchedVecEnv(make, n_copies)
    w = BatchedVecEnv(make, n_copies, backend="warp", device="cpu")
    assert isinstance(w, WarpBatchedVecEnv) and w.device == "cpu"
    return c, w


def _lockstep(c, w, actions, obs_atol, q_atol, rew_atol):
    """Both seeded alike; step both with each action array. Returns the largest
    observation and qpos differences and the C side's per-step info lists."""
    c.seed(11)
    w.seed(11)
    np.testing.assert_allclose(w.reset(), c.reset(), atol=1e-6, rtol=0)
    worst_o = worst_q = 0.0
    run = []
    for act in actions:
        o1, r1, d1, i1 = c.step(act)
        o2, r2, d2, i2 = w.step(act)
        np.testing.assert_array_equal(d2, d1)
        np.testing.assert_allclose(r2, r1, atol=rew_atol, rtol=0)
        np.testing.assert_allclose(o2, o1, atol=obs_atol, rtol=0)
        q1 = np.stack([e.data.qpos for e in c.envs])
        q2 = w.batch.d.qpos.numpy()
        if not d1.any():  # (after a reset both hold the new episode's start)
            np.testing.assert_allclose(q2, q1, atol=q_atol, rtol=0)
            worst_q = max(worst_q, float(np.abs(q2 - q1).max()))
        worst_o = max(worst_o, float(np.abs(o2 - o1).max()))
        for a, b in zip(i1, i2):
            assert a.keys() == b.keys()
            for k in ("terminal_observation", "f_bb", "f_control", "distance_to_goal"):
                if k in a:
                    np.testing.assert_allclose(b[k], a[k], atol=obs_atol, rtol=0, err_msg=k)
            for k in ("TimeLimit.truncated", "reached_goal", "reset_info"):
                if k in a:
                    assert a[k] == b[k], k
            for k in ("episode", "episode_metrics"):
                if k in a:
                    assert a[k].keys() == b[k].keys()
                    for kk in a[k]:
                        if kk != "t":
                            assert abs(a[k][kk] - b[k][kk]) <= 1e-3 * max(1, abs(a[k][kk])), kk
        run.append((i1, d1))
    return worst_o, worst_q, run


def _actions(n_slots, steps, seed, bias=0.0, scale=0.5):
    rng = np.random.default_rng(seed)
    return [(bias + scale * rng.uniform(-1, 1, (n_slots, 2))).astype(np.float32)
            for _ in range(steps)]


def _contact_free(c, actions) -> bool:
    """Replays ``actions`` on the C backend: no robot ever touches a wall or another
    robot (the worlds have no obstacles; MuJoCo's contact margin is 0)."""
    c.seed(11)
    c.reset()
    cfg = c.envs[0].config
    r, L = cfg.agent_radius, cfg.arena_size
    for act in actions:
        c.step(act)
        for e in c.envs:
            p = e.positions()
            if (p - r <= 0).any() or (p + r >= L).any():
                return False
            gaps = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 9
            if (gaps <= 2 * r).any():
                return False
    return True


@pytest.mark.slow
@pytest.mark.parametrize("version", [0, 1])
@pytest.mark.parametrize("kw", [
    dict(obstacle_coverage=0.0, max_steps=120),
    dict(obstacle_coverage=0.0, max_steps=90, random_start_goal=True, block_direct_path=False),
])
def test_warp_matches_the_c_backend_without_contacts(kw, version):
    """300 steps of 4 copies, episode ends and resets included (fixed world: one staged
    episode for all copies; random start and goal: each copy's own draws). Without
    contacts the two differ only by float32 rounding (MuJoCo Warp's precision): to 1e-5,
    on v0 and on v1 (whose goal distance Warp writes too)."""
    c, w = _pair(4, version, **kw)
    assert w.observation_space.shape == (25 + version,)
    acts = _actions(c.num_envs, 300, seed=0)
    assert _contact_free(BatchedVecEnv(functools.partial(formation_v0.parallel_env, **kw), 4),
                         acts)
    _, worst_q, run = _lockstep(c, w, acts, obs_atol=1e-5, q_atol=1e-5, rew_atol=1e-5)
    assert sum(int(d.sum()) for _, d in run) >= 2 * c.num_envs  # episodes ended and reset
    assert worst_q > 0  # float32 against float64: close, not equal


_COLLIDING = dict(max_steps=70, residual=False, arena_size=4.0, obstacle_radius=0.3,
                  formation_spacing=0.5, k_oc=1.0, k_fd=0.1, k_arg=5.0)


@pytest.mark.slow
def test_warp_matches_the_c_backend_with_contacts():
    """Raw forces towards the goal drive 3 copies into the obstacle on the diagonal and
    the walls for 200 steps (hundreds of contact steps). Tolerances: positions 1e-4 m
    and observations 5e-3. Why looser than without contacts: a contact's penalty force
    is ``S = 133`` N/m per kg of overlap, so float32 rounding of the overlap (MuJoCo
    Warp's precision, ~1e-7 m at these coordinates) and MuJoCo Warp's own
    collision routines (sphere-cylinder, sphere-box) move a robot by up to ~3e-5 m over
    a run (measured: 3.3e-5 m), and a sensor's power near contact changes by
    ``1 / sensor_range`` per metre of gap, by up to ~2e-3 with the step's geometry
    (measured: 1.6e-3). Rewards to 1e-4 (the formation-displacement term weighs a
    float32 distance; a touch flipped by rounding would differ by k_oc = 1), episode
    ends exactly."""
    c, w = _pair(3, **_COLLIDING)
    acts = _actions(c.num_envs, 200, seed=2, bias=0.7, scale=0.3)
    _, _, run = _lockstep(c, w, acts, obs_atol=5e-3, q_atol=1e-4, rew_atol=1e-4)
    assert sum(bool(a.get("collision")) for i1, _ in run for a in i1) > 100
    assert sum(int(d.sum()) for _, d in run) > 0


@pytest.mark.slow
def test_warp_backend_trains_ppo_on_formation_exp2():
    """SB3 PPO on the preset's env through the warp backend: 4 copies x 3 robots, two
    rollouts of 256 env steps each (6144 agent-steps), a finite policy at the end."""
    import torch
    from stable_baselines3 import PPO

    from mjrescue.train import registry
    from mjrescue.train.factory import make_parallel

    p = registry.get_preset("formation-exp2")
    venv = BatchedVecEnv(lambda: make_parallel(p, {"max_steps": 200}), 4, backend="warp",
                         device="cpu")
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, n_epochs=1, seed=0,
                device="cpu")
    model.learn(total_timesteps=2 * 256 * venv.num_envs)
    assert model.num_timesteps == 6144
    assert all(torch.isfinite(t).all() for t in model.policy.parameters())
    # observations handed to torch without a copy: views of the device arrays
    obs, rew, done = venv.step_tensors(torch.zeros(venv.num_envs, 2))
    assert obs.shape == (venv.num_envs, venv.observation_space.shape[0])
    assert obs.data_ptr() == venv.batch.obs.ptr
    assert rew.shape == done.shape == (venv.num_envs,)
    venv.close()


def test_unknown_backend_and_uncovered_configs_say_so_in_one_line():
    make = formation_v0.parallel_env
    with pytest.raises(ValueError, match="backend='cuda'; valid: mujoco, warp"):
        BatchedVecEnv(make, 2, backend="cuda")
    with pytest.raises(ValueError, match="backend='warp' covers the formation task"):
        BatchedVecEnv(lambda: formation_v0.parallel_env(reference="leader"), 2,
                      backend="warp", device="cpu")
    with pytest.raises(ValueError, match="Warp device 'cuda:7' not found"):
        BatchedVecEnv(make, 2, backend="warp", device="cuda:7")
