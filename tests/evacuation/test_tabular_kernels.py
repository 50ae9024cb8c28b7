"""The three Q-learning kernels give the same results bit for bit: the lookup-table
kernel (rooms without moving threats), the moving-threat kernel (``reference``, the
world's rules written out in its loop, also checked against a fixture recorded before
it was written out) and the ``world`` kernel that steps the world with ``step_world``."""

import concurrent.futures as cf
from pathlib import Path

import numpy as np
import pytest

from mjrescue.agents.evacuation.tabular import SHARING, QConfig, static_world, train
from mjrescue.envs.evacuation.grid import EvacuationGridConfig, make_task

FIELDS = ("time_s", "deaths", "reward", "exited", "visits")


def _assert_same(a, b):
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    np.testing.assert_array_equal(a.learner.q, b.learner.q)


@pytest.mark.parametrize("sharing", SHARING)
@pytest.mark.parametrize("config", [
    EvacuationGridConfig(layout="simple"),
    EvacuationGridConfig(layout="complex"),
    EvacuationGridConfig(layout="simple", rules="end"),
    EvacuationGridConfig(layout="complex", rules="end"),
    # study-2 rules (back to the start on a death), the distance state, three agents
    EvacuationGridConfig(layout="complex", rules="study2", obs="distance", n_agents=3,
                         max_steps=150),
], ids=["simple", "complex", "simple-end", "complex-end", "complex-study2-distance"])
def test_static_kernel_equals_reference_bit_for_bit(config, sharing):
    task = make_task(config)
    q = QConfig(alpha=0.01, gamma=0.9)  # the Table 2 settings
    world = train(task, 400, sharing=sharing, config=q, seed=11, kernel="world")
    ref = train(task, 400, sharing=sharing, config=q, seed=11, kernel="reference")
    fast = train(task, 400, sharing=sharing, config=q, seed=11, kernel="static")
    _assert_same(world, ref)
    _assert_same(ref, fast)
    assert train(task, 5, sharing=sharing, seed=3).time_s.shape == (5, task.n_agents)


def test_static_kernel_continues_a_learner_like_the_reference():
    task = make_task(EvacuationGridConfig(layout="complex"))
    out = {}
    for kernel in ("reference", "static"):
        first = train(task, 200, sharing="summary_target", seed=5, kernel=kernel)
        out[kernel] = train(task, 200, sharing="summary_target", seed=6, kernel=kernel,
                            learner=first.learner, start_episode=200)
    _assert_same(out["reference"], out["static"])


def test_trials_in_threads_equal_trials_alone():
    """numba's random state is per thread and reseeded by every trial (the kernels release
    the GIL): trials run two at a time in threads give what they give alone."""
    task = make_task(EvacuationGridConfig(layout="simple"))
    seeds = list(range(6))
    alone = [train(task, 300, sharing="independent", seed=s) for s in seeds]
    with cf.ThreadPoolExecutor(max_workers=2) as pool:
        threaded = list(pool.map(lambda s: train(task, 300, sharing="independent", seed=s),
                                 seeds))
    for a, b in zip(alone, threaded):
        _assert_same(a, b)


def test_static_world_tables_and_kernel_choice():
    task = make_task(EvacuationGridConfig(layout="simple"))
    trans, cell_state, cell_event, rew_event, start_cell = static_world(task)
    nx = task.blocked.shape[1]
    assert trans.shape == (task.blocked.size, 8) and static_world(task)[0] is trans
    x, y = task.starts[0]
    assert start_cell[0] == y * nx + x and cell_state[start_cell[0]] == y * nx + x
    assert (cell_event[task.exits.ravel()] == 2).all()
    assert (cell_event[task.danger.ravel()] == 1).all()
    assert rew_event.tolist() == [-1.0, -101.0, 99.0]
    moving = make_task(EvacuationGridConfig(layout="study2", max_steps=50))
    with pytest.raises(ValueError, match="moving threats"):
        train(moving, 2, kernel="static")
    with pytest.raises(ValueError, match="kernel"):
        train(task, 2, kernel="fast")
    # auto picks the reference kernel where a threat moves
    res = train(moving, 3, sharing="shared", seed=0)
    ref = train(moving, 3, sharing="shared", seed=0, kernel="reference")
    _assert_same(res, ref)


# ------------------------------------------------------------------ moving threats
# The reference kernel (rooms with moving threats: study 2, the airports) against
# values recorded from the code before its speed-up (tests/data/tabular_moving_reference.npz,
# recorded at commit 67d488e with ``python tests/evacuation/test_tabular_kernels.py --record``):
# the same random draws in the same order, so the same tables and outputs bit for bit.

FIXTURE = Path(__file__).parents[1] / "data" / "tabular_moving_reference.npz"
MOVING_CASES = {
    # name: (config, sharing, seed); the study-2 room's threat follows a path, the
    # airports' threat moves at random (draws from the kernel's stream)
    # recorded in the room now called study2_centre with the offset state
    **{f"study2-{s}": (dict(layout="study2_centre", obs="distance", max_steps=60), s, 7)
       for s in SHARING},
    "study2-study1rules-3agents": (dict(layout="study2_centre", obs="distance", rules="study1",
                                        n_agents=3,
                                        max_steps=60), "summary", 8),
    # recorded under the rule then the airports' default (a death ends the episode)
    "pier-shared": (dict(layout="airport_pier", rules="end", max_steps=80), "shared", 9),
    "satellite-summary_target": (dict(layout="airport_satellite", rules="end", max_steps=80),
                                 "summary_target", 10),
}
MOVING_EPISODES = 30


