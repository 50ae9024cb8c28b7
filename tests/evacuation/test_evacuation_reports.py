"""Evacuation reports: statistics on synthetic data with known answers, report plumbing."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from mjrescue.agents.evacuation.tabular import QConfig
from mjrescue.train import registry
from mjrescue.train.reports.evacuation import (
    TABLE2_COLUMNS,
    _summary,
    levene_test,
    run_condition,
    two_way_anova,
)
from mjrescue.train.reports.toolkit import md_table


def _synthetic():
    # balanced 2 x 2, n = 3 per cell, cell means 10/14/20/30, errors -1, 0, +1
    means = {("simple", "collab"): 10.0, ("simple", "independent"): 14.0,
             ("complex", "collab"): 20.0, ("complex", "independent"): 30.0}
    rows = [dict(environment=e, condition=c, y=m + d)
            for (e, c), m in means.items() for d in (-1.0, 0.0, 1.0)]
    return pd.DataFrame(rows)


def test_two_way_anova_type3_known_answer():
    tab = two_way_anova(_synthetic(), "y")
    # grand mean 18.5; row means 12 / 25; column means 15 / 22; interaction +-1.5
    assert tab.loc["environment", "sum_sq"] == pytest.approx(507.0)
    assert tab.loc["condition", "sum_sq"] == pytest.approx(147.0)
    assert tab.loc["environment:condition", "sum_sq"] == pytest.approx(27.0)
    assert tab.loc["Residual", "sum_sq"] == pytest.approx(8.0)
    assert tab.loc["Residual", "df"] == 8
    # MSE = 1, so F equals the effect's SS (df 1 each)
    for src, f in (("environment", 507.0), ("condition", 147.0), ("environment:condition", 27.0)):
        assert tab.loc[src, "df"] == 1
        assert tab.loc[src, "mean_sq"] == pytest.approx(tab.loc[src, "sum_sq"])
        assert tab.loc[src, "F"] == pytest.approx(f)
        assert tab.loc[src, "p"] < 1e-3


def test_anova_type3_differs_from_type1_when_unbalanced():
    df = _synthetic().iloc[1:]  # drop one observation: unbalanced
    tab = two_way_anova(df, "y")
    assert np.isfinite(tab["F"].dropna()).all()
    assert tab.loc["Residual", "df"] == 7


def test_levene_equal_and_unequal_spread():
    w, p = levene_test(_synthetic(), "y")
    assert w == pytest.approx(0.0, abs=1e-12) and p == pytest.approx(1.0)
    df = _synthetic()
    mask = (df.environment == "complex") & (df.condition == "independent")
    df.loc[mask, "y"] = 30.0 + np.array([-4.0, 0.0, 4.0])
    # by hand: Z = |y - cell mean| is (1, 0, 1) in three cells and (4, 0, 4) in one
    z = [np.array([1.0, 0.0, 1.0])] * 3 + [np.array([4.0, 0.0, 4.0])]
    zbar = np.mean(np.concatenate(z))
    between = sum(3 * (g.mean() - zbar) ** 2 for g in z)
    within = sum(((g - g.mean()) ** 2).sum() for g in z)
    expected = (12 - 4) / (4 - 1) * between / within
    w2, p2 = levene_test(df, "y")
    assert w2 == pytest.approx(expected)
    assert 0.0 < p2 < 1.0


def test_run_condition_and_summary_columns():
    cond = run_condition("simple", "collab", trials=2, episodes=200, seed=0,
                         qcfg=QConfig(alpha=0.1, gamma=0.99))
    s = _summary(cond)
    for key in TABLE2_COLUMNS[2:]:
        assert key in s
    assert s["trials"] == 2 and s["episodes"] == 200
    assert 0.0 <= s["greedy_optimal_share"] <= 1.0
    assert cond["curve_time"].shape == (200,)
    # common random numbers: the same trial seeds in every condition
    other = run_condition("simple", "independent", trials=2, episodes=10, seed=0,
                          qcfg=QConfig())
    assert [r["seed"] for r in other["rows"]] == [r["seed"] for r in cond["rows"]]


def test_reports_are_registered():
    registry.load_all()
    for name in ("evacuation-table-2", "evacuation-study-2", "evacuation-airports",
                 "evacuation-physical"):
        assert name in registry.REPORTS
    assert "evacuation-ppo" in registry.PRESETS


def test_md_table():
    out = md_table(["a", "b"], [[1, 0.5], ["x", float("nan")]])
    assert out.splitlines()[2] == "| 1 | 0.500 |"
    assert "n/a" in out


@pytest.mark.slow
@pytest.mark.parametrize("name,files", [
    ("evacuation-table-2", ("report.md", "results.csv", "anova.csv", "interaction.png",
                            "learning_curves.png", "layouts.png", "grid.csv", "grid.png",
                            "layout_seeds.csv")),
    ("evacuation-study-2", ("report.md", "results.csv", "reward_curves.png", "heatmaps.png",
                            "tests.csv", "convergence.csv")),
    ("evacuation-airports", ("report.md", "results.csv", "curves.csv", "reward_curves.png",
                             "tests.csv", "variants.csv", "layouts.png")),
    ("evacuation-physical", ("report.md", "results.csv", "scene_ppo.png", "ppo_learning.png",
                             "ppo/unguided_0/model.zip", "ppo/guided_0/model.zip",
                             "ppo_summary.csv", "step_cost.csv", "scene_crowd.png")),
])
def test_quick_report_writes_its_files(tmp_path, name, files):
    from mjrescue.train.cli import main

    assert main(["reproduce", name, "--quick", "--out", str(tmp_path)]) == 0
    for f in files:
        assert (tmp_path / f).stat().st_size > 0, f
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["wall_time_s"] > 0
    if name == "evacuation-table-2":
        df = pd.read_csv(tmp_path / "results.csv")
        assert tuple(df.columns) == TABLE2_COLUMNS
        assert set(df.environment) == {"simple", "complex"}
        assert set(df.condition) == {"collab", "independent"}
    text = (tmp_path / "report.md").read_text()
    from mjrescue.train.reports.toolkit import template_slips

    assert not template_slips(text), template_slips(text)  # no sentence with an empty slot
    text = text.lower()
    assert "study" in text and "wall time" in text and "machine" in text


# ------------------------------------------------------------------ study 1's grid and score
def test_table2_score_and_checks():
    from mjrescue.train.reports.evacuation import PAPER_TABLE2
    from mjrescue.train.reports.evacuation_grid import table2_checks, table2_score

    paper = {k: dict(time_mean=v["time_mean"], deaths_mean=v["deaths_mean"],
                     greedy_exit_share=1.0) for k, v in PAPER_TABLE2.items()}
    assert table2_score(paper) == 0.0
    chk = table2_checks(paper)
    assert chk["within"] and chk["collab_better"] and chk["interaction"] and chk["greedy_complex"]
    # one time off by a factor e, one death count off: the score is their mean share
    off = {k: dict(v) for k, v in paper.items()}
    off[("simple", "collab")]["time_mean"] *= np.e
    assert table2_score(off) == pytest.approx(1 / 4)
    off[("complex", "collab")]["deaths_mean"] = (0.102 + 0.01) * np.e**2 - 0.01
    assert table2_score(off) == pytest.approx(3 / 4)
    chk = table2_checks(off)
    assert not chk["within"] and chk["n_within"] == 3 and not chk["collab_better"]


def test_paper_table3_follows_from_its_table2_with_the_reward_rows_swapped():
    from mjrescue.train.reports.evacuation import PAPER_TABLE3
    from mjrescue.train.reports.evacuation_table2 import paper_table3_from_table2

    d = paper_table3_from_table2()
    for src in ("environment", "condition", "environment:condition"):
        assert d[("time", src)] == pytest.approx(PAPER_TABLE3[("time", src)][0], rel=1e-4)
        assert d[("deaths", src)] == pytest.approx(PAPER_TABLE3[("deaths", src)][0], rel=2e-3)
    assert d[("reward", "environment")] == pytest.approx(PAPER_TABLE3[("reward", "environment")][0],
                                                         rel=1e-4)
    # swapped in the study's table
    assert d[("reward", "condition")] == pytest.approx(
        PAPER_TABLE3[("reward", "environment:condition")][0], rel=1e-4)
    assert d[("reward", "environment:condition")] == pytest.approx(
        PAPER_TABLE3[("reward", "condition")][0], rel=1e-4)


def test_grid_points_cover_every_combination():
    from mjrescue.train.reports.evacuation_grid import grid_points, point_spec
    from mjrescue.train.reports.evacuation_table2 import TABLE2_GRID

    pts = grid_points(TABLE2_GRID)
    assert len(pts) == np.prod([len(v) for v in TABLE2_GRID.values()])
    assert len({tuple(p.values()) for p in pts}) == len(pts)
    layout, cond, q, tk = point_spec(pts[0], "complex", "independent")
    assert tk["n_agents"] == 1 and point_spec(pts[0], "simple", "collab")[3]["n_agents"] == 2
    assert q.alpha == pts[0]["alpha"] and tk["rules"] == pts[0]["rules"]


def test_threats_per_trial_place_new_threats():
    from mjrescue.train.reports.evacuation import _trial_task

    a = _trial_task("complex", {"threats": "trial"}, 0)
    b = _trial_task("complex", {"threats": "trial"}, 3)
    c = _trial_task("complex", {"threats": "layout"}, 3)
    assert not np.array_equal(a.danger, b.danger)
    assert np.array_equal(a.danger, c.danger)
    with pytest.raises(ValueError, match="threats"):
        _trial_task("complex", {"threats": "room"}, 0)


# ------------------------------------------------------------------ convergence
def test_shortest_time_past_a_path_threat():
    from mjrescue.agents.evacuation.oracle import shortest_time_past_path_threats
    from mjrescue.envs.evacuation.grid import EvacuationGridConfig, make_task

    task = make_task(EvacuationGridConfig(layout="study2"))
    assert shortest_time_past_path_threats(task) == 9  # the diagonal clears the obstacle
    # start the obstacle so that it sits on the exit when the diagonal gets there
    plen = int(task.mv_plen[0])
    at_exit = next(i for i in range(plen) if tuple(task.mv_path[0, i]) == (9, 9))
    t = shortest_time_past_path_threats(task, phase=(at_exit - 9) % plen)
    assert t > 9
    with pytest.raises(ValueError, match="cyclic"):
        shortest_time_past_path_threats(make_task(EvacuationGridConfig(layout="airport_pier")))


def test_convergence_trial_and_test():
    from dataclasses import asdict

    from mjrescue.train.reports.evacuation import (STUDY2_Q, convergence_test,
                                                   run_convergence)

    specs = {c: ("study2", c, STUDY2_Q, {"obs": "distance"}, "rollout")
             for c in ("collab", "independent")}
    out = run_convergence(specs, 3, 3000, 10, 0, workers=0)
    r = out["collab"]
    assert r["routes"].shape == (3, 10) and r["optimal"].shape == (3, 10)
    row = r["rows"][0]
    assert row["optimum"] == 9
    # converged: optimal at every check from then on
    for tr, x in zip(r["optimal"], r["rows"]):
        if np.isfinite(x["converged_episode"]):
            c = int(x["converged_episode"] // r["chunk"]) - 1
            assert tr[c:].all() and (c == 0 or not tr[c - 1])
    assert any(np.isfinite(x["converged_episode"]) for x in r["rows"])
    t = convergence_test(out["collab"], out["independent"], 3000)
    assert 0.0 <= t["p"] <= 1.0 and t["a_faster"] + t["b_faster"] <= 3
    same = convergence_test(out["collab"], out["collab"], 3000)
    assert same["p"] == 1.0 and same["mean_diff"] == 0.0
    assert asdict(STUDY2_Q)["alpha_decay"] == 1.0


def test_rules_in_words_follow_the_config():
    from mjrescue.envs.evacuation.grid import EvacuationGridConfig, make_task
    from mjrescue.train.reports.evacuation import _rules

    end = _rules(make_task(EvacuationGridConfig(layout="simple", rules="end")))
    restart = _rules(make_task(EvacuationGridConfig(layout="simple")))
    assert "ends the agent's episode" in end and "back to its start" not in end
    assert "back to its start" in restart and "ends the agent's episode" not in restart
    assert "ends the agent's episode" in _rules(make_task(EvacuationGridConfig(
        layout="simple", rules="study1")))


def test_table2_pick_prefers_points_whose_greedy_paths_leave_the_complex_room():
    from mjrescue.train.reports.evacuation_grid import table2_pick

    rows = [dict(score=1.0, greedy_complex=False), dict(score=3.0, greedy_complex=True),
            dict(score=2.0, greedy_complex=True), dict(score=2.0, greedy_complex=True)]
    assert table2_pick(rows) == 2  # least score among the eligible, the earlier on a tie
    assert table2_pick([dict(score=2.0, greedy_complex=False),
                        dict(score=1.0, greedy_complex=False)]) == 1  # none eligible


def test_airport_pick_rule():
    from mjrescue.train.reports.evacuation_airports import AIRPORT_CANDIDATES, airport_pick

    names = list(AIRPORT_CANDIDATES)
    text = [n for n in names if not AIRPORT_CANDIDATES[n][3]]
    departs = [n for n in names if AIRPORT_CANDIDATES[n][3]]
    assert text and departs
    shares = {n: {"a": 0.5, "b": 0.5} for n in names}
    shares[departs[0]] = {"a": 1.0, "b": 0.6}  # the best worst terminal wins
    assert airport_pick(shares) == departs[0]
    shares[text[-1]] = {"a": 0.6, "b": 0.6}  # tie on the worst terminal: the study's text
    assert airport_pick(shares) == text[-1]
    shares[text[0]] = {"a": 0.6, "b": 0.9}  # both keep to the text: the higher mean
    assert airport_pick(shares) == text[0]


def test_interaction_from_grid_names_where_it_holds():
    """The Table 3 explanation counts, per learning rate, the exit-rule points whose three
    interactions reach p < 0.001, and names the nearest such point to the study's cells."""
    from mjrescue.train.reports.evacuation_table2 import _interaction_from_grid

    def pt(alpha, sig, ok, score, gs, gc):
        p = 1e-6 if sig else 0.5
        return dict(rules="restart", alpha=alpha, gamma=0.9, exit_reward=100.0, max_steps=200,
                    threats="layout", score=score, greedy_complex=ok, gain_simple=gs,
                    gain_complex=gc, p_time_interaction=p, p_deaths_interaction=p,
                    p_reward_interaction=p)

    rows = [pt(0.1, False, True, 1.0, 1.0, 2.0), pt(0.1, False, True, 2.0, 1.0, 3.0),
            pt(0.01, True, True, 4.0, 10.0, 50.0), pt(0.01, True, True, 3.0, 12.0, 40.0),
            pt(0.001, True, False, 0.5, 90.0, 300.0)]
    md = _interaction_from_grid(rows, 10, best=0)
    assert "| 0.010 | 2 | 2 | 2 | 2 | 11.000 | 45.000 | 45.000 |" in md
    assert "| 0.100 | 2 | 0 | 2 | 0 | 1.000 | 2.500 | n/a |" in md
    assert "| 0.001 | 1 | 1 | 0 | 0 | n/a | n/a | n/a |" in md
    assert "nearest of them to the study's Table 2 is #3" in md  # score 3.0 beats 4.0
    assert "all 2 have alpha 0.01" in md and "still pays" in md
    rows = [pt(0.1, False, True, 1.0, 1.0, 2.0)]
    md = _interaction_from_grid(rows, 10, best=0)
    assert "No point meets the exit rule and has all three" in md
    assert "does not single out" in md
    # no point with all three: the sentence says so instead of "a median gain of n/a s"
    assert ("Among the points meeting the exit rule, none has all three interactions at "
            "p < 0.001; the 1 without them have a median gain of 2.00 s against 1.00 s") in md
    rows = [pt(0.1, True, False, 1.0, 1.0, 2.0)]
    md = _interaction_from_grid(rows, 10, best=0)
    assert "No grid point meets the exit rule." in md
    from mjrescue.train.reports.toolkit import template_slips

    assert not template_slips(md)


