"""Multi-agent evacuation study (MARL evacuation under emergency) reproduction reports.

``mjrescue reproduce evacuation-table-2 | evacuation-study-2 | evacuation-airports |
evacuation-physical``. Each writes ``report.md``, ``results.csv`` and figures into the
output folder, with the study's values beside ours, headed by the run's provenance
(:class:`~mjrescue.train.reports.toolkit.ReportRun`: command, budget, seeds, wall time,
machine, load, git commit). Trials are independent compiled Q-learning runs
(:func:`mjrescue.agents.evacuation.tabular.train`): the kernels make a whole condition
take seconds. Every trial of every report (a Q-learning trial; in
``evacuation-physical`` the PPO training and each controller's evaluation) goes through
the trial cache of :meth:`ReportRun.trials` in ``DIR/.trials`` until the report is
written, so a rerun after an interruption runs only the missing trials.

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

Every number in a report's prose is computed from the run, read from the task or
learner configuration, or taken from the study's tables held below
(:data:`PAPER_TABLE2`, :data:`PAPER_TABLE3`, ...).
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from mjrescue.agents.evacuation.oracle import (
    shortest_length,
    shortest_safe_path,
    shortest_time_past_path_threats,
)
from mjrescue.agents.evacuation.tabular import QConfig, TabularQ, greedy_rollout, train
from mjrescue.envs.evacuation.grid import (
    EvacuationGridConfig,
    EvacuationGridEnv,
    draw_grid,
    make_task,
)
from mjrescue.models.evacuation.grid import try_move
from mjrescue.models.evacuation.layouts import AIRPORTS, get_layout

from ..registry import Preset, register_evaluator, register_preset
from ..runio import save_image
from ..sweep import run_trials
from .toolkit import ReportRun, study_report, Trial, fmt, fmt_p, md_table, pyplot, sha1_of

# ------------------------------------------------------------------ the study's numbers
#: Study 1's budget: "N = 50" trials per cell (Table 2), each "the average result
#: through 5000 episodes".
PAPER_TRIALS, PAPER_EPISODES = 50, 5000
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
#: Table 3 of the study: every effect has p < .001.
PAPER_TABLE3_P = 0.001
#: Study 2: "about 5-7.5 ms" of compute per episode in the study's Python.
PAPER_STUDY2_MS_PER_EPISODE = (5.0, 7.5)
#: Study 2: "The collaboration's method cost 6.5 milliseconds per episode. However, the
#: no-collaboration one costs 7.5 milliseconds per episode".
PAPER_STUDY2_COLLAB_MS, PAPER_STUDY2_SEPARATE_MS = 6.5, 7.5

CONDITION_SHARING = {"collab": "shared", "independent": "independent",
                     "summary": "summary", "summary_target": "summary_target",
                     "independent_pair": "independent"}
#: Agents of each study-1 condition: "no collaboration" is the study's single agent
#: ("A single Q-table was employed in the single-agent simulation"), collaboration two
#: ("For multi-agent simulation, two agents both started at the origin point");
#: ``independent_pair``: two agents side by side with a table each, no sharing.
CONDITION_AGENTS = {"collab": 2, "independent": 1, "summary": 2, "summary_target": 2,
                    "independent_pair": 2}
#: Where the threats of a trial come from (:func:`_trial_task`).
THREATS = ("layout", "trial")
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
#: The "first" and "last" part of a trial's episodes: 1 / TAIL_DIVISOR of them.
TAIL_DIVISOR = 10
#: Significance level of the report's tests.
SIGNIFICANCE = 0.05
#: "Close to the study": within this share of the study's value.
TOLERANCE = 0.1
#: Share of episodes with every robot out that the physical PPO policy should reach.
PPO_TARGET = 0.9
#: CSV style of every table of these reports: six significant digits, NaN empty.
CSV = dict(float_format="%.6g", na_rep="")


# ------------------------------------------------------------------ statistics
def two_way_anova(df, dv: str, a: str = "environment", b: str = "condition",
                  robust: str | None = None):
    """Two-way between-subjects ANOVA with Type III sums of squares (statsmodels).

    Sum-to-zero contrasts, so the Type III tests are the textbook (SPSS) ones;
    ``robust="hc3"``: the tests with heteroscedasticity-robust covariance. Returns
    a DataFrame indexed ``a``, ``b``, ``a:b``, ``Residual`` with ``sum_sq``, ``df``,
    ``mean_sq``, ``F``, ``p``.
    """
    import statsmodels.api as sm
    from statsmodels.formula.api import ols

    model = ols(f"{dv} ~ C({a}, Sum) * C({b}, Sum)", data=df).fit()
    table = sm.stats.anova_lm(model, typ=3, robust=robust)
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


def _tail(episodes: int) -> int:
    """Episodes in the first or last 1 / TAIL_DIVISOR of a trial (at least one)."""
    return max(episodes // TAIL_DIVISOR, 1)


def _trial_task(layout: str, task_kwargs: dict, trial: int):
    """The task of trial ``trial``: ``task_kwargs`` are config fields, except ``threats``
    (``layout``: every trial in the layout of ``layout_seed``; ``trial``: the threats
    placed afresh for each trial, layout seed ``layout_seed + trial``, the study's
    "placed randomly" read per trial)."""
    tk = dict(task_kwargs)
    threats = tk.pop("threats", "layout")
    if threats not in THREATS:
        raise ValueError(f"threats must be one of {THREATS}, got {threats!r}")
    if threats == "trial":
        tk["layout_seed"] = int(tk.get("layout_seed", 0)) + int(trial)
    return make_task(EvacuationGridConfig(layout=layout, **tk))


def _run_trial(layout: str, condition: str, q: dict, task_kwargs: dict, trial: int,
               episodes: int, seed: int):
    """One Q-learning trial and its greedy path: ``(row, result, rollout, task)``."""
    task = _trial_task(layout, task_kwargs, trial)
    res = train(task, episodes, sharing=CONDITION_SHARING[condition], config=QConfig(**q),
                seed=seed)
    ro = greedy_rollout(task, res.learner, agent=0, seed=seed)
    bfs = shortest_length(task.grid)
    row = dict(
        trial=trial, seed=seed,
        time=float(res.time_s.mean()), deaths=float(res.deaths.mean()),
        reward=float(res.reward.mean()),
        final_reward=float(res.reward[-_tail(episodes):].mean()),
        final_exit=float(res.exited[-_tail(episodes):].mean()),
        first_out=float(res.time_s.min(axis=1).mean()),
        greedy_exited=bool(ro.exited), greedy_steps=int(ro.steps),
        greedy_optimal=bool(ro.exited and ro.steps == bfs), bfs=int(bfs),
    )
    return row, res, ro, task


def condition_trial(params: dict, seed: int) -> dict:
    """One trial of a layout x condition: a sweep trial (:mod:`mjrescue.train.sweep`)."""
    row, res, ro, _ = _run_trial(params["layout"], params["condition"], params["q"],
                                 params["task_kwargs"], params["trial"], params["episodes"],
                                 seed)
    return dict(row=row, kernel_s=float(res.wall_s), path=np.asarray(ro.path).tolist(),
                curve_time=res.time_s.mean(axis=1).tolist(),
                curve_reward=res.reward.mean(axis=1).tolist(),
                curve_deaths=res.deaths.mean(axis=1).tolist(),
                visits=np.asarray(res.visits).tolist())


def grid_trial(params: dict, seed: int) -> dict:
    """All ``trials`` trials of one Table 2 cell at one point of the parameter grid, in
    this process (a sweep trial): per-trial rows only, no curves. Trial ``k`` has seed
    ``_trial_seed(seed, k)`` as in :func:`run_conditions`."""
    rows, kernel_s = [], 0.0
    for k in range(params["trials"]):
        row, res, _, _ = _run_trial(params["layout"], params["condition"], params["q"],
                                    params["task_kwargs"], k, params["episodes"],
                                    _trial_seed(seed, k))
        rows.append(row)
        kernel_s += float(res.wall_s)
    return dict(rows=rows, kernel_s=kernel_s)


def run_conditions(specs: dict, trials: int, episodes: int, seed: int,
                   run: ReportRun | None = None, workers: int | None = None) -> dict:
    """All trials of several conditions as one sweep.

    ``specs``: name -> ``(layout, condition, qcfg, task_kwargs)``; returns name ->
    the per-condition dict of :func:`run_condition`. With ``run``, on the report's
    backend (local pool or Ray) through its trial cache (:meth:`ReportRun.trials`;
    ``workers=0``: in this process); without, uncached on the local backend. Trial
    ``k`` of every condition keeps seed ``1000 * seed + k`` (common random numbers),
    whatever the backend.
    """
    trial_list, owner = [], []
    for name, (layout, condition, qcfg, task_kwargs) in specs.items():
        for k in range(trials):
            params = dict(layout=layout, condition=condition, episodes=episodes, trial=k,
                          q=asdict(qcfg), task_kwargs=dict(task_kwargs))
            decay = "" if qcfg.alpha_decay == 1.0 else f"alpha_decay={qcfg.alpha_decay}/"
            key = (f"{layout}/{condition}/alpha={qcfg.alpha}/gamma={qcfg.gamma}/{decay}"
                   f"{sorted(task_kwargs.items())}/trial={k}")
            trial_list.append(Trial(key, params, _trial_seed(seed, k)))
            owner.append(name)
    if run is None:
        results = run_trials(condition_trial, trial_list, workers=workers, desc="trials")
    else:
        results = run.trials(condition_trial, trial_list, workers=workers, local=workers == 0,
                             desc="trials")
    out = {}
    for name, (layout, condition, qcfg, task_kwargs) in specs.items():
        task = _trial_task(layout, task_kwargs, 0)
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
            bfs_mean=float(np.mean([r["row"]["bfs"] for r in mine])),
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
        optimal_gap_mean=(ok.greedy_steps - ok.bfs).mean() if len(ok) else float("nan"),
        bfs_length=cond["bfs"],
    )


# ------------------------------------------------------------------ words from the task
def _signed(v: float, nd: int = 2) -> str:
    """``fmt`` with a ``+`` on positive values (differences)."""
    return ("+" if v > 0 else "") + fmt(float(v), nd)


def _num(v: float) -> str:
    """A configuration value to 3 decimals, trailing zeros dropped (``10``, ``0.15``)."""
    s = fmt(float(v), 3)
    return s.rstrip("0").rstrip(".") if "." in s and "e" not in s else s


def _rewards(cfg: EvacuationGridConfig) -> str:
    return (f"{_num(cfg.step_reward)} per move, {_num(cfg.death_reward)} per death, "
            f"{'+' if cfg.exit_reward > 0 else ''}{_num(cfg.exit_reward)} at the exit")


def _room(task) -> str:
    """One layout in words, every size read from the task: room, threats, start, exit."""
    g, cfg = task.grid, task.config
    scene = get_layout(cfg.layout, seed=cfg.layout_seed, n_agents=task.n_agents)
    shapes: dict[tuple, int] = {}
    for t in scene.threats:
        key = (t.motion.kind, _num(2 * t.half_x / g.cell), _num(2 * t.half_y / g.cell),
               _num(t.danger_margin / g.cell))
        shapes[key] = shapes.get(key, 0) + 1
    threats = []
    for (kind, w, h, ring), n in shapes.items():
        s = f"{n} {'static ' if kind == 'static' else ''}threat{'s' if n > 1 else ''} of " \
            f"{w} x {h} cells" + (f" with a {ring}-cell danger ring" if ring != "0" else "")
        if kind == "path":
            k = int(np.flatnonzero(task.mv_geom[:, 3] == 1)[0])
            track = task.mv_path[k, :task.mv_plen[k]]
            (x0, y0), (x1, y1) = track.min(axis=0), track.max(axis=0)
            s += (f" moving one cell per step round the edge of the {x1 - x0 + 1} x "
                  f"{y1 - y0 + 1}-cell square of cells {x0}..{x1} ({task.mv_plen[k]} cells "
                  "round)")
        elif kind == "random":
            s += (" starting at a random valid cell each episode and moving to a random "
                  "neighbouring cell each step")
        threats.append(s)
    sx, sy = (int(v) for v in task.starts[0])
    tx, ty = g.target
    return (f"{_num(g.nx * g.cell)} x {_num(g.ny * g.cell)} m, {', '.join(threats)}; start "
            f"cell ({sx}, {sy}), exit cell ({tx}, {ty}); layout seed {cfg.layout_seed}")


def _rooms(tasks) -> str:
    """Layouts in words (:func:`_room`), those alike under one description."""
    alike: dict[str, list[str]] = {}
    for t in tasks:
        alike.setdefault(_room(t), []).append(f"`{t.config.layout}`")
    return " and ".join(
        (names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1])
        + f" ({'each ' if len(names) > 1 else ''}{room})" for room, names in alike.items())


def _rules(task) -> str:
    """The task's rules, state, moves, rewards and horizon in words (from its config)."""
    cfg = task.config
    death = ("entering danger is a death and ends the agent's episode (rule `end`)"
             if cfg.resolved_rules == "end" else
             "a death (entering danger or meeting a threat) sends the agent back to its start "
             "and its episode goes on (rule `restart`)")
    state = {"cell": "state = the agent's cell",
             "distances": "state = (distance to the exit, distance to the nearest threat), "
                          "Chebyshev, in cells (the study's two distances)"}.get(
        cfg.resolved_obs, f"state = (offset to the exit, offset to the nearest threat within "
                          f"{cfg.obs_radius} cells or 'far')")
    return (f"{death}; {state}; {task.n_actions} moves; rewards {_rewards(cfg)}; at most "
            f"{cfg.max_steps} moves per episode")


