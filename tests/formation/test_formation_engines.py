"""Every engine of the formation task on the same recorded cases, faults included.

The one place a step path registers (:data:`ENGINES`): the reference
(:class:`~mjrescue.envs.formation.env.FormationTask` alone, the numpy hooks; and with
MuJoCo's own sensing), the base's step with the compiled task step, the
fused single step, the batched C step (compiled and on the copies' hooks) and the
Warp step on Warp's CPU device. Each engine replays

- the recorded trajectories of ``formation_cases.CASES`` (fixture
  ``tests/data/formation_trajectories.npz``, recorded from the numpy
  implementation of v0): every observation, reward term, info value, termination,
  truncation and episode metric, to 1e-9 (rewards of the batched engines, which
  SB3's VecEnv hands out as float32, to float32 rounding); Warp, in float32
  throughout, is held to the C backend in ``tests/formation/test_warp_backend.py``;
- the same cases on v1 (the goal distance observed): everything but the
  observations is the fixture's, the observations without the goal-distance slot
  are the fixture's, the slot of a step's observation is the float32 of the step's
  ``distance_to_goal / arena_size``, and a reset's observations are the reference's;
- the fault case :data:`FAULT`: a robot put outside the walled world mid-episode
  (envs/base.py's fault contract): the steps before it as the fused step's, then
  every robot truncated with ``physics_error`` naming it, zero rewards, and the next
  episode as the first.

A new engine adds one runner to :data:`ENGINES` (and, where it covers the recorded
cases, to :data:`RECORDED`).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from formation_cases import (CASES, FIXTURE, INFO_FLOATS, METRICS, STEPS, HookedEnv, NumpyEnv,
                             action, case_config, rollout)

from mjrescue.envs import formation_v0
from mjrescue.envs.batched import BatchedVecEnv
from mjrescue.envs.formation.env import VERSIONS, FormationParallelEnv, FormationTask, make_version
from mjrescue.envs.formation.task import observation_layout


# ------------------------------------------------------------------ runners
def _single(cls):
    """A runner of a single env of ``cls`` (the path its hooks choose)."""
    def run(name, version=0):
        return rollout(name, cls, version)
    return run


def _batched(vectorized: bool):
    """A runner of ``BatchedVecEnv`` with one copy, the fixture's keys (no trail)."""
    def run(name, version=0):
        style = CASES[name][1]
        cfg = {k: v for k, v in case_config(name, version).items() if k != "render_mode"}
        venv = BatchedVecEnv(functools.partial(make_version, version, **cfg), 1,
                             vectorized=vectorized)
        assert venv.vectorized == (vectorized and cfg.get("reference") != "leader")
        n = venv.n_agents
        venv.seed(11)
        obs = venv.reset()
        rng = np.random.default_rng(7)
        rec = {k: [] for k in ("obs", "reward", "term", "trunc", "info", "f_bb",
                               "f_control", "metrics", "reset_obs")}
        rec["reset_obs"].append(obs.copy())
        for t in range(STEPS):
            acts = [action(style, rng, t, i) for i in range(n)]
            if cfg.get("discrete"):
                arr = np.array([int(np.asarray(a).reshape(-1)[0]) for a in acts])
            else:  # float64 rows: a float32 action widens exactly
                arr = np.stack([np.asarray(a, dtype=np.float64) for a in acts])
            obs, rew, done, infos = venv.step(arr)
            last = bool(done.any())
            rec["obs"].append(np.stack([inf["terminal_observation"] for inf in infos])
                              if last else obs.copy())
            if last and t < STEPS - 1:  # (the single env resets before its next step)
                rec["reset_obs"].append(obs.copy())
            trunc = [bool(inf.get("TimeLimit.truncated", False)) for inf in infos]
            rec["reward"].append(rew.astype(np.float64))
            rec["term"].append([bool(d) and not tr for d, tr in zip(done, trunc)])
            rec["trunc"].append(trunc)
            rec["info"].append([[float(inf[k]) for k in INFO_FLOATS] for inf in infos])
            rec["f_bb"].append(np.stack([inf["f_bb"] for inf in infos]))
            rec["f_control"].append(np.stack([inf["f_control"] for inf in infos]))
            rec["metrics"].append([[inf.get("episode_metrics", {}).get(k, np.nan)
                                    for k in METRICS] for inf in infos])
        venv.close()
        return {k: np.asarray(v, dtype=np.float64) for k, v in rec.items()}
    return run


#: engine -> runner of a recorded case (returns the fixture's arrays)
RECORDED = {
    "reference": _single(FormationTask),
    "numpy_hooks": _single(NumpyEnv),
    "compiled_finish": _single(HookedEnv),
    "fused": _single(None),
    "batched_c": _batched(True),
    "batched_hooks": _batched(False),
}