def test_which_settings_always_or_never_meet_the_target_in_words():
    from mjrescue.train.reports.evacuation_table2 import _settings_sentence

    assert _settings_sentence(["alpha 0.001"], []) == "No point meets the target with alpha 0.001."
    assert _settings_sentence([], ["alpha 0.1", "alpha 0.5"]) == \
        "Every point does with alpha 0.1, alpha 0.5."
    assert _settings_sentence(["a"], ["b"]) == \
        "No point meets the target with a; every point does with b."
    assert _settings_sentence([], []) == \
        "With every setting some grid points meet the target and some do not."


def test_study2_marks_the_tests_that_cannot_inform():
    """Both conditions censored in every trial (p = 1 by construction) and the kernel
    time (machine noise) are shown, not tested, and left out of Holm's family."""
    from mjrescue.train.reports.evacuation_study2 import (CENSORED_BOTH, TIMING_NOISE,
                                                          _study2_tests)

    nan = float("nan")

    def cond(converged, settled, kernel):
        return dict(chunk=100, rows=[dict(converged_episode=c, settled_episode=s,
                                          kernel_ms_per_episode=k)
                                     for c, s, k in zip(converged, settled, kernel)])

    a = cond([nan] * 6, [100, 200, 300, 400, 500, 600], [1, 2, 3, 4, 5, 6])
    b = cond([nan] * 6, [700, 800, 900, 1000, 1100, 1200], [2, 1, 4, 3, 6, 5])
    tests = _study2_tests({("distances", "collab"): a, ("distances", "independent"): b},
                          {"distances": ("collab", "independent")}, 1000)
    by = {t["measure"]: t for t in tests}
    assert by["episodes until optimal and staying so"]["read_as"] == CENSORED_BOTH
    assert by["kernel ms per episode"]["read_as"] == TIMING_NOISE
    settle = by["episodes until the greedy path settles"]
    assert settle["read_as"] == "test" and settle["a_faster"] == 6
    # one real test: its Holm p is its own p; the others have none
    assert settle["p_holm"] == settle["p"] < 0.05
    for t in (by["episodes until optimal and staying so"], by["kernel ms per episode"]):
        assert t["p"] != t["p"] and t["p_holm"] != t["p_holm"]  # NaN: not tested


