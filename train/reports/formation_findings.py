"""The formation report's results beside the study's: the study's numbers (tables
4.2-4.5), the mean and SD over training seeds, the study's findings each with the
rule fixed before the grid ran, the checks fixed before the runs (FC on exp. 7, the
PPO success rule, DDQN on exp. 7), the aggregate over experiments (IQM with a
stratified bootstrap CI) and the tables of how the learners act and trained."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..formation_study import METRICS
from .formation_figures import plot_grid_curves, plot_seeds
from .stats import iqm_stratified_ci
from .formation_grid import BUDGET_CHECK_DDQN, BUDGET_CHECK_EXPS, GRID_BUDGET, GRID_SEEDS, PPO_RULE

# ------------------------------------------------------------- the study's numbers
#: The study's numbers (tables 4.2-4.5): (exp, algo) -> metrics.
PAPER: dict[tuple[int, str], dict[str, float]] = {}


def _paper(exp, algo, pr, ocf, afd, succ, it, mr):
    PAPER[(exp, algo)] = {"path_ratio": pr, "obstacle_collision_frequency": ocf,
                          "avg_formation_displacement": afd, "success_rate": succ,
                          "iterations_to_goal": it, "mean_reward": mr}


for _e in range(1, 8):
    _paper(_e, "fc", 1.10, 0.021, 0.15, 1.0, 549, float("nan"))
_paper(8, "fc", 1.12, 0.035, 0.13, 0.91, 349, float("nan"))
_paper(9, "fc", 1.10, 0.033, 0.13, 0.91, 336, float("nan"))
for _row in [
    (1, "ppo", 2.74, .254, .24, 0, None, 0.00), (1, "ddqn", 2.25, .301, .28, 0, None, 0.00),
    (2, "ppo", 1.06, .020, .18, 1, 277, 0.36), (2, "ddqn", 1.11, .030, .18, 1, 418, 0.24),
    (3, "ppo", 1.06, .036, .19, 1, 277, 0.24), (3, "ddqn", 1.13, .020, .18, 1, 402, 0.33),
    (4, "ppo", 0.32, .000, .04, 0, None, 0.00), (4, "ddqn", 1.20, .000, .18, 1, 574, 0.17),
    (5, "ppo", 1.12, .039, .15, 1, 492, 0.12), (5, "ddqn", 1.07, .034, .18, 1, 320, 0.22),
    (6, "ppo", 1.09, .031, .15, 1, 507, -0.11), (6, "ddqn", 1.14, .000, .14, 1, 600, -0.12),
    (7, "ppo", 1.12, .000, .14, 1, 423, 0.10), (7, "ddqn", 1.20, .000, .16, 1, 474, 0.05),
    (8, "ppo", 1.20, .057, .13, .65, 329, -0.15), (8, "ddqn", 1.18, .000, .15, .94, 480, 0.12),
    (9, "ppo", 1.09, .038, .14, .89, 353, -0.01), (9, "ddqn", 1.10, .013, .13, .91, 391, 0.11),
    (10, "dqn-linear", 1.19, .032, .14, 1.0, 367, 0.11),
    (11, "dqn-linear", 1.34, .050, .17, .50, 292, -0.03),
]:
    _paper(_row[0], _row[1], *_row[2:6], float("nan") if _row[6] is None else _row[6],
           _row[7])


def fmt3(v, pct=False):
    """A number for the report's tables: 3 significant digits, or a percentage."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{100 * v:.1f} %" if pct else (f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}")


def hp_label(hp: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(hp.items()))


def alg_label(exp: int, algo: str) -> str:
    """How a learner is named in the tables: experiments 10-11 train DDQN without a
    hidden layer (the study's Table 4.5 "Double QN")."""
    return f"{algo} (no hidden layer)" if exp >= 10 and algo == "ddqn" else algo


def paper_row(exp: int, algo: str) -> dict:
    return PAPER.get((exp, "dqn-linear" if exp >= 10 and algo == "ddqn" else algo), {})


