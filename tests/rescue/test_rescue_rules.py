"""The rescue city's rules pinned by hand-built cases: fire injuries only inside burning
buildings, the ``neighbor`` behaviour's choice, the L_RP automata's reward and penalty
rule and states, and the scenario screening rule with the count the report names."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mjrescue.agents.rescue.learners import LRPAutomata
from mjrescue.envs.rescue.behaviors import behavior_id, select_target
from mjrescue.envs.rescue.scenarios import (FEATURES, draw_scenario, episode_rng,
                                            reset_kwargs, scenario_features)
from mjrescue.envs.rescue.sim import RescueConfig, RescueSim


# ------------------------------------------------------------------ civilians
@pytest.mark.parametrize("model", ["server", "legacy"])
def test_fire_injuries_only_while_the_building_burns(model):
    """``MiscSimulator.processBurningBuildings`` (rcrs-server ``modules/misc``): a civilian
    is hurt by fire only inside a building with fieryness 1-3 (heating, burning,
    inferno); unburnt (0), watered (4), extinguished (5-7) and burnt-out (8) buildings
    hurt nobody, and a civilian in a refuge (building -1) is never burnt."""
    sim = RescueSim(RescueConfig(n_civilians=400, n_cycles=5, civilian_model=model))
    sim.reset(np.random.default_rng(0), brigades=False)
    b = int(sim.ordinary[0])
    for code in range(9):
        sim.reset(np.random.default_rng(code), brigades=False)
        sim.civ_building[:] = b
        sim.civ_building[:10] = -1  # in a refuge
        sim.civ_fire[:] = 0.0
        sim.civ_burned[:] = False
        sim.fieryness = sim.fieryness.copy()
        sim.fieryness[b] = code
        sim._civilians()
        burning = 1 <= code <= 3
        assert not sim.civ_burned[:10].any() and np.all(sim.civ_fire[:10] == 0.0), code
        assert sim.civ_burned[10:].all() == burning, code
        assert (sim.civ_fire[10:] > 0).any() == burning, code
        if not burning:
            np.testing.assert_array_equal(sim.civ_fire, 0.0)
            if model == "server":
                np.testing.assert_array_equal(sim.civ_hp, 10000.0)


# ------------------------------------------------------------------ neighbor
@pytest.fixture(scope="module")
def burning_sim():
    sim = RescueSim(RescueConfig())
    sim.reset(np.random.default_rng(1), behaviors=[0] * sim.n_brigades)
    sim.brigades_on = False
    sim.run(40)
    assert len(sim.burning_idx) >= 3
    return sim


def test_neighbor_takes_the_target_of_the_nearest_other_brigade(burning_sim):
    """Behaviour 8 of the study ("the fiery building which is extinguishing by neighbor
    agent"), read as the module docstring of ``envs/rescue/behaviors.py`` states it: the
    target of the nearest other brigade by road that has a target still burning; the
    brigade's own target and brigades without one (or whose target no longer burns) do
    not count; with none, the nearest burning building."""
    sim = burning_sim
    nb = behavior_id("neighbor")
    rng = np.random.default_rng(0)
    assert sim.n_brigades == 5
    burning = [int(v) for v in sim.burning_idx[:3]]
    not_burning = int(sim.ordinary[np.flatnonzero(sim.fieryness[sim.ordinary] == 0)[0]])
    here = int(sim.br_node[0])
    order = [int(n) for n in np.argsort(sim.city.node_dist[here]) if n != here]
    near, mid, far = order[0], order[len(order) // 3], order[-1]
    assert sim.city.node_dist[here, near] < sim.city.node_dist[here, mid] \
        < sim.city.node_dist[here, far]
    # brigade 0 asks; its own target (burning[2]) never counts
    sim.br_target[:] = [burning[2], burning[0], burning[1], not_burning, -1]
    sim.br_node[1:] = [far, mid, near, near]
    assert select_target(sim, 0, nb, rng) == burning[1]  # brigade 2, the nearest valid
    sim.br_node[1:3] = [mid, far]
    assert select_target(sim, 0, nb, rng) == burning[0]  # now brigade 1 is nearer
    sim.br_target[1:3] = -1
    sim._cache = {}
    nearest = select_target(sim, 0, behavior_id("nearest"), rng)
    assert select_target(sim, 0, nb, rng) == nearest


# ------------------------------------------------------------------ L_RP
def _stub(burned: int, burning: int):
    return SimpleNamespace(civ_burned=np.array([True] * burned + [False] * 3),
                           burning_idx=np.arange(burning))


@pytest.mark.parametrize("burned, burning, penalty", [
    (1, 4, True),    # a civilian burnt: penalty, whatever the fires did
    (1, 2, True),
    (0, 5, True),    # more buildings burning: penalty
    (0, 4, False),   # as many: reward
    (0, 2, False),   # fewer: reward
])
def test_lrp_learn_gives_the_seeds_reward_and_penalty(burned, burning, penalty):
    """The seed's pseudo-code (section "Learning Automata"): penalty if a civilian was
    burnt, else penalty if the fiery (here: burning) buildings grew, else reward; the
    reward step ``p_i + a (1 - p_i)``, ``(1 - a) p_j``; the penalty step (standard L_RP)
    ``(1 - b) p_i``, ``b / (r - 1) + (1 - b) p_j``; every decision of the period updated
    in its own state."""
    a, b, r = 0.1, 0.02, 8
    la = LRPAutomata(a=a, b=b)
    la.p[2] = np.arange(1, 9) / 36.0
    p2, p4 = la.p[2].copy(), la.p[4].copy()
    la.learn(_stub(burned, burning), {"burned_civilians": 0, "burning": 4},
             [(0, 2, 5, 10), (1, 4, 0, 11)])
    for s, i, p in ((2, 5, p2), (4, 0, p4)):
        if penalty:
            want = b / (r - 1) + (1 - b) * p
            want[i] = (1 - b) * p[i]
        else:
            want = (1 - a) * p
            want[i] = p[i] + a * (1 - p[i])
        np.testing.assert_allclose(la.p[s], want, rtol=1e-12)
    untouched = [k for k in range(6) if k not in (2, 4)]
    np.testing.assert_array_equal(la.p[untouched], 1.0 / 8)


@pytest.mark.parametrize("share, state", [(0.0, 0), (0.019, 0), (0.02, 1), (0.049, 1),
                                          (0.05, 2), (0.1, 3), (0.19, 3), (0.2, 4),
                                          (0.5, 5), (1.0, 5)])
def test_automata_states_are_the_seeds_six_bands(share, state):
    """States 1-6 of the seed: 0-2, 2-5, 5-10, 10-20, 20-50, 50-100 % of buildings burnt
    (a share on an edge belongs to the band above it)."""
    stub = SimpleNamespace(metrics=lambda: {"burned_share": share})
    assert RescueSim.automata_state(stub) == state


# ------------------------------------------------------------------ scenarios
def test_screening_reads_the_fiery_buildings_the_report_names():
    """A candidate discriminates when its no-brigade run leaves at least a quarter of the
    ordinary buildings fire-damaged (``fiery_buildings``: fieryness 1-3 or 5-8), the
    count the report's text and ``scenarios.csv`` name; ``burning_buildings`` and
    ``burnt_out`` are set here to disagree with it."""
    from mjrescue.train.reports import rescue_trials as rt

    fiery = [30, 10, 25, 5, 40, 26, 0, 50, 31, 32]
    sim = SimpleNamespace(ordinary=np.arange(100),
                          config=SimpleNamespace(n_ignitions=3, n_civilians=5))

    class Run:
        calls = []

        def trials(self, fn, trials, **kw):
            assert fn is rt.eval_trial
            Run.calls.append([t.params["scenario"]["index"] for t in trials])
            return [{"fiery_buildings": fiery[i], "burning_buildings": 30 - fiery[i] % 30,
                     "burnt_out": 100 - fiery[i]}
                    for i in (t.params["scenario"]["index"] for t in trials)]

    B = dict(suite_eval=2, suite_val=2, suite_train=1, max_candidates=10, screen_batch=4,
             n_cycles=10)
    S = rt.build_suites(Run(), sim, B, seed=3, parallel=False)
    assert S["threshold"] == 25.0
    assert Run.calls == [[0, 1, 2, 3], [4, 5, 6, 7]]  # stops once the suites are full
    assert [sc["index"] for sc in S["eval"]] == [0, 2]
    assert [sc["index"] for sc in S["val"]] == [4, 5]
    assert [sc["index"] for sc in S["train"]] == [7]
    assert S["trivial"] == [1, 3, 6] and S["padded"] == 0
    assert [r["fiery_buildings"] for r in S["eval_base"]] == [30, 25]
    assert all(sc["suite_seed"] == rt.SUITE_SEED0 + 3 for sc in S["screened"])


def test_screening_pads_a_short_suite_with_the_fiercest_trivial():
    from mjrescue.train.reports import rescue_trials as rt

    fiery = [30, 10, 24, 5]
    sim = SimpleNamespace(ordinary=np.arange(100),
                          config=SimpleNamespace(n_ignitions=2, n_civilians=1))

    class Run:
        def trials(self, fn, trials, **kw):
            return [{"fiery_buildings": fiery[t.params["scenario"]["index"]]} for t in trials]

    B = dict(suite_eval=2, suite_val=1, suite_train=0, max_candidates=4, screen_batch=4,
             n_cycles=10)
    S = rt.build_suites(Run(), sim, B, seed=0, parallel=False)
    assert [sc["index"] for sc in S["eval"]] == [0, 2] and S["padded"] == 2
    assert [sc["index"] for sc in S["val"]] == [1]
    assert S["trivial"] == [1, 2, 3]


def test_draw_scenario_and_its_generators():
    """Candidate ``i`` of suite ``s``: ``default_rng([s, i])`` draws the distinct ignitions,
    then the civilians' buildings (with replacement); every episode on it uses
    ``default_rng([s, i, 1])``."""
    sim = SimpleNamespace(ordinary=np.arange(10, 60),
                          config=SimpleNamespace(n_ignitions=4, n_civilians=7))
    sc = draw_scenario(sim, 5, 123)
    rng = np.random.default_rng([123, 5])
    assert sc["ignitions"] == [int(v) for v in rng.choice(sim.ordinary, 4, replace=False)]
    assert sc["civilians"] == [int(v) for v in rng.choice(sim.ordinary, 7, replace=True)]
    assert (sc["index"], sc["suite_seed"]) == (5, 123)
    assert len(set(sc["ignitions"])) == 4
    assert draw_scenario(sim, 6, 123)["ignitions"] != sc["ignitions"]
    a, b = episode_rng(sc), np.random.default_rng([123, 5, 1])
    assert a.integers(1 << 30, size=5).tolist() == b.integers(1 << 30, size=5).tolist()
    assert reset_kwargs(sc) == {"ignitions": sc["ignitions"], "civilians": sc["civilians"]}
    assert reset_kwargs(None) == {}


def test_scenario_features_by_hand():
    """Five buildings: the features of :data:`FEATURES` computed by hand, with a wooden
    neighbour just inside the 40 m radius and one just outside it."""
    city = SimpleNamespace(
        floors=np.array([1, 3, 2, 1, 1]), material=np.array([0, 1, 0, 0, 0]),
        area=np.array([100.0, 200.0, 50.0, 400.0, 80.0]), road_diameter=1000.0,
        node_dist=np.array([[0.0, 100.0, 300.0], [100.0, 0.0, 200.0], [300.0, 200.0, 0.0]]),
        station_node=0, access_node=np.array([1, 2, 1, 0, 1]),
        inflammable=np.array([True, True, True, False, True]),
        bx=np.array([0.0, 30.0, 60.0, 300.0, 0.0]), by=np.array([0.0, 0.0, 0.0, 0.0, 39.5]))
    f = scenario_features(city, [1, 4])
    assert len(f) == len(FEATURES)
    span = np.hypot(300.0, 39.5)
    want = [2 / 3, 1.0, 0.5,
            np.mean(np.log1p([600.0, 80.0])) / np.log1p(3000.0),
            0.1, 0.2,  # station to access nodes 2 and 1: 300 and 100 of 1000 m
            # wooden inflammable buildings within 40 m, not itself, per 10: building 1 has
            # 0 and 2 (30 m each); building 4 has 0 (39.5 m; 2 is 71.8 m away)
            0.15, 0.2,
            np.hypot(30.0, 39.5) / span]
    np.testing.assert_allclose(f, want, rtol=1e-12)
    one = scenario_features(city, [0])
    assert one[-1] == 0.0  # one ignition: no spread
    assert one[6] == pytest.approx(0.1)  # building 4, 39.5 m away (1 is steel)