def test_picked_settings_are_reported_on_trials_the_pick_never_saw():
    """run_convergence / run_conditions with ``first_trial``: trial k keeps its seed and
    key, so the main runs after a pick on trials 0..n-1 are trials n, n+1, ..."""
    from mjrescue.train.reports.evacuation import (QConfig, _trial_seed, run_conditions,
                                                    run_convergence)

    q = QConfig(alpha=0.1, gamma=0.9)
    out = run_convergence({"c": ("simple", "collab", q, {}, "rollout")}, 2, 40, 2, 0,
                          workers=0, first_trial=3)["c"]
    assert [r["trial"] for r in out["rows"]] == [3, 4]
    assert [r["seed"] for r in out["rows"]] == [_trial_seed(0, 3), _trial_seed(0, 4)]
    assert out["first_trial"] == 3
    same = run_convergence({"c": ("simple", "collab", q, {}, "rollout")}, 5, 40, 2, 0,
                           workers=0)["c"]
    def untimed(row):
        return {k: v for k, v in row.items() if not k.startswith("kernel_")}

    assert untimed(same["rows"][3]) == untimed(out["rows"][0])  # trial 3 wherever it runs
    done = run_conditions({"c": ("simple", "collab", q, {})}, 1, 20, 0, workers=0,
                          first_trial=2)["c"]
    assert done["first_trial"] == 2 and len(done["rows"]) == 1