#: Columns of ``summary.csv`` that are averaged over training seeds.
SUMMARY_METRICS = (*METRICS, "mean_reward_change", "iterations_to_goal_change",
                   "action_power", "do_nothing_share")


def _group_key(r: dict) -> tuple:
    return (r["experiment"], r["algorithm"], r.get("budget") or 0,
            hp_label(r.get("hp") or {}))


def summarize_seeds(rows: list[dict]) -> list[dict]:
    """One row per experiment x algorithm x budget x overrides: the number of
    training seeds, mean and SD (ddof 1) over seeds of every metric, and the
    study's value beside it. ``iterations_to_goal`` averages the seeds that reached
    the goal at all (``seeds_reaching_goal`` says how many)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(_group_key(r), []).append(r)
    out = []
    for (exp, algo, budget, hp), rs in groups.items():
        rec: dict[str, Any] = {"experiment": exp, "algorithm": alg_label(exp, algo),
                               "budget": budget, "overrides": hp, "seeds": len(rs),
                               "seeds_reaching_goal": sum(
                                   math.isfinite(r.get("iterations_to_goal", float("nan")))
                                   for r in rs)}
        for m in SUMMARY_METRICS:
            v = np.array([float(r.get(m, float("nan"))) for r in rs], dtype=float)
            v = v[np.isfinite(v)]
            rec[f"{m}_mean"] = float(v.mean()) if v.size else float("nan")
            rec[f"{m}_sd"] = float(v.std(ddof=1)) if v.size > 1 else float("nan")
        p = paper_row(exp, algo)
        for m in METRICS:
            rec[f"paper_{m}"] = p.get(m, float("nan"))
        out.append(rec)
    return out


def grid_rows(rows, exp, algo):
    return [r for r in rows if r["experiment"] == exp and r["algorithm"] == algo
            and not r.get("hp") and r.get("budget") == GRID_BUDGET.get(algo)]


#: The study's findings, each with the rule that decides it on our grid rows (the
#: final models of the GRID_BUDGET runs, all seeds), fixed before the grid had a
#: result. "0 % OCF" is the study's printing (one decimal): below 0.05 %.
FINDINGS: tuple[tuple[str, str, str], ...] = (
    ("exp1", "exp. 1 (R_ARG only): both learners fail to reach the goal (0 %)",
     "every seed of PPO and DDQN has success 0"),
    ("exp2", "exp. 2 (R_GRG only): PPO about halves the iterations to goal (277 vs "
     "FC 549) while keeping success",
     "the PPO rule (PPO_RULE) is met; the grid's PPO runs shown beside"),
    ("exp4_ppo", "exp. 4 (high collision penalty): PPO freezes at the start "
     "(PR 0.32, 0 % success)",
     "at least 2 of 3 PPO seeds fail and PPO's mean PR < 0.5"),
    ("exp4_ddqn", "exp. 4: DDQN succeeds with 0 % OCF",
     "every DDQN seed succeeds and DDQN's mean OCF < 0.05 %"),
    ("exp67_ddqn", "exps. 6-7: DDQN never collides (0 % OCF) and succeeds",
     "in both experiments every DDQN seed succeeds and the mean OCF < 0.05 %"),
    ("exp8_ddqn", "exp. 8 (random start/goal): DDQN fixes FC's deadlocks: success "
     "94 % vs FC 91 %, 0 % OCF",
     "DDQN's mean success > FC's on the same episodes, fewer between-obstacle "
     "failures than FC (mean over seeds), and mean OCF < 0.05 %"),
    ("exp8_ppo", "exp. 8: PPO drops to 65 % success (FC 91 %)",
     "PPO's mean success at least 10 points below FC's"),
    ("exp9_ppo", "exp. 9 (random world): PPO steps back, using about 10 % of its "
     "action power", "PPO's mean action power <= 20 % of the maximum"),
    ("exp9_ddqn", "exp. 9: DDQN steps back, choosing do-nothing about 80 % of the "
     "time", "DDQN's mean do-nothing share >= 60 %"),
    ("exp9_both", "exp. 9: both learners about keep FC's success (PPO 89 %, DDQN 91 %, "
     "FC 91 %)", "both learners' mean success within 5 points of FC's"),
    ("exp10_11", "exps. 10-11: DDQN without a hidden layer succeeds only in the basic "
     "case (100 % in the fixed world, 50 % with random start/goal)",
     "exp. 10 mean success >= 90 % and exp. 11 mean success <= 75 %"),
    ("fixed_vs_random", "abstract: the greatest improvements came in fixed worlds "
     "(reward more than doubled); in random worlds the learners barely improve on FC",
     "some learner in exps. 2-7 has mean MR >= 2x FC's, and no learner in exps. 8-9 "
     "improves mean MR on FC by more than 0.02"),
)


def finding_results(rows: list[dict], summary: list[dict]) -> dict[str, tuple]:
    """finding id -> (ours as text, holds: True / False / None when rows are missing)."""
    out: dict[str, tuple] = {}
    fc = {r["experiment"]: r for r in rows if r["algorithm"] == "fc"}

    def g(exp, algo):
        return grid_rows(rows, exp, algo)

    def pct(v):
        return fmt3(v, True)

    a, b = g(1, "ppo"), g(1, "ddqn")
    if a and b:
        sa, sb = [r["success_rate"] for r in a], [r["success_rate"] for r in b]
        out["exp1"] = (f"success PPO {', '.join(pct(x) for x in sa)}; DDQN "
                       f"{', '.join(pct(x) for x in sb)}",
                       all(x == 0 for x in sa + sb))
    summ = ppo_rule_summary(rows)
    if summ and 2 in fc:
        grid = g(2, "ppo")
        txt = (f"rule runs: median {fmt3(summ['exp2_ppo_rule_median_iterations_to_goal'])} "
               f"iterations vs FC {fmt3(fc[2]['iterations_to_goal'])} (cut "
               f"{pct(summ['exp2_ppo_rule_iterations_cut'])}), lowest success "
               f"{pct(summ['exp2_ppo_rule_min_success_rate'])}")
        if grid:
            txt += "; grid runs: " + ", ".join(
                f"{fmt3(r['iterations_to_goal'])} ({pct(r['success_rate'])})" for r in grid)
        out["exp2"] = (txt, bool(summ["exp2_ppo_rule_met"]))
    a = g(4, "ppo")
    if a:
        fails = sum(r["success_rate"] == 0 for r in a)
        pr = float(np.mean([r["path_ratio"] for r in a]))
        out["exp4_ppo"] = (f"{fails} of {len(a)} seeds fail; mean PR {fmt3(pr)}",
                           fails >= 2 and pr < 0.5)
    b = g(4, "ddqn")
    if b:
        ocf = float(np.mean([r["obstacle_collision_frequency"] for r in b]))
        ok = all(r["success_rate"] >= 1 for r in b)
        out["exp4_ddqn"] = (f"success {', '.join(pct(r['success_rate']) for r in b)}; "
                            f"mean OCF {pct(ocf)}", ok and ocf < 0.0005)
    b6, b7 = g(6, "ddqn"), g(7, "ddqn")
    if b6 and b7:
        parts, ok = [], True
        for e, rs in ((6, b6), (7, b7)):
            ocf = float(np.mean([r["obstacle_collision_frequency"] for r in rs]))
            succ = all(r["success_rate"] >= 1 for r in rs)
            ok = ok and succ and ocf < 0.0005
            parts.append(f"exp. {e}: mean OCF {pct(ocf)}, "
                         f"{sum(r['success_rate'] >= 1 for r in rs)}/{len(rs)} seeds succeed")
        out["exp67_ddqn"] = ("; ".join(parts), ok)
    b = g(8, "ddqn")
    if b and 8 in fc:
        succ = float(np.mean([r["success_rate"] for r in b]))
        between = float(np.mean([r.get("failures_between_obstacles", 0) for r in b]))
        fc_between = fc[8].get("failures_between_obstacles", 0) * b[0]["episodes"] / \
            max(fc[8]["episodes"], 1)
        ocf = float(np.mean([r["obstacle_collision_frequency"] for r in b]))
        out["exp8_ddqn"] = (f"success {pct(succ)} vs FC {pct(fc[8]['success_rate'])}; "
                            f"between-obstacle failures {between:.1f} vs FC "
                            f"{fc_between:.1f} per {b[0]['episodes']} episodes; OCF "
                            f"{pct(ocf)}",
                            succ > fc[8]["success_rate"] and between < fc_between
                            and ocf < 0.0005)
    a = g(8, "ppo")
    if a and 8 in fc:
        succ = float(np.mean([r["success_rate"] for r in a]))
        out["exp8_ppo"] = (f"success {pct(succ)} vs FC {pct(fc[8]['success_rate'])}",
                           succ <= fc[8]["success_rate"] - 0.10)
    a = g(9, "ppo")
    if a:
        pw = float(np.mean([r["action_power"] for r in a]))
        out["exp9_ppo"] = (f"action power {pct(pw)} (seeds "
                           f"{', '.join(pct(r['action_power']) for r in a)})", pw <= 0.20)
    b = g(9, "ddqn")
    if b:
        dn = float(np.mean([r["do_nothing_share"] for r in b]))
        out["exp9_ddqn"] = (f"do-nothing {pct(dn)} (seeds "
                            f"{', '.join(pct(r['do_nothing_share']) for r in b)})",
                            dn >= 0.60)
    a, b = g(9, "ppo"), g(9, "ddqn")
    if a and b and 9 in fc:
        sa = float(np.mean([r["success_rate"] for r in a]))
        sb = float(np.mean([r["success_rate"] for r in b]))
        f9 = fc[9]["success_rate"]
        out["exp9_both"] = (f"PPO {pct(sa)}, DDQN {pct(sb)}, FC {pct(f9)}",
                            abs(sa - f9) <= 0.05 and abs(sb - f9) <= 0.05)
    b10, b11 = g(10, "ddqn"), g(11, "ddqn")
    if b10 and b11:
        s10 = float(np.mean([r["success_rate"] for r in b10]))
        s11 = float(np.mean([r["success_rate"] for r in b11]))
        out["exp10_11"] = (f"exp. 10 {pct(s10)}, exp. 11 {pct(s11)} (FC "
                           f"{pct(fc[11]['success_rate']) if 11 in fc else '–'})",
                           s10 >= 0.90 and s11 <= 0.75)
    fixed = [(e, al, float(np.mean([r["mean_reward"] for r in g(e, al)])))
             for e in range(2, 8) for al in ("ppo", "ddqn") if g(e, al) and e in fc]
    rand = [(e, al, float(np.mean([r["mean_reward_change"] for r in g(e, al)])))
            for e in (8, 9) for al in ("ppo", "ddqn") if g(e, al)]
    if fixed and rand:
        ratio = [(e, al, mr / fc[e]["mean_reward"]) for e, al, mr in fixed
                 if fc[e]["mean_reward"] > 0]
        best = max(ratio, key=lambda t: t[2]) if ratio else None
        top = max(rand, key=lambda t: t[2])
        out["fixed_vs_random"] = (
            (f"best fixed-world MR ratio {best[2]:.2f}x FC ({best[1].upper()} exp. "
             f"{best[0]})" if best else "no positive FC reward") +
            f"; largest random-world dMR {top[2]:+.3f} ({top[1].upper()} exp. {top[0]})",
            bool(best and best[2] >= 2.0) and top[2] <= 0.02)
    return out


def findings_md(rows: list[dict], summary: list[dict]) -> list[str]:
    res = finding_results(rows, summary)
    lines = ["## The study's findings, tested", "",
             "Each finding with the rule that decides it on our runs (all training seeds "
             "of the grid, final models), fixed in `FINDINGS` before the grid had a "
             "result.", "",
             "| finding | the study | rule | ours | reproduced? |", "|---|---|---|---|---|"]
    for fid, text, rule in FINDINGS:
        ours, ok = res.get(fid, ("not run", None))
        verdict = "–" if ok is None else ("**yes**" if ok else "**no**")
        thesis, _, claim = text.partition(": ")
        lines.append(f"| {thesis} | {claim} | {rule} | {ours} | {verdict} |")
    held = [v[1] for v in res.values() if v[1] is not None]
    lines += ["", f"{sum(held)} of {len(held)} findings tested hold on our runs."]
    return lines + [""]


def summary_md(summary: list[dict]) -> list[str]:
    lines = ["## Results beside the study's", "",
             "Mean ± SD over training seeds (n in the table; FC is one deterministic "
             "controller). The study's value after the slash (tables 4.2-4.5; it reports "
             "one run per cell). PR path ratio, OCF obstacle collision frequency, AFD "
             "average formation displacement (m), Iter. iterations to goal (mean over "
             "the seeds that reached the goal; k/n of them), MR mean reward per "
             "robot-step and dMR its change vs FC on the same episodes.", "",
             "| Exp | Alg. | agent-steps | n | PR | OCF | AFD | Success | Iter. | MR | dMR |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]

    def ms(r, m, pct=False):
        mean, sd = r[f"{m}_mean"], r[f"{m}_sd"]
        txt = fmt3(mean, pct)
        if math.isfinite(sd):
            txt += " ± " + fmt3(sd, pct)
        p = r.get(f"paper_{m}")
        if p is not None and math.isfinite(p):
            txt += " / " + fmt3(p, pct)
        return txt

    for r in sorted(summary, key=lambda r: (r["experiment"], r["algorithm"] != "fc",
                                            r["algorithm"], r["budget"], r["overrides"])):
        steps = f"{r['budget'] or '–'}" + (f" {r['overrides']}" if r["overrides"] else "")
        it = ms(r, "iterations_to_goal")
        if r["algorithm"] != "fc":
            it += f" ({r['seeds_reaching_goal']}/{r['seeds']})"
        lines.append(
            f"| {r['experiment']} | {r['algorithm']} | {steps} | {r['seeds']} | "
            f"{ms(r, 'path_ratio')} | {ms(r, 'obstacle_collision_frequency', True)} | "
            f"{ms(r, 'avg_formation_displacement')} | {ms(r, 'success_rate', True)} | "
            f"{it} | {ms(r, 'mean_reward')} | {fmt3(r['mean_reward_change_mean'])} |")
    return lines + [""]


def action_md(summary: list[dict]) -> list[str]:
    rows = [r for r in summary if r["algorithm"] != "fc" and not r["overrides"]]
    if not rows:
        return []
    lines = ["How much the learners act (greedy, mean over robot-steps and seeds): PPO's "
             "action power (norm of F_rl after Algorithm 2's first clip; 1 = full) and "
             "the DQNs' share of do-nothing. The study measured both on exp. 9 (PPO "
             "about 10 %, DDQN about 80 %).", "",
             "| Exp | " + " | ".join(f"{e}" for e in sorted({r['experiment'] for r in rows}))
             + " |", "|---|" + "---|" * len({r['experiment'] for r in rows})]
    exps = sorted({r["experiment"] for r in rows})
    for label, algo, m in (("PPO action power", "ppo", "action_power"),
                           ("DDQN do-nothing", "ddqn", "do_nothing_share"),
                           ("DDQN action power", "ddqn", "action_power")):
        cells = []
        for e in exps:
            v = [r[f"{m}_mean"] for r in rows if r["experiment"] == e
                 and r["algorithm"] == alg_label(e, algo) and
                 r["budget"] == GRID_BUDGET.get(algo)]
            cells.append(fmt3(v[0], True) if v else "–")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines + [""]


def aggregate_md(rows: list[dict], path: Path) -> list[str]:
    """IQM of dMR over seeds x experiments with stratified bootstrap CIs, per learner,
    in the fixed (1-7) and random (8-9) worlds; and a figure of every seed's dMR and
    success per experiment (distributions, not only means)."""
    lines = []
    recs = []
    for world, exps in (("fixed (exps. 1-7)", range(1, 8)), ("random (exps. 8-9)", (8, 9))):
        for algo in ("ppo", "ddqn"):
            cols = [[r["mean_reward_change"] for r in grid_rows(rows, e, algo)]
                    for e in exps]
            cols = [c for c in cols if c]
            n = min((len(c) for c in cols), default=0)
            if not cols or n < 2:
                continue
            mat = np.array([c[:n] for c in cols], dtype=float).T
            m, lo, hi = iqm_stratified_ci(mat)
            recs.append((world, algo, mat.shape, m, lo, hi))
    if recs:
        lines += ["Aggregate over experiments (Agarwal et al. 2021): interquartile mean of "
                  "dMR (mean reward change vs FC) over seeds x experiments, 95 % "
                  "stratified bootstrap CI (2000 resamples).", "",
                  "| world | learner | seeds x experiments | IQM dMR | 95 % CI |",
                  "|---|---|---|---|---|"]
        for world, algo, shape, m, lo, hi in recs:
            lines.append(f"| {world} | {algo} | {shape[0]} x {shape[1]} | {m:+.3f} | "
                         f"[{lo:+.3f}, {hi:+.3f}] |")
        lines.append("")
    if plot_seeds(rows, path):
        lines += [f"![](figures/{path.name})", ""]
    return lines


def ppo_rule_summary(rows) -> dict[str, float]:
    """The PPO rule's figures of :data:`PPO_RULE` (empty when no row decides)."""
    rule = [r for r in rows if r.get("rule")]
    fc = next((r for r in rows if r["experiment"] == 2 and r["algorithm"] == "fc"), None)
    if not rule or fc is None:
        return {}
    its = np.array([r["iterations_to_goal"] if math.isfinite(r["iterations_to_goal"])
                    else np.inf for r in rule], dtype=float)
    med = float(np.median(its))
    fc_it = float(fc["iterations_to_goal"])
    cut = 1.0 - med / fc_it if math.isfinite(med) and fc_it > 0 else float("nan")
    min_succ = float(min(r["success_rate"] for r in rule))
    ok = min_succ >= 0.95 and math.isfinite(cut) and cut >= 0.25
    return {"exp2_ppo_rule_runs": float(len(rule)),
            "exp2_ppo_rule_median_iterations_to_goal": med if math.isfinite(med)
            else float("nan"),
            "exp2_ppo_rule_iterations_cut": cut, "exp2_ppo_rule_min_success_rate": min_succ,
            "exp2_ppo_rule_met": float(ok)}