def _death_odds(task) -> tuple[int, int, int] | None:
    """Of the moves from a cell of the BFS shortest safe path that borders danger, how
    many end in danger: ``(fewest, most, moves)`` over those cells (None: none borders
    danger)."""
    deadly = []
    for x, y in shortest_safe_path(task.grid):
        k = sum(bool(task.danger[y2, x2]) for a in range(task.n_actions)
                for x2, y2 in [try_move(task.blocked, x, y, a)])
        if k:
            deadly.append(k)
    return (min(deadly), max(deadly), task.n_actions) if deadly else None


def _study_header(run: ReportRun, title: str, *, budget: str, seeds: str, q: QConfig,
                  task: str) -> str:
    """The run's provenance (:meth:`ReportRun.header`), the learner, the task and the
    definition of time (the study's Table 2: "the average result through 5000
    episodes")."""
    learner = (f"learner: Q-learning, {', '.join(f'{k}={v}' for k, v in asdict(q).items())}; "
               f"epsilon = eps0 * eps_decay^episode = {q.eps0} * {q.eps_decay}^episode")
    time_note = ("**time** = seconds of walking, one cell per second: the moves an agent makes "
                 "in an episode until it exits, dies or the episode is truncated, averaged "
                 "over the episodes of a trial and over the agents (as the study's Table 2: "
                 f"\"the average result through {PAPER_EPISODES} episodes\"); SDs are across "
                 "trials")
    return run.header(title, budget=budget, seeds=seeds,
                      extra=[learner, f"task: {task}", time_note])


def _moving_average(x: np.ndarray, w: int) -> np.ndarray:
    w = max(1, min(w, len(x)))
    c = np.cumsum(np.insert(np.asarray(x, float), 0, 0.0))
    return (c[w:] - c[:-w]) / w


def _layout_picture(task, paths, path_rgb=(255, 220, 120)) -> np.ndarray:
    trail = np.concatenate(paths) if paths else None
    n = len(task.starts)
    return draw_grid(task, task.starts, np.ones(n, bool), task.mv_path[:, 0].copy()
                     if len(task.mv_geom) else np.zeros((0, 2), np.int64), 16, trail)


def _layouts_figure(run: ReportRun, runs: dict, layouts, title, figsize,
                    **subplot_kw) -> str:
    """``layouts.png``: each layout with its BFS shortest safe path; ``runs[layout]`` is
    one condition of that layout, ``title(layout, bfs)`` a panel's title."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(layouts), figsize=figsize, **subplot_kw)
    for ax, layout in zip(axes, layouts):
        task = runs[layout]["task"]
        ax.imshow(_layout_picture(task, [np.array(shortest_safe_path(task.grid))]))
        ax.set_title(title(layout, runs[layout]["bfs"]))
        ax.axis("off")
    fig.tight_layout()
    return run.figure(fig, "layouts.png", dpi=120)


def _reward_figure(run: ReportRun, name: str, panels: dict, w: int, title,
                   n: int | None = None, figsize=None) -> str:
    """Reward per episode (moving average of ``w``) of each condition, one panel per
    ``panels`` entry (title -> {condition: run}); ``n``: the first ``n`` episodes only."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=figsize or (5 * len(panels), 3.8),
                             sharey=True, squeeze=False)
    for ax, (panel, conds) in zip(axes[0], panels.items()):
        for c, r in conds.items():
            ax.plot(_moving_average(r["curve_reward"][:n], w), label=c)
        ax.set_title(title(panel))
        ax.set_xlabel("episode")
    axes[0, 0].set_ylabel(f"reward per episode (moving average, {w})")
    axes[0, 0].legend()
    fig.tight_layout()
    return run.figure(fig, name, dpi=120)


# ------------------------------------------------------------------ report: Table 2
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
#: Deaths are compared on ln(deaths + DEATH_OFFSET): the study's 0.009 and ours 0.0
#: stay comparable.
DEATH_OFFSET = 0.01
#: "Close": our time within this factor of the study's.
TIME_FACTOR = 1.5
#: Share of trials whose greedy path should reach the exit (complex room).
GREEDY_TARGET = 0.9
#: How the report's Table 2 point is picked from the grid, fixed before the runs: the
#: least score among the points whose greedy paths reach the exit of the complex room
#: in >= :data:`GREEDY_TARGET` of trials in both conditions (the study: "the agents can
#: learn the optimal evacuation path universally"; a table whose greedy path never
#: exits has not learnt the room, whatever its averages), the least score overall when
#: no point does. The first full grid was picked by least score alone; its pick had
#: greedy exits in 0 % of complex-room trials.
TABLE2_PICK = ("least score among the points with complex-room greedy exits >= "
               f"{100 * GREEDY_TARGET:.0f} % in both conditions")
TABLE2_CELLS = tuple(PAPER_TABLE2)


def grid_points(grid: dict) -> list[dict]:
    """Every combination of ``grid``'s values, in the order of its keys."""
    import itertools

    keys = list(grid)
    return [dict(zip(keys, vals)) for vals in itertools.product(*grid.values())]


def point_key(point: dict) -> str:
    return "/".join(f"{k}={v}" for k, v in point.items())


def point_spec(point: dict, env: str, cond: str, **extra) -> tuple:
    """``(layout, condition, QConfig, task_kwargs)`` of one cell at a grid point."""
    q = QConfig(alpha=point["alpha"], gamma=point["gamma"])
    tk = dict(rules=point["rules"], exit_reward=float(point["exit_reward"]),
              max_steps=int(point["max_steps"]), threats=point["threats"],
              n_agents=CONDITION_AGENTS[cond], **extra)
    return (env, cond, q, tk)


def table2_score(cells: dict) -> float:
    """Distance of the four Table 2 cells to the study's: the mean over the cells of
    ``|ln(time / paper time)| + |ln((deaths + D) / (paper deaths + D))|``, D =
    :data:`DEATH_OFFSET` (0 = every time and every death count equal to the study's;
    ln 1.5 = 0.41 is a factor 1.5). ``cells``: (room, condition) -> dict with
    ``time_mean`` and ``deaths_mean``."""
    tot = 0.0
    for key, p in PAPER_TABLE2.items():
        c = cells[key]
        tot += abs(np.log(c["time_mean"] / p["time_mean"]))
        tot += abs(np.log((c["deaths_mean"] + DEATH_OFFSET) / (p["deaths_mean"] + DEATH_OFFSET)))
    return float(tot / len(PAPER_TABLE2))


def table2_checks(cells: dict) -> dict:
    """The study's findings tested on four cells (each a :func:`_summary`-like dict):
    every time within :data:`TIME_FACTOR` of the study's; collaboration lower in time
    and deaths in both rooms; collaboration's time advantage larger in the complex room;
    greedy paths exiting in >= :data:`GREEDY_TARGET` of complex-room trials."""
    ratio = {k: cells[k]["time_mean"] / PAPER_TABLE2[k]["time_mean"] for k in TABLE2_CELLS}
    gain = {e: cells[(e, "independent")]["time_mean"] - cells[(e, "collab")]["time_mean"]
            for e in ("simple", "complex")}
    return dict(
        within=all(1 / TIME_FACTOR <= r <= TIME_FACTOR for r in ratio.values()),
        n_within=sum(1 / TIME_FACTOR <= r <= TIME_FACTOR for r in ratio.values()),
        collab_better=all(cells[(e, "collab")][k] < cells[(e, "independent")][k]
                          for e in ("simple", "complex") for k in ("time_mean", "deaths_mean")),
        interaction=gain["complex"] > gain["simple"],
        greedy_complex=min(cells[("complex", c)]["greedy_exit_share"]
                           for c in ("collab", "independent")) >= GREEDY_TARGET,
        **{f"ratio_{e}_{c}": r for (e, c), r in ratio.items()},
        gain_simple=gain["simple"], gain_complex=gain["complex"])


def table2_pick(grid_rows: list[dict]) -> int:
    """Index of the grid point the report's Table 2 reruns (:data:`TABLE2_PICK`): the
    least ``score`` among the rows with ``greedy_complex``, the least overall when no
    row has it; ties go to the earlier point."""
    eligible = [i for i, r in enumerate(grid_rows) if r["greedy_complex"]]
    return min(eligible or range(len(grid_rows)), key=lambda i: (grid_rows[i]["score"], i))


def _rows_summary(rows: list[dict]) -> dict:
    import pandas as pd

    df = pd.DataFrame(rows)
    ok = df[df.greedy_exited]
    return dict(time_mean=df.time.mean(), time_sd=df.time.std(ddof=1),
                deaths_mean=df.deaths.mean(), deaths_sd=df.deaths.std(ddof=1),
                reward_mean=df.reward.mean(), reward_sd=df.reward.std(ddof=1),
                greedy_exit_share=df.greedy_exited.mean(),
                greedy_optimal_share=df.greedy_optimal.mean(),
                optimal_gap_mean=(ok.greedy_steps - ok.bfs).mean() if len(ok) else float("nan"))


