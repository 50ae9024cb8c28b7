"""``RaySensor.sense`` (one compiled call on arrays bound once) gives what the ray
kernel gives when called with the arrays themselves, bit for bit, follows the
``data`` it is handed, survives copies, and agrees with the formation env's fused
step and with MuJoCo's own ray casts."""

from __future__ import annotations

import copy
import pickle

import mujoco
import numpy as np
import pytest

from mjrescue.envs import formation_v0
from mjrescue.envs.sensing import RaySensor, cast_rays


def _direct(s: RaySensor, data, active) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ray kernel called with the arrays themselves (what ``sense`` did before it
    bound them): powers, distances and geom ids."""
    n = len(s.agent_body)
    act = np.ones((1, n), bool) if active is None else np.asarray(active, bool)[None]
    dist = np.full((1, n, s.n_rays, 2), -1.0)
    gid = np.full((1, n, s.n_rays, 2), -1, np.int32)
    pw = np.zeros((1, n, s.n_rays, 2))
    cast_rays(data.xpos[s.agent_body][None], act, s.agent_body, s.directions, s.geoms, s.chan,
              s.gtype, s.gsize, s.gbody, s.grbound, data.geom_xpos[None],
              data.geom_xmat[None], s.cutoff, s.radius, s.sensor_range, dist, gid, pw,
              s.sector, s.boundaries)
    return pw[0], dist[0], gid[0]


def _random_states(env, rng, count):
    for t in range(count):
        if t % 2:
            env.data.qpos[:] = rng.uniform(0, env.config.arena_size, env.model.nq)
            mujoco.mj_kinematics(env.model, env.data)
        else:
            env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
            if not env.agents:
                env.reset(seed=1000 + t)
        yield t


@pytest.mark.parametrize("mode", ["sector", "ray"])
def test_sense_equals_the_kernel_called_directly_and_mujoco(mode):
    env = formation_v0.parallel_env(random_obstacles=True, sensor_model=mode)
    rng = np.random.default_rng(3)
    hits = 0
    for ep in range(3):
        env.reset(seed=ep)
        s = env.sensor
        assert s.backend == "numba"
        ref = RaySensor(env.model, s.agent_body, s.directions, s.radius, s.sensor_range,
                        backend="mujoco", mode=mode, agent_geom=s.agent_geom)
        for t in _random_states(env, rng, 30):
            active = [None, rng.random(env.n) > 0.3, list(rng.random(env.n) > 0.5),
                      (rng.random(env.n) > 0.3).astype(float)][t % 4]
            p = s.sense(env.data, active)
            want_p, want_d, want_g = _direct(s, env.data, active)
            assert p.dtype == want_p.dtype and p.shape == want_p.shape
            assert p.tobytes() == want_p.tobytes()
            assert s.dist.tobytes() == want_d.tobytes()
            np.testing.assert_array_equal(s.geomid, want_g)
            np.testing.assert_allclose(p, ref.sense(env.data, active), rtol=0, atol=1e-9)
            hits += int((s.dist >= 0).sum())
    assert hits > 100


def test_sense_returns_fresh_arrays_and_keeps_no_active():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    s = env.sensor
    active = np.ones(env.n, bool)
    a = s.sense(env.data, active)
    active[0] = False  # the caller's array is read, not kept
    b = s.sense(env.data)
    assert a is not b and not np.shares_memory(a, b)
    np.testing.assert_array_equal(a, b)
    a[...] = 7.0  # a returned array is the caller's
    assert s.sense(env.data).max() <= 1.0


def test_sense_follows_its_data_and_survives_copies():
    """A sensor binds the ``data`` it is handed; another ``data`` (and a copied sensor,
    deep copy or pickle) binds again."""
    env = formation_v0.parallel_env(random_obstacles=True)
    env.reset(seed=2)
    s = env.sensor
    rng = np.random.default_rng(5)
    other = mujoco.MjData(env.model)
    other.qpos[:] = rng.uniform(0, env.config.arena_size, env.model.nq)
    mujoco.mj_kinematics(env.model, other)
    for _ in range(3):  # alternating: each call senses the data it is given
        for d in (env.data, other):
            assert s.sense(d).tobytes() == _direct(s, d, None)[0].tobytes()
    s.sense(other)
    twin = copy.deepcopy(env)  # copied after sensing ``other``
    loaded = pickle.loads(pickle.dumps(s))
    want = s.sense(env.data)
    for c, d in ((twin.sensor, twin.data), (loaded, env.data)):
        assert c.sense(d).tobytes() == want.tobytes()
        assert not np.shares_memory(c.dist, s.dist)
        # the copy's dist and geomid are its buffers' views: this call's
        np.testing.assert_array_equal(c.dist, s.dist)
        np.testing.assert_array_equal(c.geomid, s.geomid)


@pytest.mark.parametrize("mode", ["sector", "ray"])
def test_sense_equals_the_fused_step(mode):
    """The env's fused step senses inside its compiled call; ``sense`` on the same
    state gives the same powers, bit for bit."""
    env = formation_v0.parallel_env(random_obstacles=True, sensor_model=mode)
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    s = env.sensor
    assert env._fast().fused
    for _ in range(40):
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
        if not env.agents:
            env.reset()
            continue
        fused = s._pow.copy()  # the fused step wrote the sensor's buffer
        assert s.sense(env.data, env.active).tobytes() == fused.tobytes()


def test_sense_takes_any_layout_of_its_arguments():
    """The constructor's arrays and ``active`` may come in any layout and integer or
    float type: they are copied into the sensor's own contiguous arrays."""
    env = formation_v0.parallel_env(random_obstacles=True)
    env.reset(seed=6)
    s = env.sensor
    body = np.repeat(np.asarray(s.agent_body, np.int64), 2)[::2]  # strided int64
    twin = RaySensor(env.model, body, np.asfortranarray(s.directions), s.radius,
                     s.sensor_range, mode=s.mode)
    active = np.repeat(np.array([True, False, True]), 2)[::2]
    assert twin.sense(env.data, active).tobytes() == s.sense(env.data, active).tobytes()
