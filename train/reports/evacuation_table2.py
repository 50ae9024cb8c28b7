"""``mjrescue reproduce evacuation-table-2``: study 1 of the multi-agent evacuation study
(simple and complex room x collaboration or not), its Table 2 and Table 3 (two-way
ANOVA, Type III SS; Levene's test).

The study leaves parameters unstated: every point of :data:`TABLE2_GRID` runs the four
Table 2 cells (:mod:`mjrescue.train.reports.evacuation_grid`), the point picked by the
rule fixed before the runs is rerun with the study's budget beside the variants
(:data:`~mjrescue.train.reports.evacuation.CONDITION_SHARING`), and again in other
layouts (:data:`TABLE2_SEEDS`). Every trial goes through the report's trial cache.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from mjrescue.agents.evacuation.tabular import QConfig

from .evacuation import (
    CONDITION_AGENTS,
    CSV,
    PAPER_EPISODES,
    PAPER_TABLE2,
    PAPER_TABLE3,
    PAPER_TABLE3_P,
    PAPER_TRIALS,
    SIGNIFICANCE,
    TABLE2_COLUMNS,
    _layouts_figure,
    _moving_average,
    _num,
    _rewards,
    _rooms,
    _rules,
    _signed,
    _study_header,
    _summary,
    _trial_seed,
    levene_test,
    run_conditions,
    two_way_anova,
)
from .evacuation_grid import (
    DEATH_OFFSET,
    GREEDY_TARGET,
    TABLE2_CELLS,
    TABLE2_PICK,
    TIME_FACTOR,
    grid_points,
    point_spec,
    run_grid,
    table2_checks,
    table2_pick,
    table2_score,
)
from .toolkit import ReportRun, fmt, fmt_p, md_table, pyplot, study_report

#: The rooms and the two main conditions of study 1's Table 2.
ENVS, CONDS = ("simple", "complex"), ("collab", "independent")

#: The study's unstated parameters of study 1 and the values tried, fixed before any
#: run of the grid: the rule on a death (:data:`mjrescue.envs.evacuation.grid.RULES`),
#: the learning rate, the discount, the exit reward (the study gives no rewards; -1 per
#: move and -100 per death stay), the step cap and where the threats come from ("placed
#: randomly": once per layout, or afresh for every trial). Every point is run, scored by
#: :func:`table2_score` and published; the report's Table 2 is the point picked by
#: :data:`TABLE2_PICK`.
TABLE2_GRID = dict(rules=("restart", "end"), alpha=(0.001, 0.01, 0.1, 0.5), gamma=(0.9, 0.99),
                   exit_reward=(10.0, 100.0), max_steps=(200, 1000, 3000),
                   threats=("layout", "trial"))
#: The grid of ``--quick`` runs (the same code path, four points).
QUICK_TABLE2_GRID = dict(rules=("restart", "end"), alpha=(0.1,), gamma=(0.99,),
                         exit_reward=(100.0,), max_steps=(200,), threats=("layout", "trial"))
#: Trials per Table 2 cell at each grid point (the picked point is rerun with the study's
#: 50). Cost measured before the grid was fixed: about 0.06 s per 5000-episode trial
#: at 6-10 million moves per second on one core, so 192 points x 4 cells x 10 trials
#: take about 8 minutes of one core.
TABLE2_GRID_TRIALS = 10
#: Layout seeds of the sensitivity runs at the picked point, and their trials per cell.
TABLE2_SEEDS = (0, 1, 2, 3, 4)
TABLE2_SEED_TRIALS = 20


def _interaction_from_grid(grid_rows: list[dict], grid_trials: int, best: int) -> str:
    """Why the picked point's Table 3 interactions are not significant, from the grid:
    where in the grid the three interactions reach the study's p < 0.001, and how large
    collaboration's gain in time is there, per learning rate, among the points that meet
    the pick rule's exit condition and among all. The study's interaction is its
    complex-room gain (616.2 - 137.4 s against 30.1 - 24.1 s in the simple room, Table 2)."""
    dvs = ("time", "deaths", "reward")

    def all_sig(r):
        return all(r[f"p_{dv}_interaction"] < PAPER_TABLE3_P for dv in dvs)

    rows, alphas = [], sorted({r["alpha"] for r in grid_rows})
    for a in alphas:
        pts = [r for r in grid_rows if r["alpha"] == a]
        ok = [r for r in pts if r["greedy_complex"]]
        rows.append([a, len(pts), sum(all_sig(r) for r in pts), len(ok),
                     sum(all_sig(r) for r in ok),
                     float(np.median([r["gain_simple"] for r in ok])) if ok else float("nan"),
                     float(np.median([r["gain_complex"] for r in ok])) if ok else float("nan"),
                     float(np.median([r["gain_complex"] for r in ok if all_sig(r)] or [np.nan]))])
    ok_sig = [i for i, r in enumerate(grid_rows) if r["greedy_complex"] and all_sig(r)]
    pick = grid_rows[best]
    ok_other = [r for r in grid_rows if r["greedy_complex"] and not all_sig(r)]

    def med(pts, key):
        return fmt(float(np.median([r[key] for r in pts])), 2) if pts else "n/a"

    sig_alphas = sorted({grid_rows[i]["alpha"] for i in ok_sig})
    grows = bool(ok_sig) and bool(ok_other) and (
        np.median([grid_rows[i]["gain_complex"] for i in ok_sig])
        > np.median([r["gain_complex"] for r in ok_other]))
    sig_pts = [grid_rows[i] for i in ok_sig]
    p_txt = fmt(PAPER_TABLE3_P)
    if sig_pts:
        sig_txt = (f"the {len(sig_pts)} with all three interactions at p < {p_txt} have a "
                   f"median gain of {med(sig_pts, 'gain_complex')} s in the complex room "
                   f"against {med(sig_pts, 'gain_simple')} s in the simple one")
    else:
        sig_txt = f"none has all three interactions at p < {p_txt}"
    if ok_other:
        other_txt = (f"the {'other ' if sig_pts else ''}{len(ok_other)} "
                     f"{'without them ' if not sig_pts else ''}have a median gain of "
                     f"{med(ok_other, 'gain_complex')} s against {med(ok_other, 'gain_simple')} s")
    else:
        other_txt = "there are no others"
    gains_txt = (
        (f"Among the points meeting the exit rule, {sig_txt}; {other_txt}"
         + (f", and all {len(ok_sig)} have alpha "
            + " or ".join(str(a) for a in sig_alphas) if ok_sig else "")
         if sig_pts or ok_other else "No grid point meets the exit rule")
        + ". " + ("So the interaction shows where a learning rate leaves a lone agent still "
                  "learning the complex room when the budget ends and the shared table's "
                  "doubled experience still pays; where both conditions have learned it, "
                  "collaboration's gain is small in both rooms and its growth is lost in the "
                  "trial-to-trial spread." if grows else
                  "The grid does not single out where the interaction comes from."))
    table = md_table(
        ["alpha", "grid points", "all three p < 0.001", "points meeting the exit rule",
         "of these, all three p < 0.001", "median gain simple (s)", "median gain complex (s)",
         "median gain complex where all three p < 0.001 (s)"], rows)
    if ok_sig:
        near = min(ok_sig, key=lambda i: grid_rows[i]["score"])
        n = grid_rows[near]
        near_txt = (f" The nearest of them to the study's Table 2 is #{near} (rules "
                    f"`{n['rules']}`, alpha {n['alpha']}, gamma {n['gamma']}, exit reward "
                    f"{_num(n['exit_reward'])}, cap {n['max_steps']}, threats per "
                    f"{n['threats']}) with score {fmt(n['score'], 3)} against the pick's "
                    f"{fmt(pick['score'], 3)}: the pick rule ranks by distance to the study's "
                    "times and deaths, fixed before the runs, not by the ANOVA's pattern, so it "
                    "is not picked.")
    else:
        near_txt = " No point meets the exit rule and has all three interactions."
    return (
        "**Why the interactions are not significant here, from the grid.** The study's "
        "interaction is collaboration's gain in time (no collaboration minus collaboration) "
        "growing from the simple room to the complex one: "
        f"{fmt(PAPER_TABLE2[('simple', 'independent')]['time_mean'] - PAPER_TABLE2[('simple', 'collab')]['time_mean'], 1)} s against "
        f"{fmt(PAPER_TABLE2[('complex', 'independent')]['time_mean'] - PAPER_TABLE2[('complex', 'collab')]['time_mean'], 1)} s. "
        f"Per learning rate over the grid ({grid_trials} trials per cell; \"exit rule\": "
        f"greedy paths leave the complex room in >= {fmt(GREEDY_TARGET, pct=True)} of trials "
        "in both conditions, as the pick requires):\n\n" + table + "\n\n"
        f"The picked point (alpha {pick['alpha']}) has gains of "
        f"{fmt(pick['gain_simple'], 2)} s (simple) and {fmt(pick['gain_complex'], 2)} s "
        "(complex) in the grid. " + gains_txt + near_txt)


def paper_table3_from_table2() -> dict:
    """The sums of squares that the study's Table 2 (cell means, N = 50 per cell) implies
    for its Table 3: in a balanced 2 x 2 design Type III = Type I, ``SS_A = 2N sum_a
    (mean_a - M)^2``, likewise B, and ``SS_AB = N sum_ab (m_ab - mean_a - mean_b +
    M)^2``. Returns (DV, source) -> SS."""
    out = {}
    n = PAPER_TRIALS
    for dv in ("time", "deaths", "reward"):
        m = {k: v[f"{dv}_mean"] for k, v in PAPER_TABLE2.items()}
        M = np.mean(list(m.values()))
        ma = {e: np.mean([m[(e, c)] for c in ("collab", "independent")])
              for e in ("simple", "complex")}
        mb = {c: np.mean([m[(e, c)] for e in ("simple", "complex")])
              for c in ("collab", "independent")}
        out[(dv, "environment")] = 2 * n * sum((v - M) ** 2 for v in ma.values())
        out[(dv, "condition")] = 2 * n * sum((v - M) ** 2 for v in mb.values())
        out[(dv, "environment:condition")] = n * sum(
            (m[(e, c)] - ma[e] - mb[c] + M) ** 2 for e, c in m)
    return out


@study_report("evacuation-table-2",
              "multi-agent evacuation study 1: simple/complex room x collab/no collaboration, the "
              "unstated parameters' grid, Table 2 + Table 3 (two-way ANOVA Type III, Levene)")
def run_table2(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
               address: str | None = None, run: ReportRun | None = None,
               **_ignored) -> dict:
    import pandas as pd

    trials, episodes = (5, 500) if quick else (PAPER_TRIALS, PAPER_EPISODES)
    grid_trials = 2 if quick else TABLE2_GRID_TRIALS
    seed_trials = 2 if quick else TABLE2_SEED_TRIALS
    layout_seeds = TABLE2_SEEDS[:2] if quick else TABLE2_SEEDS
    envs = ("simple", "complex")
    main_conds = ("collab", "independent")
    variant_conds = ("summary", "summary_target", "independent_pair")

    # 1. the whole grid (every trial through DIR/.trials until the report is written)
    points = grid_points(QUICK_TABLE2_GRID if quick else TABLE2_GRID)
    t_grid = time.perf_counter()
    grid = run_grid(points, grid_trials, episodes, seed, run=run)
    grid_wall = time.perf_counter() - t_grid
    grid_rows = []
    for point, cells in zip(points, grid):
        row = dict(point, score=table2_score(cells), **table2_checks(cells))
        df = pd.DataFrame([dict(environment=e, condition=c, **t) for (e, c), v in cells.items()
                           for t in v["rows"]])
        for dv in ("time", "deaths", "reward"):
            row[f"p_{dv}_interaction"] = float(
                two_way_anova(df, dv).loc["environment:condition", "p"])
        for (e, c), v in cells.items():
            for k in ("time_mean", "deaths_mean", "reward_mean", "greedy_exit_share",
                      "greedy_optimal_share"):
                row[f"{e}_{c}_{k}"] = v[k]
        grid_rows.append(row)
    best = table2_pick(grid_rows)
    pick = points[best]
    grid_cols = (*points[0], "score", "n_within", "within", "collab_better", "interaction",
                 "greedy_complex", *[f"ratio_{e}_{c}" for e, c in TABLE2_CELLS],
                 "gain_simple", "gain_complex", "p_time_interaction",
                 "p_deaths_interaction", "p_reward_interaction",
                 *[f"{e}_{c}_{k}" for e, c in TABLE2_CELLS
                   for k in ("time_mean", "deaths_mean", "reward_mean", "greedy_exit_share",
                             "greedy_optimal_share")])
    run.write_csv("grid.csv", grid_rows, grid_cols, **CSV)

    # 2. the picked point with the study's budget, the variants beside it
    specs = {("main", env, cond): point_spec(pick, env, cond)
             for env in envs for cond in main_conds + variant_conds}
    # on trials the grid did not run (grid_trials, grid_trials + 1, ...): the point was
    # picked on trials 0 .. grid_trials - 1, so these report it out of sample
    done = run_conditions(specs, trials, episodes, seed, run=run, first_trial=grid_trials)
    runs = {(env, cond): done[("main", env, cond)]
            for env in envs for cond in main_conds + variant_conds}
    # 3. its sensitivity to the layout seed
    base = {"layout": 1, "trial": 1000}[pick["threats"]]
    seed_specs = {("seed", s, env, cond): point_spec(pick, env, cond, layout_seed=base * s)
                  for s in layout_seeds for env in envs for cond in main_conds}
    seed_done = run_conditions(seed_specs, seed_trials, episodes, seed, run=run)
    seed_rows = []
    for s in layout_seeds:
        cells = {(e, c): _summary(seed_done[("seed", s, e, c)]) for e in envs for c in main_conds}
        row = dict(layout_seed=base * s, score=table2_score(cells), **table2_checks(cells))
        for (e, c), v in cells.items():
            row[f"{e}_{c}_time_mean"] = v["time_mean"]
            row[f"{e}_{c}_deaths_mean"] = v["deaths_mean"]
        row["bfs_simple"] = seed_done[("seed", s, "simple", "collab")]["bfs_mean"]
        row["bfs_complex"] = seed_done[("seed", s, "complex", "collab")]["bfs_mean"]
        seed_rows.append(row)
    run.write_csv("layout_seeds.csv", seed_rows, tuple(seed_rows[0]), **CSV)

    rows = []
    for env in envs:
        for cond in main_conds:
            rows.append(dict(environment=env, condition=cond, **_summary(runs[(env, cond)])))
    run.write_csv("results.csv", rows, TABLE2_COLUMNS, **CSV)
    var_rows = [dict(environment=env, condition=cond, sharing=r["sharing"],
                     n_agents=CONDITION_AGENTS[cond], **_summary(r))
                for (env, cond), r in runs.items()]
    var_cols = ("environment", "condition", "sharing", "n_agents", "trials", "episodes",
                "time_mean", "time_sd", "deaths_mean", "deaths_sd", "reward_mean",
                "reward_sd", "first_out_mean", "final_exit_share", "greedy_exit_share",
                "greedy_optimal_share", "optimal_gap_mean", "bfs_length")
    run.write_csv("results_variants.csv", var_rows, var_cols, **CSV)

    # Table 3 on the per-trial values (N = trials per cell); floats in full
    dvs = ("time", "deaths", "reward")
    trial_rows = [dict(environment=env, condition=cond, **{k: r[k] for k in dvs})
                  for env in envs for cond in main_conds for r in runs[(env, cond)]["rows"]]
    run.write_csv("per_trial.csv", trial_rows, ("environment", "condition", *dvs), na_rep="")
    per_trial = pd.DataFrame(trial_rows)
    anova = {dv: two_way_anova(per_trial, dv) for dv in dvs}
    robust = {dv: two_way_anova(per_trial, dv, robust="hc3") for dv in dvs}
    levene = {dv: levene_test(per_trial, dv) for dv in dvs}
    anova_rows = []
    for dv, tab in anova.items():
        for src, r in tab.iterrows():
            anova_rows.append(dict(dv=dv, source=src, sum_sq=r.sum_sq, df=r.df,
                                   mean_sq=r.mean_sq, F=r.F, p=r.p,
                                   p_hc3=robust[dv].loc[src, "p"] if src != "Residual"
                                   else float("nan")))
    run.write_csv("anova.csv", anova_rows,
                  ("dv", "source", "sum_sq", "df", "mean_sq", "F", "p", "p_hc3"), **CSV)

    figs = _table2_figures(run, runs, rows, envs, main_conds, grid_rows, best)
    run.write_report(_table2_report(
        run, trials, episodes, runs, rows, anova, robust, levene, figs, points, grid,
        grid_rows, best, grid_trials, grid_wall, seed_rows, seed_trials))
    metrics = {"wall_time_s": round(run.wall(), 3), "trials": trials, "episodes": episodes,
               "grid_points": len(points), "grid_trials": grid_trials,
               "grid_wall_s": round(grid_wall, 3), "pick_score": grid_rows[best]["score"],
               "pick_index": best}
    metrics.update({f"pick_{k}": (float(v) if not isinstance(v, str) else v)
                    for k, v in pick.items()})
    for r in rows:
        for k in ("time_mean", "deaths_mean", "reward_mean", "greedy_exit_share",
                  "greedy_optimal_share", "optimal_gap_mean"):
            metrics[f"{r['environment']}_{r['condition']}_{k}"] = float(r[k])
    for dv, tab in anova.items():
        for src, r in tab.iterrows():
            if src != "Residual":
                metrics[f"anova_{dv}_{src.replace(':', '_x_')}_p"] = float(r.p)
        metrics[f"levene_{dv}_p"] = levene[dv][1]
    metrics["kernel_s_total"] = round(sum(r["kernel_s"] for r in runs.values()), 3)
    metrics["grid_kernel_s"] = round(sum(c["kernel_s"] for g in grid for c in g.values()), 3)
    shutil.rmtree(run.cache_dir, ignore_errors=True)  # kept until the report is written
    return metrics


def _settings_sentence(never: list[str], always: list[str]) -> str:
    """Which settings no grid point, and which every grid point, meets the target with;
    each clause only where it has members."""
    parts = ([f"no point meets the target with {', '.join(never)}"] if never else []) + \
        ([f"every point does with {', '.join(always)}"] if always else [])
    if not parts:
        return "With every setting some grid points meet the target and some do not."
    text = "; ".join(parts)
    return text[0].upper() + text[1:] + "."


def _table2_figures(run: ReportRun, runs, rows, envs, conds, grid_rows, best) -> list[str]:
    plt = pyplot()
    files = []
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for ax, (key, label) in zip(axes, (("time", "time (s)"), ("deaths", "deaths / episode"),
                                       ("reward", "reward / episode"))):
        for cond, colour in zip(conds, ("tab:blue", "tab:orange")):
            m = [next(r for r in rows if r["environment"] == e and r["condition"] == cond)
                 for e in envs]
            ax.errorbar(range(len(envs)), [x[f"{key}_mean"] for x in m],
                        yerr=[x[f"{key}_sd"] for x in m], marker="o", capsize=4,
                        label=f"{cond} (ours)", color=colour)
            ax.plot(range(len(envs)), [PAPER_TABLE2[(e, cond)][f"{key}_mean"] for e in envs],
                    ls="--", marker="x", color=colour, alpha=0.6, label=f"{cond} (study)")
        ax.set_xticks(range(len(envs)), envs)
        ax.set_title(f"interaction: {label}")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    files.append(run.figure(fig, "interaction.png", dpi=120))

    # the whole grid: each point's four time and death ratios to the study's
    order = np.argsort([r["score"] for r in grid_rows], kind="stable")
    fig, axes = plt.subplots(3, 1, figsize=(12, 8), sharex=True)
    for (e, c), mk in zip(TABLE2_CELLS, ("o", "s", "^", "v")):
        t = [grid_rows[i][f"ratio_{e}_{c}"] for i in order]
        d = [(grid_rows[i][f"{e}_{c}_deaths_mean"] + DEATH_OFFSET)
             / (PAPER_TABLE2[(e, c)]["deaths_mean"] + DEATH_OFFSET) for i in order]
        axes[0].plot(t, mk, ms=3, label=f"{e} {c}")
        axes[1].plot(d, mk, ms=3, label=f"{e} {c}")
    axes[2].plot([grid_rows[i]["score"] for i in order], "k.", ms=3, label="grid point")
    # the pick is the best-scoring point among those meeting the pick rule's conditions,
    # not always rank 0: its rank is marked
    rank = int(np.flatnonzero(order == best)[0])
    for ax in axes:
        ax.axvline(rank, color="tab:red", lw=0.8, ls="--")
    axes[2].plot([rank], [grid_rows[best]["score"]], "*", color="tab:red", ms=10,
                 label=f"the pick (point #{best}, rank {rank})")
    for ax in axes[:2]:
        ax.set_yscale("log")
        ax.axhline(1.0, color="k", lw=0.8)
    axes[0].axhspan(1 / TIME_FACTOR, TIME_FACTOR, color="g", alpha=0.15)
    axes[0].set_ylabel("time / study's")
    axes[1].set_ylabel(f"(deaths+{DEATH_OFFSET}) / study's")
    axes[2].set_ylabel("score (lower: nearer the study)")
    axes[2].set_xlabel("grid points ranked by score (rank 0: the lowest score)")
    from matplotlib.ticker import MaxNLocator

    axes[2].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[2].legend(fontsize=7)
    axes[0].legend(fontsize=7, ncol=4)
    axes[0].set_title(f"every grid point ({len(grid_rows)}): ours over the study's, per cell")
    fig.tight_layout()
    files.append(run.figure(fig, "grid.png", dpi=110))

    fig, axes = plt.subplots(2, len(envs), figsize=(11, 6), sharex=True)
    for j, env in enumerate(envs):
        for cond in ("collab", "independent", "summary"):
            r = runs[(env, cond)]
            w = max(len(r["curve_time"]) // 50, 1)
            axes[0, j].plot(_moving_average(r["curve_time"], w), label=cond)
            axes[1, j].plot(_moving_average(r["curve_deaths"], w), label=cond)
        axes[0, j].set_title(f"{env}: time per episode (moving avg)")
        axes[0, j].set_ylabel("time (s)")
        axes[1, j].set_ylabel("deaths / episode")
        axes[1, j].set_xlabel("episode")
        axes[0, j].axhline(runs[(env, "collab")]["bfs"], color="k", lw=0.8, ls=":",
                           label=f"BFS optimum (layout of trial "
                                 f"{runs[(env, 'collab')]['first_trial']})")
    axes[0, 0].legend()
    fig.tight_layout()
    files.append(run.figure(fig, "learning_curves.png", dpi=120))
    files.append(_layouts_figure(run, {e: runs[(e, "collab")] for e in envs}, envs,
                                 lambda e, bfs: f"{e}: BFS safe path ({bfs} s)", (11, 4),
                                 gridspec_kw={"width_ratios": [1, 2]}))
    return files


def _table2_report(run: ReportRun, trials, episodes, runs, rows, anova, robust, levene, figs,
                   points, grid, grid_rows, best, grid_trials, grid_wall, seed_rows,
                   seed_trials) -> list[str]:
    """``report.md``'s parts, in order: header and rules, the grid, Table 2 at the picked
    point, Table 3, the variants and the layout seeds, figures and files."""
    pick = points[best]
    tasks = {e: runs[(e, "collab")]["task"] for e in ENVS}
    return [*_intro_section(run, trials, episodes, runs, points, best, grid_trials, seed_rows,
                            seed_trials),
            *_grid_section(run, trials, episodes, grid, grid_rows, grid_trials, grid_wall),
            *_picked_section(runs, rows, grid_rows, best, pick, trials),
            *_table3_section(anova, robust, levene, rows, grid_rows, grid_trials, best),
            *_variants_section(runs, seed_rows, seed_trials, pick, tasks, figs)]


def _intro_section(run: ReportRun, trials, episodes, runs, points, best, grid_trials, seed_rows,
                   seed_trials) -> list[str]:
    """The header (provenance, learner, task) and the rules and conditions."""
    pick = points[best]
    tasks = {e: runs[(e, "collab")]["task"] for e in ENVS}
    q = QConfig(alpha=pick["alpha"], gamma=pick["gamma"])
    threats_note = ("threats placed once, layout seed 0, the same room in every trial"
                    if pick["threats"] == "layout" else
                    "threats placed afresh in every trial (trial k: layout seed k)")
    head = _study_header(
        run, "Multi-agent evacuation, study 1: Table 2 and Table 3",
        budget=f"{len(points)} grid points x 4 cells x {grid_trials} trials x {episodes} "
               f"episodes; the picked point {trials} trials x {episodes} episodes per cell; "
               f"{len(seed_rows)} layout seeds x 4 cells x {seed_trials} trials"
               f"{' (QUICK run: not the study budget)' if run.quick else ''}",
        seeds=f"trial k of every condition and grid point uses seed {_trial_seed(run.seed, 0)}"
              f" + k (common random numbers); the grid runs trials 0-{grid_trials - 1}, the "
              f"picked point trials {grid_trials}-{grid_trials + trials - 1}, none of which the "
              "pick was made on (out of sample)",
        q=q,
        task=f"EvacuationGrid layouts {_rooms(tasks.values())}; {_rules(tasks['simple'])}; "
             f"{threats_note}; collab = {CONDITION_AGENTS['collab']} agents on one shared "
             f"table (Algorithm 2), no collaboration = {CONDITION_AGENTS['independent']} agent "
             "alone (the study gives no rewards)")
    rules_md = f"""## Rules and conditions, and what they rest on

