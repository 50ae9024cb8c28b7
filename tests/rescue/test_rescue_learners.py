"""Rescue city learners: the seed's Q-learning (eq. 1) and L_RP automata; report smoke."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from mjrescue.agents.rescue.learners import (
    LRPAutomata,
    QLearningSelector,
    RandomBehavior,
    run_episode,
)
from mjrescue.envs.rescue.sim import RescueConfig, RescueSim


def test_lrp_reward_and_standard_penalty_update():
    la = LRPAutomata(a=0.1, b=0.2)
    p0 = la.p[0].copy()
    la.update(0, 3, penalty=False)
    assert la.p[0, 3] == pytest.approx(p0[3] + 0.1 * (1 - p0[3]))
    others = np.delete(la.p[0], 3)
    np.testing.assert_allclose(others, 0.9 * np.delete(p0, 3))
    p1 = la.p[1].copy()
    la.update(1, 2, penalty=True)
    r = len(p1)
    assert la.p[1, 2] == pytest.approx((1 - 0.2) * p1[2])
    np.testing.assert_allclose(np.delete(la.p[1], 2), 0.2 / (r - 1) + 0.8 * np.delete(p1, 2))
    assert la.p.sum(axis=1) == pytest.approx(np.ones(6))
    with pytest.raises(ValueError, match="LRPAutomata.a"):
        LRPAutomata(a=0.0)


def test_qlearning_equation_one():
    q = QLearningSelector(lr=0.5)

    class FakeSim:
        burning_idx = np.arange(8)  # state 2
        done = False
        fieryness = np.array([5, 8, 2])

    q.q[2] = [1.0, 3.0, 2.0]
    before = {"burning": 10, "burned_civilians": 0}  # fewer burning now: R = +1
    q.learn(FakeSim(), before, [(0, 1, 0, 0), (1, 1, 2, 1), (2, 1, 1, -1)])
    # Q = (1 - lr) Q + lr (R + Res + max Q[j]); max Q[2] = 3
    assert q.q[1, 0] == pytest.approx(0.5 * (1 + 1 + 3))   # target extinguished: Res +1
    assert q.q[1, 2] == pytest.approx(0.5 * (1 - 1 + 3))   # target burnt out: Res -1
    assert q.q[1, 1] == pytest.approx(0.5 * (1 + 0 + 3))   # no target: Res 0
    assert q.shared


def test_learners_run_and_change_their_tables():
    sim = RescueSim(RescueConfig(n_cycles=40))
    q = QLearningSelector(explore_uniform=True)
    run_episode(sim, q, np.random.default_rng(0), learn=True)
    assert np.any(q.q != 0)
    la = LRPAutomata()
    run_episode(sim, la, np.random.default_rng(0), learn=True)
    assert not np.allclose(la.p, 1 / 8)


def test_run_episode_follows_the_decision_schedule():
    """run_episode = reset, then every decision_period cycles each brigade's behaviour:
    the same final state as that loop written out; random behaviours cover all eight."""
    from mjrescue.agents.rescue.learners import FixedBehavior

    cfg = RescueConfig(n_cycles=60, decision_period=5)
    sim = RescueSim(cfg)
    m = run_episode(sim, FixedBehavior(3), np.random.default_rng(7))
    e = sim.fire.energy.copy()
    ref = RescueSim(cfg)
    ref.reset(np.random.default_rng(7))
    while not ref.done:
        for k in range(ref.n_brigades):
            ref.set_behavior(k, 3)
        ref.run(cfg.decision_period)
    assert ref.metrics() == m and ref.cycle == 60
    np.testing.assert_array_equal(ref.fire.energy, e)

    class Log(RandomBehavior):
        picks: list = []

        def act(self, sim, k, rng):
            b = super().act(sim, k, rng)
            self.picks.append(b)
            return b

    sel = Log()
    run_episode(RescueSim(RescueConfig(n_cycles=300)), sel, np.random.default_rng(0))
    counts = np.bincount(sel.picks, minlength=8)
    assert len(sel.picks) == 60 * 5
    assert counts.min() >= 15 and counts.max() <= 65  # binomial(300, 1/8): mean 37.5


@pytest.mark.slow
def test_reports_quick(tmp_path):
    from mjrescue.train.reports.rescue_behaviors import RESULT_COLS, run_behaviors
    from mjrescue.train.reports.rescue_qlearning import run_qlearning
    from mjrescue.train.reports.rescue_trials import SUITE_CONTROLLERS

    m = run_behaviors(tmp_path / "b", quick=True)
    with open(tmp_path / "b" / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == RESULT_COLS
    assert [r["controller"] for r in rows] == list(SUITE_CONTROLLERS)
    by = {r["controller"]: r for r in rows}
    fixed = [float(by[b]["fiery_buildings_mean"]) for b in
             ("nearest", "most-difficult", "easiest", "biggest", "smallest", "most-dangerous",
              "nearest-civilian", "neighbor")]
    # the oracle takes the best behaviour per scenario: never worse than the best on average
    assert float(by["oracle"]["fiery_buildings_mean"]) <= min(fixed) + 1e-9
    with open(tmp_path / "b" / "tests.csv") as fh:
        tests = list(csv.DictReader(fh))
    assert all(float(t["p_holm"]) >= float(t["p"]) - 1e-12 for t in tests)
    for f in ("ecdf_fiery.png", "fire_over_time.png", "distributions.png",
              "learning_curves.png", "scenarios.csv", "report.md"):
        assert (tmp_path / "b" / f).exists(), f
    assert m["wall_time_s"] > 0
    m2 = run_qlearning(tmp_path / "q", quick=True)
    assert (tmp_path / "q" / "q_values.png").exists() and m2["states_visited"] >= 1


def test_context_selector_fits_and_picks_the_cheapest():
    from mjrescue.agents.rescue.learners import ContextSelector

    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 3))
    # behaviour 2 is cheap when x0 > 0, behaviour 5 when x0 < 0
    cost = np.full((200, 8), 10.0)
    cost[:, 2] = 5 - 4 * X[:, 0]
    cost[:, 5] = 5 + 4 * X[:, 0]
    sel = ContextSelector(ridge=0.1).fit(X, cost)
    assert sel.choose([2.0, 0.0, 0.0]) == 2
    assert sel.choose([-2.0, 0.0, 0.0]) == 5


def test_lookahead_never_worse_than_its_own_first_choice_alone():
    """The lookahead's horizon covers the whole (short) episode with one decision: it
    must end at the best of the fixed behaviours on that scenario."""
    from mjrescue.agents.rescue.learners import FixedBehavior, run_lookahead
    from mjrescue.envs.rescue.scenarios import draw_scenario, episode_rng

    sim = RescueSim(RescueConfig(n_cycles=30))
    sc = draw_scenario(sim, 3, 99)
    m, chosen = run_lookahead(sim, episode_rng(sc), sc, every=30, horizon=30)
    assert len(chosen) == 1
    costs = []
    for b in range(8):
        r = run_episode(sim, FixedBehavior(b), episode_rng(sc), scenario=sc)
        costs.append(r["fiery_buildings"] + 10 * r["burned_civilians"])
    assert m["fiery_buildings"] + 10 * m["burned_civilians"] == min(costs)


def test_report_ppo_model_loads_only_with_its_checksum_and_unpickles_nothing(tmp_path):
    """The rescue report loads the PPO model its trial cache names only when the file
    still has the recorded checksum, and without unpickling anything from the zip."""
    import pickle
    import zipfile

    import pytest
    from stable_baselines3 import PPO

    from mjrescue.envs.rescue.env import RescueCityEnv
    from mjrescue.envs.rescue.sim import RescueConfig
    from mjrescue.train.presets.rescue import RESCUE_PPO
    from mjrescue.train.reports.rescue_trials import load_report_ppo
    from mjrescue.train.reports.toolkit import sha1_of

    env = RescueCityEnv(RescueConfig(n_cycles=20))
    path = tmp_path / "model.zip"
    PPO("MlpPolicy", env, device="cpu", **RESCUE_PPO).save(path)
    learnt = {"model_path": str(path), "model_sha1": sha1_of(path)}
    assert load_report_ppo(learnt, env).predict(env.observation_space.sample())[0] in range(8)
    with pytest.raises(ValueError, match="checksum"):
        load_report_ppo({**learnt, "model_sha1": "0" * 40}, env)
    # a zip whose pickled entries would run code: loading it runs none
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    import base64
    import json

    with zipfile.ZipFile(path) as z:
        files = {n: z.read(n) for n in z.namelist()}
    data = json.loads(files["data"])
    data["observation_space"][":serialized:"] = base64.b64encode(
        pickle.dumps(Payload())).decode()
    files["data"] = json.dumps(data).encode()
    crafted = tmp_path / "crafted.zip"
    with zipfile.ZipFile(crafted, "w") as z:
        for n, b in files.items():
            z.writestr(n, b)
    load_report_ppo({"model_path": str(crafted), "model_sha1": sha1_of(crafted)}, env)
    assert not marker.exists()


def test_report_dqn_trains_saves_checkpoints_and_loads_by_checksum(tmp_path):
    """The report's DQN selector: SB3 DQN over the brigades' behaviours, its checkpoints
    saved on the way, each loaded back by its recorded checksum."""
    import pytest

    from mjrescue.envs.rescue.env import RescueCityEnv
    from mjrescue.envs.rescue.sim import RescueConfig
    from mjrescue.train.reports.rescue_trials import load_report_model, train_sb3
    from mjrescue.train.reports.toolkit import sha1_of

    cfg = RescueConfig(n_cycles=20)
    model, log, saved = train_sb3("dqn", cfg, 100, seed=0, checkpoints=(50,),
                                  checkpoint_path=lambda c: tmp_path / f"dqn_{c}.zip")
    assert list(saved) == [50] and (tmp_path / "dqn_50.zip").exists()
    assert model.num_timesteps >= 100 and log == []  # episode logs come from suite envs
    env = RescueCityEnv(cfg)
    learnt = {"model_path": saved[50], "model_sha1": sha1_of(saved[50])}
    assert load_report_model("dqn", learnt, env).predict(
        env.observation_space.sample())[0] in range(8)
    with pytest.raises(ValueError, match="checksum"):
        load_report_model("dqn", {**learnt, "model_sha1": "0" * 40}, env)


def test_the_no_peek_lookahead_plans_on_noise_of_its_own(monkeypatch):
    """``peek=False``: at each decision every candidate's rollout starts from the same
    generator state, which is not the episode's (the future noise), and the episode's
    own noise is what the played cycles get; ``peek=True`` rolls out on the episode's."""
    import mjrescue.agents.rescue.learners as L
    from mjrescue.envs.rescue.scenarios import draw_scenario, episode_rng

    sim = RescueSim(RescueConfig(n_cycles=40))
    sc = draw_scenario(sim, 3, 99)
    real_play = L._play
    for peek in (True, False):
        starts: list[tuple] = []

        def play(s, b, cycles):
            starts.append((s.cycle, cycles, repr(s.rng.bit_generator.state)))
            real_play(s, b, cycles)

        monkeypatch.setattr(L, "_play", play)
        m, chosen = L.run_lookahead(sim, episode_rng(sc), sc, every=20, horizon=20, peek=peek,
                                    planner_seed=5)
        monkeypatch.setattr(L, "_play", real_play)
        assert len(chosen) == 2 and len(starts) == 2 * 9  # 8 trials and the played cycles
        for d in range(2):
            trials, played = starts[9 * d: 9 * d + 8], starts[9 * d + 8]
            assert len({t[2] for t in trials}) == 1  # the same noise for every candidate
            assert (trials[0][2] == played[2]) is peek  # the future noise only when peeking
    # several noise draws per candidate: the same draws for every candidate, in order
    starts = []

    def play2(s, b, cycles):
        starts.append(repr(s.rng.bit_generator.state))
        real_play(s, b, cycles)

    monkeypatch.setattr(L, "_play", play2)
    L.run_lookahead(sim, episode_rng(sc), sc, every=40, horizon=20, peek=False,
                    planner_seed=5, samples=3)
    monkeypatch.setattr(L, "_play", real_play)
    trials = starts[:24]
    assert len(starts) == 25 and len(set(trials[:3])) == 3
    assert all(trials[3 * i: 3 * i + 3] == trials[:3] for i in range(8))
    # reproducible under its seed, and another planner seed may plan otherwise
    a = L.run_lookahead(sim, episode_rng(sc), sc, every=20, horizon=20, peek=False,
                        planner_seed=5)
    b = L.run_lookahead(sim, episode_rng(sc), sc, every=20, horizon=20, peek=False,
                        planner_seed=5)
    assert a == b