def checks_md(rows) -> list[str]:
    """The checks fixed before the runs: FC on exp. 7, the PPO rule, DDQN on exp. 7."""
    get = {(r["experiment"], r["algorithm"]): r for r in rows if r["algorithm"] == "fc"}
    out = []
    fc7 = get.get((7, "fc"))
    if fc7:
        ok = (fc7["success_rate"] >= 0.95 and fc7["path_ratio"] <= 1.25
              and fc7["obstacle_collision_frequency"] <= 0.05)
        out.append(f"- FC on experiment 7 ({fc7['episodes']} episodes): success "
                   f"{fmt3(fc7['success_rate'], True)} (>= 95 %), path ratio "
                   f"{fmt3(fc7['path_ratio'])} (<= 1.25), OCF "
                   f"{fmt3(fc7['obstacle_collision_frequency'], True)} (<= 5 %): "
                   f"**{'met' if ok else 'missed'}**.")
    summ = ppo_rule_summary(rows)
    fc2 = get.get((2, "fc"))
    if summ and fc2:
        rule = [r for r in rows if r.get("rule")]
        per = ", ".join(f"seed {r['train_seed']}: {fmt3(r['iterations_to_goal'])} "
                        f"(cut {fmt3(-r.get('iterations_to_goal_change', float('nan')), True)}"
                        f", success {fmt3(r['success_rate'], True)}, OCF "
                        f"{fmt3(r['obstacle_collision_frequency'], True)})" for r in rule)
        ok = bool(summ["exp2_ppo_rule_met"])
        out.append(
            f"- PPO on experiment 2: median iterations to goal "
            f"{fmt3(summ['exp2_ppo_rule_median_iterations_to_goal'])} vs FC "
            f"{fmt3(fc2['iterations_to_goal'])} "
            f"(cut {fmt3(summ['exp2_ppo_rule_iterations_cut'], True)}, target >= 25 %), "
            f"lowest success {fmt3(summ['exp2_ppo_rule_min_success_rate'], True)} "
            f"(>= 95 %): **{'met' if ok else 'missed'}**. Final models of "
            f"{', '.join('`' + r['run'] + '`' for r in rule)}: {per}. The rows below do "
            "not decide.")
        others = [r for r in rows if r["experiment"] == 2 and r["algorithm"] == "ppo"
                  and not r.get("rule")]
        if others:
            out.append("  Other PPO runs (final models): " + ", ".join(
                f"`{r['run']}` {fmt3(r['iterations_to_goal'])} iterations (cut "
                f"{fmt3(-r.get('iterations_to_goal_change', float('nan')), True)}, success "
                f"{fmt3(r['success_rate'], True)})" for r in others) + ".")
    f7 = get.get((7, "fc"))
    for d7 in (grid_rows(rows, 7, "ddqn") if f7 else []):
        ok = (d7["success_rate"] >= 0.95 and d7["obstacle_collision_frequency"]
              <= f7["obstacle_collision_frequency"])
        out.append(f"- DDQN on experiment 7, seed {d7['train_seed']}: success "
                   f"{fmt3(d7['success_rate'], True)} (>= 95 %), OCF "
                   f"{fmt3(d7['obstacle_collision_frequency'], True)} vs "
                   f"FC {fmt3(f7['obstacle_collision_frequency'], True)}: "
                   f"**{'met' if ok else 'missed'}** (final model of `{d7['run']}`).")
    return out