def _reward_atol(engine: str) -> float:
    return 1e-9 if engine in ("reference", "numpy_hooks", "compiled_finish", "fused") else 1e-4


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("engine", list(RECORDED))
def test_every_engine_replays_the_recorded_trajectories(engine, name):
    ref = np.load(FIXTURE)
    got = RECORDED[engine](name)
    for k, v in got.items():
        want = ref[f"{name}/{k}"]
        assert v.shape == want.shape, (k, v.shape, want.shape)
        # (SB3's VecEnv hands rewards out as float32: float32 rounding of the float64 sum)
        atol = _reward_atol(engine) if k == "reward" else 1e-9
        rtol = 0 if atol == 1e-9 else 1e-6
        np.testing.assert_allclose(v, want, rtol=rtol, atol=atol, equal_nan=True, err_msg=k)


@functools.cache
def _reference_v1(name):
    return RECORDED["reference"](name, 1)


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("engine", list(RECORDED))
def test_every_engine_replays_the_recorded_trajectories_on_v1(engine, name):
    """v1 observes the goal distance and changes nothing else: on every engine the
    recorded v0 case with the slot left out, and in the slot the step's own
    ``distance_to_goal`` over the arena's side (a reset's: the reference's)."""
    ref = np.load(FIXTURE)
    got = RECORDED[engine](name, 1)
    lay = observation_layout(8, True)
    gd = lay["goal_distance"].start
    L = case_config(name, 1).get("arena_size", 10.0)
    for k, v in got.items():
        want = ref[f"{name}/{k}"]
        if k in ("obs", "reset_obs"):
            assert v.shape[:-1] == want.shape[:-1] and v.shape[-1] == want.shape[-1] + 1, k
            np.testing.assert_allclose(np.delete(v, gd, axis=-1), want, rtol=0, atol=1e-9,
                                       err_msg=k)
            continue
        atol = _reward_atol(engine) if k == "reward" else 1e-9
        np.testing.assert_allclose(v, want, rtol=0 if atol == 1e-9 else 1e-6, atol=atol,
                                   equal_nan=True, err_msg=k)
    dist = ref[f"{name}/info"][..., INFO_FLOATS.index("distance_to_goal")]
    np.testing.assert_array_equal(got["obs"][..., gd], (dist / L).astype(np.float32))
    np.testing.assert_array_equal(got["reset_obs"], _reference_v1(name)["reset_obs"])
    assert (got["reset_obs"][..., gd] > 0).all()


@pytest.mark.parametrize("version", list(VERSIONS))
def test_the_engines_are_the_ones_named(version):
    """Each single-env runner takes the path it is registered for (engines.choose), on
    every version (v1's goal distance is written by the kernels, not left to numpy)."""
    for cls, fused, post in ((None, True, True), (HookedEnv, False, True),
                             (NumpyEnv, False, False)):
        env = make_version(version) if cls is None else cls(**VERSIONS[version])
        env.reset(seed=0)
        fs = env._fast()
        assert (fs.fused, fs.post) == (fused, post), cls
        assert env.version == version
    make = functools.partial(make_version, version)
    assert BatchedVecEnv(make, 1).vectorized and not BatchedVecEnv(make, 1,
                                                                   vectorized=False).vectorized


def test_every_engine_hands_out_the_named_terms():
    """An info holds task.STEP_TERMS (but the summed reward) by name, f_bb and
    f_control, on every engine (step_info makes them all)."""
    from mjrescue.envs.formation.task import STEP_TERMS

    want = {*STEP_TERMS, "f_bb", "f_control"} - {"reward"}
    for cls in (FormationTask, NumpyEnv, HookedEnv, FormationParallelEnv):
        env = cls()
        env.reset(seed=0)
        _, rew, _, _, info = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        assert all(set(info[a]) == want for a in env.possible_agents), cls
        assert all(type(info[a]["collision"]) is bool for a in env.possible_agents)
    for vectorized in (True, False):
        venv = BatchedVecEnv(formation_v0.parallel_env, 2, vectorized=vectorized)
        venv.reset()
        _, _, _, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
        assert all(set(inf) == want | {"active"} for inf in infos), vectorized


# --------------------------------------------------------------------- faults
#: the fault case: the default world, zero actions, robot 1 put at OUT before step
#: AT (its velocity zeroed): every engine truncates that step with the same error
FAULT = dict(at=3, out=(-5.0, 3.0), robot=1, steps=6)
NEEDLE = "robot agent_1 left the world at (-5, 3) m"


def _put_out(qpos, qvel, qpos_adr, qvel_adr) -> None:
    qpos[qpos_adr] = FAULT["out"]
    if qvel is not None:
        qvel[qvel_adr] = 0.0


def _fault_single(cls):
    def run(version=0):
        env = cls(**VERSIONS[version])
        obs, _ = env.reset(seed=5)
        ix = env.index
        rows = []
        for t in range(FAULT["steps"]):
            if not env.agents:
                obs, _ = env.reset()
                rows.append(("reset", np.stack([obs[a] for a in env.possible_agents])))
            if t == FAULT["at"]:
                _put_out(env.data.qpos, env.data.qvel, ix.agent_qpos[FAULT["robot"]],
                         ix.agent_qvel[FAULT["robot"]])
            o, r, te, tr, inf = env.step({a: np.zeros(2, np.float32) for a in env.agents})
            ag = env.possible_agents
            rows.append(("step", np.stack([o[a] for a in ag]), np.array([r[a] for a in ag]),
                         [tr[a] for a in ag], [inf[a] for a in ag]))
        return rows
    return run


