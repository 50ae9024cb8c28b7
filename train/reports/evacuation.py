"""Evacuation study (seed 001) reproduction reports.

``mjrescue reproduce evacuation-table-2 | evacuation-study-2 | evacuation-airports``.
Each writes ``report.md``, ``results.csv`` and figures into the output folder, with
the study's values beside ours, the budget, seeds, wall time and machine. Trials are
independent compiled Q-learning runs (:func:`mjrescue.agents.evacuation.tabular.train`): the
kernels make a whole condition take seconds. Every trial of every report (a Q-learning
trial; in ``evacuation-physical`` the PPO training and each controller's evaluation)
goes through the trial cache of :mod:`mjrescue.train.sweep` in ``DIR/.trials`` until
the report is written, so a rerun after an interruption runs only the missing trials.

Definitions used everywhere (also written into each report):

- **time**: seconds of walking, one cell per second: the moves an agent makes in
  an episode until it exits, dies (study 1 rules) or is truncated; averaged over all
  episodes of a trial and over the agents, as the study's "average result through
  5000 episodes";
- **deaths**: deaths per agent and episode (study 2: collisions, each sending the
  agent back to its start);
- **reward**: undiscounted return per agent and episode;
- a trial's **greedy path**: agent 0 following its acting table with epsilon = 0
  after the last episode; compared with the BFS shortest safe path.

Conditions: ``collab`` = both agents update and act on ONE shared table (the
study's Algorithm 2); ``independent`` = one table per agent, no sharing (each agent
is the study's single agent); variants: ``summary`` (each agent updates its own
table, both act on the average, the study's prose), ``summary_target`` (as summary,
bootstrapping from the average too).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from mjrescue.agents.evacuation.oracle import shortest_length, shortest_safe_path
from mjrescue.agents.evacuation.tabular import QConfig, TabularQ, greedy_rollout, train
from mjrescue.envs.evacuation.grid import (
    EvacuationGridConfig,
    EvacuationGridEnv,
    draw_grid,
    make_task,
)
from mjrescue.models.evacuation.layouts import AIRPORTS

from ..registry import Preset, register_evaluator, register_preset, register_report
from ..runio import atomic_write_text, machine_description, save_figure, save_image

# ------------------------------------------------------------------ the study's numbers
#: Table 2 of the study (N = 50 trials per cell).
PAPER_TABLE2 = {
    ("simple", "collab"): dict(time_mean=24.099, time_sd=0.180, deaths_mean=0.009,
                               deaths_sd=0.001, reward_mean=-36.280, reward_sd=0.043),
    ("simple", "independent"): dict(time_mean=30.116, time_sd=0.444, deaths_mean=0.140,
                                    deaths_sd=0.006, reward_mean=-44.273, reward_sd=1.496),
    ("complex", "collab"): dict(time_mean=137.415, time_sd=7.063, deaths_mean=0.102,
                                deaths_sd=0.007, reward_mean=-82.820, reward_sd=0.048),
    ("complex", "independent"): dict(time_mean=616.215, time_sd=22.348, deaths_mean=2.466,
                                     deaths_sd=0.099, reward_mean=-364.295, reward_sd=18.834),
}
#: Table 3 of the study: (Type III SS, df, F) per DV and source.
PAPER_TABLE3 = {
    ("time", "environment"): (6114755.287, 1, 44506.830),
    ("time", "condition"): (2938105.373, 1, 21385.280),
    ("time", "environment:condition"): (2794053.190, 1, 20336.783),
    ("deaths", "environment"): (73.136, 1, 29626.705),
    ("deaths", "condition"): (77.785, 1, 31510.208),
    ("deaths", "environment:condition"): (62.278, 1, 25228.536),
    ("reward", "environment"): (1679604.422, 1, 18821.675),
    ("reward", "condition"): (934902.948, 1, 10476.538),
    ("reward", "environment:condition"): (1047398.477, 1, 11737.165),
}
CONDITION_SHARING = {"collab": "shared", "independent": "independent",
                     "summary": "summary", "summary_target": "summary_target"}
TABLE2_COLUMNS = ("environment", "condition", "trials", "episodes", "time_mean", "time_sd",
                  "deaths_mean", "deaths_sd", "reward_mean", "reward_sd",
                  "greedy_optimal_share", "optimal_gap_mean")
#: Learner settings of study 1: the study states epsilon only; alpha = 0.01 and
#: gamma = 0.9 are the values of the Q-learning maze tutorial whose vocabulary the
#: study uses ("Q-reality", "Q-estimate").
TABLE2_Q = QConfig(alpha=0.01, gamma=0.9)
#: Study 2 and the airports: paths of 30-40 moves past a moving threat need a longer
#: horizon; gamma = 0.9 gives the exit a weight of 0.9^38 = 0.02 and nothing is learnt.
STUDY2_Q = QConfig(alpha=0.1, gamma=0.99)


# ------------------------------------------------------------------ statistics
def two_way_anova(df, dv: str, a: str = "environment", b: str = "condition"):
    """Two-way between-subjects ANOVA with Type III sums of squares (statsmodels).

    Sum-to-zero contrasts, so the Type III tests are the textbook (SPSS) ones. Returns
    a DataFrame indexed ``a``, ``b``, ``a:b``, ``Residual`` with ``sum_sq``, ``df``,
    ``mean_sq``, ``F``, ``p``.
    """
    import statsmodels.api as sm
    from statsmodels.formula.api import ols

    model = ols(f"{dv} ~ C({a}, Sum) * C({b}, Sum)", data=df).fit()
    table = sm.stats.anova_lm(model, typ=3)
    rename = {f"C({a}, Sum)": a, f"C({b}, Sum)": b, f"C({a}, Sum):C({b}, Sum)": f"{a}:{b}"}
    table = table.rename(index=rename).drop(index="Intercept")
    table = table.rename(columns={"PR(>F)": "p"})
    table["mean_sq"] = table["sum_sq"] / table["df"]
    return table[["sum_sq", "df", "mean_sq", "F", "p"]]


def levene_test(df, dv: str, by: tuple[str, ...] = ("environment", "condition")):
    """Levene's test of equal variances over the cells of ``by`` (mean-centred, as SPSS)."""
    from scipy import stats

    groups = [g[dv].to_numpy() for _, g in df.groupby(list(by))]
    res = stats.levene(*groups, center="mean")
    return float(res.statistic), float(res.pvalue)


# ------------------------------------------------------------------ running trials
def _trial_seed(seed: int, k: int) -> int:
    # Trial k of every condition uses the same seed (common random numbers).
    return 1000 * seed + k