def budget_check_md(rows: list[dict]) -> list[str]:
    """The DDQN budget check beside the same seed's grid run."""
    pairs = []
    for exp in BUDGET_CHECK_EXPS:
        long = [r for r in rows if r["experiment"] == exp and r["algorithm"] == "ddqn"
                and r.get("budget") == BUDGET_CHECK_DDQN and not r.get("hp")]
        short = [r for r in grid_rows(rows, exp, "ddqn") if r["train_seed"] ==
                 (long[0]["train_seed"] if long else None)]
        if long and short:
            pairs.append((exp, short[0], long[0]))
    if not pairs:
        return []
    lines = ["### DDQN with 4x the budget", "",
             f"Added after the grid's results, so it decides nothing: seed 0 of DDQN on "
             f"exps. {', '.join(map(str, BUDGET_CHECK_EXPS))} trained for "
             f"{BUDGET_CHECK_DDQN} agent-steps (exploration decays over the same 10 % "
             "share of the budget) beside the grid's run of the same seed.", "",
             "| Exp | agent-steps | success | OCF | Iter. | dMR | do-nothing |",
             "|---|---|---|---|---|---|---|"]
    for exp, a, b in pairs:
        for r in (a, b):
            lines.append(f"| {exp} | {r['budget']} | {fmt3(r['success_rate'], True)} | "
                         f"{fmt3(r['obstacle_collision_frequency'], True)} | "
                         f"{fmt3(r['iterations_to_goal'])} | "
                         f"{r['mean_reward_change']:+.3f} | "
                         f"{fmt3(r['do_nothing_share'], True)} |")
    return lines + [""]