- **A death sends the agent back to its start and the episode goes on** (`rules=restart`,
  the env's default). Study 2 states it ("once the moving agent collides the red area,
  the agent will go back to the beginning point"); study 1 states no rule, but its
  Table 2 has {fmt(PAPER_TABLE2[('complex', 'independent')]['deaths_mean'])} deaths per
  episode in the complex room without collaboration, more than one, which a rule ending
  the episode at the first death cannot produce. The other reading (`rules=end`: a death
  ends the agent's episode, the earlier default) is one axis of the grid below.
- **No collaboration = one agent alone** ("A single Q-table was employed in the
  single-agent simulation"); **collaboration = two agents updating and acting on one
  table** (Algorithm 2: "agents would examine the environment jointly and renew the same
  Q-table"; "two agents both started at the origin point"). Time, deaths and reward are
  per agent and episode, averaged over the {episodes} episodes of a trial (and over the
  two agents with collaboration). Variants beside them: `summary` (each agent updates its
  own table, both act on the average: the study's prose "the final Q-table would be the
  average of the two individual Q-learning tables"), `summary_target` (the same,
  bootstrapping from the average) and `independent_pair` (two agents, a table each, no
  sharing: per-agent means as one agent's, SDs across trials shrink by about 1/sqrt 2).
- Exploration as stated: epsilon = {q.eps0} * {q.eps_decay}^episode (from
  {fmt(q.epsilon(0))} to {fmt(q.epsilon(episodes))} over {episodes} episodes); 8 moves."""
    return [head, rules_md]


def _grid_section(run: ReportRun, trials, episodes, grid, grid_rows, grid_trials,
                  grid_wall) -> list[str]:
    """The grid of unstated parameters: its values, best points, ranges, greedy exits, cost."""
    conds = CONDS
    g_md_vals = "; ".join(f"{k} in {{{', '.join(_num(v) if not isinstance(v, str) else v for v in vals)}}}"
                          for k, vals in (QUICK_TABLE2_GRID if run.quick else TABLE2_GRID).items())
    order = list(np.argsort([r["score"] for r in grid_rows], kind="stable"))
    top = []
    for i in order[:12]:
        r = grid_rows[i]
        top.append([i, r["rules"], r["alpha"], r["gamma"], r["exit_reward"], r["max_steps"],
                    r["threats"], r["score"]]
                   + [f"{fmt(r[f'{e}_{c}_time_mean'], 1)} / {fmt(r[f'{e}_{c}_deaths_mean'], 3)}"
                      for e, c in TABLE2_CELLS]
                   + [r["n_within"], "yes" if r["collab_better"] else "no",
                      "yes" if r["interaction"] else "no",
                      fmt(min(r[f"complex_{c}_greedy_exit_share"] for c in conds), 2)])
    top_md = md_table(["#", "rules", "alpha", "gamma", "exit", "cap", "threats", "score",
                       *[f"{e} {c} time / deaths" for e, c in TABLE2_CELLS], "cells within",
                       "collab better", "interaction", "complex greedy exits (min)"], top)
    paper_row = ["study", "", "", "", "", "", "", 0.0] + [
        f"{fmt(PAPER_TABLE2[k]['time_mean'], 1)} / {fmt(PAPER_TABLE2[k]['deaths_mean'], 3)}"
        for k in TABLE2_CELLS] + ["4", "yes", "yes", ""]
    top_md += "\n" + "| " + " | ".join(str(v) for v in paper_row) + " |"
    reach = []
    for e, c in TABLE2_CELLS:
        for k, nd in (("time_mean", 1), ("deaths_mean", 3)):
            vals = np.array([r[f"{e}_{c}_{k}"] for r in grid_rows])
            p = PAPER_TABLE2[(e, c)][k]
            reach.append([f"{e} {c}", k.split("_")[0], fmt(vals.min(), nd), fmt(vals.max(), nd),
                          fmt(p, nd), "yes" if vals.min() <= p <= vals.max() else "no"])
    reach_md = md_table(["cell", "measure", "grid min", "grid max", "study", "study inside"],
                        reach)
    n_pts = len(grid_rows)
    count = {k: sum(bool(r[k]) for r in grid_rows) for k in
             ("within", "collab_better", "interaction", "greedy_complex")}
    all_four = sum(all(r[k] for k in ("within", "collab_better", "interaction",
                                      "greedy_complex")) for r in grid_rows)
    by_rule = {rule: min(r["score"] for r in grid_rows if r["rules"] == rule)
               for rule in {r["rules"] for r in grid_rows}}
    grid_kernel = sum(c["kernel_s"] for g in grid for c in g.values())
    grid_md = f"""## The unstated parameters: the grid, fixed before the runs

The study gives no learning rate, discount, rewards, step cap or rule for deaths, and
says only that threats were "placed randomly". Before any run these values were fixed
in code (`TABLE2_GRID`): {g_md_vals}; every combination ({n_pts} points) runs the four
Table 2 cells with {grid_trials} trials of {episodes} episodes each. The **score** of a
point (`table2_score`, also fixed before the runs) is the mean over the four cells of
|ln(time / study's time)| + |ln((deaths + {DEATH_OFFSET}) / (study's deaths +
{DEATH_OFFSET}))|: 0 when every time and death count equals the study's, ln 1.5 =
{fmt(np.log(1.5), 2)} for one measure off by a factor 1.5. The report's Table 2 is the
point picked by the rule `TABLE2_PICK`, also fixed before the runs: the {TABLE2_PICK}
(the study's agents "learn the optimal evacuation path"; a table whose greedy path never
leaves the room has not learnt it, whatever its averages), rerun with the study's
{trials} trials; least score alone, the earlier rule, picked a point whose greedy paths
exit the complex room in no trial. The whole grid is `grid.csv` and figure `grid.png`;
the best 12 points by score:

Cells are "time / deaths" per agent and episode; "cells within": cells whose time is
within a factor {fmt(TIME_FACTOR, 1)} of the study's; "interaction": collaboration's
time advantage larger in the complex room than in the simple one."""
    grid_after = (
        f"Over the whole grid: {count['within']} of {n_pts} points have all four times within "
        f"a factor {fmt(TIME_FACTOR, 1)}; {count['collab_better']} have collaboration lower in "
        f"time and deaths in both rooms; {count['interaction']} show the interaction in time; "
        f"{count['greedy_complex']} have greedy paths exiting the complex room in >= "
        f"{fmt(GREEDY_TARGET, pct=True)} of trials in both conditions; {all_four} meet all "
        f"four. Best score by rule: "
        + ", ".join(f"`{k}` {fmt(v, 3)}" for k, v in sorted(by_rule.items()))
        + f". Range each cell reached across the grid, with the study's value:")
    crit = {"all four times within the factor": ("within",),
            "collaboration lower in time and deaths": ("collab_better",),
            "interaction in time": ("interaction",),
            f"complex greedy exits >= {fmt(GREEDY_TARGET, pct=True)}": ("greedy_complex",),
            "all but the times": ("collab_better", "interaction", "greedy_complex")}
    best_rows = []
    for name, keys in crit.items():
        ok = [i for i in order if all(grid_rows[i][k] for k in keys)]
        if not ok:
            best_rows.append([name, 0, "none", "", "", "", "", "", "", ""])
            continue
        r = grid_rows[ok[0]]
        best_rows.append([name, len(ok), ok[0], r["rules"], r["alpha"], r["gamma"],
                          r["exit_reward"], r["max_steps"], r["threats"], r["score"]]
                         + [fmt(r[f"ratio_{e}_{c}"], 2) for e, c in TABLE2_CELLS])
    for r in best_rows:
        r += [""] * (14 - len(r))
    best_md = md_table(["criterion", "points meeting it", "best of them (#)", "rules", "alpha",
                        "gamma", "exit", "cap", "threats", "score",
                        *[f"{e} {c} time / study's" for e, c in TABLE2_CELLS]], best_rows)
    # why greedy paths do or do not leave the complex room: by learning rate, discount, rule
    why = []
    for rule in sorted({r["rules"] for r in grid_rows}):
        for a in sorted({r["alpha"] for r in grid_rows}):
            for g in sorted({r["gamma"] for r in grid_rows}):
                sub = [r for r in grid_rows
                       if r["rules"] == rule and r["alpha"] == a and r["gamma"] == g]
                if not sub:
                    continue
                ex = [min(r[f"complex_{c}_greedy_exit_share"] for c in conds) for r in sub]
                why.append([rule, a, g, len(sub), sum(r["greedy_complex"] for r in sub),
                            float(np.mean(ex)), float(np.min(ex)), float(np.max(ex))])
    why_md = md_table(["rules", "alpha", "gamma", "points", "points meeting the target",
                       "complex greedy exits (min of conditions): mean", "lowest",
                       "highest"], why)
    never = [f"alpha {_num(r[1])}, gamma {_num(r[2])} (`{r[0]}`)" for r in why if r[4] == 0]
    always = [f"alpha {_num(r[1])}, gamma {_num(r[2])} (`{r[0]}`)" for r in why
              if r[4] == r[3]]
    why_note = " ".join([
        _settings_sentence(never, always),
        f"Each greedy path is read off the trial's final table, after {episodes} episodes."])
    cost = (f"Cost: the grid's kernels ran {fmt(grid_kernel, 1)} s "
            f"({fmt(grid_kernel / max(n_pts * 4 * grid_trials, 1), 3)} s per trial); the grid "
            f"took {fmt(grid_wall, 1)} s of wall time on this machine.")
    return [
        grid_md,
        top_md,
        grid_after,
        reach_md,
        "The best-scoring point among those that meet each of the study's findings:",
        best_md,
        ("Greedy paths out of the complex room, by learning rate, discount and rule (each "
         "row over the grid's exit rewards, step caps and threat placements; per point the "
         "lower of the two conditions' shares of trials whose greedy path exits):"),
        why_md,
        why_note,
        cost,
    ]


def _picked_section(runs, rows, grid_rows, best, pick, trials) -> list[str]:
    """Table 2 at the picked point beside the study's, and the study's findings there."""
    envs, conds = ENVS, CONDS
    n_pts = len(grid_rows)
    count = {"within": sum(bool(r["within"]) for r in grid_rows)}
    get = {(r["environment"], r["condition"]): r for r in rows}
    t2 = []
    for r in rows:
        p = PAPER_TABLE2[(r["environment"], r["condition"])]
        t2.append([r["environment"], r["condition"], r["time_mean"], r["time_sd"],
                   p["time_mean"], r["time_mean"] / p["time_mean"], r["deaths_mean"],
                   r["deaths_sd"], p["deaths_mean"], r["reward_mean"], r["reward_sd"],
                   p["reward_mean"], r["greedy_exit_share"], r["greedy_optimal_share"],
                   r["optimal_gap_mean"]])
    t2_md = md_table(["room", "condition", "time", "SD", "study time", "ours / study",
                      "deaths", "SD", "study deaths", "reward", "SD", "study reward",
                      "greedy exits", "greedy = BFS", "greedy - BFS (s)"], t2)
    chk = table2_checks({k: get[k] for k in TABLE2_CELLS})
    yes = lambda b: "**holds**" if b else "**does not hold**"  # noqa: E731
    missing = [f"{e} {c} ({fmt(chk[f'ratio_{e}_{c}'], 2)}x)" for e, c in TABLE2_CELLS
               if not 1 / TIME_FACTOR <= chk[f"ratio_{e}_{c}"] <= TIME_FACTOR]
    reachable = {f"{e} {c}": sum(1 / TIME_FACTOR <= r[f"ratio_{e}_{c}"] <= TIME_FACTOR
                                 for r in grid_rows) for e, c in TABLE2_CELLS}
    checks = [
        f"- Every time within a factor {fmt(TIME_FACTOR, 1)} of the study's: {yes(chk['within'])}"
        + (f" (misses: {', '.join(missing)}). Grid points whose time is within the factor, per "
           "cell: " + ", ".join(f"{k} {v}/{n_pts}" for k, v in reachable.items())
           + f"; all four at once: {count['within']}/{n_pts}." if missing else "."),
        f"- Collaboration lower than no collaboration in time and deaths in both rooms: "
        f"{yes(chk['collab_better'])} (time "
        + ", ".join(f"{_signed(-chk[f'gain_{e}'])} s {e}" for e in envs) + "; deaths "
        + ", ".join(f"{_signed(get[(e, 'collab')]['deaths_mean'] - get[(e, 'independent')]['deaths_mean'], 3)} {e}"
                    for e in envs) + ", collab minus no collaboration).",
        f"- Collaboration's time advantage larger in the complex room: {yes(chk['interaction'])} "
        f"({fmt(chk['gain_complex'], 2)} s against {fmt(chk['gain_simple'], 2)} s; the study: "
        f"{fmt(PAPER_TABLE2[('complex', 'independent')]['time_mean'] - PAPER_TABLE2[('complex', 'collab')]['time_mean'], 1)}"
        f" s against {fmt(PAPER_TABLE2[('simple', 'independent')]['time_mean'] - PAPER_TABLE2[('simple', 'collab')]['time_mean'], 1)} s).",
        f"- Greedy paths reach the exit of the complex room in >= {fmt(GREEDY_TARGET, pct=True)} "
        f"of trials in both conditions: {yes(chk['greedy_complex'])} ("
        + ", ".join(f"{c} {fmt(get[('complex', c)]['greedy_exit_share'], pct=True)}" for c in conds)
        + ").",
    ]
    return [
        f"""## Table 2 at the picked point, beside the study's

Picked point (#{best}, the {TABLE2_PICK}{'' if grid_rows[best]['greedy_complex'] else
' (no point meets it: the least score overall)'}; score {fmt(grid_rows[best]['score'], 3)}):
rules `{pick['rules']}`,
alpha = {pick['alpha']}, gamma = {pick['gamma']}, exit reward {_num(pick['exit_reward'])},
step cap {pick['max_steps']}, threats per {pick['threats']}; {trials} trials per cell.
"greedy exits" / "greedy = BFS": share of trials whose final greedy path (agent 0,
epsilon = 0) reaches the exit / does so in the BFS shortest safe time (the trial's own
layout: {fmt(runs[('simple', 'collab')]['bfs_mean'], 1)} s simple,
{fmt(runs[('complex', 'collab')]['bfs_mean'], 1)} s complex on average); "greedy - BFS":
mean extra seconds of greedy paths that exit.""",
        t2_md,
        "The study's findings at the picked point:",
        "\n".join(checks),
    ]


def _table3_section(anova, robust, levene, rows, grid_rows, grid_trials, best) -> list[str]:
    """Table 3 (two-way ANOVA) beside the study's and the SS its Table 2 implies; Levene."""
    n_pts = len(grid_rows)
    derived = paper_table3_from_table2()
    t3 = []
    for dv, tab in anova.items():
        for src, r in tab.iterrows():
            p = PAPER_TABLE3.get((dv, src))
            t3.append([dv, src, r.sum_sq, int(r.df), r.mean_sq, r.F, fmt_p(r.p),
                       fmt_p(robust[dv].loc[src, "p"]) if src != "Residual" else "n/a",
                       "yes" if src != "Residual" and r.p < PAPER_TABLE3_P else
                       ("no" if src != "Residual" else "n/a"),
                       p[0] if p else float("nan"), derived.get((dv, src), float("nan")),
                       p[2] if p else float("nan")])
    t3_md = md_table(["DV", "source", "SS (III)", "df", "MS", "F", "p", "p (HC3)",
                      f"p < {fmt(PAPER_TABLE3_P)} (study: all)", "study SS",
                      "SS from study's Table 2", "study F"], t3)
    swapped = [dv for dv in ("time", "deaths", "reward")
               if abs(PAPER_TABLE3[(dv, "condition")][0] - derived[(dv, "environment:condition")])
               < abs(PAPER_TABLE3[(dv, "condition")][0] - derived[(dv, "condition")])]
    swap_note = (
        "The study's Table 3 follows from its Table 2 (balanced 2 x 2, N = "
        f"{PAPER_TRIALS}): the column \"SS from study's Table 2\" recomputes it from the cell "
        "means. " + (f"For {', '.join(swapped)} the study's condition and interaction rows are "
                     "swapped: its condition SS is the interaction SS its Table 2 implies and "
                     "the other way round. " if swapped else "Every row agrees. ")
        + "Its deaths SS are a little off because Table 2 rounds the means.")
    not_sig = [f"{dv} {src}" for dv, tab in anova.items() for src, r in tab.iterrows()
               if src != "Residual" and not r.p < PAPER_TABLE3_P]
    inter_p = {dv: anova[dv].loc["environment:condition", "p"] for dv in anova}
    sig_note = ("Every effect has p < " + fmt(PAPER_TABLE3_P) + ", the study's pattern."
                if not not_sig else
                f"Not p < {fmt(PAPER_TABLE3_P)}: {', '.join(not_sig)} (the study: every effect)."
                " Interaction p: " + ", ".join(f"{dv} {fmt_p(p)}" for dv, p in inter_p.items())
                + f". Across the grid ({grid_trials} trials per cell) the interaction has p < "
                f"{fmt(PAPER_TABLE3_P)} at " + ", ".join(
                    f"{sum(r[f'p_{dv}_interaction'] < PAPER_TABLE3_P for r in grid_rows)} "
                    f"of {n_pts} points for {dv}" for dv in ("time", "deaths", "reward"))
                + f", and at {sum(all(r[f'p_{dv}_interaction'] < PAPER_TABLE3_P for dv in ('time', 'deaths', 'reward')) for r in grid_rows)}"
                " points for all three (column `p_*_interaction` of `grid.csv`).")
    inter_md = _interaction_from_grid(grid_rows, grid_trials, best) if not_sig else ""
    lev_md = md_table(["DV", "Levene W", "p"],
                      [[dv, w, fmt_p(p)] for dv, (w, p) in levene.items()])
    lev_sig = [dv for dv, (_, p) in levene.items() if p < SIGNIFICANCE]
    lev_note = ((f"Levene's test is significant (p < {fmt(SIGNIFICANCE, 2)}) for "
                 f"{', '.join(lev_sig)}" if lev_sig else
                 f"Levene's test is significant (p < {fmt(SIGNIFICANCE, 2)}) for none of the "
                 "three")
                + "; the study found it significant for all three "
                "and assumed unequal variances. The HC3 column repeats each test with "
                "heteroscedasticity-robust (HC3) covariance, which does not assume equal "
                "variances.")
    return [
        "## Table 3: two-way ANOVA (environment x condition, Type III SS) on the per-trial values",
        t3_md,
        swap_note + " " + sig_note,
        *([inter_md] if inter_md else []),
        f"Levene's test of equal variances (mean-centred, as SPSS) over the {len(rows)} cells:",
        lev_md,
        lev_note,
    ]


def _variants_section(runs, seed_rows, seed_trials, pick, tasks, figs) -> list[str]:
    """The variants and the layout seeds at the picked point; rewards, figures, files."""
    var = []
    for (env, cond), r in runs.items():
        s = _summary(r)
        var.append([env, cond, r["sharing"], CONDITION_AGENTS[cond], s["time_mean"],
                    s["time_sd"], s["deaths_mean"], s["deaths_sd"], s["reward_mean"],
                    s["first_out_mean"], s["greedy_exit_share"], s["greedy_optimal_share"]])
    var_md = md_table(["room", "condition", "sharing", "agents", "time", "SD", "deaths", "SD",
                       "reward", "first agent out (s)", "greedy exits", "greedy = BFS"], var)
    seeds = []
    for r in seed_rows:
        seeds.append([r["layout_seed"], fmt(r["bfs_simple"], 1), fmt(r["bfs_complex"], 1),
                      r["score"]] + [f"{fmt(r[f'{e}_{c}_time_mean'], 1)} / "
                                     f"{fmt(r[f'{e}_{c}_deaths_mean'], 3)}"
                                     for e, c in TABLE2_CELLS]
                     + [r["n_within"], "yes" if r["collab_better"] else "no",
                        "yes" if r["interaction"] else "no"])
    seeds_md = md_table(["layout seed", "BFS simple (s)", "BFS complex (s)", "score",
                         *[f"{e} {c} time / deaths" for e, c in TABLE2_CELLS],
                         "cells within", "collab better", "interaction"], seeds)
    spread = {k: (min(r[f"{k}_time_mean"] for r in seed_rows),
                  max(r[f"{k}_time_mean"] for r in seed_rows))
              for k in (f"{e}_{c}" for e, c in TABLE2_CELLS)}
    seeds_note = ("Time range over the layout seeds: " + "; ".join(
        f"{k.replace('_', ' ')} {fmt(a, 1)}-{fmt(b, 1)} s" for k, (a, b) in spread.items())
        + (". With threats placed per trial the seeds are blocks of layouts "
           "(seed s: layouts 1000 s + k)." if pick["threats"] == "trial" else "."))
    return [
        "## Variants at the picked point",
        var_md,
        (f"## Sensitivity to the layout seed\n\nThe picked point with {seed_trials} trials per "
         "cell in other layouts (threats placed by other seeds):"),
        seeds_md,
        seeds_note,
        ("- **Rewards** are not comparable: the study does not give its reward values; ours "
         f"are {_rewards(tasks['simple'].config)}."),
        "## Figures",
        "\n\n".join(f"![{f[:-4].replace('_', ' ')}]({f})" for f in figs),
        (f"Files: `results.csv` (Table 2), `grid.csv` (every grid point), `layout_seeds.csv`, "
         "`results_variants.csv`, `anova.csv` (Table 3), `per_trial.csv` (the ANOVA's input), "
         f"figures {', '.join(f'`{f}`' for f in figs)}. Kernel time of the picked point's "
         f"{len(runs)} conditions: {fmt(sum(r['kernel_s'] for r in runs.values()), 1)} s."),
    ]
