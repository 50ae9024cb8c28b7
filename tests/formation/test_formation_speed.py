"""The compiled single step's own behaviour: the fused step is the default, copies,
rejected actions, the Gymnasium view's one-robot step, the array table, resets.

The recorded cases (``formation_cases.py``, ``tests/data/formation_trajectories.npz``)
run on every engine in ``tests/formation/test_formation_engines.py``.

Re-record the fixture (only when a behaviour change is intended):
``python tests/formation/test_formation_speed.py --record``.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from formation_cases import CASES, FIXTURE, INFO_FLOATS
from formation_cases import NumpyEnv as _NumpyEnv
from formation_cases import record as _record

from mjrescue.envs import formation_v0
from mjrescue.envs.formation.env import FormationParallelEnv

def test_fused_step_is_the_default():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    assert env._fast().fused
    assert not formation_v0.parallel_env(reference="leader")._fast().post


def test_deep_copy_mid_episode_steps_on_its_own_data():
    import copy

    env = formation_v0.parallel_env(k_oc=1.0, k_fd=0.1)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (30, env.n, 2)).astype(np.float32)
    for t in range(5):
        env.step({a: acts[t, i] for i, a in enumerate(env.agents)})
    twin = copy.deepcopy(env)
    ref = copy.deepcopy(env)
    for t in range(5, 30):
        a = {ag: acts[t, i] for i, ag in enumerate(env.possible_agents)}
        o1, r1, *_ , i1 = env.step(a)
        o2, r2, *_ , i2 = twin.step(a)
        for ag in a:
            np.testing.assert_array_equal(o1[ag], o2[ag])
            assert r1[ag] == r2[ag]
            assert i1[ag]["formation_displacement"] == i2[ag]["formation_displacement"]
        np.testing.assert_array_equal(env.data.qpos, twin.data.qpos)
        np.testing.assert_array_equal(env.behaviors["slots"], twin.behaviors["slots"])
        np.testing.assert_array_equal(env.powers, twin.powers)
        np.testing.assert_array_equal(env.travelled, twin.travelled)
    assert env.steps == twin.steps == 30 and ref.steps == 5  # the copy taken at 5 untouched
    assert not np.array_equal(ref.data.qpos, env.data.qpos)


def test_fixture_exercises_every_term():
    ref = np.load(FIXTURE)
    info = {k: np.concatenate([ref[f"{n}/info"][..., j].ravel() for n in CASES])
            for j, k in enumerate(INFO_FLOATS)}
    for k in ("reward_arg", "reward_grg", "reward_oc", "reward_fd", "collision",
              "reached_goal"):
        assert np.any(info[k] != 0), k
    terms = np.concatenate([ref[f"{n}/term"].ravel() for n in CASES])
    truncs = np.concatenate([ref[f"{n}/trunc"].ravel() for n in CASES])
    assert terms.any() and truncs.any()
    assert len(ref["fixed_continuous/trail"]) > 1


if __name__ == "__main__":
    if "--record" in sys.argv:
        _record()


def test_a_rejected_action_leaves_the_env_as_it_was():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    good = {a: np.full(2, 0.3, np.float32) for a in env.agents}
    env.step(good)
    state = (env.data.qpos.copy(), env.data.ctrl.copy(), env.f_control.copy(), env.steps)
    bad = dict(good, agent_1=np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="agent_1"):
        env.step(bad)
    np.testing.assert_array_equal(env.data.qpos, state[0])
    np.testing.assert_array_equal(env.data.ctrl, state[1])
    np.testing.assert_array_equal(env.f_control, state[2])
    assert env.steps == state[3]
    twin = formation_v0.parallel_env()
    twin.reset(seed=0)
    twin.step(good)
    o1, *_ = env.step(good)
    o2, *_ = twin.step(good)
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])


#: Gymnasium view cases: config, action style of the controlled robot
GYM_CASES = {
    "default": (dict(k_oc=1.0, k_fd=0.1, max_steps=120), "box"),
    "discrete_random": (dict(discrete=True, random_obstacles=True, random_start_goal=True,
                             k_oc=1.0, k_fd=0.05, max_steps=60), "discrete"),
    "direct_wedge": (dict(residual=False, n_agents=4, formation="wedge", k_arg=5.0,
                          max_steps=80), "box"),
    "small_goal": (dict(arena_size=4.0, formation_spacing=0.5, goal_radius=1.5, k_arg=5.0,
                        fd_reduction="mean", k_fd=0.2, max_steps=150), "box_small"),
}


def _gym_rollout(name: str, one_robot_step: bool, steps: int = 260) -> list:
    from mjrescue.envs.registration import make_formation

    cfg, style = GYM_CASES[name]
    env = make_formation(**cfg)
    if not one_robot_step:
        env._step_agent = None  # the dict path: the parallel env's step, then agent_0's
    rng = np.random.default_rng(5)
    out = [env.reset(seed=2)]
    for t in range(steps):
        if style == "discrete":
            a = [int(rng.integers(0, 5)), np.int64(rng.integers(0, 5))][t % 2]
        else:
            a = rng.uniform(-1.5, 1.5, 2) * (0.3 if style == "box_small" else 1.0)
            # float64, float32, a strided float32 view, float32 of the other byte order
            a = [a, a.astype(np.float32), np.repeat(a.astype(np.float32), 2)[::2],
                 a.astype(np.dtype(np.float32).newbyteorder())][t % 4]
        res = env.step(a)
        out.append(res + (env.par.data.qpos.copy(), env.par.f_control.copy(),
                          env.par.behaviors["keeps"].copy(), env.par.powers.copy()))
        if res[2] or res[3]:
            out.append(env.reset())
    return out


@pytest.mark.parametrize("name", list(GYM_CASES))
def test_gymnasium_view_one_robot_step_equals_the_dict_path(name):
    fast, ref = _gym_rollout(name, True), _gym_rollout(name, False)
    assert len(fast) == len(ref)
    ends = 0
    for a, b in zip(fast, ref):
        assert len(a) == len(b)
        if len(a) == 2:  # a reset
            np.testing.assert_array_equal(a[0], b[0])
            continue
        obs, rew, term, trunc, info = a[:5]
        assert type(obs) is np.ndarray and obs.dtype == np.float32
        assert type(rew) is float and type(term) is bool and type(trunc) is bool
        np.testing.assert_array_equal(obs, b[0])
        assert (rew, term, trunc) == b[1:4]
        assert info.keys() == b[4].keys()
        for k, v in info.items():
            if k == "episode_metrics":
                assert v == b[4][k]
                ends += 1
            else:
                assert type(v) is type(b[4][k]), k
                np.testing.assert_array_equal(v, b[4][k], err_msg=k)
        for x, y in zip(a[5:], b[5:]):
            np.testing.assert_array_equal(x, y)
    assert ends > 0  # episodes ended inside the rollout


def test_gymnasium_view_outputs_are_not_reused_and_bad_actions_raise():
    from mjrescue.envs.registration import make_formation

    env = make_formation()
    env.reset(seed=0)
    a = np.zeros(2, np.float32)
    o1, *_, i1 = env.step(a)
    o2, *_, i2 = env.step(a)
    assert not np.shares_memory(o1, o2)
    assert not np.shares_memory(i1["f_bb"], i2["f_bb"])
    with pytest.raises(ValueError, match="agent_0"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="agent_0"):
        env.step(np.array([0.0, np.inf]))
    obs, *_ = env.step([0.1, 0.2])  # a list: the dict path's validation takes it
    assert obs.shape == env.observation_space.shape
    assert env.par._step_agent("agent_0", a) is not None  # the one-robot step covers it
    strided = np.array([0.3, 9.0, -0.2, 9.0])[::2]  # the kernel reads its strides
    out = env.par._step_agent("agent_0", strided)
    assert out is not None and env.par.f_control[0].tolist() != [0.0, 0.0]
    twin = make_formation()
    twin.reset(seed=0)
    for act in (a, a, [0.1, 0.2], a):  # the steps above (the refused ones changed nothing)
        twin.step(act)
    np.testing.assert_array_equal(out[0], twin.step(np.array([0.3, -0.2]))[0])
    assert env.par._step_agent("agent_0", [0.0, 0.0]) is None


def array_table_arrays(env):
    """The arrays of the env's table, in its order, as the env holds them now."""
    from mjrescue.envs.formation.engines.single_kernels import TABLE_NAMES

    fs, v = env._fast_step, env._views()
    named = {"qpos": v.qpos, "qvel": v.qvel, "xpos": v.xpos, "geom_xpos": v.geom_xpos,
             "geom_xmat": v.geom_xmat, "warnings": v.warnings, "ep": env._ep,
             "warning_counts": env._warn_counts, "ints": fs.ints, "floats": fs.floats,
             "dist4": fs.dist4, "gid4": fs.gid4, "pow4": fs.pow4, "rows": fs.rows,
             "cf": fs.cf, "ci": fs.ci, "ctrl": v.ctrl, "scratch": fs.scratch,
             "active": env.active}
    return tuple(named[k] for k in TABLE_NAMES)