def run_grid(points: list[dict], trials: int, episodes: int, seed: int,
             run: ReportRun | None = None, workers: int | None = None) -> list[dict]:
    """Every Table 2 cell at every grid point (one sweep trial per point x cell, through
    the report's trial cache); returns, per point, ``{(room, condition): summary}`` with
    the per-trial rows under ``"rows"`` and the kernel seconds under ``"kernel_s"``."""
    trial_list = []
    for i, point in enumerate(points):
        for env, cond in TABLE2_CELLS:
            layout, _, q, tk = point_spec(point, env, cond)
            params = dict(layout=layout, condition=cond, q=asdict(q), task_kwargs=tk,
                          trials=trials, episodes=episodes)
            key = f"grid/{point_key(point)}/{env}/{cond}/trials={trials}/episodes={episodes}"
            trial_list.append(Trial(key, params, seed))
    if run is None:
        results = run_trials(grid_trial, trial_list, workers=workers, desc="grid")
    else:
        results = run.trials(grid_trial, trial_list, workers=workers, local=workers == 0,
                             desc="grid")
    out, it = [], iter(results)
    for _ in points:
        cells = {}
        for key in TABLE2_CELLS:
            r = next(it)
            cells[key] = dict(_rows_summary(r["rows"]), rows=r["rows"], kernel_s=r["kernel_s"])
        out.append(cells)
    return out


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
    gains_txt = (
        f"Among the points meeting the exit rule, the {len(ok_sig)} with all three "
        f"interactions at p < {fmt(PAPER_TABLE3_P)} have a median gain of "
        f"{med([grid_rows[i] for i in ok_sig], 'gain_complex')} s in the complex room "
        f"against {med([grid_rows[i] for i in ok_sig], 'gain_simple')} s in the simple one; "
        f"the other {len(ok_other)} have {med(ok_other, 'gain_complex')} s against "
        f"{med(ok_other, 'gain_simple')} s"
        + (f", and all {len(ok_sig)} have alpha "
           + " or ".join(str(a) for a in sig_alphas) if ok_sig else "")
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
    done = run_conditions(specs, trials, episodes, seed, run=run)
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
    axes[2].plot([grid_rows[i]["score"] for i in order], "k.", ms=3)
    for ax in axes[:2]:
        ax.set_yscale("log")
        ax.axhline(1.0, color="k", lw=0.8)
    axes[0].axhspan(1 / TIME_FACTOR, TIME_FACTOR, color="g", alpha=0.15)
    axes[0].set_ylabel("time / study's")
    axes[1].set_ylabel(f"(deaths+{DEATH_OFFSET}) / study's")
    axes[2].set_ylabel("score")
    axes[2].set_xlabel("grid point, by score (0 = the pick)")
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
                           label="BFS optimum (layout of trial 0)")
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
    envs = ("simple", "complex")
    conds = ("collab", "independent")
    pick = points[best]
    tasks = {e: runs[(e, "collab")]["task"] for e in envs}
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
              " + k (common random numbers)",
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

    # ---- the grid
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
    why_note = (f"No point meets the target with {', '.join(never) or 'none'}; every point "
                f"does with {', '.join(always) or 'none'}. Each greedy path is read off "
                f"the trial's final table, after {episodes} episodes.")
    cost = (f"Cost: the grid's kernels ran {fmt(grid_kernel, 1)} s "
            f"({fmt(grid_kernel / max(n_pts * 4 * grid_trials, 1), 3)} s per trial); the grid "
            f"took {fmt(grid_wall, 1)} s of wall time on this machine.")

    # ---- Table 2 at the pick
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

    # ---- Table 3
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
    lev_note = (f"Levene's test is significant (p < {fmt(SIGNIFICANCE, 2)}) for "
                f"{', '.join(lev_sig) or 'none'}; the study found it significant for all three "
                "and assumed unequal variances. The HC3 column repeats each test with "
                "heteroscedasticity-robust (HC3) covariance, which does not assume equal "
                "variances.")

    # ---- variants and layout seeds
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
        head,
        rules_md,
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
        "## Table 3: two-way ANOVA (environment x condition, Type III SS) on the per-trial values",
        t3_md,
        swap_note + " " + sig_note,
        *([inter_md] if inter_md else []),
        f"Levene's test of equal variances (mean-centred, as SPSS) over the {len(rows)} cells:",
        lev_md,
        lev_note,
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


# ------------------------------------------------------------------ convergence (study 2)
def _out_of_sight(task):
    """The task with its moving threats removed: greedy paths in it follow the states an
    agent is in while no threat is in sight (the learnt route, as a map would show it)."""
    import dataclasses

    return dataclasses.replace(task, mv_geom=task.mv_geom[:0], mv_path=task.mv_path[:0],
                               mv_plen=task.mv_plen[:0], extra={})


def route_optimum(task) -> int:
    """The optimum a greedy route is held to: with threats on cyclic paths (study 2) the
    fewest moves that never meet one (:func:`shortest_time_past_path_threats`); with
    random threats (the airports) the BFS shortest path of the layout without them."""
    if len(task.mv_geom) and all(task.mv_geom[:, 3] == 1):
        return shortest_time_past_path_threats(task)
    return shortest_length(task.grid)


