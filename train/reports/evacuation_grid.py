"""Study 1's grid of unstated parameters (multi-agent evacuation study, Table 2): its
points, the score of a point against the study's Table 2, the study's findings tested on
a point's four cells, the rule that picks the point the report reruns, and the runs of
every cell at every point (one sweep trial per point x cell, cached in ``DIR/.trials``).

The report is :mod:`mjrescue.train.reports.evacuation_table2`; the values of the grid
(:data:`~mjrescue.train.reports.evacuation_table2.TABLE2_GRID`) are fixed there.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from mjrescue.agents.evacuation.tabular import QConfig

from ..sweep import run_trials
from .evacuation import CONDITION_AGENTS, PAPER_TABLE2, _run_trial, _trial_seed
from .toolkit import ReportRun, Trial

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