def test_array_table_takes_only_the_arrays_it_can_view():
    """The kernels view the table's memory in place: wrong dtypes, layouts or counts
    are refused (TypeError), and the env's table holds this episode's arrays (made
    again at reset), with a strided view of MuJoCo's warning numbers."""
    from mjrescue.envs.formation.engines.single_kernels import (
        TAB_DIST4, TAB_EP, TAB_WARNING_COUNTS, TABLE_DTYPES, array_table)

    arrays = [np.zeros(6, dt) for dt in TABLE_DTYPES]
    tab = array_table(arrays)
    assert tab.dtype == np.int64 and tab.shape == (3 * len(arrays),)
    assert tab[0] == arrays[0].__array_interface__["data"][0] and tab[1] == 6 and tab[2] == 1
    with pytest.raises(TypeError, match="takes"):
        array_table(arrays[:-1])
    for k, bad in ((0, np.zeros(6, np.float32)), (1, np.zeros((4, 6))[:, 0]),
                   (2, np.zeros((3, 4))[:, :2]), (5, np.zeros((2, 3), np.int32))):
        with pytest.raises(TypeError, match=f"array {k}"):
            array_table([bad if j == k else a for j, a in enumerate(arrays)])
    strided = np.zeros(12, np.int32)[1::2]  # the warning numbers' layout
    assert array_table([strided if j == 5 else a for j, a in enumerate(arrays)])[17] == 2

    env = formation_v0.parallel_env()
    env.reset(seed=0)
    env.step({a: np.zeros(2, np.float32) for a in env.agents})
    calls = env._fast_step.calls
    assert calls.arrays[TAB_EP] is env._ep and calls.arrays[TAB_WARNING_COUNTS] is env._warn_counts
    tab = calls.tab
    env.reset(seed=1)
    # the new episode's arrays in the table (the reset's sensing resolves it): the
    # last table, rewritten at their two positions, the others as they were
    calls = env._fast_step.calls
    assert calls.arrays[TAB_EP] is env._ep and calls.arrays[TAB_WARNING_COUNTS] is env._warn_counts
    assert calls.tab is tab
    assert (TAB_EP, TAB_WARNING_COUNTS) == (6, 7)  # the triples read below
    assert tab[18] == env._ep.__array_interface__["data"][0] and tab[19] == env._ep.size
    assert tab[21] == env._warn_counts.__array_interface__["data"][0]
    assert all(a is b for k, (a, b) in enumerate(zip(calls.arrays, array_table_arrays(env)))
               if k not in (TAB_EP, TAB_WARNING_COUNTS))
    env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert env._fast_step.calls.arrays[TAB_EP] is env._ep
    env.sensor = type(env.sensor)(env.model, env.sensor.agent_body, env.sensor.directions,
                                  env.sensor.radius, env.sensor.sensor_range,
                                  mode=env.sensor.mode, agent_geom=env.sensor.agent_geom)
    env.reset(seed=2)  # another sensor: a table made anew
    assert env._fast_step.calls.tab is not tab
    assert env._fast_step.calls.arrays[TAB_DIST4] is env.sensor._dist4