def _fault_batched(backend: str, vectorized: bool = True):
    def run(version=0):
        kw = dict(backend="warp", device="cpu") if backend == "warp" else \
            dict(vectorized=vectorized)
        venv = BatchedVecEnv(functools.partial(make_version, version), 1, **kw)
        venv.seed(5)
        obs = venv.reset()
        env0 = venv.envs[0]
        adr = np.asarray(env0.index.agent_qpos[FAULT["robot"]])
        vadr = np.asarray(env0.index.agent_qvel[FAULT["robot"]])
        rows, ended = [], False
        for t in range(FAULT["steps"]):
            if ended:
                rows.append(("reset", obs.copy()))
                ended = False
            if t == FAULT["at"]:
                if backend == "warp":
                    q, v = venv.batch.d.qpos.numpy(), venv.batch.d.qvel.numpy()
                    _put_out(q[0], v[0], adr, vadr)
                    venv.batch.d.qpos.assign(q)
                    venv.batch.d.qvel.assign(v)
                elif vectorized:  # the batch's state rows: time, qpos, qvel, ...
                    nq = venv.model.nq
                    _put_out(venv._state0[0, 1:1 + nq], venv._state0[0, 1 + nq:], adr, vadr)
                else:
                    _put_out(env0.data.qpos, env0.data.qvel, adr, vadr)
            o, r, d, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
            ended = bool(d.any())
            step_obs = np.stack([inf["terminal_observation"] for inf in infos]) if ended \
                else o.copy()
            rows.append(("step", step_obs, r.astype(np.float64),
                         [bool(inf.get("TimeLimit.truncated", False)) for inf in infos],
                         infos))
            obs = o
        return rows
    return run


def _fault_one_robot(version=0):
    """The Gymnasium view's one-robot step (``_step_agent``: agent_0 acts, the others
    the zero action): agent_0's rows alone."""
    env = make_version(version)
    obs, _ = env.reset(seed=5)
    ix = env.index
    rows = []
    for t in range(FAULT["steps"]):
        if not env.agents:
            obs, _ = env.reset()
            rows.append(("reset", obs["agent_0"][None]))
        if t == FAULT["at"]:
            _put_out(env.data.qpos, env.data.qvel, ix.agent_qpos[FAULT["robot"]],
                     ix.agent_qvel[FAULT["robot"]])
        o, r, te, tr, inf = env._step_agent("agent_0", np.zeros(2, np.float32))
        rows.append(("step", o[None], np.array([r]), [tr], [inf]))
    return rows


#: engine -> runner of the fault case (its rows: resets and steps)
ENGINES = {
    "reference": _fault_single(FormationTask),
    "one_robot": _fault_one_robot,
    "numpy_hooks": _fault_single(NumpyEnv),
    "compiled_finish": _fault_single(HookedEnv),
    "fused": _fault_single(FormationParallelEnv),
    "batched_c": _fault_batched("mujoco"),
    "batched_hooks": _fault_batched("mujoco", vectorized=False),
    "warp": _fault_batched("warp"),
}
#: tolerances against the fused step (Warp: float32, without contacts)
FAULT_ATOL = {"warp": 1e-5}
SLOW = {"warp"}


@pytest.mark.parametrize("version", list(VERSIONS))
@pytest.mark.parametrize("engine", [pytest.param(e, marks=pytest.mark.slow) if e in SLOW
                                    else e for e in ENGINES])
def test_every_engine_truncates_a_robot_that_left_the_world(engine, version):
    if engine == "warp":
        pytest.importorskip("mujoco_warp", reason="the warp extra: pip install 'mjrescue[warp]'")
    ref = ENGINES["fused"](version)
    with pytest.warns(RuntimeWarning, match="left the world"):
        got = ENGINES[engine](version)
    if engine == "one_robot":  # agent_0's outputs alone
        ref = [(r[0], r[1][:1]) if r[0] == "reset" else
               (r[0], r[1][:1], r[2][:1], r[3][:1], r[4][:1]) for r in ref]
    atol = FAULT_ATOL.get(engine, 1e-9)
    assert [r[0] for r in got] == [r[0] for r in ref]
    assert got[0][1].shape[-1] == 25 + version  # (v1: the goal distance's slot)
    for t, (a, b) in enumerate(zip(got, ref)):
        np.testing.assert_allclose(a[1], b[1], rtol=0, atol=atol, err_msg=f"row {t}")
        if a[0] == "reset":
            continue
        np.testing.assert_allclose(a[2], b[2], rtol=0, atol=max(atol, 1e-6))
        assert a[3] == b[3], t
        faulted = [("physics_error" in inf) for inf in a[4]]
        assert faulted == [("physics_error" in inf) for inf in b[4]], t
    step = [r for r in got if r[0] == "step"][FAULT["at"]]
    assert all(step[3]) and (step[2] == 0).all()
    assert all(NEEDLE in inf["physics_error"] for inf in step[4])
    assert (step[1] == 0).all()