# ------------------------------------------------------------------ the physical evaluator
def test_physical_evaluator_runs_its_episodes_through_the_episode_runner():
    """``evaluate_evacuation`` (the task evaluator of ``evacuation_v0``, episodes through
    :func:`mjrescue.train.evaluation.run_episode`) gives, episode by episode, the env's
    group summary and the return per robot of a plain step loop."""
    from mjrescue.envs.evacuation.physical import EvacuationParallelEnv
    from mjrescue.train.factory import ControllerPolicy
    from mjrescue.train.presets.evacuation import evaluate_evacuation

    kw = dict(layout="simple", max_steps=40)
    got = evaluate_evacuation(kw, ControllerPolicy("random"), 2, 7)
    env = EvacuationParallelEnv(**kw)
    policy = ControllerPolicy("random")
    rows = []
    for k in range(2):
        obs, _ = env.reset(seed=7 + k)
        policy.reset(env)
        ret = 0.0
        while env.agents:
            obs, rew, *_ = env.step(policy({a: obs[a] for a in env.agents}))
            ret += float(sum(rew.values()))
        rows.append({**env.episode_summary(), "mean_return": ret / env.n})
    env.close()
    assert got["episodes"] == 2
    for key in rows[0]:
        vals = np.array([r[key] for r in rows], dtype=float)
        want = float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")
        assert got[key] == want or (np.isnan(want) and np.isnan(got[key])), key
    assert got["all_evacuated_share"] == np.mean([r["evacuated_fraction"] == 1.0 for r in rows])
    assert rows[0]["episode_time_s"] > 0
