"""The rescue-teams report (``mjrescue reproduce rescue-teams``): the rescue city with
police, ambulances and the earthquake's collapses; RoboCup's score per fire-brigade
behaviour, a learned scenario-level selector (:class:`~mjrescue.agents.rescue.learners.
ContextSelector`) and the hindsight oracle, on screened scenarios of its own, with
paired tests against the best fixed behaviour."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from mjrescue.agents.rescue.learners import ContextSelector
from mjrescue.envs.rescue.behaviors import BEHAVIORS
from mjrescue.envs.rescue.scenarios import scenario_features
from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

from ..runio import atomic_write_text
from . import rescue_trials as rt
from .rescue_trials import CSV, DISCRIMINATING_SHARE, PER_SCENARIO_COLS
from .stats import mean_quartiles
from .toolkit import ReportRun, csv_text, fmt, fmt_p, md_table, pyplot, study_report

#: Suite of the teams report (its own candidates, screened with police and ambulances on).
TEAMS_SUITE_SEED0 = 80_000
TEAMS_CONTROLLERS = ("no-brigades", *BEHAVIORS, "random-behavior", "context", "oracle")


def _teams_budget(quick: bool) -> dict:
    if quick:
        return dict(n_cycles=40, suite_eval=2, suite_val=0, suite_train=2, screen_batch=5,
                    max_candidates=5)
    return dict(n_cycles=300, suite_eval=30, suite_val=0, suite_train=30, screen_batch=40,
                max_candidates=240)


@study_report("rescue-teams", "rescue city (fire-brigade study) with police, ambulances and the "
              "earthquake's collapses: RoboCup's score per fire-brigade behaviour, a "
              "learned scenario-level selector and the hindsight oracle")
def run_teams(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
              address: str | None = None, run: ReportRun | None = None,
              **_ignored) -> dict:
    B = _teams_budget(quick)
    cfg = RescueConfig(n_cycles=B["n_cycles"], teams=True)
    parallel = not quick
    sim = RescueSim(cfg)
    base = {"n_cycles": B["n_cycles"], "teams": True}
    S = rt.build_suites(run, sim, B, seed, parallel, extra={"teams": True},
                       suite_seed0=TEAMS_SUITE_SEED0)
    trials = []
    for name in (*BEHAVIORS, "random-behavior"):
        trials += rt.suite_trials(name, base, S["eval"], "eval")
    for name in BEHAVIORS:
        trials += rt.suite_trials(name, base, S["train"], "train")
    rows = run.trials(rt.eval_trial, trials, local=not parallel, desc="teams: fixed behaviours")
    res = rt.by_key(trials, rows)
    # the context selector, cost = minus RoboCup's (legacy) score
    Xtr = np.array([scenario_features(sim.city, sc["ignitions"]) for sc in S["train"]])
    Ctr = np.array([[-res["train"][b][i]["score_legacy"] for b in BEHAVIORS]
                    for i in range(len(S["train"]))])
    ctx = ContextSelector().fit(Xtr, Ctr)
    learnt = {"mean": ctx.mean.tolist(), "scale": ctx.scale.tolist(), "coef": ctx.coef.tolist()}
    trials = rt.suite_trials("context", dict(base, learnt=learnt), S["eval"], "eval")
    for t, r in zip(trials, run.trials(rt.eval_trial, trials, local=not parallel,
                                       desc="teams: context")):
        res["eval"].setdefault("context", []).append(r)
    ev = res["eval"]
    ev["no-brigades"] = S["eval_base"]
    n_ev = len(S["eval"])
    best_idx = [int(np.argmax([ev[b][i]["score_legacy"] for b in BEHAVIORS])) for i in range(n_ev)]
    ev["oracle"] = [ev[BEHAVIORS[j]][i] for i, j in enumerate(best_idx)]
    names = [n for n in TEAMS_CONTROLLERS if n in ev]

    def stat(n, k):
        return mean_quartiles([r[k] for r in ev[n]])

    table = []
    for n in names:
        row = {"controller": n}
        for k in ("score_legacy", "score_rsl21", "alive_civilians", "civilian_hp_share",
                  "rescued_civilians", "fiery_buildings"):
            m, q1, med, q3 = stat(n, k)
            row.update({f"{k}_mean": m, f"{k}_median": med, f"{k}_q1": q1, f"{k}_q3": q3})
        table.append(row)
    by = {r["controller"]: r for r in table}
    cols = ["controller", *[f"{k}_{s}" for k in ("score_legacy", "score_rsl21",
                                                 "alive_civilians", "civilian_hp_share",
                                                 "rescued_civilians", "fiery_buildings")
                            for s in ("mean", "median")]]
    atomic_write_text(run.path("results.csv"), csv_text(table, cols, **CSV))
    per = [{"controller": n, "scenario": sc["index"], **rt.episode_metrics(r)}
           for n in names for sc, r in zip(S["eval"], ev[n])]
    atomic_write_text(run.path("per_scenario.csv"), csv_text(
        per, [*PER_SCENARIO_COLS, "rescued_civilians"], **CSV))
    order = sorted(BEHAVIORS, key=lambda n: -by[n]["score_legacy_mean"])
    best = order[0]
    tests = []
    for i, n in enumerate(names):
        if n == best:
            continue
        for metric in ("score_legacy", "alive_civilians"):
            tests.append({"controller": n, "vs": best, "metric": metric,
                          **rt.paired([r[metric] for r in ev[n]], [r[metric] for r in ev[best]],
                                     run.seed + 11 * i + (metric == "alive_civilians"),
                                     higher_better=True)})
    rt.holm(tests)
    atomic_write_text(run.path("tests.csv"), csv_text(tests, [
        "controller", "vs", "metric", "n", "mean_difference", "ci_low", "ci_high", "wins",
        "losses", "p", "p_holm", "significant"], **CSV))
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.violinplot([[r["score_legacy"] for r in ev[n]] for n in names], showmedians=True)
    ax.set_xticks(range(1, len(names) + 1))
    ax.set_xticklabels(names, rotation=40, ha="right", fontsize=8)
    ax.set_ylabel("RoboCup score (legacy)")
    fig.tight_layout()
    run.figure(fig, "score_distributions.png", dpi=120)
    run.write_report(_teams_md(run, cfg, S, table, by, tests, order, names))
    shutil.rmtree(run.cache_dir, ignore_errors=True)
    return {"wall_time_s": run.wall(), "n_eval_scenarios": float(n_ev),
            **{f"score_legacy_mean_{r['controller'].replace('-', '_')}":
               float(r["score_legacy_mean"]) for r in table}}


def _teams_md(run: ReportRun, cfg, S: dict, table, by, tests, order, names) -> list[str]:
    """The parts of rescue-teams' ``report.md``, every number from this run."""
    best = order[0]
    suite = TEAMS_SUITE_SEED0 + run.seed
    ctx_t = next(t for t in tests
                 if t["controller"] == "context" and t["metric"] == "score_legacy")
    orc = by["oracle"]["score_legacy_mean"]
    bf = by[best]["score_legacy_mean"]
    verdict = (f"`context` vs `{best}`: {fmt(ctx_t['mean_difference'], 2)} score (95% CI "
               f"[{fmt(ctx_t['ci_low'], 2)}, {fmt(ctx_t['ci_high'], 2)}], wins/losses "
               f"{ctx_t['wins']}/{ctx_t['losses']}, Holm p = {fmt_p(ctx_t['p_holm'])}): the "
               "learned selector " + ("beats" if ctx_t["significant"] and
                                      ctx_t["mean_difference"] > 0 else
                                      ("is worse than" if ctx_t["significant"] else
                                       "is not distinguishable from"))
               + f" the best fixed behaviour; the hindsight oracle's headroom is "
               f"{fmt(orc - bf, 2)} score.")
    head = run.header(
        "rescue-teams: fire brigades, police and ambulances (fire-brigade study)",
        budget=(f"{len(S['eval'])} evaluation scenarios x {len(names)} controllers, "
                f"{cfg.n_cycles} cycles; context selector fitted on {len(S['train'])} training "
                f"scenarios x {len(BEHAVIORS)} behaviours; {len(S['screened'])} candidates "
                f"screened{' (QUICK run)' if run.quick else ''}"),
        seeds=f"scenario suite {suite} (candidate i: default_rng([{suite}, i]))",
        extra=[f"teams: {cfg.n_brigades} fire brigades, {cfg.n_police} police forces, "
               f"{cfg.n_ambulances} ambulances; road blockades on "
               f"{fmt(cfg.blockade_prob, pct=True)} "
               "of the road nodes; the earthquake's collapses and buriedness of the server's "
               "collapse.cfg / misc.cfg (`mjrescue.envs.rescue.sim`)"])
    md = md_table(["controller", "RoboCup score mean", "median [IQR]", "RSL21", "alive",
                   "HP share", "rescued", "fiery buildings"],
                  [[r["controller"], fmt(r["score_legacy_mean"], 2),
                    f"{fmt(r['score_legacy_median'], 2)} [{fmt(r['score_legacy_q1'], 2)}-"
                    f"{fmt(r['score_legacy_q3'], 2)}]", fmt(r["score_rsl21_mean"], 2),
                    fmt(r["alive_civilians_mean"], 1), fmt(r["civilian_hp_share_mean"], 3),
                    fmt(r["rescued_civilians_mean"], 1), fmt(r["fiery_buildings_mean"], 1)]
                   for r in table])
    n_triv = len(S["trivial"])
    return [
        head,
        f"Scenarios: candidates screened as in `rescue-behaviors` (no fire brigade, police "
        f"and ambulances on); {len(S['screened']) - n_triv} of {len(S['screened'])} "
        f"discriminate (at least {fmt(DISCRIMINATING_SHARE, pct=True)} of the buildings "
        f"fire-damaged at cycle {cfg.n_cycles}), {n_triv} are trivial and left out."
        + (f" QUICK run: {S['padded']} places filled with trivial candidates." if S["padded"]
           else ""),
        "RoboCup's score (the legacy one of the server's kernel): (civilians alive + their HP "
        "share) x sqrt(building factor by fieryness, weighted by floor area); RSL21: alive x "
        "exp(-5 (1 - HP share)). Police clear the blockade nearest to their brigade; "
        "ambulances dig buried civilians out (1 buriedness per cycle) and carry them to "
        "refuges; the fire brigades choose as in `rescue-behaviors`.",
        md,
        f"Best fixed behaviour by RoboCup's score: `{best}` ({fmt(bf, 2)}); hindsight oracle "
        f"(per scenario the best of the {len(BEHAVIORS)}) {fmt(orc, 2)}; no fire brigade "
        f"{fmt(by['no-brigades']['score_legacy_mean'], 2)}. Ordering: "
        + ", ".join(f"`{n}` ({fmt(by[n]['score_legacy_mean'], 2)})" for n in order) + ".",
        "Paired tests against the best fixed behaviour (score and civilians alive; bootstrap "
        "95% CI, two-sided Wilcoxon, Holm over all tests; `tests.csv`):",
        md_table(["controller", "vs", "measure", "mean diff", "95% CI", "wins/losses", "p",
                  "p (Holm)", "Holm < 0.05"],
                 [[*rt.test_row(t)[:4], f"[{fmt(t['ci_low'], 2)}, {fmt(t['ci_high'], 2)}]",
                   *rt.test_row(t)[5:]] for t in tests]),
        verdict,
        "Figure: `score_distributions.png` (violins of RoboCup's score).",
    ]