def test_imitation_data_come_from_the_no_peek_planner_and_do_not_touch_the_play():
    """The planner playing its own labels is the no-peek lookahead, decision for
    decision; a selector that plays labels nothing into the episode (the same end as
    :func:`run_episode` with that behaviour fixed)."""
    from mjrescue.agents.rescue.imitation import ImitationSelector, labelled_episode
    from mjrescue.agents.rescue.learners import FixedBehavior, run_lookahead
    from mjrescue.envs.rescue.scenarios import draw_scenario, episode_rng

    sim = RescueSim(RescueConfig(n_cycles=40))
    sc = draw_scenario(sim, 3, 99)
    m, X, C = labelled_episode(sim, sc, episode_rng(sc), planner_seed=7, every=20, horizon=20)
    ref, chosen = run_lookahead(sim, episode_rng(sc), sc, every=20, horizon=20, peek=False,
                                planner_seed=7)
    assert m == ref and list(np.argmin(C, axis=1)) == chosen
    assert X.shape[0] == C.shape[0] == 2 and C.shape[1] == 8

    class Always2(ImitationSelector):
        def choose(self, sim):
            return 2

    m2, _, _ = labelled_episode(sim, sc, episode_rng(sc), planner_seed=7, selector=Always2(),
                                every=20, horizon=20)
    assert m2 == run_episode(sim, FixedBehavior(2), episode_rng(sc), scenario=sc)


def test_imitation_selector_acts_on_the_lowest_predicted_cost_every_period():
    from types import SimpleNamespace

    from mjrescue.agents.rescue.imitation import ImitationSelector

    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 3))
    cost = np.ones((200, 8)) * 5.0
    cost[:, 4] = 5 - 3 * X[:, 1]  # behaviour 4 is cheap where feature 1 is high
    cost[:, 6] = 5 + 3 * X[:, 1]  # behaviour 6 where it is low
    sel = ImitationSelector(every=25).fit(X, cost)
    assert sel.model.choose([0.0, 2.0, 0.0]) == 4 and sel.model.choose([0.0, -2.0, 0.0]) == 6
    seen = []
    sel.choose = lambda sim: seen.append(sim.cycle) or len(seen)
    sel.begin(None)
    for cycle in range(0, 60, 5):
        for k in range(3):
            sel.act(SimpleNamespace(cycle=cycle), k, None)
    assert seen == [0, 25, 50]
    with pytest.raises(ValueError, match="fit"):
        ImitationSelector().choose(None)