def convergence_trial(params: dict, seed: int) -> dict:
    """One trial trained in ``checks`` equal chunks; after each chunk the greedy route of
    agent 0 is checked against :func:`route_optimum`. ``route="rollout"``: the greedy
    episode itself (study 2: the obstacle's motion is fixed, so it is one path);
    ``route="out_of_sight"``: the greedy path with no threat in sight (airports: the
    threat moves at random, so no single path is optimal in every episode), plus five
    greedy episodes with the threat for the exit share."""
    task = _trial_task(params["layout"], params["task_kwargs"], params["trial"])
    q = QConfig(**params["q"])
    episodes, checks = params["episodes"], params["checks"]
    chunk = episodes // checks
    opt = route_optimum(task)
    walk = _out_of_sight(task) if params["route"] == "out_of_sight" else task
    cap = max(4 * opt, 50)
    learner, kernel_s = None, 0.0
    n = task.n_agents
    time_s = np.zeros((chunk * checks, n), dtype=np.int64)
    deaths = np.zeros_like(time_s)
    reward = np.zeros((chunk * checks, n))
    visits = np.zeros(task.blocked.shape, dtype=np.int64)
    route, exits = [], []
    for c in range(checks):
        res = train(task, chunk, sharing=CONDITION_SHARING[params["condition"]], config=q,
                    seed=(seed + 100_003 * c) % (2**32), learner=learner,
                    start_episode=c * chunk)
        learner = res.learner
        kernel_s += res.wall_s
        sl = slice(c * chunk, (c + 1) * chunk)
        time_s[sl], deaths[sl], reward[sl] = res.time_s, res.deaths, res.reward
        visits += res.visits
        ro = greedy_rollout(walk, learner, agent=0, seed=seed, max_steps=cap)
        route.append(int(ro.steps) if ro.exited else -1)
        if params["route"] == "out_of_sight":
            exits.append(float(np.mean([greedy_rollout(task, learner, 0, seed=seed + j).exited
                                        for j in range(5)])))
        else:
            exits.append(float(ro.exited))
    optimal = [r == opt for r in route]
    conv = next((c for c in range(checks) if all(optimal[c:])), None)
    # settled: the greedy route exits and keeps its final length from check c on
    settle = (next(c for c in range(checks) if all(r == route[-1] for r in route[c:]))
              if route[-1] >= 0 else None)
    block = max(chunk * checks // 250, 1)
    nb = chunk * checks // block
    rmean = reward.mean(axis=1)[: nb * block].reshape(nb, block).mean(axis=1)
    row = dict(trial=params["trial"], seed=seed, optimum=int(opt), final_route=route[-1],
               final_optimal=bool(optimal[-1]), final_exit_share=exits[-1],
               converged_episode=(conv + 1) * chunk if conv is not None else float("nan"),
               settled_episode=(settle + 1) * chunk if settle is not None else float("nan"),
               time=float(time_s.mean()), deaths=float(deaths.mean()),
               reward=float(reward.mean()),
               final_reward=float(reward[-_tail(len(reward)):].mean()),
               kernel_ms_per_episode=1000 * kernel_s / (chunk * checks),
               kernel_us_per_move=1e6 * kernel_s / max(int(time_s.sum()), 1))
    return dict(row=row, route=route, exits=exits, optimal=optimal, reward_blocks=rmean.tolist(),
                block=block, chunk=chunk, kernel_s=kernel_s, visits=visits.tolist())


def run_convergence(specs: dict, trials: int, episodes: int, checks: int, seed: int,
                    run: ReportRun | None = None, workers: int | None = None) -> dict:
    """``trials`` convergence trials (:func:`convergence_trial`) per spec, one sweep:
    ``specs``: name -> ``(layout, condition, qcfg, task_kwargs, route)``. Returns name ->
    dict(rows, routes (trials x checks), optimal, exits, reward (block means over trials),
    visits, kernel_s, chunk, block, task)."""
    trial_list, owner = [], []
    for name, (layout, condition, qcfg, task_kwargs, route) in specs.items():
        for k in range(trials):
            params = dict(layout=layout, condition=condition, q=asdict(qcfg),
                          task_kwargs=dict(task_kwargs), episodes=episodes, checks=checks,
                          route=route, trial=k)
            key = (f"conv/{layout}/{condition}/{sorted(asdict(qcfg).items())}/"
                   f"{sorted(task_kwargs.items())}/{route}/{episodes}/{checks}/trial={k}")
            trial_list.append(Trial(key, params, _trial_seed(seed, k)))
            owner.append(name)
    if run is None:
        results = run_trials(convergence_trial, trial_list, workers=workers, desc="trials")
    else:
        results = run.trials(convergence_trial, trial_list, workers=workers,
                             local=workers == 0, desc="trials")
    out = {}
    for name, (layout, condition, qcfg, task_kwargs, route) in specs.items():
        mine = [r for r, o in zip(results, owner) if o == name]
        out[name] = dict(
            layout=layout, condition=condition, task=_trial_task(layout, task_kwargs, 0),
            rows=[r["row"] for r in mine], routes=np.array([r["route"] for r in mine]),
            optimal=np.array([r["optimal"] for r in mine]),
            exits=np.array([r["exits"] for r in mine]),
            reward=np.mean([r["reward_blocks"] for r in mine], axis=0),
            visits=np.sum([np.asarray(r["visits"]) for r in mine], axis=0),
            kernel_s=sum(r["kernel_s"] for r in mine), chunk=mine[0]["chunk"],
            block=mine[0]["block"], trials=trials, episodes=episodes)
    return out


def convergence_test(a: dict, b: dict, budget: int, key: str = "converged_episode") -> dict:
    """Episodes until the greedy route is optimal and stays so, condition ``a`` against
    ``b`` over trials paired by seed: a trial that never settles counts as ``budget``
    episodes plus one chunk (a lower bound on its true value). Wilcoxon signed-rank test
    (two-sided, scipy) on the paired differences; with all differences zero, p = 1."""
    from scipy import stats

    def vals(c):
        return np.array([r[key] if np.isfinite(r[key])
                         else budget + c["chunk"] for r in c["rows"]], dtype=float)

    x, y = vals(a), vals(b)
    d = x - y
    p = 1.0 if np.all(d == 0) else float(stats.wilcoxon(x, y).pvalue)
    return dict(median_a=float(np.median(x)), median_b=float(np.median(y)),
                mean_diff=float(d.mean()), a_faster=int((d < 0).sum()),
                b_faster=int((d > 0).sum()), p=p)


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


@study_report("evacuation-study-2",
              "multi-agent evacuation study 2: obstacle on a 9x9 square path, the study's distance "
              "state, convergence speed collab vs separate (Wilcoxon), compute time per "
              "episode, visit heat maps")
def run_study2(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
               address: str | None = None, run: ReportRun | None = None,
               **_ignored) -> dict:
    from statsmodels.stats.multitest import multipletests

    trials, episodes, checks = (3, 1000, 10) if quick else (20, 20000, 100)
    py_episodes = 50 if quick else 500
    conds = ("collab", "independent", "summary")
    # the study's state (the two distances) for every condition; the signed offsets beside
    states = {"distances": conds, "distance": ("collab", "independent")}
    specs = {(st, c): ("study2", c, STUDY2_Q, {"obs": st}, "rollout")
             for st, cs in states.items() for c in cs}
    # in this process on the local backend, as the kernel time per episode is a result
    runs = run_convergence(specs, trials, episodes, checks, seed, run=run,
                           workers=0 if backend == "local" else None)
    py_ms, py_us_move = _python_ms_per_episode("study2", py_episodes, seed, STUDY2_Q)
    rows = []
    for (st, c), r in runs.items():
        df = [x for x in r["rows"]]
        conv = np.array([x["converged_episode"] for x in df], dtype=float)
        sett = np.array([x["settled_episode"] for x in df], dtype=float)
        rows.append(dict(
            state=st, condition=c, sharing=CONDITION_SHARING[c], trials=trials,
            episodes=episodes, optimum=df[0]["optimum"],
            final_optimal_share=float(np.mean([x["final_optimal"] for x in df])),
            final_route_mean=float(np.mean([x["final_route"] for x in df if x["final_route"] >= 0]
                                           or [np.nan])),
            final_exit_share=float(np.mean([x["final_exit_share"] for x in df])),
            converged_share=float(np.isfinite(conv).mean()),
            converged_median=float(np.nanmedian(conv)) if np.isfinite(conv).any() else np.nan,
            settled_share=float(np.isfinite(sett).mean()),
            settled_median=float(np.nanmedian(sett)) if np.isfinite(sett).any() else np.nan,
            time_mean=float(np.mean([x["time"] for x in df])),
            collisions_mean=float(np.mean([x["deaths"] for x in df])),
            reward_mean=float(np.mean([x["reward"] for x in df])),
            final_reward_mean=float(np.mean([x["final_reward"] for x in df])),
            kernel_ms_per_episode=float(np.mean([x["kernel_ms_per_episode"] for x in df])),
            kernel_us_per_move=float(np.mean([x["kernel_us_per_move"] for x in df])),
            python_ms_per_episode=py_ms, python_us_per_move=py_us_move))
    cols = tuple(rows[0])
    run.write_csv("results.csv", rows, cols, **CSV)
    # tests: collab against independent, paired by trial seed, Holm over all of them
    from scipy import stats

    tests = []
    for st in states:
        a, b = runs[(st, "collab")], runs[(st, "independent")]
        for key, what in (("converged_episode", "episodes until optimal and staying so"),
                          ("settled_episode", "episodes until the greedy path settles")):
            t = convergence_test(a, b, episodes, key)
            tests.append(dict(state=st, measure=what, **t))
        ka = [x["kernel_ms_per_episode"] for x in a["rows"]]
        kb = [x["kernel_ms_per_episode"] for x in b["rows"]]
        d = np.subtract(ka, kb)
        tests.append(dict(state=st, measure="kernel ms per episode", median_a=float(np.median(ka)),
                          median_b=float(np.median(kb)), mean_diff=float(d.mean()),
                          a_faster=int((d < 0).sum()), b_faster=int((d > 0).sum()),
                          p=1.0 if np.all(d == 0) else float(stats.wilcoxon(ka, kb).pvalue)))
    holm = multipletests([t["p"] for t in tests], method="holm")[1]
    for t, ph in zip(tests, holm):
        t["p_holm"] = float(ph)
    run.write_csv("tests.csv", tests, tuple(tests[0]), **CSV)
    curve_rows = []
    for (st, c), r in runs.items():
        for j in range(checks):
            curve_rows.append(dict(state=st, condition=c, episode=(j + 1) * r["chunk"],
                                   optimal_share=float(r["optimal"][:, j].mean()),
                                   route_mean=float(np.mean([v for v in r["routes"][:, j] if v >= 0]
                                                            or [np.nan]))))
    run.write_csv("convergence.csv", curve_rows, tuple(curve_rows[0]), **CSV)

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for (st, c), r in runs.items():
        ls = "-" if st == "distances" else ":"
        x = np.arange(len(r["reward"])) * r["block"]
        axes[0].plot(x, r["reward"], ls, label=f"{c} ({st})")
        axes[1].plot((np.arange(checks) + 1) * r["chunk"], r["optimal"].mean(axis=0), ls,
                     label=f"{c} ({st})")
    axes[0].set_title(f"reward per episode ({runs[('distances', 'collab')]['block']}-episode means)")
    axes[1].set_title("share of trials whose greedy path is optimal")
    for ax in axes:
        ax.set_xlabel("episode")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    run.figure(fig, "reward_curves.png", dpi=120)
    fig, axes = plt.subplots(2, len(conds), figsize=(4 * len(conds), 7))
    for j, c in enumerate(conds):
        v = runs[("distances", c)]["visits"]
        for i, (data, lab) in enumerate(((v, "visits"), (np.log1p(v), "log(visits + 1)"))):
            im = axes[i, j].imshow(data, origin="lower", cmap="viridis")
            axes[i, j].set_title(f"{c}: {lab}")
            fig.colorbar(im, ax=axes[i, j], fraction=0.046)
    fig.tight_layout()
    run.figure(fig, "heatmaps.png", dpi=120)
    task = runs[("distances", "collab")]["task"]
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.imshow(_layout_picture(task, []))
    ax.set_title("study-2 room")
    ax.axis("off")
    fig.tight_layout()
    run.figure(fig, "layout.png", dpi=120)

    head = _study_header(
        run, "Multi-agent evacuation, study 2: moving obstacle",
        budget=f"{trials} trials x {episodes} episodes per condition and state, {task.n_agents} "
               f"agents, the greedy path checked every {episodes // checks} episodes"
               f"{' (QUICK run)' if quick else ''}",
        seeds=f"trial k uses seed {_trial_seed(seed, 0)} + k (chunk c of a trial: + 100003 c)",
        q=STUDY2_Q,
        task=f"layout {_rooms([task])}; {_rules(task)}")
    table = md_table(
        ["state", "condition", "optimal greedy (end)", "greedy length (end)", "optimum",
         "settled share", "settled by (median ep.)", "optimal-and-stays share",
         "optimal by (median ep.)", "time (s)", "collisions", "reward", "kernel ms/episode",
         "kernel us/move"],
        [[r["state"], r["condition"], r["final_optimal_share"], r["final_route_mean"],
          r["optimum"], r["settled_share"], r["settled_median"], r["converged_share"],
          r["converged_median"], r["time_mean"], r["collisions_mean"], r["reward_mean"],
          r["kernel_ms_per_episode"], r["kernel_us_per_move"]] for r in rows])
    ttable = md_table(["state", "measure", "collab median", "independent median",
                       "mean difference", "trials collab lower", "trials independent lower",
                       "p (Wilcoxon)", "p (Holm)"],
                      [[t["state"], t["measure"], t["median_a"], t["median_b"], t["mean_diff"],
                        t["a_faster"], t["b_faster"], fmt_p(t["p"]), fmt_p(t["p_holm"])]
                       for t in tests])
    get = {(r["state"], r["condition"]): r for r in rows}
    lo, hi = PAPER_STUDY2_MS_PER_EPISODE
    k = int(np.flatnonzero(task.mv_geom[:, 3] == 1)[0])
    sig = [t for t in tests if t["p_holm"] < SIGNIFICANCE]
    main_tests = [t for t in tests if t["state"] == "distances"]
    finding = "; ".join(
        f"{t['measure']}: collab median {fmt(t['median_a'], 4 if 'ms' in t['measure'] else 0)}"
        f" vs independent {fmt(t['median_b'], 4 if 'ms' in t['measure'] else 0)} "
        f"(Holm p = {fmt_p(t['p_holm'])}, "
        + ("collab faster" if t["p_holm"] < SIGNIFICANCE and t["mean_diff"] < 0 else
           "independent faster" if t["p_holm"] < SIGNIFICANCE else "no significant difference")
        + ")" for t in main_tests)
    text = f"""Conditions: `collab` = both agents update and act on one shared table (Algorithm 2),
`independent` = the two agents move to the target separately, a table each (the study's
"two agents moving to the target separately"), `summary` = own tables, act on the
average. States: `distances` = the study's (distance to the target, distance to the
obstacle); `distance` = signed offsets to the target and a window round the obstacle
(richer; shown beside). The **optimum** is the fewest moves from the start that never
meet the obstacle (breadth-first search over cell x time on its fixed track). A trial's
greedy path is **optimal and stays so** from the first check after which every later
check is optimal; it has **settled** from the first check after which it exits with
its final length. Trials that never get there count as the budget plus one check
interval in the tests (a lower bound).

{table}

Convergence speed, collab against independent, over trials paired by seed (Wilcoxon
signed-rank, two-sided; Holm over the {len(tests)} tests of this report):

{ttable}

With the study's state: {finding}. {len(sig)} of {len(tests)} tests are significant at
{fmt(SIGNIFICANCE, 2)} after Holm.

**Compute time per episode.** The study: collaboration {fmt(PAPER_STUDY2_COLLAB_MS, 1)} ms,
separate {fmt(PAPER_STUDY2_SEPARATE_MS, 1)} ms per episode ({lo:g}-{hi:g} ms overall) in its
Python. Our compiled kernel (both agents, shared 2-core machine):
{fmt(get[('distances', 'collab')]['kernel_ms_per_episode'], 4)} ms collab and
{fmt(get[('distances', 'independent')]['kernel_ms_per_episode'], 4)} ms independent per
episode ({fmt(get[('distances', 'collab')]['kernel_us_per_move'], 3)} /
{fmt(get[('distances', 'independent')]['kernel_us_per_move'], 3)} us per agent-move); the
plain-Python loop through the Gymnasium env and `TabularQ` needs {fmt(py_ms, 2)} ms per
episode (one agent, {fmt(py_us_move, 1)} us per move, first {py_episodes} episodes).
Per episode the cost follows the episode's length; per move the two conditions cost
about the same.

**What is guessed.** The study gives the room, the obstacle's 9 x 9 square track, the
state, the rule that a collision sends the agent back, and no numbers. The exit's place
(the upper-right corner, on the track's corner), the obstacle's direction and start
({task.mv_plen[k]} cells round, one cell per step), the rewards ({_rewards(task.config)})
and the learner are ours.

![reward curves and convergence](reward_curves.png)

![visit heat maps](heatmaps.png)

![layout](layout.png)

Files: `results.csv`, `tests.csv`, `convergence.csv` (share of trials optimal at each
check), figures."""
    run.write_report([head, text])
    shutil.rmtree(run.cache_dir, ignore_errors=True)  # kept until the report is written
    metrics = {"wall_time_s": round(run.wall(), 3), "trials": trials, "episodes": episodes,
               "python_ms_per_episode": py_ms, "python_us_per_move": py_us_move}
    for r in rows:
        for key in ("final_optimal_share", "converged_share", "converged_median",
                    "settled_median", "collisions_mean", "reward_mean", "kernel_ms_per_episode"):
            metrics[f"{r['state']}_{r['condition']}_{key}"] = float(r[key])
    for t in tests:
        metrics[f"test_{t['state']}_{t['measure'].split()[0]}_{t['measure'].split()[-1]}_p_holm"] = t["p_holm"]
    return metrics


# ------------------------------------------------------------------ report: airports
#: Airports: the study-2 learner with a learning rate decaying per episode, so the
#: tables settle while the threat moves at random (one run each of 4 trials on
#: ``airport_pier`` with decay 1, 0.9998 and 0.9999 was looked at before this was fixed:
#: with a constant rate the greedy routes loop or wander).
AIRPORT_Q = QConfig(alpha=0.1, gamma=0.99, alpha_decay=0.9998)
#: The airports' learner candidates, fixed before the runs: name -> (learner, task
#: settings, episodes as a multiple of the study's 25000, what departs from the study's
#: text ("" = nothing)). Each runs collab with :data:`AIRPORT_GRID_TRIALS` trials per
#: terminal; :func:`airport_pick` picks the one the main conditions run with. Why these:
#: the greedy route is read off a table learnt under a randomly moving threat, where
#: one death shifts a value by alpha * 100 while routes one move apart differ by about
#: 1.4 in value (gamma 0.99); so the candidates vary how long values keep averaging
#: (the learning-rate schedule, the episodes), how long alternatives keep being tried
#: (the exploration schedule, an optimistic start: the study "initialize[s] Q(s, a)
#: arbitrarily"; its values along a route are positive, so a start at 0 is pessimistic
#: and an untried move is never taken again once exploration fades), and two readings of
#: the text (a death ends the episode; the state is the agent's cell).
AIRPORT_CANDIDATES = {
    "study schedule": (AIRPORT_Q, {}, 1, ""),
    "constant alpha": (STUDY2_Q, {}, 1, ""),
    "alpha decay 0.9996": (replace(AIRPORT_Q, alpha_decay=0.9996), {}, 1, ""),
    "optimistic start": (replace(AIRPORT_Q, q_init=100.0), {}, 1, ""),
    "4x episodes": (replace(AIRPORT_Q, alpha_decay=float(AIRPORT_Q.alpha_decay ** 0.25)), {},
                    4, ""),
    "epsilon decay 0.99995": (replace(AIRPORT_Q, eps_decay=0.99995), {}, 1,
                              "epsilon decays by 0.99995 per episode, not 0.9999"),
    "epsilon decay 0.99999": (replace(AIRPORT_Q, eps_decay=0.99999), {}, 1,
                              "epsilon decays by 0.99999 per episode, not 0.9999"),
    "epsilon decay 0.99999, optimistic start": (
        replace(AIRPORT_Q, eps_decay=0.99999, q_init=100.0), {}, 1,
        "epsilon decays by 0.99999 per episode, not 0.9999"),
    "end rule": (AIRPORT_Q, {"rules": "end"}, 1,
                 "a death ends the agent's episode instead of sending it back to the start"),
    "cell state": (AIRPORT_Q, {"obs": "cell"}, 1,
                   "the state is the agent's cell, not its distances to target and threat"),
}
#: The second round of candidates, fixed after the first round (above) missed
#: :data:`AIRPORT_TARGET` and before any of these ran; both rounds are run and published
#: and the pick is by the same rule over all of them. Why these: the first round's best
#: ends at alpha = 0.1 x 0.9998^25000 = 0.0067, so one death still shifts a value by about
#: 0.67 against the 1.4 between routes one move apart, and its greedy routes flicker
#: between the optimum and one move more from check to check. So the round learns 4 x
#: longer (the study's "learn until" convergence, not its 25000 episodes) with the
#: first round's best exploration, and lets the learning rate end lower: at the same
#: 0.0067 (the longer run alone), at 0.001 and at 0.0001; one more keeps epsilon's
#: decay scaled to the 4 x run (0.5 x 0.99999^25000 = 0.39 at its end).
AIRPORT_SECOND_ROUND = {
    "4x episodes, epsilon decay 0.99999": (
        replace(AIRPORT_Q, alpha_decay=float(AIRPORT_Q.alpha_decay ** 0.25), eps_decay=0.99999),
        {}, 4, "epsilon decays by 0.99999 per episode, not 0.9999"),
    "4x episodes, epsilon decay 0.99999, final alpha 0.001": (
        replace(AIRPORT_Q, alpha_decay=float(0.01 ** (1 / 100_000)), eps_decay=0.99999),
        {}, 4, "epsilon decays by 0.99999 per episode, not 0.9999"),
    "4x episodes, epsilon decay 0.99999, final alpha 0.0001": (
        replace(AIRPORT_Q, alpha_decay=float(0.001 ** (1 / 100_000)), eps_decay=0.99999),
        {}, 4, "epsilon decays by 0.99999 per episode, not 0.9999"),
    "4x episodes, epsilon decay 0.9999975, final alpha 0.001": (
        replace(AIRPORT_Q, alpha_decay=float(0.01 ** (1 / 100_000)),
                eps_decay=float(0.99999 ** 0.25)),
        {}, 4, "epsilon decays by 0.9999975 per episode, not 0.9999"),
}
AIRPORT_CANDIDATES.update(AIRPORT_SECOND_ROUND)
#: Trials per terminal of each candidate (collab).
AIRPORT_GRID_TRIALS = 10
#: The share of trials whose collaborative greedy route should be the BFS optimum.
AIRPORT_TARGET = 0.9


def _mean_finite(vals) -> float:
    """The mean of the finite values, NaN when there are none."""
    v = np.asarray(vals, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else float("nan")


def airport_pick(shares: dict[str, dict[str, float]]) -> str:
    """The candidate the airports' main conditions run with, by the rule fixed before the
    runs: the highest share of collab trials whose greedy route is the BFS optimum in its
    worst terminal; ties go to a candidate that keeps to the study's text, then to the
    higher mean share over the terminals, then to the earlier in
    :data:`AIRPORT_CANDIDATES`. ``shares``: candidate -> terminal -> share."""
    order = list(AIRPORT_CANDIDATES)
    return max(shares, key=lambda n: (min(shares[n].values()),
                                      not AIRPORT_CANDIDATES[n][3],
                                      float(np.mean(list(shares[n].values()))),
                                      -order.index(n)))


@study_report("evacuation-airports",
              "multi-agent evacuation study 2: three airport terminals with a random moving "
              "threat, collab vs independent: convergence of the greedy route to the BFS optimum, "
              "reward curves")
def run_airports(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                 address: str | None = None, run: ReportRun | None = None,
                 **_ignored) -> dict:
    from statsmodels.stats.multitest import multipletests

    trials, episodes, checks = (2, 1500, 5) if quick else (20, 25000, 50)
    var_trials = 2 if quick else AIRPORT_GRID_TRIALS
    max_steps = 2000
    conds = ("collab", "independent", "summary")
    base = {"max_steps": max_steps}
    # 1. the candidates (collab), every one run; 2. the main conditions at the pick
    vruns = {}
    for factor in sorted({v[2] for v in AIRPORT_CANDIDATES.values()}):
        vruns.update(run_convergence(
            {(a, v): (a, "collab", q, {**base, **tk}, "out_of_sight")
             for a in AIRPORTS for v, (q, tk, f, _) in AIRPORT_CANDIDATES.items()
             if f == factor}, var_trials, factor * episodes, checks, seed, run=run))
    cand_share = {v: {a: float(np.mean([x["final_optimal"] for x in vruns[(a, v)]["rows"]]))
                      for a in AIRPORTS} for v in AIRPORT_CANDIDATES}
    pick = airport_pick(cand_share)
    pick_q, pick_tk, pick_f, pick_departs = AIRPORT_CANDIDATES[pick]
    specs = {(a, c): (a, c, pick_q, {**base, **pick_tk}, "out_of_sight")
             for a in AIRPORTS for c in conds}
    runs = run_convergence(specs, trials, pick_f * episodes, checks, seed, run=run)
    episodes_main = pick_f * episodes
    variants = {v: (q, tk) for v, (q, tk, _, _) in AIRPORT_CANDIDATES.items()}

    def summary(r):
        rows = r["rows"]
        ok = [x["final_route"] for x in rows if x["final_route"] >= 0]
        conv = np.array([x["converged_episode"] for x in rows], dtype=float)
        return dict(
            trials=len(rows), episodes=r["episodes"], bfs=rows[0]["optimum"],
            optimal_share=float(np.mean([x["final_optimal"] for x in rows])),
            route_mean=float(np.mean(ok)) if ok else float("nan"),
            gap_mean=float(np.mean(ok) - rows[0]["optimum"]) if ok else float("nan"),
            route_found_share=len(ok) / len(rows),
            converged_share=float(np.isfinite(conv).mean()),
            converged_median=float(np.nanmedian(conv)) if np.isfinite(conv).any() else np.nan,
            greedy_exit_share=float(np.mean([x["final_exit_share"] for x in rows])),
            reward_mean=float(np.mean([x["reward"] for x in rows])),
            final_reward_mean=float(np.mean([x["final_reward"] for x in rows])),
            early_reward_mean=float(np.mean(r["reward"][: max(len(r["reward"]) // TAIL_DIVISOR, 1)])),
            deaths_mean=float(np.mean([x["deaths"] for x in rows])),
            time_mean=float(np.mean([x["time"] for x in rows])))

    rows = [dict(layout=a, condition=c, sharing=CONDITION_SHARING[c], **summary(runs[(a, c)]))
            for a in AIRPORTS for c in conds]
    run.write_csv("results.csv", rows, tuple(rows[0]), **CSV)
    vrows = [dict(layout=a, variant=v, alpha=q.alpha, alpha_decay=q.alpha_decay,
                  eps_decay=q.eps_decay, q_init=q.q_init,
                  rules=tk.get("rules", "restart"), obs=tk.get("obs", "distance"),
                  departs=AIRPORT_CANDIDATES[v][3], picked=v == pick,
                  **summary(vruns[(a, v)]))
             for v, (q, tk) in variants.items() for a in AIRPORTS]
    vcols = ("layout", "variant", "picked", "alpha", "alpha_decay", "eps_decay", "q_init",
             "rules", "obs", "departs", "trials", "episodes", "optimal_share", "route_mean",
             "gap_mean", "route_found_share", "greedy_exit_share", "final_reward_mean")
    run.write_csv("variants.csv", vrows, vcols, **CSV)
    curve_rows = []
    for (a, c), r in runs.items():
        for j in range(checks):
            ok = [v for v in r["routes"][:, j] if v >= 0]
            curve_rows.append(dict(layout=a, condition=c, episode=(j + 1) * r["chunk"],
                                   optimal_share=float(r["optimal"][:, j].mean()),
                                   route_mean=float(np.mean(ok)) if ok else float("nan"),
                                   route_found_share=len(ok) / trials,
                                   exit_share=float(r["exits"][:, j].mean())))
    run.write_csv("curves.csv", curve_rows, tuple(curve_rows[0]), **CSV)
    tests = []
    for a in AIRPORTS:
        t = convergence_test(runs[(a, "collab")], runs[(a, "independent")], episodes_main)
        tests.append(dict(layout=a, **t))
    holm = multipletests([t["p"] for t in tests], method="holm")[1]
    for t, ph in zip(tests, holm):
        t["p_holm"] = float(ph)
    run.write_csv("tests.csv", tests, tuple(tests[0]), **CSV)

    plt = pyplot()
    fig, axes = plt.subplots(3, len(AIRPORTS), figsize=(5 * len(AIRPORTS), 9), sharex=True)
    for j, a in enumerate(AIRPORTS):
        for c in conds:
            r = runs[(a, c)]
            xs = (np.arange(checks) + 1) * r["chunk"]
            axes[0, j].plot(np.arange(len(r["reward"])) * r["block"], r["reward"], label=c)
            axes[1, j].plot(xs, r["optimal"].mean(axis=0), label=c)
            gap = [np.mean([v for v in r["routes"][:, k] if v >= 0] or [np.nan])
                   - r["rows"][0]["optimum"] for k in range(checks)]
            axes[2, j].plot(xs, gap, label=c)
        axes[0, j].set_title(f"{a}: reward per episode")
        axes[1, j].set_title("share of trials: greedy route = BFS optimum")
        axes[2, j].set_title("greedy route - BFS (moves, routes that exit)")
        axes[2, j].set_xlabel("episode")
    axes[0, 0].legend()
    fig.tight_layout()
    run.figure(fig, "reward_curves.png", dpi=110)
    _layouts_figure(run, {a: dict(task=runs[(a, "collab")]["task"],
                                  bfs=runs[(a, "collab")]["rows"][0]["optimum"])
                          for a in AIRPORTS}, AIRPORTS,
                    lambda a, bfs: f"{a} (BFS {bfs} s)", (5 * len(AIRPORTS), 3.6))
    fig, axes = plt.subplots(2, len(AIRPORTS), figsize=(5 * len(AIRPORTS), 6.5))
    for j, a in enumerate(AIRPORTS):
        for i, c in enumerate(("collab", "independent")):
            axes[i, j].imshow(np.log1p(runs[(a, c)]["visits"]), origin="lower", cmap="viridis")
            axes[i, j].set_title(f"{a} {c}: log(visits + 1)")
            axes[i, j].axis("off")
    fig.tight_layout()
    run.figure(fig, "heatmaps.png", dpi=120)

    tasks = {a: runs[(a, "collab")]["task"] for a in AIRPORTS}
    first = tasks[AIRPORTS[0]]
    head = _study_header(
        run, "Multi-agent evacuation, study 2: three airport terminals",
        budget=f"{len(AIRPORT_CANDIDATES)} learner candidates x {var_trials} trials per "
               f"terminal (collab), then {trials} trials x {episodes_main} episodes per "
               f"terminal x condition at the picked one, {first.n_agents} agents, at most "
               f"{max_steps} moves per episode, the greedy route checked {checks} times "
               f"per trial{' (QUICK run)' if quick else ''}",
        seeds=f"trial k uses seed {_trial_seed(seed, 0)} + k (chunk c: + 100003 c)",
        q=pick_q,
        task=f"terminals (check-in, security lanes, concourses, gate lounges) "
             f"{_rooms(tasks.values())}; {_rules(first)}")
    table = md_table(
        ["terminal", "condition", "greedy route = BFS", "route (moves)", "BFS", "gap",
         "route found", "optimal and stays", "by (median ep.)", "greedy exits (threat on)",
         "reward", "first 10 % reward", "last 10 % reward", "deaths"],
        [[r["layout"], r["condition"], r["optimal_share"], r["route_mean"], r["bfs"],
          r["gap_mean"], r["route_found_share"], r["converged_share"], r["converged_median"],
          r["greedy_exit_share"], r["reward_mean"], r["early_reward_mean"],
          r["final_reward_mean"], r["deaths_mean"]] for r in rows])
    ttable = md_table(["terminal", "collab median", "independent median", "mean difference",
                       "trials collab sooner", "trials independent sooner", "p (Wilcoxon)",
                       "p (Holm)"],
                      [[t["layout"], t["median_a"], t["median_b"], t["mean_diff"], t["a_faster"],
                        t["b_faster"], fmt_p(t["p"]), fmt_p(t["p_holm"])] for t in tests])
    vtable = md_table(
        ["candidate (collab)", "round", "alpha", "alpha decay", "epsilon decay", "Q init", "episodes",
         *[f"greedy = BFS, {a}" for a in AIRPORTS], "worst terminal", "mean gap (moves)",
         "greedy exits (threat on, mean)", "departs from the study's text"],
        [[f"**{v}** (picked)" if v == pick else v, 2 if v in AIRPORT_SECOND_ROUND else 1,
          q.alpha, f"{q.alpha_decay:.6g}",
          f"{q.eps_decay:.6g}", q.q_init, AIRPORT_CANDIDATES[v][2] * episodes,
          *[cand_share[v][a] for a in AIRPORTS], min(cand_share[v].values()),
          _mean_finite([r["gap_mean"] for r in vrows if r["variant"] == v]),
          float(np.mean([r["greedy_exit_share"] for r in vrows if r["variant"] == v])),
          AIRPORT_CANDIDATES[v][3] or "no"]
         for v, (q, tk) in variants.items()])
    n_first = len(AIRPORT_CANDIDATES) - len(AIRPORT_SECOND_ROUND)
    first_best = airport_pick({v: cand_share[v] for v in list(AIRPORT_CANDIDATES)[:n_first]})
    first_q = AIRPORT_CANDIDATES[first_best][0]
    alpha_end = first_q.alpha * first_q.alpha_decay ** (AIRPORT_CANDIDATES[first_best][2]
                                                         * episodes)
    bfs0, g, cfg0 = rows[0]["bfs"], first_q.gamma, first.config

    def route_value(n):  # -1 per move, the exit reward on the n-th move, discounted
        return cfg0.step_reward * (1 - g ** n) / (1 - g) + cfg0.exit_reward * g ** (n - 1)

    move_gap = route_value(bfs0) - route_value(bfs0 + 1)
    last_k = max(checks // 5, 2)
    flicker = float(np.mean([len(set(tr[-last_k:])) > 1 for a in AIRPORTS
                             for tr in vruns[(a, first_best)]["routes"].tolist()]))
    first_met = min(cand_share[first_best].values()) >= AIRPORT_TARGET
    pick_note = ("it keeps to the study's text" if not pick_departs
                 else f"it departs from the study's text: {pick_departs}")
    get = {(r["layout"], r["condition"]): r for r in rows}
    share = {a: get[(a, "collab")]["optimal_share"] for a in AIRPORTS}
    sooner = [t for t in tests if t["median_a"] < t["median_b"] and t["p_holm"] < SIGNIFICANCE]
    conv_note = (
        "The study's airport finding: both conditions \"achieve similar results after 25000 "
        "episodes or so\" and \"the collaboration case converges much faster\". Here the "
        "collaborative greedy routes become the BFS optimum and stay so at a median of "
        + ", ".join(f"{_num(t['median_a'])} ({t['layout']})" for t in tests)
        + f" episodes ({episodes_main} per trial), no collaboration at "
        + ", ".join(f"{_num(t['median_b'])}" for t in tests)
        + ". Collaboration converging sooner: "
        + ("**holds** in " + ", ".join(t["layout"] for t in sooner) if sooner else
           f"**does not hold** (no terminal with a lower collab median at Holm p < "
           f"{fmt(SIGNIFICANCE, 2)})") + ".")
    met = all(v >= AIRPORT_TARGET for v in share.values())
    text = f"""Conditions: `collab` = one shared table (Algorithm 2), `independent` = two
agents exploring independently, a table each (the study: "the two agents explored
environment independently without any collaboration"), `summary` = own tables, act on the
average.

**The route and its optimum.** The threat moves at random, so no single path is best in
every episode. A trial's **greedy route** is the path agent 0 takes following its table
with epsilon = 0 while no threat is in sight (the states of the `distance` observation
with the threat out of its window: the route a map shown to evacuees would draw); it is
held to the **BFS optimum**, the shortest path of the terminal without the threat. Moves
are the grid's (8 directions; a diagonal move that would cut the corner of a wall or
obstacle cell is not allowed, in the BFS and in the env alike). A route that loops or
takes over 4 x BFS moves is "not found". "greedy exits (threat on)": share of 5 greedy
episodes with the threat moving that reach the exit.

{table}

Collaborative greedy routes equal the BFS optimum in
{", ".join(f"{fmt(v, pct=True)} ({a})" for a, v in share.items())} of trials: the target of
{fmt(AIRPORT_TARGET, pct=True)} in every terminal {"is met" if met else "is **not** met"}.

Episodes until the greedy route is the BFS optimum and stays so, collab against
independent, paired by seed (Wilcoxon signed-rank; trials that never get there count as the
budget plus one check; Holm over the {len(tests)} terminals):

{ttable}

{conv_note}

**The learner, picked in the open.** The study gives no learning rate, discount or
initial values for the airports. Before the runs, {n_first} learner
candidates and the rule to pick one were fixed in code (`AIRPORT_CANDIDATES`,
`airport_pick`): every candidate runs the collab condition with {var_trials} trials per
terminal; the pick is the candidate with the highest share of trials whose greedy route
is the BFS optimum in its worst terminal (ties: one that keeps to the study's text, then
the higher mean over the terminals, then the earlier in the list). The best of those
{n_first} ({first_best}: {fmt(min(cand_share[first_best].values()), pct=True)} in its worst
terminal) {"met" if first_met else "missed"} the target of {fmt(AIRPORT_TARGET, pct=True)}: its learning rate ends at
{fmt(alpha_end, 4)}, where one death ({_num(first.config.death_reward)}) still moves a
value by {fmt(alpha_end * abs(first.config.death_reward), 2)} against the
{fmt(move_gap, 2)} between routes of {bfs0} and {bfs0 + 1} moves (gamma {first_q.gamma}), and its
greedy route still changes within the last {last_k} checks in {fmt(flicker, pct=True)} of its trials. So a second round of {len(AIRPORT_SECOND_ROUND)} candidates
(`AIRPORT_SECOND_ROUND`, round 2 below) was fixed before any of it ran: 4 x the episodes
with a learning rate ending lower. Both rounds are run and shown, and the pick is by the
same rule over all {len(AIRPORT_CANDIDATES)}. Every candidate:

{vtable}

Picked: **{pick}** ({pick_note}); the first table of this report is that learner with {trials}
trials per condition.

**What is traced and what is guessed.** The study shows its three airport maps as
pictures only; its text gives two agents, the exit at the upper right, a threat starting
at a random place and moving in a random direction every step, the reward scheme of
study 1, and reward curves that both conditions "successfully converge to the optimal
evacuation policy" after about 25000 episodes. Everything else of our terminals is
guessed: the sizes ({_num(first.grid.nx)} x {_num(first.grid.ny)} m), walls, doors,
counters and gates of a pier, a linear and a satellite terminal, the threat's size (one
cell with the study-1 danger ring), the rewards ({_rewards(first.config)}) and the
learner (the picked candidate: alpha = {pick_q.alpha} decaying by {pick_q.alpha_decay:.6g}
per episode, gamma = {pick_q.gamma}, epsilon = {pick_q.eps0} x {pick_q.eps_decay:.6g}^episode,
tables starting at {_num(pick_q.q_init)}).

![reward and convergence curves](reward_curves.png)

![layouts](layouts.png)

![heat maps](heatmaps.png)

Files: `results.csv`, `curves.csv` (at each check: share optimal, mean route, exit share),
`tests.csv`, `variants.csv`, figures. Kernel time of the main conditions:
{fmt(sum(r["kernel_s"] for r in runs.values()), 1)} s."""
    run.write_report([head, text])
    shutil.rmtree(run.cache_dir, ignore_errors=True)  # kept until the report is written
    metrics = {"wall_time_s": round(run.wall(), 3), "trials": trials,
               "episodes": episodes_main, "candidate_trials": var_trials,
               "picked_worst_terminal_share": min(cand_share[pick].values())}
    for v in AIRPORT_CANDIDATES:
        for a in AIRPORTS:
            metrics[f"candidate_{v.replace(' ', '_').replace(',', '')}_{a}_optimal_share"] = \
                cand_share[v][a]
    for r in rows:
        for k in ("optimal_share", "gap_mean", "converged_share", "greedy_exit_share",
                  "reward_mean", "final_reward_mean"):
            metrics[f"{r['layout']}_{r['condition']}_{k}"] = float(r[k])
    for t in tests:
        metrics[f"test_{t['layout']}_p_holm"] = t["p_holm"]
    return metrics


# ------------------------------------------------------------------ physical layer
def _evac_ppo_kwargs() -> dict:
    # SB3's defaults (lr 3e-4, 10 epochs, clip 0.2) learnt to evacuate by 30k agent-steps
    # and then oscillated between evacuating and dying (evaluations 1.0, 0.1, 0.0, 0.9 of
    # robots out at 30k-120k). Smaller, fewer updates and a death penalty of -20 still
    # ended at 0.5 at 150k (1.0 at 30k-120k): the policy learnt to cut past danger
    # corners; the env's near-danger cost (k_near) removes that incentive.
    # log_std_init -1 (exploration std 0.37 instead of SB3's 1.0): with std 1.0 the
    # Gaussian's mean drifts beyond the [-1, 1] command bounds (|mean| 1.9-2.5 along a
    # whole episode of the 150k model, whose std had stayed at 0.98), where the env clips
    # it. The sampled commands the policy is trained on, clip(mean + noise), then average
    # far inside the bounds while the greedy command clip(mean) sits on them: that model
    # evacuated 100 % of robots acting stochastically and 10 % greedily (10 episodes,
    # simple room). With std 0.37 the two agree (100 % greedy, 95 % sampled).
    return dict(n_steps=256, batch_size=512, n_epochs=4, learning_rate=1e-4, gamma=0.99,
                gae_lambda=0.95, clip_range=0.1, ent_coef=0.0,
                policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]),
                                   log_std_init=-1.0))


#: PPO with parameter sharing (one policy, one VecEnv slot per robot) in the physical
#: simple room; 4 env copies x 2 robots = 8 slots, 2048 agent-steps per rollout;
#: death penalty -20 (the env default is -10).
EVAC_PPO_TIMESTEPS = 150_000
register_preset(Preset(
    name="evacuation-ppo",
    description="multi-agent evacuation, physical simple room: PPO, parameter sharing, 2 robots, "
                "guided (observe and follow the BFS route)",
    env_id="pz:evacuation_v0",
    env_kwargs={"layout": "simple", "k_death": -20.0},
    algo="ppo",
    algo_kwargs={"ppo": _evac_ppo_kwargs()},
    timesteps=EVAC_PPO_TIMESTEPS,
    n_copies=4,
    tags=("evacuation", "multi-agent-evacuation"),
))
register_preset(Preset(
    name="evacuation-ppo-unguided",
    description="multi-agent evacuation, physical simple room: PPO, parameter sharing, 2 robots, "
                "unguided (sensors and the exit's bearing only, straight-line progress)",
    env_id="pz:evacuation_v0",
    env_kwargs={"layout": "simple", "k_death": -20.0, "guidance": False},
    algo="ppo",
    algo_kwargs={"ppo": _evac_ppo_kwargs()},
    timesteps=EVAC_PPO_TIMESTEPS,
    n_copies=4,
    tags=("evacuation", "multi-agent-evacuation"),
))
#: The physical report's PPO variants: (name, preset). ``unguided`` is the main result
#: (the robots find the route themselves), ``guided`` the ablation that is given it.
PPO_VARIANTS = (("unguided", "evacuation-ppo-unguided"), ("guided", "evacuation-ppo"))
#: Training seeds of each PPO variant (offsets to the report's ``--seed``): three for the
#: main result and three for the ablation, so the two rows compare over seeds (each
#: 150k-step run takes about 3 min of a free core; the report trains every model afresh,
#: and an interrupted report reuses the runs its trial cache finished).
PPO_SEEDS = {"unguided": (0, 1, 2), "guided": (0, 1, 2)}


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


def physical_ppo_trial(params: dict, seed: int) -> dict:
    """Sweep trial of ``evacuation-physical``: PPO (preset ``params["preset"]``) trained
    from scratch into ``params["run_dir"]``; keeps the final model (its path and SHA-1 in
    the result), metrics and TensorBoard log."""
    from .. import trainer

    run_dir = Path(params["run_dir"])
    shutil.rmtree(run_dir, ignore_errors=True)
    cfg = trainer.resolve_config(params["preset"], run_dir, timesteps=params["timesteps"],
                                 seed=seed, eval_episodes=params["eval_episodes"],
                                 progress=False)
    t = time.perf_counter()
    trainer.train(cfg)
    wall = time.perf_counter() - t
    shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
    model = run_dir / "model.zip"
    return {"ppo_wall_s": wall, "model_path": str(model), "model_sha1": sha1_of(model)}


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


#: The physical report's crowd: robots, terminal, episodes, step cap (0.1 s steps).
CROWD_ROBOTS, CROWD_LAYOUT, CROWD_EPISODES, CROWD_MAX_STEPS = 16, "airport_pier", 10, 1200
#: Robot counts of the step-cost measurement.
STEP_COST_ROBOTS = (1, 2, 4, 8, 16, 32)


def physical_step_cost(layout: str, counts, steps: int) -> list[dict]:
    """Wall time of ``EvacuationParallelEnv.step`` (zero commands) per step and per robot
    for each robot count, after 10 warm-up steps; and the smallest start gap."""
    from mjrescue.envs.evacuation.physical import EvacuationParallelEnv

    out = []
    for n in counts:
        env = EvacuationParallelEnv(layout=layout, n_agents=n, max_steps=steps + 20)
        env.reset(seed=0)
        p = env.positions()
        gap = float(np.min(np.linalg.norm(p[:, None] - p[None], axis=-1) + 1e9 * np.eye(n)))
        zero = np.zeros(2, np.float32)
        for _ in range(10):
            env.step({a: zero for a in env.agents})
        t0 = time.perf_counter()
        k = 0
        while k < steps and env.agents:
            env.step({a: zero for a in env.agents})
            k += 1
        dt = (time.perf_counter() - t0) / max(k, 1)
        env.close()
        out.append(dict(robots=n, us_per_step=1e6 * dt, us_per_robot=1e6 * dt / n,
                        min_start_gap_m=gap if n > 1 else float("nan"), steps=k))
    return out


@study_report("evacuation-physical",
              "multi-agent evacuation study's layouts in MuJoCo: PPO (parameter sharing) and "
              "Q-table waypoints in the physical simple room; evacuated fraction, evacuation "
              "time, deaths")
def run_physical(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                 address: str | None = None, run: ReportRun | None = None,
                 **_ignored) -> dict:
    """PPO unguided (main) and guided (ablation), seeds ``PPO_SEEDS``, beside the grid
    layer's Q-table routes, the BFS route (``evac_guide``) and random commands.

    What the robots sense (``evacuation_v0`` observation): unguided, their 8 range rays
    (neighbours and obstacles), the danger sensor (offset to the nearest danger area
    within ``sensor_range``), their own velocity and position, and the exit's bearing and
    straight-line distance; guided, the same with the bearing and distance replaced by
    the BFS guidance vector and the geodesic distance. Reward per robot: progress (the
    decrease of the straight-line distance to the exit unguided, of the geodesic distance
    guided) + ``k_exit`` on reaching the exit + ``k_death`` on entering a danger area
    (the robot's episode ends) + ``k_step`` per step + the near-danger cost ``k_near``.
    """
    from mjrescue.envs.evacuation.physical import EvacuationConfig, EvacuationParallelEnv

    from .. import trainer
    from ..factory import load_policy

    timesteps = 6_000 if quick else EVAC_PPO_TIMESTEPS
    episodes = 5 if quick else 50
    layouts = ("simple",) if quick else ("simple", "complex")
    eval_episodes = 3 if quick else 5
    seeds = {v: [seed + k for k in (ks[:1] if quick else ks)] for v, ks in PPO_SEEDS.items()}
    # every step is a sweep trial cached in DIR/.trials until the report is written, so a
    # rerun after an interruption redoes only what did not finish. 1. PPO with parameter
    # sharing, through the project trainer, into DIR/ppo/<variant>_<seed> (fresh runs: a
    # report reproduces from scratch; a cached PPO trial counts only while its model.zip
    # is still there); on the report's backend (one process each), in this one if quick
    models, cfgs = [], {}
    for variant, preset in PPO_VARIANTS:
        for s in seeds[variant]:
            d = run.out / "ppo" / f"{variant}_{s}"
            cfgs[variant] = trainer.resolve_config(preset, d, timesteps=timesteps, seed=s,
                                                   eval_episodes=eval_episodes,
                                                   progress=False)
            models.append(dict(variant=variant, preset=preset, seed=s, run_dir=d))
    ppo_trials = [Trial(f"ppo/{m['variant']}/{m['seed']}", dict(
        preset=m["preset"], run_dir=str(m["run_dir"]), timesteps=timesteps,
        eval_episodes=eval_episodes), m["seed"]) for m in models]
    run.forget_stale(physical_ppo_trial, ppo_trials, "model_path")
    ppo_done = run.trials(physical_ppo_trial, ppo_trials, local=quick, desc="PPO")
    for m, r in zip(models, ppo_done):
        m["wall_s"] = r["ppo_wall_s"]
    # 2. evaluations, one trial per layout x controller; grid Q-tables (shared table)
    # drive the robots cell to cell
    eval_seed = 100_000 + seed
    qcfg = STUDY2_Q
    q_eps = 500 if quick else PAPER_EPISODES
    base_kw = dict(cfgs["guided"].env_kwargs)
    trials, names = [], []
    for layout in layouts:
        kw = {**base_kw, "layout": layout}
        common = dict(layout=layout, env_kwargs=kw, episodes=episodes)
        if layout == "simple":
            for m in models:
                trials.append(Trial(f"{layout}/ppo/{m['variant']}/{m['seed']}", dict(
                    common, env_kwargs=dict(cfgs[m["variant"]].env_kwargs),
                    controller="ppo", run_dir=str(m["run_dir"])), eval_seed))
                names.append(f"ppo {m['variant']}, seed {m['seed']} ({timesteps} agent-steps)")
        for safe in (True, False):
            trials.append(Trial(f"{layout}/q-table/safe={safe}", dict(
                common, controller="q-table", safe=safe, q_episodes=q_eps, q=asdict(qcfg),
                q_seed=seed), eval_seed))
            names.append(f"q-table waypoints ({q_eps} grid episodes"
                         f"{', safe corners' if safe else ''})")
        for ctl in ("evac_guide", "random"):
            trials.append(Trial(f"{layout}/{ctl}", dict(common, controller=ctl), eval_seed))
            names.append(ctl)
    # 3. a crowd: CROWD_ROBOTS robots in an airport terminal, guided, in the same sweep
    crowd_eps = 1 if quick else CROWD_EPISODES
    crowd_kw = {**base_kw, "layout": CROWD_LAYOUT, "n_agents": CROWD_ROBOTS,
                "max_steps": CROWD_MAX_STEPS}
    trials.append(Trial(f"crowd/{CROWD_LAYOUT}/evac_guide/{CROWD_ROBOTS}", dict(
        layout=CROWD_LAYOUT, env_kwargs=crowd_kw, episodes=crowd_eps, controller="evac_guide"),
        eval_seed))
    names.append(f"evac_guide, {CROWD_ROBOTS} robots")
    done = run.trials(physical_eval_trial, trials, local=quick, desc="evaluations")
    cost = physical_step_cost(CROWD_LAYOUT, (1, CROWD_ROBOTS) if quick else STEP_COST_ROBOTS,
                              20 if quick else 200)
    run.write_csv("step_cost.csv", cost, tuple(cost[0]), **CSV)
    skip = {"key", "seed", "env_kwargs", "run_dir", "safe", "q_episodes", "q", "q_seed",
            "controller", "wall_s"}
    rows = [dict(layout=r["layout"], controller=name,
                 **{k: v for k, v in r.items() if k not in skip and k != "layout"})
            for r, name in zip(done, names)]
    for m, r in zip(models, rows):  # the PPO rows come first, in the order of models
        m["row"] = r
    cols = ("layout", "controller", "episodes", "evacuated_fraction", "all_evacuated_share",
            "evacuation_time_s", "deaths", "time_in_danger_s", "episode_time_s", "mean_return")
    run.write_csv("results.csv", rows, cols, **CSV)
    # the PPO variants over their seeds: mean and SD of the per-model values
    summary_keys = ("evacuated_fraction", "all_evacuated_share", "evacuation_time_s",
                    "deaths", "mean_return")
    summary = []
    for variant, preset in PPO_VARIANTS:
        ms = [m for m in models if m["variant"] == variant]
        row = dict(variant=variant, preset=preset, seeds=len(ms),
                   models_meeting_target=sum(m["row"]["all_evacuated_share"] >= PPO_TARGET
                                             for m in ms),
                   wall_s_mean=float(np.mean([m["wall_s"] for m in ms])))
        for k in summary_keys:
            vals = np.array([m["row"][k] for m in ms], dtype=float)
            fin = vals[np.isfinite(vals)]
            row[f"{k}_mean"] = float(fin.mean()) if len(fin) else float("nan")
            row[f"{k}_sd"] = float(fin.std(ddof=1)) if len(fin) > 1 else float("nan")
            row[f"{k}_n"] = len(fin)
        summary.append(row)
    run.write_csv("ppo_summary.csv", summary, tuple(summary[0]), **CSV)

    # a frame of the scene with the first unguided PPO model's robots mid-way
    main = models[0]
    policy = load_policy(main["run_dir"])
    plt = pyplot()
    env = EvacuationParallelEnv(**{**cfgs[main["variant"]].env_kwargs,
                                   "render_mode": "rgb_array"})
    obs, _ = env.reset(seed=eval_seed)
    policy.reset(env)
    for _ in range(60):
        if not env.agents:
            break
        obs, *_ = env.step(policy(obs))
    frame = env.render()
    dt, n_rays, n_robots = env.dt, env.agent_spec.n_rays, env.n
    env.close()
    save_image(run.path("scene_ppo.png"), frame)
    import csv as _csv

    # the trainer's periodic evaluations: share of robots out
    for m in models:
        with open(m["run_dir"] / "metrics.csv") as fh:
            curve = list(_csv.DictReader(fh))
        m["evals"] = [(int(float(r["timesteps"])), float(r["evacuated_fraction"]))
                      for r in curve]
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    colours = {"unguided": "tab:blue", "guided": "tab:orange"}
    for m in models:
        ax.plot([t for t, _ in m["evals"]], [v for _, v in m["evals"]], "o-", ms=3,
                color=colours[m["variant"]], alpha=0.8,
                label=f"{m['variant']}, seed {m['seed']}")
    ax.set_ylabel("evacuated share of robots (eval)")
    ax.set_xlabel("agent-steps")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("PPO, physical simple room")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    run.figure(fig, "ppo_learning.png", dpi=120)

    hp = ", ".join(f"{k}={v}" for k, v in cfgs["guided"].algo_kwargs.items())
    ec = EvacuationConfig(**base_kw)
    walls = ", ".join(f"{m['variant']} {m['seed']}: {fmt(m['wall_s'], 1)}" for m in models)
    head = run.header(
        "Evacuation in physics (the multi-agent evacuation study's layouts in MuJoCo)",
        budget=f"PPO {timesteps} agent-steps per model, "
               f"{', '.join(f'{v} {len(seeds[v])} seeds' for v, _ in PPO_VARIANTS)} (presets "
               f"{', '.join(f'`{p}`' for _, p in PPO_VARIANTS)}: "
               f"{cfgs['guided'].n_copies} env copies x {n_robots} robots, parameter "
               f"sharing); evaluation {episodes} episodes per controller"
               f"{' (QUICK run)' if quick else ''}",
        seeds=f"PPO {'; '.join(f'{v} ' + ', '.join(map(str, seeds[v])) for v, _ in PPO_VARIANTS)}; evaluation "
              f"{eval_seed}..{eval_seed + episodes - 1}",
        extra=[(f"PPO: {hp}; env {cfgs['guided'].env_kwargs} (unguided: "
                f"{cfgs['unguided'].env_kwargs}); PPO wall time per model (s): {walls}"),
               (f"task: `evacuation_v0` (`mjrescue/Evacuation-v0`): the grid layouts compiled "
                f"to MJCF, {n_robots} point-mass robots (radius {_num(ec.agent_radius)} m, up "
                f"to {_num(ec.max_speed)} m/s per axis, dt {_num(dt)} s), {n_rays} range rays, "
                "static threats with their danger ring as zones: a robot whose centre enters "
                "one dies (study-1 rule); exit = the upper-right cell; at most "
                f"{_num(ec.max_steps * dt)} s. Metrics per episode: `evacuated_fraction` "
                "(robots out), `evacuation_time_s` (last robot out; mean over the episodes in "
                "which all got out), `deaths`, `time_in_danger_s`")])
    table = md_table(
        ["layout", "controller", "robots out", "episodes all out", "evacuation time (s)",
         "deaths / episode", "time in danger (s)", "return / robot"],
        [[r["layout"], r["controller"], r["evacuated_fraction"], r["all_evacuated_share"],
          r["evacuation_time_s"], r["deaths"], r["time_in_danger_s"], r["mean_return"]]
         for r in rows])

    def _ms(row, k):
        if row[f"{k}_n"] == 0:
            return "n/a"
        sd = row[f"{k}_sd"]
        return fmt(row[f"{k}_mean"], 3) + ("" if not np.isfinite(sd) else f" ± {fmt(sd, 3)}")

    sum_table = md_table(
        ["PPO variant", "seeds", "robots out", "episodes all out", "evacuation time (s)",
         "deaths / episode", "return / robot",
         f"models with >= {fmt(PPO_TARGET, pct=True)} all out"],
        [[r["variant"], r["seeds"], _ms(r, "evacuated_fraction"),
          _ms(r, "all_evacuated_share"),
          _ms(r, "evacuation_time_s") + ("" if r["evacuation_time_s_n"] == r["seeds"]
                                         else f" ({r['evacuation_time_s_n']} models)"),
          _ms(r, "deaths"), _ms(r, "mean_return"), r["models_meeting_target"]]
         for r in summary])
    target = f"{fmt(PPO_TARGET, 1)} of the robots out"

    def _learning(m) -> str:
        evals = m["evals"]
        hist = ", ".join(f"{t}: {fmt(v, 1)}" for t, v in evals)
        first = next((i for i, (_, v) in enumerate(evals) if v >= PPO_TARGET), None)
        if not evals:
            verdict = "no periodic evaluation"
        elif first is None:
            verdict = f"never {target}"
        else:
            dips = [t for t, v in evals[first:] if v < PPO_TARGET]
            verdict = (f"{target} from {evals[first][0]} agent-steps on" if not dips else
                       f"{target} at {evals[first][0]} agent-steps, then {len(dips)} later "
                       f"evaluations below it")
        return f"- {m['variant']}, seed {m['seed']}: {hist} ({verdict})"

    by = {r["variant"]: r for r in summary}
    guide = next(r for r in rows if r["layout"] == "simple" and r["controller"] == "evac_guide")
    q_rows = {("safe" if "safe corners" in r["controller"] else "plain"): r for r in rows
              if r["layout"] == "simple" and r["controller"].startswith("q-table")}
    clipped = q_rows["plain"]["deaths"] > q_rows["safe"]["deaths"]
    u, g = by["unguided"], by["guided"]
    text = f"""## PPO: unguided (main) and guided (ablation)

{sum_table}

Mean ± SD over the models (one per seed), each model evaluated greedily on the same
{episodes} episodes (`ppo_summary.csv`; evacuation time over the models whose robots all
got out in at least one episode). **Unguided** robots sense what a robot can: their
{n_rays} range rays (neighbour and obstacle power), the danger sensor (offset to the
nearest danger area within {_num(ec.sensor_range)} m), their own velocity and position,
and the exit's bearing and straight-line distance; they are rewarded {_num(ec.k_progress)}
per metre of straight-line progress towards the exit, {_num(ec.k_exit)} on reaching it,
{_num(cfgs['unguided'].env_kwargs['k_death'])} on entering a danger area (their episode
ends), {_num(ec.k_step)} per step and the near-danger cost ({_num(ec.k_near)} per step at
the danger edge, falling to 0 at {_num(ec.near_band)} m). In this room the straight line
from the start to the exit crosses the danger area, so the route around it has to be
learnt. **Guided** robots observe the BFS guidance vector and geodesic distance instead
of the bearing and straight-line distance, and are rewarded for geodesic progress: the
route is given. Unguided PPO got all robots out in
{fmt(u['all_evacuated_share_mean'], pct=True)} of episodes on average
({u['models_meeting_target']} of {u['seeds']} models at the
{fmt(PPO_TARGET, pct=True)} target), guided PPO in
{fmt(g['all_evacuated_share_mean'], pct=True)} ({g['models_meeting_target']} of
{g['seeds']}); the BFS route (`evac_guide`) takes {fmt(guide['evacuation_time_s'], 2)} s,
unguided PPO {fmt(u['evacuation_time_s_mean'], 2)} s and guided PPO
{fmt(g['evacuation_time_s_mean'], 2)} s (means of the models with episodes all out).

The trainer's periodic evaluations ({eval_episodes} greedy episodes each; share of robots
out at agent-steps):

{chr(10).join(_learning(m) for m in models)}

Each model is the final one of its run (no pick by evaluation).

## Every controller

{table}

"robots out" is the mean share of robots that reached the exit; "episodes all out" the share
of episodes in which all did.

The Q-table rows take a table learnt on the grid layer (shared table, alpha {qcfg.alpha},
gamma {qcfg.gamma}) and let it choose each robot's next cell; a proportional controller
steers the robot to that cell's centre. On the grid a diagonal move may pass the corner of a
danger cell; a robot of finite size tracking that diagonal clips the danger area. "safe
corners" replaces such a diagonal by the safe orthogonal step first. In the simple room the
plain waypoint follower has {fmt(q_rows['plain']['deaths'], 2)} deaths per episode, with safe
corners {fmt(q_rows['safe']['deaths'], 2)}{': the clipped corners kill robots that the grid '
'policy would not lose' if clipped else ''}. `evac_guide` follows the env's guidance vector
(the BFS path with danger treated as walls); `random` is uniform random commands.

The study has no physical layer; there is nothing to set beside these numbers.

![unguided PPO robots mid-way, MuJoCo render](scene_ppo.png)

![PPO learning](ppo_learning.png)"""

    crowd = rows[-1]
    cost_md = md_table(["robots", "us per env step", "us per robot and step", "start gap (m)"],
                       [[c["robots"], c["us_per_step"], c["us_per_robot"], c["min_start_gap_m"]]
                        for c in cost])
    per = [c["us_per_robot"] for c in cost]
    fit = np.polyfit([c["robots"] for c in cost], [c["us_per_step"] for c in cost], 1)
    text += f"""

## A crowd in an airport terminal

{CROWD_ROBOTS} robots (4 to a cell, 0.5 m apart, in the start cell and the free safe cells
nearest it; the env checks that they fit) evacuate `{CROWD_LAYOUT}` with its random threat,
following `evac_guide`, {crowd_eps} episodes of at most {_num(CROWD_MAX_STEPS * dt)} s:
{fmt(crowd['evacuated_fraction'], pct=True)} of the robots out on average, all out in
{fmt(crowd['all_evacuated_share'], pct=True)} of episodes, last robot out after
{fmt(crowd['evacuation_time_s'], 1)} s (mean over the episodes in which all got out),
{fmt(crowd['deaths'], 2)} deaths per episode.

Cost of one env step (zero commands, `{CROWD_LAYOUT}`, mean of the steps timed on this
shared machine; "start gap": the smallest distance between two robots' centres at reset,
radius {_num(ec.agent_radius)} m):

{cost_md}

The cost per robot goes from {fmt(per[0], 0)} us (1 robot) to {fmt(per[-1], 0)} us
({cost[-1]['robots']} robots); a least-squares line through the per-step times gives
{fmt(fit[1], 0)} us per step plus {fmt(fit[0], 0)} us per robot.

![crowd of {CROWD_ROBOTS} robots in {CROWD_LAYOUT}](scene_crowd.png)"""
    from ..factory import ControllerPolicy

    env = EvacuationParallelEnv(**{**crowd_kw, "render_mode": "rgb_array"})
    pol = ControllerPolicy("evac_guide")
    obs, _ = env.reset(seed=eval_seed)
    pol.reset(env)
    for _ in range(150):
        if not env.agents:
            break
        obs, *_ = env.step(pol({a: obs[a] for a in env.agents}))
    save_image(run.path("scene_crowd.png"), env.render())
    env.close()
    run.write_report([head, text])
    shutil.rmtree(run.cache_dir, ignore_errors=True)  # kept until the report is written
    metrics = {"wall_time_s": round(run.wall(), 3), "ppo_timesteps": timesteps,
               **{f"ppo_{v}_seeds": len(ks) for v, ks in seeds.items()}}
    for c in cost:
        metrics[f"step_us_per_robot_{c['robots']}"] = c["us_per_robot"]
    for r in summary:
        for k in summary_keys:
            metrics[f"ppo_{r['variant']}_{k}_mean"] = r[f"{k}_mean"]
            metrics[f"ppo_{r['variant']}_{k}_sd"] = r[f"{k}_sd"]
        metrics[f"ppo_{r['variant']}_models_meeting_target"] = r["models_meeting_target"]
    for r in rows[len(models):]:
        tag = f"{r['layout']}_{r['controller'].split(' (')[0].replace(' ', '_').replace('-', '_')}"
        if "safe corners" in r["controller"]:
            tag += "_safe"
        for k in ("evacuated_fraction", "all_evacuated_share", "evacuation_time_s", "deaths",
                  "time_in_danger_s"):
            metrics[f"{tag}_{k}"] = float(r[k])
    return metrics
