"""The tabular learner's Python side on hand-built cases: eq. 8's update worked out by
hand for every sharing mode, epsilon-greedy action with random ties, the
hyper-parameter bounds, and what :func:`train` refuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mjrescue.agents.evacuation.tabular import (
    SHARING,
    QConfig,
    TabularQ,
    greedy_rollout,
    train,
)
from mjrescue.envs.evacuation.grid import EvacuationGridConfig, make_task


def _learner(sharing, n_agents=2):
    lr = TabularQ(3, 4, n_agents, sharing, QConfig(alpha=0.5, gamma=0.8))
    for t, tab in enumerate(lr.tables):
        tab[:] = np.arange(12, dtype=float).reshape(3, 4) * (t + 1)
    return lr


def test_update_by_hand_for_every_sharing_mode():
    # independent: agent 1's table is 2x; s2 = 2 holds 16, 18, 20, 22: max 22
    lr = _learner("independent")
    delta = lr.update(1, 0, 1, 1.0, 2, False)  # Q = 2, target 1 + 0.8 * 22 = 18.6
    assert delta == pytest.approx(16.6)
    assert lr.table(1)[0, 1] == pytest.approx(2 + 0.5 * 16.6)
    assert lr.table(0)[0, 1] == 1.0
    delta = lr.update(0, 1, 3, -2.0, 2, True)  # terminal: target -2, Q = 7
    assert delta == pytest.approx(-9.0) and lr.table(0)[1, 3] == pytest.approx(2.5)
    # shared: one table, every agent writes it
    lr = _learner("shared", 3)
    lr.update(2, 0, 0, 0.0, 1, False)  # target 0.8 * 7
    assert lr.table(0)[0, 0] == pytest.approx(0.5 * 5.6)
    assert lr.q.shape == (1, 3, 4)
    # summary: own table, own bootstrap
    lr = _learner("summary")
    lr.update(0, 2, 0, 0.0, 1, False)  # Q = 8, target 0.8 * 7
    assert lr.table(0)[2, 0] == pytest.approx(8 + 0.5 * (5.6 - 8))
    assert lr.table(1)[2, 0] == 16.0
    # summary_target: bootstraps from the mean table: row 1 of the mean is 1.5x
    lr = _learner("summary_target")
    delta = lr.update(1, 2, 0, 1.0, 1, False)  # Q = 16, target 1 + 0.8 * 10.5
    assert delta == pytest.approx(1 + 8.4 - 16)
    assert lr.table(1)[2, 0] == pytest.approx(16 + 0.5 * (9.4 - 16))
    assert lr.table(0)[2, 0] == 8.0


def test_tables_acting_and_summary():
    lr = _learner("summary", 3)
    np.testing.assert_allclose(lr.summary_table, np.arange(12).reshape(3, 4) * 2.0)
    assert lr.acting_table(2) is not lr.table(2)
    np.testing.assert_allclose(lr.acting_table(0), lr.summary_table)
    lr = _learner("independent", 3)
    assert lr.acting_table(2) is lr.table(2)
    assert [TabularQ(2, 2, 2, s).sharing_code for s in SHARING] == [0, 1, 2, 3]
    q = TabularQ(2, 3, 4, "independent", QConfig(q_init=-1.5))
    assert q.q.shape == (4, 2, 3) and (q.q == -1.5).all()
    assert all(np.shares_memory(q.tables[t], q.q) for t in range(4))
    for bad in ((0, 8, 2), (5, 0, 2), (5, 8, 0)):
        with pytest.raises(ValueError, match=">= 1"):
            TabularQ(*bad, "shared")
    TabularQ(1, 1, 1, "shared")


def test_act_is_greedy_with_random_ties_and_explores():
    lr = TabularQ(2, 4, 2, "independent")
    lr.table(0)[0] = [0.0, 3.0, 1.0, 3.0]
    lr.table(1)[0] = [5.0, 0.0, 0.0, 0.0]
    rng = np.random.default_rng(0)
    picks = {lr.act(0, 0, 0.0, rng) for _ in range(200)}
    assert picks == {1, 3}
    assert {lr.act(1, 0, 0.0, rng) for _ in range(50)} == {0}
    assert {lr.act(0, 1, 0.0, rng) for _ in range(300)} == {0, 1, 2, 3}  # all tied
    assert {lr.act(1, 0, 1.0, rng) for _ in range(300)} == {0, 1, 2, 3}  # exploring
    sm = TabularQ(1, 3, 2, "summary_target")
    sm.table(0)[0] = [4.0, 0.0, 0.0]
    sm.table(1)[0] = [-5.0, 0.0, 0.2]  # means -0.5, 0, 0.1
    assert {sm.act(0, 0, 0.0, rng) for _ in range(50)} == {2}
    sm = TabularQ(1, 3, 2, "summary")
    sm.table(1)[0] = [0.0, 1.0, 0.0]
    assert {sm.act(0, 0, 0.0, rng) for _ in range(50)} == {1}


def test_q_config_bounds():
    c = QConfig(eps0=0.4, eps_decay=0.5)
    assert c.epsilon(0) == 0.4 and c.epsilon(3) == pytest.approx(0.05)
    for key in ("alpha", "alpha_decay", "gamma", "eps0", "eps_decay"):
        QConfig(**{key: 0.0})
        QConfig(**{key: 1.0})
        QConfig(**{key: 1})
        for bad in (-0.01, 1.01, math.nan, math.inf, "0.5", None):
            with pytest.raises(ValueError, match=rf"QConfig.{key} must be in \[0.0, 1.0\]"):
                QConfig(**{key: bad})
    for bad in (math.inf, -math.inf, math.nan):
        with pytest.raises(ValueError, match="q_init must be finite"):
            QConfig(q_init=bad)
    QConfig(q_init=-1e6)


def test_train_refuses_what_does_not_fit():
    task = make_task(EvacuationGridConfig(layout="simple"))
    with pytest.raises(ValueError, match="kernel must be one of"):
        train(task, 1, kernel="fast")
    moving = make_task(EvacuationGridConfig(layout="study2", max_steps=20))
    with pytest.raises(ValueError, match="kernel='static' needs a task without moving"):
        train(moving, 1, kernel="static")
    with pytest.raises(ValueError, match="learner does not match"):
        train(task, 1, learner=TabularQ(task.n_states, 8, 3, "shared"))
    with pytest.raises(ValueError, match="learner does not match"):
        train(task, 1, learner=TabularQ(task.n_states + 1, 8, 2, "shared"))
    with pytest.raises(ValueError, match="learner does not match"):  # too few agents
        train(task, 1, learner=TabularQ(task.n_states, 8, 1, "independent"))
    res = train(EvacuationGridConfig(layout="simple", max_steps=30), 4, n_agents=3,
                sharing="shared", seed=2)
    assert res.time_s.shape == res.deaths.shape == res.reward.shape == (4, 3)
    assert res.exited.dtype == np.bool_ and res.learner.n_agents == 3
    assert (res.time_s <= 30).all() and res.time_s.dtype == np.int64
    res = train(task, 2, n_agents=1, seed=0)
    assert res.time_s.shape == (2, 1)


def test_greedy_rollout_path_and_limit():
    task = make_task(EvacuationGridConfig(layout="simple"))
    lr = TabularQ(task.n_states, 8, 2, "independent")
    ro = greedy_rollout(task, lr, max_steps=7)  # an empty table wanders at random
    assert ro.path.shape == (ro.steps + 1, 2) and ro.steps <= 7
    assert tuple(ro.path[0]) == tuple(task.starts[0])
    again = greedy_rollout(task, lr, max_steps=7)
    np.testing.assert_array_equal(ro.path, again.path)
    other = greedy_rollout(task, lr, agent=1, max_steps=7)
    assert tuple(other.path[0]) == tuple(task.starts[1])


def test_q_config_is_frozen():
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        QConfig().alpha = 0.5


def _fresh(s: str) -> str:
    """An equal string that is not the interned literal (as one parsed from a config)."""
    out = "".join(list(s))
    assert out == s and out is not s
    return out


def test_names_compare_by_value_not_identity():
    assert len(TabularQ(2, 2, 3, _fresh("shared")).tables) == 1
    lr = _learner("summary_target")
    lr.sharing = _fresh("summary_target")
    lr.update(1, 2, 0, 1.0, 1, False)
    assert lr.table(1)[2, 0] == pytest.approx(16 + 0.5 * (9.4 - 16))
    task = make_task(EvacuationGridConfig(layout="simple", max_steps=40))
    want = train(task, 30, sharing="independent", seed=4, kernel="reference")
    for k in ("static", "world", "auto", "reference"):
        got = train(task, 30, sharing=_fresh("independent"), seed=4, kernel=_fresh(k))
        np.testing.assert_array_equal(got.time_s, want.time_s)
        np.testing.assert_array_equal(got.learner.q, want.learner.q)


# Greedy rollouts among moving threats, recorded with this code: (layout, table, steps,
# exited, deaths, reward, SHA-256 of the path). The study-2 rollout of the trained
# table walks the env's cells (checked by stepping EvacuationGridEnv when recorded).
GREEDY_RECORDED = [
    ("study2", "zero", 120, False, 0, -120.0, "dda70e88dac0b9d7"),
    ("study2", "trained", 20, True, 0, 80.0, "11fc8952f9b5296f"),
    ("airport_satellite", "zero", 120, False, 0, -120.0, "035df6fe7268ea92"),
    ("airport_satellite", "trained", 120, False, 0, -120.0, "3fcb1e1041f63f75"),
]


def test_greedy_rollouts_among_moving_threats_equal_recorded_values():
    import hashlib

    for layout in ("study2", "airport_satellite"):
        task = make_task(EvacuationGridConfig(layout=layout, max_steps=120))
        tables = {"zero": TabularQ(task.n_states, 8, task.n_agents, "shared"),
                  "trained": train(task, 200, sharing="summary", seed=2).learner}
        for lay, name, steps, exited, deaths, reward, digest in GREEDY_RECORDED:
            if lay != layout:
                continue
            for agent in range(task.n_agents):
                ro = greedy_rollout(task, tables[name], agent=agent, seed=9)
                got = (ro.steps, ro.exited, ro.deaths, ro.reward,
                       hashlib.sha256(ro.path.tobytes()).hexdigest()[:16])
                assert got == (steps, exited, deaths, reward, digest), (layout, name, agent)
