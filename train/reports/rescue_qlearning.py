"""The rescue-qlearning report (``mjrescue reproduce rescue-qlearning``): the Q values
per state of the seed's Q-learning after the offline (50 simulations, 3 fires, 5
brigades) and online (60 simulations, 4 fires, 10 brigades) phases, the seed's Figs.
7-8, and the greedy final table against random behaviours 1-3."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from mjrescue.envs.rescue.behaviors import BEHAVIORS
from mjrescue.envs.rescue.sim import RescueConfig

from ..presets import rescue as _presets  # noqa: F401  (the presets, registered)
from ..runio import atomic_write_text
from . import rescue_trials as rt
from .rescue_trials import CSV, EVAL_SEED0, Q_ONLINE_EPSILON
from .toolkit import ReportRun, csv_text, fmt, pyplot, study_report

#: The seed's reading of its Figs. 7-8 (it prints no Q values), states numbered from 1:
#: easiest first in the early states (before ``early_easiest_before``), never
#: most-difficult in the ``never_most_difficult`` range, nearest after ``nearest_after``,
#: nothing helps after ``nothing_helps_after``.
SEED_Q_READING = {"early_easiest_before": 6, "never_most_difficult": (6, 35),
                  "nearest_after": 35, "nothing_helps_after": 51}


# The description is a literal (mjrescue list reads it without importing this module);
# tests/platform/test_cli_list.py holds its two phase lengths to rt.budget(False).
@study_report("rescue-qlearning", "rescue city (fire-brigade study): Q values per state after the "
              "offline (50) and online (60) Q-learning phases (Figs. 7-8)")
def run_qlearning(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                  address: str | None = None, run: ReportRun | None = None,
                  **_ignored) -> dict:
    B = rt.budget(quick)
    cfg = RescueConfig(n_cycles=B["n_cycles"])
    # the training (sequential simulations) and each evaluation episode are sweep trials
    # cached in DIR/.trials until the report is written (an interrupted run resumes)
    trained = rt.train_learners(run, B, seed, ("qlearning",))["qlearning"]
    q = rt.q_selector(trained)
    q_off, q_on = np.array(trained["q_off"]), np.array(trained["q_on"])
    log_rows = trained["log"]
    names = [BEHAVIORS[a] for a in q.actions]
    rows = []
    for phase, table in (("offline", q_off), ("online", q_on)):
        for s in range(q.n_states):
            row = {"phase": phase, "state": s + 1}
            for a, n in enumerate(names):
                row[f"q_{n.replace('-', '_')}"] = float(table[s, a])
            row["greedy"] = names[int(np.argmax(table[s]))] if np.any(table[s]) else ""
            rows.append(row)
    cols = ["phase", "state", *[f"q_{n.replace('-', '_')}" for n in names], "greedy"]
    atomic_write_text(run.path("results.csv"), csv_text(rows, cols, **CSV))
    log_cols = ["phase", "seed", "fiery_buildings", "burning_buildings", "burned_civilians",
                "dead_civilians", "score_rsl21"]
    atomic_write_text(run.path("training.csv"), csv_text(log_rows, log_cols, **CSV))
    _q_figure(run, q_off, q_on, names, B)
    # greedy evaluation of the final table (3 fires, 5 brigades) vs random behaviours 1-3
    ev = rt.seed_range(EVAL_SEED0, seed, B["n_eval"])
    runs = rt.evaluate_controllers(run, {"qlearning": trained}, ("qlearning", "random-1-3"), ev,
                     B["n_cycles"])
    greedy = [r["fiery_buildings"] for r in runs["qlearning"]]
    rand3 = [r["fiery_buildings"] for r in runs["random-1-3"]]
    visited = [int(np.any(q_on[s])) for s in range(q.n_states)]
    online = {r["state"]: r["greedy"] for r in rows if r["phase"] == "online" and r["greedy"]}

    def sd(x):
        return np.std(x, ddof=1) if len(x) > 1 else 0.0

    head = run.header(
        "rescue-qlearning: Q values per state (fire-brigade study, Figs. 7-8)",
        budget=f"{rt.training_text(B, q)}; {cfg.n_cycles} cycles; greedy evaluation on {len(ev)} "
               f"episodes{' (QUICK run)' if quick else ''}",
        seeds=f"training {rt.seeds_text(seed, False)}; evaluation {ev[0]}..{ev[-1]}")
    lines = [
        head,
        f"Offline: {B['q_off']} simulations with behaviours chosen uniformly at random, Q "
        f"updated by eq. 1 (lr {q.lr}, no discount). Online: {B['q_on']} simulations from the "
        f"offline table, epsilon-greedy ({Q_ONLINE_EPSILON}). State = min({q.n_states - 1}, "
        f"burning buildings // {q.state_width}) + 1 (states 1-{q.n_states} in the figure); "
        f"{sum(visited)} of {q.n_states} states were visited.",
        "Figure `q_values.png`: Q per state after each phase; `results.csv`: the tables; "
        "`training.csv`: every training episode.",
        "Greedy behaviour per state after the online phase (visited states): "
        + ", ".join(f"{s}: {g}" for s, g in online.items()) + ".",
        f"Greedy final table on {len(ev)} evaluation seeds ({cfg.n_ignitions} fires, "
        f"{cfg.n_brigades} brigades): {fmt(np.mean(greedy), 1)} ± {fmt(sd(greedy), 1)} fiery "
        f"buildings vs {fmt(np.mean(rand3), 1)} ± {fmt(sd(rand3), 1)} for behaviours "
        f"{q.actions[0] + 1}-{q.actions[-1] + 1} at random.",
        _q_reading(online) + " The seed's Q values are shown as probabilities; ours are the "
        "raw undiscounted returns of eq. 1 (sums of +-1 rewards), so only their order "
        "compares.",
    ]
    run.write_report(lines)
    shutil.rmtree(run.cache_dir, ignore_errors=True)  # kept until the report is written
    return {"wall_time_s": run.wall(), "states_visited": sum(visited),
            "greedy_fiery_buildings_mean": float(np.mean(greedy)),
            "random3_fiery_buildings_mean": float(np.mean(rand3))}


def _q_reading(online: dict[int, str]) -> str:
    """The seed's reading of Figs. 7-8 (:data:`SEED_Q_READING`) beside ours: ``online``
    maps each visited state (from 1) to its greedy behaviour after the online phase."""
    r = SEED_Q_READING
    lo, hi = r["never_most_difficult"]
    early = [g for s, g in online.items() if s < r["early_easiest_before"]]
    middle = [g for s, g in online.items() if lo <= s <= hi]
    late = [g for s, g in online.items() if s > r["nearest_after"]]
    hopeless = [s for s in online if s > r["nothing_helps_after"]]
    return (f"The seed reads its figures as: easiest first in early states, never "
            f"most-difficult in states {lo}-{hi}, nearest after {r['nearest_after']}, nothing "
            f"helps after {r['nothing_helps_after']}. Ours: easiest in "
            f"{early.count('easiest')} of the {len(early)} visited states before "
            f"{r['early_easiest_before']}; most-difficult in {middle.count('most-difficult')} "
            f"of the {len(middle)} visited states {lo}-{hi}; nearest in "
            f"{late.count('nearest')} of the {len(late)} visited states after "
            f"{r['nearest_after']}; {len(hopeless)} visited states after "
            f"{r['nothing_helps_after']}.")


def _q_figure(run: ReportRun, q_off, q_on, names, B) -> str:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    states = np.arange(1, q_off.shape[0] + 1)
    for ax, table, title in ((axes[0], q_off, f"after {B['q_off']} offline simulations"),
                             (axes[1], q_on, f"after {B['q_on']} online simulations")):
        for a, n in enumerate(names):
            ax.plot(states, table[:, a], marker=".", label=n)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("state")
    axes[0].set_ylabel("Q")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return run.figure(fig, "q_values.png", dpi=120)