def runs_md() -> list[str]:
    steps, hp = PPO_RULE["full"]
    return [
        "- **Learners.** Every cell of tables 4.2-4.5 is trained with "
        f"{len(GRID_SEEDS)} seeds at the grid's budgets (PPO {GRID_BUDGET['ppo']}, DDQN "
        f"{GRID_BUDGET['ddqn']} agent-steps), fixed before the grid ran; runs of earlier "
        "versions of this report (another physics split, thin-ray sensors, R_FD summed "
        "over the episode, easier random worlds) are not shown.",
        "- **What was tried beyond the grid**: exp. 2 PPO for "
        f"{steps} agent-steps with {hp_label(hp)} (the PPO rule's runs, 3 seeds) and "
        f"DDQN for {BUDGET_CHECK_DDQN} agent-steps on exps. "
        f"{', '.join(map(str, BUDGET_CHECK_EXPS))} (one seed). Not tried: other DQN "
        "hyper-parameters (target-update period, learning rate, exploration), which "
        "the study takes from Baselines' defaults (section 3.6.1), and choosing a "
        "checkpoint by evaluation: the study reports the final greedy model, and in a "
        "fixed world the evaluation "
        "episode is the test episode.",
        "- **The PPO rule** (`PPO_RULE`, fixed before any of its runs had a result): the "
        f"final models of the planned exp-2 PPO seeds with {steps} agent-steps and "
        f"{hp_label(hp)} decide; met when every seed reaches >= 95 % success and the "
        "median of their iterations to goal is at most 75 % of FC's.",
    ]