@pytest.mark.parametrize("cfg", [{}, dict(random_obstacles=True, random_start_goal=True),
                                 dict(sensor_model="ray", n_agents=4, formation="wedge")])
def test_a_reset_senses_as_the_numpy_path(cfg):
    """A reset's compiled sensing (one call of reset_post_kernel on the step's table)
    gives the numpy path's behaviours, powers and observations, for every robot."""
    env, ref = formation_v0.parallel_env(**cfg), _NumpyEnv(**cfg)
    for seed in (0, 1, 2):
        obs, _ = env.reset(seed=seed)
        want, _ = ref.reset(seed=seed)
        assert env._beh is not None and ref._beh is None  # compiled here, numpy there
        for k, v in ref.behaviors.items():
            np.testing.assert_allclose(env.behaviors[k], v, rtol=0, atol=1e-9, err_msg=k)
        np.testing.assert_allclose(env.powers, ref.powers, rtol=0, atol=1e-9)
        for a in env.possible_agents:
            np.testing.assert_allclose(obs[a], want[a], rtol=0, atol=1e-6, err_msg=a)
            np.testing.assert_array_equal(obs[a], env._observe(env.agent_id[a]))
        assert [k for k in obs] == env.agents
        # the observations are the robots' own: changing one leaves the others
        obs[env.agents[0]][:] = 99.0
        assert not np.any(obs[env.agents[1]] == 99.0)