def _moving_run(name, kernel="reference"):
    cfg, sharing, seed = MOVING_CASES[name]
    task = make_task(EvacuationGridConfig(**cfg))
    first = train(task, MOVING_EPISODES, sharing=sharing, config=QConfig(alpha=0.1, gamma=0.99),
                  seed=seed, kernel=kernel)
    # continue the learner (start_episode: the exploration schedule goes on)
    second = train(task, MOVING_EPISODES // 2, sharing=sharing, seed=seed + 100,
                   learner=first.learner, start_episode=MOVING_EPISODES, kernel=kernel)
    return first, second


def _moving_record(name):
    out = {}
    first, second = _moving_run(name)
    for tag, res in (("a", first), ("b", second)):
        for f in FIELDS:
            out[f"{name}/{tag}/{f}"] = getattr(res, f)
    q = second.learner.q.reshape(-1)  # q_init = 0: the touched entries, sparse
    idx = np.flatnonzero(q)
    out[f"{name}/q_shape"] = np.array(second.learner.q.shape)
    out[f"{name}/q_index"] = idx.astype(np.int32)
    out[f"{name}/q_value"] = q[idx]
    return out


@pytest.mark.parametrize("kernel", ["reference", "world"])
@pytest.mark.parametrize("name", list(MOVING_CASES))
def test_moving_threat_kernel_equals_recorded_values_bit_for_bit(name, kernel):
    """Both the kernel of these rooms (``reference``: the world written out in its loop)
    and the one that calls ``step_world`` (``world``) give the recorded values."""
    ref = np.load(FIXTURE)
    first, second = _moving_run(name, kernel)
    for tag, res in (("a", first), ("b", second)):
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(res, f), ref[f"{name}/{tag}/{f}"],
                                          err_msg=f"{tag}/{f}")
    want = np.zeros(tuple(ref[f"{name}/q_shape"]))
    want.reshape(-1)[ref[f"{name}/q_index"]] = ref[f"{name}/q_value"]
    np.testing.assert_array_equal(second.learner.q, want)  # exact, every entry


@pytest.mark.parametrize("sharing", SHARING)
@pytest.mark.parametrize("config", [
    EvacuationGridConfig(layout="study2", max_steps=300),  # the study's distances
    EvacuationGridConfig(layout="study2_centre", max_steps=300),
    EvacuationGridConfig(layout="study2", obs="cell", obs_radius=1, n_agents=3,
                         step_reward=-0.3, death_reward=-7.5, exit_reward=13.0),
    EvacuationGridConfig(layout="airport_linear", layout_seed=3, rules="study2",
                         obs_radius=3, max_steps=300),
    EvacuationGridConfig(layout="airport_pier", max_steps=200),  # today's default rule
], ids=["study2", "study2_centre", "study2-cell-3agents", "airport_linear-seed3",
        "airport_pier-default"])
def test_moving_threat_kernel_equals_world_kernel_bit_for_bit(config, sharing):
    task = make_task(config)
    q = QConfig(alpha=0.3, gamma=0.95, eps0=0.9, eps_decay=0.995)
    world = train(task, 300, sharing=sharing, config=q, seed=21, kernel="world")
    ref = train(task, 300, sharing=sharing, config=q, seed=21, kernel="reference")
    _assert_same(world, ref)


@pytest.mark.parametrize("layout", ["complex", "airport_pier"])
def test_learning_rate_decay_is_the_same_in_every_kernel(layout):
    """``alpha_decay``: episode k learns with alpha * alpha_decay^k in all kernels alike;
    1 gives the constant rate bit for bit, < 1 changes the tables."""
    task = make_task(EvacuationGridConfig(layout=layout, max_steps=150))
    kernels = ("world", "reference") + (("static",) if layout == "complex" else ())
    dec = QConfig(alpha=0.5, gamma=0.95, alpha_decay=0.99)
    runs = [train(task, 120, sharing="shared", config=dec, seed=4, kernel=k) for k in kernels]
    for other in runs[1:]:
        _assert_same(runs[0], other)
    const = train(task, 120, sharing="shared", config=QConfig(alpha=0.5, gamma=0.95), seed=4)
    one = train(task, 120, sharing="shared", config=QConfig(alpha=0.5, gamma=0.95,
                                                            alpha_decay=1.0), seed=4)
    _assert_same(const, one)
    assert not np.array_equal(const.learner.q, runs[0].learner.q)
    # continued learners go on from the decayed rate (start_episode counts)
    a = train(task, 60, sharing="shared", config=dec, seed=4)
    b = train(task, 60, sharing="shared", seed=5, learner=a.learner, start_episode=60)
    c = train(task, 60, sharing="shared", config=dec, seed=4)
    d = train(task, 60, sharing="shared", seed=5, learner=c.learner, start_episode=0)
    assert not np.array_equal(b.learner.q, d.learner.q)
    with pytest.raises(ValueError, match="alpha_decay"):
        QConfig(alpha_decay=1.5)


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["--record"]:
        data = {}
        for case in MOVING_CASES:
            data.update(_moving_record(case))
        FIXTURE.parent.mkdir(exist_ok=True)
        np.savez_compressed(FIXTURE, **data)
        print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes)")