def curve_md(trains: list[dict], fig_dir: Path) -> list[str]:
    """Where each learner stood during training: the mean over seeds of the greedy
    success at each evaluation, and its peak beside the final one."""
    grid = [t for t in trains if not t.get("hp_overrides") and t.get("curve")
            and t.get("tag", "").endswith(f"-t{GRID_BUDGET.get(t['algo'])}")]
    if not grid:
        return []
    lines = ["### During training", "",
             "The trainer's greedy evaluations during training (every 50 000 agent-steps; "
             "one episode in a fixed world, 5 in a random one, on the trainer's own "
             "evaluation seeds, not the report's): mean success over seeds at each "
             "evaluation, and the mean dMR at the peak and at the end. A learner that "
             "peaks and then falls back has learned something it did not keep.", "",
             "| Exp | learner | mean greedy success at each evaluation | peak dMR (at k "
             "agent-steps) | final dMR |", "|---|---|---|---|---|"]
    for e in sorted({t["experiment"] for t in grid}):
        for algo in ("ppo", "ddqn"):
            runs = [t for t in grid if t["experiment"] == e and t["algo"] == algo]
            if not runs:
                continue
            n = min(len(t["curve"]) for t in runs)
            x = [int(r["timesteps"]) for r in runs[0]["curve"][:n]]
            succ = np.nanmean([[r["success_rate"] for r in t["curve"][:n]] for t in runs],
                              axis=0)
            dmr = np.nanmean([[r.get("mean_reward_change", float("nan"))
                               for r in t["curve"][:n]] for t in runs], axis=0)
            k = int(np.nanargmax(dmr)) if np.isfinite(dmr).any() else -1
            lines.append(f"| {e} | {alg_label(e, algo)} | "
                         + ", ".join(f"{fmt3(v, True)}" for v in succ) + " | "
                         + (f"{dmr[k]:+.3f} ({x[k] // 1000})" if k >= 0 else "–")
                         + f" | {dmr[-1]:+.3f} |")
    if plot_grid_curves(trains, fig_dir / "training_curves.png"):
        lines += ["", "![](figures/training_curves.png)"]
    return lines + [""]


def ppo_table(trains: list[dict]) -> list[str]:
    """Per PPO run: the final action std and the spread of its last evaluations."""
    ppo = [t for t in trains if t["algo"] == "ppo" and t.get("curve")]
    if not ppo:
        return []
    lines = ["", "PPO runs: the final policy's action standard deviation (actions in "
             "[-1, 1]) and the greedy iterations to goal of the last four evaluations "
             "during training:", "",
             "| run | action std | last four evaluations: iterations to goal |",
             "|---|---|---|"]
    for t in ppo:
        last = [c["iterations_to_goal"] for c in t["curve"][-4:]]
        lines.append(f"| `{t['tag']}` | {fmt3(t.get('policy_std'))} | "
                     f"{', '.join(fmt3(v) for v in last)} |")
    return lines