def condition_trial(params: dict, seed: int) -> dict:
    """One trial of a layout x condition: a sweep trial (:mod:`mjrescue.train.sweep`)."""
    task = make_task(EvacuationGridConfig(layout=params["layout"], **params["task_kwargs"]))
    episodes = params["episodes"]
    res = train(task, episodes, sharing=CONDITION_SHARING[params["condition"]],
                config=QConfig(**params["q"]), seed=seed)
    ro = greedy_rollout(task, res.learner, agent=0, seed=seed)
    bfs = shortest_length(task.grid)
    row = dict(
        trial=params["trial"], seed=seed,
        time=float(res.time_s.mean()), deaths=float(res.deaths.mean()),
        reward=float(res.reward.mean()),
        final_reward=float(res.reward[-max(episodes // 10, 1):].mean()),
        final_exit=float(res.exited[-max(episodes // 10, 1):].mean()),
        first_out=float(res.time_s.min(axis=1).mean()),
        greedy_exited=bool(ro.exited), greedy_steps=int(ro.steps),
        greedy_optimal=bool(ro.exited and ro.steps == bfs),
    )
    return dict(row=row, kernel_s=float(res.wall_s), path=np.asarray(ro.path).tolist(),
                curve_time=res.time_s.mean(axis=1).tolist(),
                curve_reward=res.reward.mean(axis=1).tolist(),
                curve_deaths=res.deaths.mean(axis=1).tolist(),
                visits=np.asarray(res.visits).tolist())


def run_conditions(specs: dict, trials: int, episodes: int, seed: int, backend: str = "local",
                   address: str | None = None, cache_dir: Path | None = None,
                   workers: int | None = None) -> dict:
    """All trials of several conditions as one sweep on ``backend`` (local pool or Ray).

    ``specs``: name -> ``(layout, condition, qcfg, task_kwargs)``; returns name ->
    the per-condition dict of :func:`run_condition`. Trial ``k`` of every condition
    keeps seed ``1000 * seed + k`` (common random numbers), whatever the backend.
    """
    from ..sweep import Trial, run_trials

    trial_list, owner = [], []
    for name, (layout, condition, qcfg, task_kwargs) in specs.items():
        for k in range(trials):
            params = dict(layout=layout, condition=condition, episodes=episodes, trial=k,
                          q=asdict(qcfg), task_kwargs=dict(task_kwargs))
            key = (f"{layout}/{condition}/alpha={qcfg.alpha}/gamma={qcfg.gamma}/"
                   f"{sorted(task_kwargs.items())}/trial={k}")
            trial_list.append(Trial(key, params, _trial_seed(seed, k)))
            owner.append(name)
    results = run_trials(condition_trial, trial_list, backend=backend, address=address,
                         workers=workers, cache_dir=cache_dir, desc="trials")
    out = {}
    for name, (layout, condition, qcfg, task_kwargs) in specs.items():
        task = make_task(EvacuationGridConfig(layout=layout, **task_kwargs))
        mine = [r for r, o in zip(results, owner) if o == name]
        curve_time = np.zeros(episodes)
        curve_reward = np.zeros(episodes)
        curve_deaths = np.zeros(episodes)
        visits = np.zeros(task.blocked.shape, dtype=np.int64)
        for r in mine:
            curve_time += np.asarray(r["curve_time"])
            curve_reward += np.asarray(r["curve_reward"])
            curve_deaths += np.asarray(r["curve_deaths"])
            visits += np.asarray(r["visits"], dtype=np.int64)
        out[name] = dict(
            layout=layout, condition=condition, sharing=CONDITION_SHARING[condition], task=task,
            bfs=shortest_length(task.grid), rows=[r["row"] for r in mine],
            curve_time=curve_time / trials, curve_reward=curve_reward / trials,
            curve_deaths=curve_deaths / trials, visits=visits,
            kernel_s=sum(r["kernel_s"] for r in mine),
            greedy_paths=[np.asarray(r["path"], dtype=np.int64) for r in mine],
            trials=trials, episodes=episodes)
    return out


def run_condition(layout: str, condition: str, trials: int, episodes: int, seed: int,
                  qcfg: QConfig, **task_kwargs) -> dict:
    """``trials`` independent runs of one layout x condition, in this process."""
    return run_conditions({0: (layout, condition, qcfg, task_kwargs)}, trials, episodes, seed,
                          workers=0)[0]


def _summary(cond: dict) -> dict:
    import pandas as pd

    df = pd.DataFrame(cond["rows"])
    ok = df[df.greedy_exited]
    return dict(
        trials=cond["trials"], episodes=cond["episodes"],
        time_mean=df.time.mean(), time_sd=df.time.std(ddof=1),
        deaths_mean=df.deaths.mean(), deaths_sd=df.deaths.std(ddof=1),
        reward_mean=df.reward.mean(), reward_sd=df.reward.std(ddof=1),
        final_reward_mean=df.final_reward.mean(), final_reward_sd=df.final_reward.std(ddof=1),
        final_exit_share=df.final_exit.mean(), first_out_mean=df.first_out.mean(),
        greedy_exit_share=df.greedy_exited.mean(),
        greedy_optimal_share=df.greedy_optimal.mean(),
        greedy_steps_mean=ok.greedy_steps.mean() if len(ok) else float("nan"),
        optimal_gap_mean=(ok.greedy_steps - cond["bfs"]).mean() if len(ok) else float("nan"),
        bfs_length=cond["bfs"],
    )


# ------------------------------------------------------------------ output helpers
def _fmt(v, nd=3) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, float) or isinstance(v, np.floating):
        if math.isnan(v):
            return "n/a"
        if abs(v) >= 1e5:
            return f"{v:.4g}"
        return f"{v:.{nd}f}"
    return str(v)


def md_table(header: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        out.append("| " + " | ".join(_fmt(v) for v in r) + " |")
    return "\n".join(out)


def _write_csv(path: Path, columns, rows: list[dict]) -> None:
    import pandas as pd

    df = pd.DataFrame(rows)[list(columns)]
    atomic_write_text(path, df.to_csv(index=False, float_format="%.6g"))


def _moving_average(x: np.ndarray, w: int) -> np.ndarray:
    w = max(1, min(w, len(x)))
    c = np.cumsum(np.insert(np.asarray(x, float), 0, 0.0))
    return (c[w:] - c[:-w]) / w


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _load() -> str:
    import os

    try:
        return ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def _header(title: str, command: str, budget: str, seeds: str, wall: float, q: QConfig,
            task_note: str) -> str:
    return f"""# {title}

- command: `{command}`
- budget: {budget}
- seeds: {seeds}
- wall time: {wall:.1f} s (whole report, including figures)
- machine: {machine_description()}; load average at the end {_load()} (the 2 cores are
  shared with other jobs, so wall times are upper bounds)
- learner: Q-learning, {', '.join(f'{k}={v}' for k, v in asdict(q).items())};
  epsilon = eps0 * eps_decay^episode = 0.5 * 0.9999^episode
- task: {task_note}
- **time** = seconds of walking, one cell per second: the moves an agent makes in an
  episode until it exits, dies or the episode is truncated, averaged over the
  episodes of a trial and over the agents (as the study's Table 2: "the average
  result through 5000 episodes"); SDs are across trials.
"""


def _layout_picture(task, paths, path_rgb=(255, 220, 120)) -> np.ndarray:
    trail = np.concatenate(paths) if paths else None
    n = len(task.starts)
    return draw_grid(task, task.starts, np.ones(n, bool), task.mv_path[:, 0].copy()
                     if len(task.mv_geom) else np.zeros((0, 2), np.int64), 16, trail)


# ------------------------------------------------------------------ report: Table 2
@register_report("evacuation-table-2",
                 "seed 001 study 1: simple/complex room x collab/independent, Table 2 + "
                 "Table 3 (two-way ANOVA Type III, Levene)")
def run_table2(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
               address: str | None = None, **_ignored) -> dict:
    import pandas as pd

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    trials, episodes = (5, 500) if quick else (50, 5000)
    envs = ("simple", "complex")
    main_conds = ("collab", "independent")
    variant_conds = ("summary", "summary_target")
    # sensitivity: a faster learner (alpha 0.1, gamma 0.99), main conditions only
    sens_q = STUDY2_Q
    # every trial of the report is one sweep (local process pool or Ray, --backend);
    # finished trials wait in DIR/.trials until the report is written, so a rerun
    # after an interruption does not redo them
    specs = {("main", env, cond): (env, cond, TABLE2_Q, {})
             for env in envs for cond in main_conds + variant_conds}
    specs.update({("sens", env, cond): (env, cond, sens_q, {})
                  for env in envs for cond in main_conds})
    cache = out_dir / ".trials"
    done = run_conditions(specs, trials, episodes, seed, backend=backend, address=address,
                          cache_dir=cache)
    runs = {(env, cond): done[("main", env, cond)]
            for env in envs for cond in main_conds + variant_conds}
    sens = {(env, cond): done[("sens", env, cond)] for env in envs for cond in main_conds}

    rows = []
    for env in envs:
        for cond in main_conds:
            s = _summary(runs[(env, cond)])
            rows.append(dict(environment=env, condition=cond, **s))
    _write_csv(out_dir / "results.csv", TABLE2_COLUMNS, rows)
    var_rows = []
    for (env, cond), r in list(runs.items()) + list(sens.items()):
        q = sens_q if (env, cond) in sens and r is sens[(env, cond)] else TABLE2_Q
        s = _summary(r)
        var_rows.append(dict(environment=env, condition=cond, sharing=r["sharing"],
                             alpha=q.alpha, gamma=q.gamma, **s))
    var_cols = ("environment", "condition", "sharing", "alpha", "gamma", "trials", "episodes",
                "time_mean", "time_sd", "deaths_mean", "deaths_sd", "reward_mean",
                "reward_sd", "first_out_mean", "final_exit_share", "greedy_exit_share",
                "greedy_optimal_share", "optimal_gap_mean", "bfs_length")
    _write_csv(out_dir / "results_variants.csv", var_cols, var_rows)

    # Table 3 on the per-trial values (N = trials per cell)
    per_trial = pd.DataFrame([
        dict(environment=env, condition=cond, **{k: r[k] for k in ("time", "deaths", "reward")})
        for env in envs for cond in main_conds for r in runs[(env, cond)]["rows"]
    ])
    atomic_write_text(out_dir / "per_trial.csv", per_trial.to_csv(index=False))
    anova = {dv: two_way_anova(per_trial, dv) for dv in ("time", "deaths", "reward")}
    levene = {dv: levene_test(per_trial, dv) for dv in ("time", "deaths", "reward")}
    anova_rows = []
    for dv, tab in anova.items():
        for src, r in tab.iterrows():
            anova_rows.append(dict(dv=dv, source=src, sum_sq=r.sum_sq, df=r.df,
                                   mean_sq=r.mean_sq, F=r.F, p=r.p))
    _write_csv(out_dir / "anova.csv", ("dv", "source", "sum_sq", "df", "mean_sq", "F", "p"),
               anova_rows)

    figs = _table2_figures(out_dir, runs, rows, envs, main_conds)
    wall = time.perf_counter() - t0
    _table2_report(out_dir, quick, seed, trials, episodes, runs, sens, rows, anova, levene,
                   figs, wall)
    metrics = {"wall_time_s": round(wall, 3), "trials": trials, "episodes": episodes}
    for r in rows:
        for k in ("time_mean", "deaths_mean", "reward_mean", "greedy_optimal_share",
                  "optimal_gap_mean"):
            metrics[f"{r['environment']}_{r['condition']}_{k}"] = float(r[k])
    for dv, tab in anova.items():
        for src, r in tab.iterrows():
            if src != "Residual":
                metrics[f"anova_{dv}_{src.replace(':', '_x_')}_p"] = float(r.p)
        metrics[f"levene_{dv}_p"] = levene[dv][1]
    metrics["kernel_s_total"] = round(sum(r["kernel_s"] for r in runs.values()), 3)
    import shutil

    shutil.rmtree(cache, ignore_errors=True)
    return metrics


def _table2_figures(out_dir, runs, rows, envs, conds) -> list[str]:
    plt = _plt()
    files = []
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for ax, (key, label) in zip(axes, (("time", "time (s)"), ("deaths", "deaths / episode"),
                                       ("reward", "reward / episode"))):
        for cond, colour in zip(conds, ("tab:blue", "tab:orange")):
            m = [next(r for r in rows if r["environment"] == e and r["condition"] == cond)
                 for e in envs]
            ax.errorbar(range(len(envs)), [x[f"{key}_mean"] for x in m],
                        yerr=[x[f"{key}_sd"] for x in m], marker="o", capsize=4,
                        label=cond, color=colour)
        ax.set_xticks(range(len(envs)), envs)
        ax.set_title(f"interaction: {label}")
        ax.set_ylabel(label)
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, out_dir / "interaction.png", dpi=120)
    plt.close(fig)
    files.append("interaction.png")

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
                           label="BFS optimum")
    axes[0, 0].legend()
    fig.tight_layout()
    save_figure(fig, out_dir / "learning_curves.png", dpi=120)
    plt.close(fig)
    files.append("learning_curves.png")

    fig, axes = plt.subplots(1, len(envs), figsize=(11, 4),
                             gridspec_kw={"width_ratios": [1, 2]})
    for ax, env in zip(axes, envs):
        r = runs[(env, "collab")]
        task = r["task"]
        ax.imshow(_layout_picture(task, [np.array(shortest_safe_path(task.grid))]))
        ax.set_title(f"{env}: BFS safe path ({r['bfs']} s)")
        ax.axis("off")
    fig.tight_layout()
    save_figure(fig, out_dir / "layouts.png", dpi=120)
    plt.close(fig)
    files.append("layouts.png")
    return files


def _table2_report(out_dir, quick, seed, trials, episodes, runs, sens, rows, anova, levene,
                   figs, wall) -> None:
    cmd = f"mjrescue reproduce evacuation-table-2{' --quick' if quick else ''} --seed {seed}"
    head = _header(
        "Evacuation study 1 (seed 001): Table 2 and Table 3", cmd,
        f"{trials} trials x {episodes} episodes per room x condition, 2 agents per trial"
        f"{' (QUICK run: not the study budget)' if quick else ''}",
        f"trial k of every condition uses seed {1000 * seed} + k", wall, TABLE2_Q,
        "EvacuationGrid layouts `simple` (10 x 10 m, one 2 x 3 threat + 1-cell danger ring) "
        "and `complex` (20 x 10 m, three threats), layout seed 0; start lower left, exit "
        "upper right; 8 moves; entering danger = death, ends the agent's episode; rewards "
        "-1 per move, -100 death, +100 exit (the study gives none); max 1000 moves")
    t2 = []
    for r in rows:
        p = PAPER_TABLE2[(r["environment"], r["condition"])]
        t2.append([r["environment"], r["condition"], r["time_mean"], r["time_sd"],
                   p["time_mean"], r["deaths_mean"], r["deaths_sd"], p["deaths_mean"],
                   r["reward_mean"], r["reward_sd"], p["reward_mean"],
                   r["greedy_optimal_share"], r["optimal_gap_mean"]])
    t2_md = md_table(["room", "condition", "time", "SD", "paper time", "deaths", "SD",
                      "paper deaths", "reward", "SD", "paper reward", "greedy = BFS",
                      "greedy - BFS (s)"], t2)
    t3 = []
    for dv, tab in anova.items():
        for src, r in tab.iterrows():
            p = PAPER_TABLE3.get((dv, src))
            t3.append([dv, src, r.sum_sq, int(r.df), r.mean_sq, r.F, r.p,
                       p[0] if p else float("nan"), p[2] if p else float("nan")])
    t3_md = md_table(["DV", "source", "SS (III)", "df", "MS", "F", "p", "paper SS",
                      "paper F"], t3)
    lev_md = md_table(["DV", "Levene W", "p"], [[dv, w, p] for dv, (w, p) in levene.items()])
    var = []
    for (env, cond), r in list(runs.items()) + [((e, c), v) for (e, c), v in sens.items()]:
        s = _summary(r)
        q = STUDY2_Q if r is sens.get((env, cond)) else TABLE2_Q
        var.append([env, cond, r["sharing"], q.alpha, q.gamma, s["time_mean"], s["deaths_mean"],
                    s["reward_mean"], s["first_out_mean"], s["greedy_exit_share"],
                    s["greedy_optimal_share"], s["optimal_gap_mean"]])
    var_md = md_table(["room", "condition", "sharing", "alpha", "gamma", "time", "deaths",
                       "reward", "first agent out (s)", "greedy exits", "greedy = BFS",
                       "greedy - BFS"], var)
    get = {(r["environment"], r["condition"]): r for r in rows}
    d_time = {e: get[(e, "independent")]["time_mean"] - get[(e, "collab")]["time_mean"]
              for e in ("simple", "complex")}
    d_death = {e: get[(e, "independent")]["deaths_mean"] - get[(e, "collab")]["deaths_mean"]
               for e in ("simple", "complex")}
    eps_end = 0.5 * 0.9999**episodes
    sens_s = {k: _summary(v) for k, v in sens.items()}
    nonsig = [f"{dv} {src}" for dv, tab in anova.items() for src, r in tab.iterrows()
              if src != "Residual" and not r.p < 0.05]
    sig_note = ("every effect is significant at .05 (the study: all p < .001)" if not nonsig
                else "not significant at .05: " + ", ".join(nonsig)
                + " (the study: every effect p < .001)")
    lev_sig = [dv for dv, (_, p) in levene.items() if p < 0.05]
    lev_note = (f"Levene's test is significant for {', '.join(lev_sig)}, so variances are "
                "unequal there, as the study found for all three"
                if lev_sig else "Levene's test finds no unequal variances (the study did)")
    main_kernel = sum(runs[(e, c)]["kernel_s"] for e in ("simple", "complex")
                      for c in ("collab", "independent"))
    simple_close = all(
        abs(get[("simple", c)]["time_mean"] - PAPER_TABLE2[("simple", c)]["time_mean"])
        < 0.1 * PAPER_TABLE2[("simple", c)]["time_mean"] for c in ("collab", "independent"))
    bfs = {e: runs[(e, "collab")]["bfs"] for e in ("simple", "complex")}
    text = f"""{head}
## Table 2: ours beside the study's

Conditions: `collab` = both agents update and act on one shared Q-table (the study's
Algorithm 2); `independent` = one table per agent, no sharing (each agent is the
study's single agent; two of them run side by side and do not interact, so per-agent
averages compare with the study's single agent). "greedy = BFS": share of trials whose
final greedy path (agent 0, epsilon = 0) reaches the exit in the BFS shortest safe
time ({bfs['simple']} s simple, {bfs['complex']} s complex); "greedy - BFS": mean
extra seconds of those greedy paths that reach the exit (n/a: none did).

{t2_md}

## Table 3: two-way ANOVA (environment x condition, Type III SS) on the per-trial values

{t3_md}

Levene's test of equal variances (mean-centred, as SPSS) over the four cells:

{lev_md}

## Variants and sensitivity

`summary` = each agent updates its own table and both act on their average (the
study's prose: "Each agent would update its own Q table, and the final Q-table would
be the average"); `summary_target` = the same, bootstrapping from the average too.
Rows with alpha = {STUDY2_Q.alpha}, gamma = {STUDY2_Q.gamma} repeat the main
conditions with a faster learner. "first agent out": mean over episodes of the
shorter of the two agents' times.

{var_md}

## What agrees with the study and what does not

- Collaboration through one shared table changes the mean time by
  {-d_time['simple']:+.2f} s in the simple room and {-d_time['complex']:+.2f} s in the
  complex room, and deaths per episode by {-d_death['simple']:+.3f} and
  {-d_death['complex']:+.3f} (negative = collaboration lower). Table 3: {sig_note}.
  {lev_note}.
- Times in the simple room are {"within 10 % of" if simple_close else "NOT within 10 % of"}
  the study's (24.1 s collab, 30.1 s without): ours
  {get[('simple', 'collab')]['time_mean']:.2f} s and
  {get[('simple', 'independent')]['time_mean']:.2f} s.
- **Deaths do not match.** The stated schedule epsilon = 0.5 * 0.9999^episode stays
  between 0.5 and {eps_end:.3f} over {episodes} episodes, so at least
  {100 * eps_end:.0f} % of moves are random; the shortest safe path runs along the
  danger ring, and a random move next to it is a death with probability 3/8 or more.
  With death ending the episode this gives
  {get[('simple', 'collab')]['deaths_mean']:.2f}-{get[('simple', 'independent')]['deaths_mean']:.2f}
  deaths per episode in the simple room and
  {get[('complex', 'collab')]['deaths_mean']:.2f}-{get[('complex', 'independent')]['deaths_mean']:.2f}
  in the complex room, against the study's 0.009-0.14 and 0.10-2.47. The study's
  complex-room figures (2.466 deaths per episode, 616 s)
  exceed one death per episode, which its own rule (a death ends the episode) cannot
  produce; they suggest deaths that did not end episodes. We keep the rule the study
  states.
- **Complex room.** With alpha = {TABLE2_Q.alpha} and deaths ending most episodes,
  the value of the exit has not propagated back to the start after {episodes}
  episodes: the greedy paths stop short of the exit (see "greedy exits" in the
  variants), and the mean times stay far below the study's 137 s / 616 s because
  episodes end early in deaths rather than in long walks. With the faster learner
  (alpha = 0.1, gamma = 0.99) the complex room's greedy paths are BFS-optimal in
  {100 * sens_s[('complex', 'collab')]['greedy_optimal_share']:.0f} % (collab) and
  {100 * sens_s[('complex', 'independent')]['greedy_optimal_share']:.0f} % (independent) of
  trials, and collaboration's time advantage is
  {sens_s[('simple', 'independent')]['time_mean'] - sens_s[('simple', 'collab')]['time_mean']:.2f} s
  (simple) and
  {sens_s[('complex', 'independent')]['time_mean'] - sens_s[('complex', 'collab')]['time_mean']:.2f} s
  (complex): learning is then quick in both conditions and the averages over
  {episodes} episodes are dominated by exploration, not by what was learnt.
- **Rewards** are not comparable: the study does not give its reward values; ours
  are -1 per move, -100 per death, +100 at the exit.
- The summary-table reading of collaboration (act on the average, update your own)
  does not lower time or deaths here: each table still learns only from its own
  agent's moves. Only pooling the updates into one table (Algorithm 2) doubles the
  experience behind each decision.
- The study's Table 3 sums of squares (10^6 for time) are much larger than ours
  because its cell means differ by hundreds of seconds; with N = {trials} per cell
  small absolute differences are still highly significant because the per-trial SDs
  are small, as in the study.

## Figures

![interaction](interaction.png)

![learning curves](learning_curves.png)

![layouts](layouts.png)

Files: `results.csv` (Table 2), `results_variants.csv`, `anova.csv` (Table 3),
`per_trial.csv` (the ANOVA's input), figures {', '.join(f'`{f}`' for f in figs)}.
Kernel time of the four Table 2 conditions ({4 * trials} trials x {episodes} episodes):
{main_kernel:.1f} s; of all {len(runs) + len(sens)} conditions:
{sum(r['kernel_s'] for r in runs.values()) + sum(r['kernel_s'] for r in sens.values()):.1f} s.
"""
    atomic_write_text(out_dir / "report.md", text)


# ------------------------------------------------------------------ report: study 2
def _python_ms_per_episode(layout: str, episodes: int, seed: int,
                           q: QConfig) -> tuple[float, float]:
    """Per-episode and per-move time of the plain-Python loop (Gym env + TabularQ)."""
    env = EvacuationGridEnv(layout=layout)
    lr = TabularQ(env.task.n_states, 8, 1, "independent", q)
    rng = np.random.default_rng(seed)
    moves = 0
    t0 = time.perf_counter()
    for ep in range(episodes):
        s, _ = env.reset(seed=seed + ep)
        eps = q.epsilon(ep)
        while True:
            a = lr.act(0, int(s), eps, rng)
            s2, r, term, trunc, _ = env.step(a)
            lr.update(0, int(s), a, r, int(s2), term)
            moves += 1
            s = s2
            if term or trunc:
                break
    dt = time.perf_counter() - t0
    return 1000 * dt / episodes, 1e6 * dt / max(moves, 1)


@register_report("evacuation-study-2",
                 "seed 001 study 2: obstacle on a 9x9 square path, collab vs separate, "
                 "compute time per episode, visit heat maps")
def run_study2(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
               **_ignored) -> dict:
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    trials, episodes = (3, 2000) if quick else (20, 25000)
    conds = ("collab", "independent", "summary")
    # one sweep, trials cached in DIR/.trials until the report is written (a rerun after
    # an interruption runs only the missing ones); in this process on the local backend,
    # as the kernel time per episode is one of the results
    cache = out_dir / ".trials"
    runs = run_conditions({c: ("study2", c, STUDY2_Q, {}) for c in conds}, trials, episodes,
                          seed, backend=backend, address=_ignored.get("address"),
                          cache_dir=cache, workers=0 if backend == "local" else None)
    py_ms, py_us_move = _python_ms_per_episode("study2", 50 if quick else 500, seed, STUDY2_Q)
    rows = []
    for c in conds:
        r = runs[c]
        s = _summary(r)
        moves = sum(row["time"] for row in r["rows"]) * episodes * len(r["task"].starts)
        rows.append(dict(condition=c, sharing=r["sharing"], **s,
                         collisions_mean=s["deaths_mean"], collisions_sd=s["deaths_sd"],
                         kernel_ms_per_episode=1000 * r["kernel_s"] / (trials * episodes),
                         kernel_us_per_move=1e6 * r["kernel_s"] / max(moves, 1),
                         python_ms_per_episode=py_ms, python_us_per_move=py_us_move))
    cols = ("condition", "sharing", "trials", "episodes", "time_mean", "time_sd",
            "collisions_mean", "collisions_sd", "reward_mean", "reward_sd",
            "final_reward_mean", "final_reward_sd", "greedy_exit_share", "greedy_steps_mean",
            "bfs_length", "kernel_ms_per_episode", "kernel_us_per_move",
            "python_ms_per_episode", "python_us_per_move")
    _write_csv(out_dir / "results.csv", cols, rows)

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    w = max(episodes // 50, 1)
    for c in conds:
        ax.plot(_moving_average(runs[c]["curve_reward"], w), label=c)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"reward per episode (moving average, {w})")
    ax.set_title("study 2: moving obstacle, reward")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, out_dir / "reward_curves.png", dpi=120)
    plt.close(fig)
    fig, axes = plt.subplots(2, len(conds), figsize=(4 * len(conds), 7))
    for j, c in enumerate(conds):
        v = runs[c]["visits"]
        for i, (data, lab) in enumerate(((v, "visits"), (np.log1p(v), "log(visits + 1)"))):
            im = axes[i, j].imshow(data, origin="lower", cmap="viridis")
            axes[i, j].set_title(f"{c}: {lab}")
            fig.colorbar(im, ax=axes[i, j], fraction=0.046)
    fig.tight_layout()
    save_figure(fig, out_dir / "heatmaps.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(4, 4))
    task = runs["collab"]["task"]
    ax.imshow(_layout_picture(task, [runs["collab"]["greedy_paths"][0]]))
    ax.set_title("study-2 room, greedy path (collab)")
    ax.axis("off")
    fig.tight_layout()
    save_figure(fig, out_dir / "layout.png", dpi=120)
    plt.close(fig)

    wall = time.perf_counter() - t0
    cmd = f"mjrescue reproduce evacuation-study-2{' --quick' if quick else ''} --seed {seed}"
    head = _header(
        "Evacuation study 2 (seed 001): moving obstacle", cmd,
        f"{trials} trials x {episodes} episodes per condition, 2 agents"
        f"{' (QUICK run)' if quick else ''}",
        f"trial k uses seed {1000 * seed} + k", wall, STUDY2_Q,
        "layout `study2`: 10 x 10 m, a 1-cell obstacle circling the 9 x 9-cell square "
        "(cells 1..9), one cell per step; start (0, 0), target (5, 5) inside the square; "
        "a collision sends the agent back to the start; state = (offset to the target, "
        "offset to the obstacle within 2 cells or 'far'); rewards -1 / -100 / +100")
    table = md_table(
        ["condition", "time (s)", "SD", "collisions", "reward", "last 10 % reward",
         "greedy exits", "greedy steps", "BFS", "kernel ms/episode", "Python ms/episode"],
        [[r["condition"], r["time_mean"], r["time_sd"], r["collisions_mean"], r["reward_mean"],
          r["final_reward_mean"], r["greedy_exit_share"], r["greedy_steps_mean"],
          r["bfs_length"], r["kernel_ms_per_episode"], r["python_ms_per_episode"]]
         for r in rows])
    text = f"""{head}
Conditions: `collab` = one shared table (Algorithm 2), `independent` = separate tables
("separate"), `summary` = own tables, act on the average.

{table}

**Compute time.** The study reports about 5-7.5 ms per episode in its Python. Our
compiled kernel needs {rows[0]['kernel_ms_per_episode']:.4f} ms per episode (two agents,
{rows[0]['kernel_us_per_move']:.3f} us per agent-move); the plain-Python loop through the
Gymnasium env and `TabularQ` needs {py_ms:.2f} ms per episode (one agent,
{py_us_move:.1f} us per move, first {50 if quick else 500} episodes, i.e. with the most
exploration). Episode lengths differ between implementations, so per-move times are the
fairer comparison.

**Differences from the study.** The study shows the room and reward curves but no
numbers for study 2, so there is nothing to set beside ours except the timing. Its
state is "the distance between the agent and the target and the distance between the
agent and the moving obstacle"; plain distances alias many cells, so we use the signed
offsets (documented in `mjrescue.envs.evacuation.grid`). The target sits inside the
obstacle's square so that every path crosses its track; the study's figure does not
fix where the target is. Collisions are rare once the path is learnt: the path crosses
the track in one cell, which the obstacle visits once every 32 steps.

![reward curves](reward_curves.png)

![visit heat maps](heatmaps.png)

![layout](layout.png)
"""
    atomic_write_text(out_dir / "report.md", text)
    import shutil

    shutil.rmtree(cache, ignore_errors=True)
    metrics = {"wall_time_s": round(wall, 3), "trials": trials, "episodes": episodes,
               "python_ms_per_episode": py_ms, "python_us_per_move": py_us_move}
    for r in rows:
        for k in ("time_mean", "collisions_mean", "reward_mean", "final_reward_mean",
                  "greedy_exit_share", "kernel_ms_per_episode"):
            metrics[f"{r['condition']}_{k}"] = float(r[k])
    return metrics


# ------------------------------------------------------------------ report: airports
@register_report("evacuation-airports",
                 "seed 001 study 2: three airport terminals with a random moving threat, "
                 "collab vs independent reward curves")
def run_airports(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                 **_ignored) -> dict:
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    trials, episodes = (2, 1500) if quick else (8, 25000)
    max_steps = 2000
    conds = ("collab", "independent", "summary")
    specs = {(a, c): (a, c, STUDY2_Q, {"max_steps": max_steps}) for a in AIRPORTS for c in conds}
    cache = out_dir / ".trials"
    runs = run_conditions(specs, trials, episodes, seed, backend=backend,
                          address=_ignored.get("address"), cache_dir=cache)
    early = max(episodes // 10, 1)
    rows = []
    for (a, c), r in runs.items():
        s = _summary(r)
        rows.append(dict(layout=a, condition=c, sharing=r["sharing"], **s,
                         early_reward_mean=float(np.mean(r["curve_reward"][:early]))))
    # learning curves as 100-episode block means (mean over trials)
    block = max(episodes // 250, 1)
    curve_rows = []
    for (a, c), r in runs.items():
        n = len(r["curve_reward"]) // block
        for b in range(n):
            sl = slice(b * block, (b + 1) * block)
            curve_rows.append(dict(layout=a, condition=c, episode_start=b * block,
                                   episodes=block, reward=float(np.mean(r["curve_reward"][sl])),
                                   time=float(np.mean(r["curve_time"][sl])),
                                   deaths=float(np.mean(r["curve_deaths"][sl]))))
    _write_csv(out_dir / "curves.csv", ("layout", "condition", "episode_start", "episodes",
                                        "reward", "time", "deaths"), curve_rows)
    cols = ("layout", "condition", "sharing", "trials", "episodes", "reward_mean", "reward_sd",
            "early_reward_mean", "final_reward_mean", "final_reward_sd", "time_mean", "time_sd",
            "deaths_mean", "deaths_sd", "final_exit_share", "greedy_exit_share",
            "greedy_steps_mean", "bfs_length")
    _write_csv(out_dir / "results.csv", cols, rows)

    plt = _plt()
    w = max(episodes // 50, 1)
    fig, axes = plt.subplots(1, len(AIRPORTS), figsize=(5 * len(AIRPORTS), 3.8), sharey=True)
    for ax, a in zip(axes, AIRPORTS):
        for c in conds:
            ax.plot(_moving_average(runs[(a, c)]["curve_reward"], w), label=c)
        ax.set_title(a)
        ax.set_xlabel("episode")
    axes[0].set_ylabel(f"reward per episode (moving average, {w})")
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, out_dir / "reward_curves.png", dpi=120)
    plt.close(fig)
    n_early = max(episodes // 10, 2)
    w_early = max(n_early // 40, 1)
    fig, axes = plt.subplots(1, len(AIRPORTS), figsize=(5 * len(AIRPORTS), 3.8), sharey=True)
    for ax, a in zip(axes, AIRPORTS):
        for c in conds:
            ax.plot(_moving_average(runs[(a, c)]["curve_reward"][:n_early], w_early), label=c)
        ax.set_title(f"{a}: first {n_early} episodes")
        ax.set_xlabel("episode")
    axes[0].set_ylabel(f"reward per episode (moving average, {w_early})")
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, out_dir / "reward_curves_early.png", dpi=120)
    plt.close(fig)
    fig, axes = plt.subplots(1, len(AIRPORTS), figsize=(5 * len(AIRPORTS), 3.6))
    for ax, a in zip(axes, AIRPORTS):
        task = runs[(a, "collab")]["task"]
        ax.imshow(_layout_picture(task, [np.array(shortest_safe_path(task.grid))]))
        ax.set_title(f"{a} (BFS {runs[(a, 'collab')]['bfs']} s)")
        ax.axis("off")
    fig.tight_layout()
    save_figure(fig, out_dir / "layouts.png", dpi=120)
    plt.close(fig)
    fig, axes = plt.subplots(2, len(AIRPORTS), figsize=(5 * len(AIRPORTS), 6.5))
    for j, a in enumerate(AIRPORTS):
        for i, c in enumerate(("collab", "independent")):
            axes[i, j].imshow(np.log1p(runs[(a, c)]["visits"]), origin="lower", cmap="viridis")
            axes[i, j].set_title(f"{a} {c}: log(visits + 1)")
            axes[i, j].axis("off")
    fig.tight_layout()
    save_figure(fig, out_dir / "heatmaps.png", dpi=120)
    plt.close(fig)

    wall = time.perf_counter() - t0
    cmd = f"mjrescue reproduce evacuation-airports{' --quick' if quick else ''} --seed {seed}"
    head = _header(
        "Evacuation study 2 (seed 001): three airport terminals", cmd,
        f"{trials} trials x {episodes} episodes per terminal x condition, 2 agents, at most "
        f"{max_steps} moves per episode{' (QUICK run)' if quick else ''}",
        f"trial k uses seed {1000 * seed} + k", wall, STUDY2_Q,
        "layouts `airport_pier`, `airport_linear`, `airport_satellite` (32 x 20 m: check-in, "
        "security lanes, concourses, gate lounges, 1 m walls); start lower left, exit upper "
        "right; one 1-cell threat with a 1-cell danger ring starting at a random valid cell "
        "each episode and moving to a random neighbouring cell each step; entering its "
        "danger area is a death (study-1 rules, 'the reward scheme was same as in study 1'); "
        "state = (offset to the exit, offset to the threat within 2 cells or 'far')")
    table = md_table(
        ["terminal", "condition", "reward", "SD", "first 10 % reward", "last 10 % reward", "SD",
         "time (s)", "deaths", "exit share (last 10 %)", "greedy exits", "greedy steps", "BFS"],
        [[r["layout"], r["condition"], r["reward_mean"], r["reward_sd"], r["early_reward_mean"],
          r["final_reward_mean"], r["final_reward_sd"], r["time_mean"], r["deaths_mean"],
          r["final_exit_share"], r["greedy_exit_share"], r["greedy_steps_mean"],
          r["bfs_length"]] for r in rows])
    get = {(r["layout"], r["condition"]): r for r in rows}
    lines = []
    for a in AIRPORTS:
        co, ind, sm = get[(a, "collab")], get[(a, "independent")], get[(a, "summary")]
        lines.append(
            f"- `{a}`: collab minus independent reward = "
            f"{co['reward_mean'] - ind['reward_mean']:+.2f}"
            f" over all episodes (SDs {co['reward_sd']:.2f} / {ind['reward_sd']:.2f}), "
            f"{co['early_reward_mean'] - ind['early_reward_mean']:+.2f} over the first 10 %, "
            f"{co['final_reward_mean'] - ind['final_reward_mean']:+.2f} over the last 10 %; "
            f"summary minus independent over the last 10 %: "
            f"{sm['final_reward_mean'] - ind['final_reward_mean']:+.2f}.")
    early_gain = all(get[(a, "collab")]["early_reward_mean"] > get[(a, "independent")]
                     ["early_reward_mean"] for a in AIRPORTS)
    late_gain = all(get[(a, "collab")]["final_reward_mean"] > get[(a, "independent")]
                    ["final_reward_mean"] for a in AIRPORTS)
    late_loss = all(get[(a, "collab")]["final_reward_mean"] < get[(a, "independent")]
                    ["final_reward_mean"] for a in AIRPORTS)
    summary_worse = all(get[(a, "summary")]["final_reward_mean"] < get[(a, "independent")]
                        ["final_reward_mean"] for a in AIRPORTS)
    verdict = (
        ("Collaboration through one shared table earns more reward early in every terminal "
         "(it learns from twice the moves)" if early_gain else
         "Collaboration does not earn more reward early in every terminal")
        + ("; the advantage persists to the end." if late_gain else
           "; by the last 10 % of episodes both conditions have learnt the terminal and the "
           "difference is small and " + ("negative in every terminal" if late_loss else
                                          "of mixed sign across terminals")
           + ", so the overall advantage comes from faster learning, not from a better "
           "final policy.")
        + (" Acting on the average of two separately updated tables (`summary`) gets worse "
           "as epsilon decays: each table bootstraps on its own greedy values while the "
           "agents follow the average's greedy actions, and the averaged greedy policy "
           "starts to loop: its episodes grow longer while epsilon falls (see `curves.csv`)."
           if summary_worse else ""))
    text = f"""{head}
Conditions: `collab` = one shared table (Algorithm 2), `independent` = separate tables,
`summary` = own tables, act on the average. Greedy rollouts meet a random threat too,
so "greedy exits" is the share of trials whose epsilon = 0 rollout (one episode) got out.

{table}

{chr(10).join(lines)}

{verdict}

**Against the study.** The study plots average reward curves for its three airport
maps and reports that collaboration earns more reward; it gives no numbers and its
maps are pictures, so our terminals are our own drawings in the same spirit (exit at
the upper right, a threat starting at a random place and moving randomly each step).
Rewards are ours (-1 per move, -100 death, +100 exit). The learner uses alpha = 0.1,
gamma = 0.99: with the study-1 setting gamma = 0.9 the exit 30-40 moves away is
discounted to about 2 % and agents learn to wander until truncation.

![reward curves](reward_curves.png)

![reward curves, early episodes](reward_curves_early.png)

![layouts](layouts.png)

![heat maps](heatmaps.png)

Files: `results.csv`, `curves.csv` (learning curves as {block}-episode block means over
trials), figures.
"""
    atomic_write_text(out_dir / "report.md", text)
    import shutil

    shutil.rmtree(cache, ignore_errors=True)  # kept until the report is written
    metrics = {"wall_time_s": round(wall, 3), "trials": trials, "episodes": episodes}
    for r in rows:
        for k in ("reward_mean", "final_reward_mean", "deaths_mean", "final_exit_share",
                  "greedy_exit_share"):
            metrics[f"{r['layout']}_{r['condition']}_{k}"] = float(r[k])
    return metrics


# ------------------------------------------------------------------ physical layer
def _evac_ppo_kwargs() -> dict:
    # SB3's defaults (lr 3e-4, 10 epochs, clip 0.2) learnt to evacuate by 30k agent-steps
    # and then oscillated between evacuating and dying (evaluations 1.0, 0.1, 0.0, 0.9 of
    # robots out at 30k-120k). Smaller, fewer updates and a death penalty of -20 still
    # ended at 0.5 at 150k (1.0 at 30k-120k): the policy learnt to cut past danger
    # corners; the env's near-danger cost (k_near) removes that incentive.
    return dict(n_steps=256, batch_size=512, n_epochs=4, learning_rate=1e-4, gamma=0.99,
                gae_lambda=0.95, clip_range=0.1, ent_coef=0.0,
                policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64])))


#: PPO with parameter sharing (one policy, one VecEnv slot per robot) in the physical
#: simple room; 4 env copies x 2 robots = 8 slots, 2048 agent-steps per rollout;
#: death penalty -20 (the env default is -10).
EVAC_PPO_TIMESTEPS = 150_000
register_preset(Preset(
    name="evacuation-ppo",
    description="seed 001 physical simple room: PPO, parameter sharing, 2 robots",
    env_id="pz:evacuation_v0",
    env_kwargs={"layout": "simple", "k_death": -20.0},
    algo="ppo",
    algo_kwargs={"ppo": _evac_ppo_kwargs()},
    timesteps=EVAC_PPO_TIMESTEPS,
    n_copies=4,
    tags=("evacuation", "seed-001"),
))


@register_evaluator("evacuation_v0")
def evaluate_evacuation(env_kwargs: dict, policy, episodes: int, seed: int) -> dict:
    """Episodes of ``policy`` (``reset(env)`` + ``__call__(obs)``) in ``evacuation_v0``.

    Returns the means over episodes of the group metrics of
    :meth:`~mjrescue.envs.evacuation.physical.EvacuationParallelEnv.episode_summary`, plus
    ``all_evacuated_share`` (episodes in which every robot got out) and
    ``evacuation_time_s`` averaged over those episodes.
    """
    from mjrescue.envs.evacuation.physical import EvacuationParallelEnv

    env = EvacuationParallelEnv(**env_kwargs)
    rows = []
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=int(seed) + k)
            policy.reset(env)
            ret = 0.0
            while env.agents:
                obs, rew, term, trunc, info = env.step(policy({a: obs[a] for a in env.agents}))
                ret += float(sum(rew.values()))
            s = env.episode_summary()
            s["mean_return"] = ret / env.n
            rows.append(s)
    finally:
        env.close()
    out = {}
    for key in rows[0]:
        vals = np.array([r[key] for r in rows], dtype=float)
        out[key] = float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")
    out["all_evacuated_share"] = float(np.mean([r["evacuated_fraction"] == 1.0 for r in rows]))
    out["episodes"] = episodes
    return out


class _QWaypoints:
    """Adapter: a fresh :class:`QTableWaypointPolicy` for every episode."""

    def __init__(self, task, learner, safe_corners: bool):
        self.task, self.learner, self.safe = task, learner, safe_corners
        self._pol = None

    def reset(self, env) -> None:
        from mjrescue.agents.evacuation.controllers import QTableWaypointPolicy

        self._pol = QTableWaypointPolicy(env, self.task, self.learner, safe_corners=self.safe)

    def __call__(self, obs):
        return self._pol(obs)


def _sha1(path: Path) -> str | None:
    import hashlib

    try:
        return hashlib.sha1(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def physical_ppo_trial(params: dict, seed: int) -> dict:
    """Sweep trial of ``evacuation-physical``: PPO (preset ``evacuation-ppo``) trained from
    scratch into ``params["run_dir"]``; keeps the final model, metrics and TensorBoard log."""
    import shutil

    from .. import trainer

    run_dir = Path(params["run_dir"])
    shutil.rmtree(run_dir, ignore_errors=True)
    cfg = trainer.resolve_config("evacuation-ppo", run_dir, timesteps=params["timesteps"],
                                 seed=seed, eval_episodes=params["eval_episodes"],
                                 progress=False)
    t = time.perf_counter()
    trainer.train(cfg)
    wall = time.perf_counter() - t
    shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
    return {"ppo_wall_s": wall, "model_sha1": _sha1(run_dir / "model.zip")}


def physical_eval_trial(params: dict, seed: int) -> dict:
    """Sweep trial of ``evacuation-physical``: ``params["episodes"]`` episodes of one
    controller in one layout (:func:`evaluate_evacuation`, seeds ``seed``, ``seed + 1``..).

    ``controller``: ``ppo`` (the model in ``run_dir``), ``q-table`` (a grid Q-table learnt
    with ``q``, ``q_episodes``, ``q_seed``; ``safe`` corners or not) or a controller name.
    """
    from ..factory import ControllerPolicy, load_policy

    ctl = params["controller"]
    if ctl == "ppo":
        policy = load_policy(params["run_dir"])
    elif ctl == "q-table":
        task = make_task(EvacuationGridConfig(layout=params["layout"]))
        res = train(task, params["q_episodes"], sharing="shared", config=QConfig(**params["q"]),
                    seed=params["q_seed"])
        policy = _QWaypoints(task, res.learner, params["safe"])
    else:
        policy = ControllerPolicy(ctl)
    return evaluate_evacuation(params["env_kwargs"], policy, params["episodes"], seed)


@register_report("evacuation-physical",
                 "seed 001 in MuJoCo: PPO (parameter sharing) and Q-table waypoints in the "
                 "physical simple room; evacuated fraction, evacuation time, deaths")
def run_physical(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                 **_ignored) -> dict:
    import shutil

    from .. import trainer
    from ..factory import load_policy
    from ..sweep import Trial, cache_path, load_cached, run_trials

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    timesteps = 6_000 if quick else EVAC_PPO_TIMESTEPS
    episodes = 5 if quick else 50
    layouts = ("simple",) if quick else ("simple", "complex")
    eval_episodes = 3 if quick else 5
    cfg = trainer.resolve_config("evacuation-ppo", out_dir / "ppo", timesteps=timesteps,
                                 seed=seed, eval_episodes=eval_episodes, progress=False)
    # every step is a sweep trial cached in DIR/.trials until the report is written, so a
    # rerun after an interruption redoes only what did not finish. 1. PPO with parameter
    # sharing, through the project trainer, into DIR/ppo (a fresh run: a report reproduces
    # from scratch; a cached PPO trial counts only while its model.zip is still there)
    cache = out_dir / ".trials"
    ppo_trial = Trial("ppo", dict(run_dir=str(out_dir / "ppo"), timesteps=timesteps,
                                  eval_episodes=eval_episodes), seed)
    hit = load_cached(cache_path(cache, physical_ppo_trial, ppo_trial))
    if hit is not None and _sha1(out_dir / "ppo" / "model.zip") != hit.get("model_sha1"):
        cache_path(cache, physical_ppo_trial, ppo_trial).unlink()
    ppo_wall = run_trials(physical_ppo_trial, [ppo_trial], workers=0, cache_dir=cache,
                          progress=False)[0]["ppo_wall_s"]
    # 2. evaluations, one trial per layout x controller (in this process, as before);
    # grid Q-tables (shared table, 5000 episodes) drive the robots cell to cell
    eval_seed = 100_000 + seed
    qcfg = STUDY2_Q
    q_eps = 500 if quick else 5000
    base_kw = dict(cfg.env_kwargs)
    trials, names = [], []
    for layout in layouts:
        kw = {**base_kw, "layout": layout}
        common = dict(layout=layout, env_kwargs=kw, episodes=episodes)
        if layout == "simple":
            trials.append(Trial(f"{layout}/ppo", dict(common, controller="ppo",
                                                     run_dir=str(out_dir / "ppo")), eval_seed))
            names.append(f"ppo ({timesteps} agent-steps)")
        for safe in (True, False):
            trials.append(Trial(f"{layout}/q-table/safe={safe}", dict(
                common, controller="q-table", safe=safe, q_episodes=q_eps, q=asdict(qcfg),
                q_seed=seed), eval_seed))
            names.append(f"q-table waypoints ({q_eps} grid episodes"
                         f"{', safe corners' if safe else ''})")
        for ctl in ("evac_guide", "random"):
            trials.append(Trial(f"{layout}/{ctl}", dict(common, controller=ctl), eval_seed))
            names.append(ctl)
    done = run_trials(physical_eval_trial, trials, workers=0, cache_dir=cache,
                      desc="evaluations")
    skip = {"key", "seed", "env_kwargs", "run_dir", "safe", "q_episodes", "q", "q_seed",
            "controller", "wall_s"}
    rows = [dict(layout=r["layout"], controller=name,
                 **{k: v for k, v in r.items() if k not in skip and k != "layout"})
            for r, name in zip(done, names)]
    policy = load_policy(out_dir / "ppo")
    cols = ("layout", "controller", "episodes", "evacuated_fraction", "all_evacuated_share",
            "evacuation_time_s", "deaths", "time_in_danger_s", "episode_time_s", "mean_return")
    _write_csv(out_dir / "results.csv", cols, rows)

    # a frame of the scene with the PPO robots mid-way, through the MuJoCo renderer
    from mjrescue.envs.evacuation.physical import EvacuationParallelEnv

    plt = _plt()
    env = EvacuationParallelEnv(layout="simple", render_mode="rgb_array")
    obs, _ = env.reset(seed=eval_seed)
    policy.reset(env)
    for _ in range(60):
        if not env.agents:
            break
        obs, *_ = env.step(policy(obs))
    frame = env.render()
    env.close()
    save_image(out_dir / "scene_ppo.png", frame)
    import csv as _csv

    curve = list(_csv.DictReader(open(out_dir / "ppo" / "metrics.csv")))
    fig, ax = plt.subplots(figsize=(6, 3.5))
    key = "evacuated" if curve and "evacuated" in curve[0] else None
    if key:
        ax.plot([float(r["timesteps"]) for r in curve], [float(r[key]) for r in curve], "o-")
        ax.set_ylabel("evacuated share of robots (eval)")
    ax.set_xlabel("agent-steps")
    ax.set_title("PPO, physical simple room")
    fig.tight_layout()
    save_figure(fig, out_dir / "ppo_learning.png", dpi=120)
    plt.close(fig)

    wall = time.perf_counter() - t0
    ppo_row = rows[0]
    history = ", ".join(f"{int(float(r['timesteps']))}: {float(r[key]):.1f}" for r in curve) \
        if key else "n/a"
    dips = [r for r in curve if key and float(r[key]) < 0.9]
    cmd = f"mjrescue reproduce evacuation-physical{' --quick' if quick else ''} --seed {seed}"
    hp = ", ".join(f"{k}={v}" for k, v in cfg.algo_kwargs.items())
    table = md_table(
        ["layout", "controller", "robots out", "episodes all out", "evacuation time (s)",
         "deaths / episode", "time in danger (s)", "return / robot"],
        [[r["layout"], r["controller"], r["evacuated_fraction"], r["all_evacuated_share"],
          r["evacuation_time_s"], r["deaths"], r["time_in_danger_s"], r["mean_return"]]
         for r in rows])
    text = f"""# Evacuation in physics (seed 001 layouts in MuJoCo)

- command: `{cmd}`
- budget: PPO {timesteps} agent-steps (preset `evacuation-ppo`: 4 env copies x 2 robots,
  parameter sharing); evaluation {episodes} episodes per controller, seeds
  {eval_seed}..{eval_seed + episodes - 1}{' (QUICK run)' if quick else ''}
- PPO: {hp}; env {cfg.env_kwargs}; PPO wall time {ppo_wall:.1f} s
- wall time: {wall:.1f} s (whole report)
- machine: {machine_description()}; load average at the end {_load()}
- task: `evacuation_v0` (`mjrescue/Evacuation-v0`): the grid layouts compiled to MJCF, two
  point-mass robots (radius 0.15 m, up to 1 m/s per axis, dt 0.1 s), 8 range rays,
  static threats with their one-cell danger ring as zones: a robot whose centre enters one
  dies (study-1 rule); exit = the upper-right cell; at most 40 s. Metrics per episode:
  `evacuated_fraction` (robots out), `evacuation_time_s` (last robot out; mean over the
  episodes in which all got out), `deaths`, `time_in_danger_s`.

{table}

"robots out" is the mean share of robots that reached the exit; "episodes all out" the share
of episodes in which both did. PPO in the simple room evacuates
{100 * ppo_row['all_evacuated_share']:.0f} % of episodes completely
({'meets' if ppo_row['all_evacuated_share'] >= 0.9 else 'does NOT meet'} the 90 % target) with
{ppo_row['deaths']:.2f} deaths per episode.
During training the trainer's periodic evaluations ({cfg.eval_episodes} greedy episodes each)
gave these shares of robots out (agent-steps: share): {history}.
{"Learning is not monotone: " + str(len(dips)) + " of these evaluations fell below 0.9, "
 "so a shorter or longer budget can land on a worse policy; the table above is the final "
 "model." if dips else "Every periodic evaluation had at least 0.9 of the robots out."}

The Q-table rows take a table learnt on the grid layer (shared table, alpha {qcfg.alpha},
gamma {qcfg.gamma}) and let it choose each robot's next cell; a proportional controller
steers the robot to that cell's centre. On the grid a diagonal move may pass the corner of a
danger cell; a robot of finite size tracking that diagonal clips the danger area, which is
why the plain waypoint follower dies where the grid policy does not. "safe corners" replaces
such a diagonal by the safe orthogonal step first. `evac_guide` follows the env's guidance
vector (the BFS path with danger treated as walls); `random` is uniform random commands.

The study has no physical layer; there is nothing to set beside these numbers.

![PPO robots mid-way, MuJoCo render](scene_ppo.png)

![PPO learning](ppo_learning.png)
"""
    atomic_write_text(out_dir / "report.md", text)
    shutil.rmtree(cache, ignore_errors=True)
    metrics = {"wall_time_s": round(wall, 3), "ppo_wall_s": round(ppo_wall, 3),
               "ppo_timesteps": timesteps}
    for r in rows:
        tag = f"{r['layout']}_{r['controller'].split(' (')[0].replace(' ', '_').replace('-', '_')}"
        if "safe corners" in r["controller"]:
            tag += "_safe"
        for k in ("evacuated_fraction", "all_evacuated_share", "evacuation_time_s", "deaths",
                  "time_in_danger_s"):
            metrics[f"{tag}_{k}"] = float(r[k])
    return metrics