def test_a_kept_world_shares_read_only_slots_and_honours_a_subclass():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    env.reset()
    slots = env._world_kept[6]
    np.testing.assert_array_equal(slots, env._start_slots(env.start_centre, env.goal))
    assert env._world_kept[7] == float(np.linalg.norm(env.goal - env.start_centre))
    assert env.start_positions is not slots and env.start_positions.flags.writeable
    with pytest.raises(ValueError):  # shared: read-only
        slots[0, 0] = 1.0

    class Shifted(FormationParallelEnv):
        def _start_slots(self, centre, goal):
            return super()._start_slots(centre, goal) + 0.25

    sub = Shifted()
    for seed in (0, None):  # the first reset and a later one
        sub.reset(seed=seed)
        want = FormationParallelEnv._start_slots(sub, sub.start_centre, sub.goal) + 0.25
        np.testing.assert_array_equal(sub.start_positions, want)  # its own slots
    assert "_world_kept" not in sub.__dict__


@pytest.mark.parametrize("leave_first", [False, True])
def test_removing_every_robot_at_once_leaves_the_state_of_one_by_one(leave_first):
    """``_remove_all`` (an episode's end) gives the state of ``_remove`` robot by robot:
    positions parked, velocities and motor commands zeroed, ``left_at`` and ``active``,
    and the kinematics of the parked state."""
    from mjrescue.envs.base import PhysicalParallelEnv

    a, b = formation_v0.parallel_env(), formation_v0.parallel_env()
    a.reset(seed=4)
    b.reset(seed=4)
    rng = np.random.default_rng(1)
    for t in range(15):
        acts = {ag: rng.uniform(-1, 1, 2).astype(np.float32) for ag in a.agents}
        a.step(acts)
        b.step(acts)
    if leave_first:  # one robot gone before the end: the general path
        a._remove("agent_1")
        b._remove("agent_1")
    agents = a.agents
    a._remove_all()
    assert a.agents is agents and agents == []
    for ag in list(b.agents):
        PhysicalParallelEnv._remove(b, ag)
    for k in ("active", "left_at", "_parked"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    for k in ("qpos", "qvel", "ctrl", "xpos", "geom_xpos", "geom_xmat"):
        np.testing.assert_array_equal(getattr(a.data, k), getattr(b.data, k), err_msg=k)
    assert not a.active.any() and np.isfinite(a.left_at).all()


def test_removing_every_robot_calls_a_subclass_remove_for_each():
    seen = []

    class Counting(FormationParallelEnv):
        def _remove(self, agent):
            seen.append(agent)
            super()._remove(agent)

    env = Counting()
    env.reset(seed=0)
    env._remove_all()
    assert seen == list(env.possible_agents) and env.agents == []


def test_address_runs():
    from mjrescue.envs.base import _run

    assert _run(np.array([[3, 4], [5, 6]])) == slice(3, 7)
    assert _run(np.array([[0, 1], [3, 4]])) is None
    assert _run(np.array([[1, 0], [2, 3]])) is None


def _reset_state(env) -> dict:
    d = env.data
    out = {k: getattr(d, k).copy() for k in ("qpos", "qvel", "ctrl", "act", "mocap_pos",
                                            "mocap_quat", "qacc_warmstart", "xpos",
                                            "geom_xpos", "qacc", "xfrc_applied",
                                            "qfrc_applied")}
    out["time"] = np.array(d.time)
    out["site_pos"] = env.model.site_pos.copy()
    for k in ("_ep", "start_centre", "start_positions", "f_control", "powers"):
        out[k] = np.array(getattr(env, k))
    out["straight_distance"] = np.array(env.straight_distance)
    for k, v in env.behaviors.items():
        out["beh_" + k] = np.array(v)
    return out


def test_a_fixed_world_starts_every_episode_from_the_same_state():
    """Resets of a fixed world after the first make its writes with the numbers that
    one made (the episode array, the start, the slots): every array equal to a fresh
    env's first reset, after episodes that moved the robots; each episode's arrays
    its own; kept only for the start, goal, obstacles and offsets it was made of."""
    fresh = formation_v0.parallel_env(k_oc=1.0)
    fresh.reset(seed=0)
    want = _reset_state(fresh)
    env = formation_v0.parallel_env(k_oc=1.0)
    env.reset(seed=0)
    assert "_world_kept" in env.__dict__
    rng = np.random.default_rng(3)
    for episode in range(3):
        old_ep, old_start = env._ep, env.start_centre
        for t in range(40):
            if not env.agents:
                break
            env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
        env.data.mocap_pos[:] += 0.5  # whatever the episode left: the reset sets it
        env.reset()
        got = _reset_state(env)
        for k, v in want.items():
            np.testing.assert_array_equal(got[k], v, err_msg=k)
        assert env._ep is not old_ep and env.start_centre is not old_start
        assert env._ep.flags.writeable and env.start_positions.flags.writeable
    env.offsets = env.offsets * 1.5  # other offsets: the world is made again
    env.reset()
    assert env._world_kept[0] == env._world_key()
    np.testing.assert_array_equal(env.start_positions,
                                  env._start_slots(env.start_centre, env.goal))
    env._fixed_goal = env._fixed_goal - 1.0  # another goal: likewise
    env.reset()
    np.testing.assert_array_equal(env.goal, env._fixed_goal)
    np.testing.assert_array_equal(env.model.site_pos[env._goal_site(), :2], env._fixed_goal)
    rand = formation_v0.parallel_env(random_obstacles=True)
    rand.reset(seed=0)
    assert "_world_kept" not in rand.__dict__  # a random world draws every episode


def test_a_reset_after_new_offsets_senses_with_them():
    """The compiled reset and step pack the formation offsets: new offsets are packed
    again at the next reset, so the reset's behaviours, observations and the steps
    after it are the numpy path's with the new offsets."""
    env, ref = formation_v0.parallel_env(k_oc=1.0), _NumpyEnv(k_oc=1.0)
    for e in (env, ref):
        e.reset(seed=0)
        e.offsets = e.offsets * 1.5
    obs, _ = env.reset(seed=0)
    want, _ = ref.reset(seed=0)
    for k, v in ref.behaviors.items():
        np.testing.assert_allclose(env.behaviors[k], v, rtol=0, atol=1e-9, err_msg=k)
    np.testing.assert_allclose(env.behaviors["slots"], env.start_positions, atol=1e-12)
    rng = np.random.default_rng(0)
    for t in range(20):
        for a in env.possible_agents:
            np.testing.assert_allclose(obs[a], want[a], rtol=0, atol=1e-6, err_msg=a)
        acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, *_ = env.step(acts)
        want, *_ = ref.step(acts)


def test_a_fixed_world_reset_keeps_what_a_subclass_and_the_model_set():
    """The kept world makes only the writes of the first reset (positions, obstacles'
    x and y, the goal site): what a subclass writes before them, and the model's own
    defaults that ``mj_resetData`` reads, are the reset's as before."""

    class Windy(FormationParallelEnv):
        def _reset_task(self, options):
            self.data.xfrc_applied[self.index.agent_body, 0] = self.np_random.uniform(
                -0.05, 0.05, self.n)
            super()._reset_task(options)

    w = Windy()
    w.reset(seed=0)
    w.reset(seed=1)
    from gymnasium.utils import seeding

    want = seeding.np_random(1)[0].uniform(-0.05, 0.05, w.n)  # the second reset's draw
    np.testing.assert_array_equal(w.data.xfrc_applied[w.index.agent_body, 0], want)

    env = formation_v0.parallel_env()
    env.reset(seed=0)
    b = int(np.flatnonzero(env.model.body_mocapid >= 0)[0])  # an obstacle's body
    env.model.body_quat[b] = [0.7071067811865476, 0.7071067811865476, 0.0, 0.0]
    env.model.body_pos[b, 2] += 0.01
    env.reset()
    m = env.model.body_mocapid[b]
    np.testing.assert_array_equal(env.data.mocap_quat[m], env.model.body_quat[b])
    assert env.data.mocap_pos[m, 2] == env.model.body_pos[b, 2]


def test_a_copied_gymnasium_env_keeps_the_action_entries():
    """A deep copy or a pickle of the Gymnasium view holds numpy's own dtype objects
    again, so its one-robot step still hands a float32 action to the kernel."""
    import copy
    import pickle

    from mjrescue.envs.registration import make_formation

    env = make_formation()
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    twins = (copy.deepcopy(env), pickle.loads(pickle.dumps(env)))
    want, *_ = env.step(np.full(2, 0.3, np.float32))
    for twin in twins:
        fs = twin.par._fast_step
        assert fs.float_dtypes[0] is np.dtype(np.float32)
        assert fs.float_dtypes[1] is np.dtype(np.float64)
        got, *_ = twin.step(np.full(2, 0.3, np.float32))
        np.testing.assert_array_equal(got, want)


def test_an_observation_space_of_another_size_keeps_the_kernels_out():
    """The kernels write the observation layout's floats a robot
    (``task.observation_size``): a subclass with an observation space of another size
    takes the numpy hooks, never a write past its arrays, and the reference's
    ``_observe`` refuses a space that does not fit its layout (smaller or larger)."""
    import gymnasium

    class Short(FormationParallelEnv):
        def _observation_space(self):
            return gymnasium.spaces.Box(-10.0, 10.0, shape=(5,), dtype=np.float32)

        def _observe(self, i):
            return np.concatenate([self.behaviors["total"][i], self.positions()[i],
                                   [i]]).astype(np.float32)

    class ShortOnly(FormationParallelEnv):  # the space alone: numpy's error, not a write
        _observation_space = Short._observation_space

    class LongOnly(FormationParallelEnv):
        def _observation_space(self):
            return gymnasium.spaces.Box(-10.0, 10.0, shape=(30,), dtype=np.float32)

    for cls in (ShortOnly, LongOnly):
        bad = cls()
        assert not bad._fast().post
        with pytest.raises(ValueError, match="override _observe"):
            bad.reset(seed=0)
    env = Short()
    obs, _ = env.reset(seed=0)
    assert not env._fast().post and not env._fast().fused
    assert all(o.shape == (5,) for o in obs.values())
    obs, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert all(o.shape == (5,) for o in obs.values())
    assert formation_v0.parallel_env()._fast().post
