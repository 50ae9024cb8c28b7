"""Multi-agent evacuation study (MARL evacuation under emergency): what its reproduction
reports share (the study's numbers, conditions, trials, statistics, words, figures).

``mjrescue reproduce evacuation-table-2 | evacuation-study-2 | evacuation-airports |
evacuation-physical``, one module each: :mod:`~mjrescue.train.reports.evacuation_table2`
(study 1's grid in :mod:`~mjrescue.train.reports.evacuation_grid`),
:mod:`~mjrescue.train.reports.evacuation_study2`,
:mod:`~mjrescue.train.reports.evacuation_airports` and
:mod:`~mjrescue.train.reports.evacuation_physical` (its presets and evaluator:
:mod:`mjrescue.train.presets.evacuation`). Each writes ``report.md``, ``results.csv``
and figures into the output folder, with the study's values beside ours, headed by the
run's provenance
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

from dataclasses import asdict

import numpy as np

from mjrescue.agents.evacuation.oracle import (
    shortest_length,
    shortest_safe_path,
    shortest_time_past_path_threats,
)
from mjrescue.agents.evacuation.tabular import QConfig, greedy_rollout, train
from mjrescue.envs.evacuation.grid import EvacuationGridConfig, draw_grid, make_task
from mjrescue.models.evacuation.layouts import get_layout

from ..sweep import run_trials
from .stats import SIGNIFICANCE, convergence_test, levene_test, two_way_anova  # noqa: F401
from .toolkit import ReportRun, Trial, fmt, pyplot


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
#: CSV style of every table of these reports: six significant digits, NaN empty.
CSV = dict(float_format="%.6g", na_rep="")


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


def run_conditions(specs: dict, trials: int, episodes: int, seed: int,
                   run: ReportRun | None = None, workers: int | None = None,
                   first_trial: int = 0) -> dict:
    """All trials of several conditions as one sweep.

    ``specs``: name -> ``(layout, condition, qcfg, task_kwargs)``; returns name ->
    the per-condition dict of :func:`run_condition`. With ``run``, on the report's
    backend (local pool or Ray) through its trial cache (:meth:`ReportRun.trials`;
    ``workers=0``: in this process); without, uncached on the local backend. Trial
    ``k`` of every condition keeps seed ``1000 * seed + k`` (common random numbers),
    whatever the backend. The trials are ``first_trial, ..., first_trial + trials - 1``:
    a report that picked its settings on trials ``0 .. n-1`` reports the pick on trials
    from ``n`` on, which the pick never saw.
    """
    trial_list, owner = [], []
    for name, (layout, condition, qcfg, task_kwargs) in specs.items():
        for k in range(first_trial, first_trial + trials):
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
        task = _trial_task(layout, task_kwargs, first_trial)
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
            trials=trials, episodes=episodes, first_trial=first_trial)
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
                    run: ReportRun | None = None, workers: int | None = None,
                    first_trial: int = 0) -> dict:
    """``trials`` convergence trials (:func:`convergence_trial`) per spec, one sweep:
    ``specs``: name -> ``(layout, condition, qcfg, task_kwargs, route)``. Returns name ->
    dict(rows, routes (trials x checks), optimal, exits, reward (block means over trials),
    visits, kernel_s, chunk, block, task). Trials ``first_trial, ...`` (as
    :func:`run_conditions`)."""
    trial_list, owner = [], []
    for name, (layout, condition, qcfg, task_kwargs, route) in specs.items():
        for k in range(first_trial, first_trial + trials):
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
            layout=layout, condition=condition,
            task=_trial_task(layout, task_kwargs, first_trial), first_trial=first_trial,
            rows=[r["row"] for r in mine], routes=np.array([r["route"] for r in mine]),
            optimal=np.array([r["optimal"] for r in mine]),
            exits=np.array([r["exits"] for r in mine]),
            reward=np.mean([r["reward_blocks"] for r in mine], axis=0),
            visits=np.sum([np.asarray(r["visits"]) for r in mine], axis=0),
            kernel_s=sum(r["kernel_s"] for r in mine), chunk=mine[0]["chunk"],
            block=mine[0]["block"], trials=trials, episodes=episodes)
    return out
