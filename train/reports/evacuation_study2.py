"""``mjrescue reproduce evacuation-study-2``: study 2 of the multi-agent evacuation study
(a moving obstacle on a 9 x 9 square track, the study's distance state): how soon the
greedy path converges with and without collaboration (Wilcoxon, Holm), compute time per
episode against the study's "6.5 / 7.5 milliseconds", visit heat maps.

Trials are :func:`~mjrescue.train.reports.evacuation.convergence_trial`, cached in
``DIR/.trials`` until the report is written.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from mjrescue.agents.evacuation.tabular import QConfig, TabularQ
from mjrescue.envs.evacuation.grid import EvacuationGridEnv

from .evacuation import (
    CONDITION_SHARING,
    CSV,
    PAPER_STUDY2_COLLAB_MS,
    PAPER_STUDY2_MS_PER_EPISODE,
    PAPER_STUDY2_SEPARATE_MS,
    SIGNIFICANCE,
    STUDY2_Q,
    _layout_picture,
    _rewards,
    _rooms,
    _rules,
    _study_header,
    _trial_seed,
    convergence_test,
    run_convergence,
)
from .stats import holm, wilcoxon_p
from .toolkit import ReportRun, fmt, fmt_p, md_table, pyplot, study_report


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
    """Study 2: convergence of the greedy path, collab against independent (and summary),
    with the study's state and the signed offsets beside it; one :class:`ReportRun`."""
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
    rows = _study2_rows(runs, trials, episodes, py_ms, py_us_move)
    run.write_csv("results.csv", rows, tuple(rows[0]), **CSV)
    # tests: collab against independent, paired by trial seed, Holm over all of them
    tests = _study2_tests(runs, states, episodes)
    run.write_csv("tests.csv", tests, tuple(tests[0]), **CSV)
    curve_rows = []
    for (st, c), r in runs.items():
        for j in range(checks):
            curve_rows.append(dict(state=st, condition=c, episode=(j + 1) * r["chunk"],
                                   optimal_share=float(r["optimal"][:, j].mean()),
                                   route_mean=float(np.mean([v for v in r["routes"][:, j] if v >= 0]
                                                            or [np.nan]))))
    run.write_csv("convergence.csv", curve_rows, tuple(curve_rows[0]), **CSV)
    _study2_figures(run, runs, conds, checks)
    run.write_report(_study2_report(run, runs, rows, tests, trials, episodes, checks, py_ms,
                                    py_us_move, py_episodes))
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


def _study2_rows(runs: dict, trials: int, episodes: int, py_ms: float,
                 py_us_move: float) -> list[dict]:
    """``results.csv``: one row per state x condition."""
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
    return rows


#: Why a comparison of ``tests.csv`` is shown but not tested (its ``read_as``).
CENSORED_BOTH = ("not a test: no trial of either condition got there within the budget, so "
                 "both sides are the same lower bound (p = 1 by construction)")
TIMING_NOISE = ("not a test: per-trial kernel times on a shared machine follow its load, not "
                "the condition (which condition is cheaper in more trials changes from one run "
                "of the same code to the next)")


def _study2_tests(runs: dict, states: dict, episodes: int) -> list[dict]:
    """``tests.csv``: collab against independent per state (episodes until optimal and
    staying so, until settled; kernel ms per episode), Wilcoxon, Holm over the real tests.

    Two kinds of comparison are uninformative by construction and are shown, with why
    (``read_as``), but neither tested nor counted in Holm's family: a convergence measure
    where every trial of both conditions is censored at the budget (both sides are the
    budget plus one check: the differences are all zero), and the kernel time, whose
    per-trial differences on a shared 2-core machine measure the machine's load (its sign
    flipped between two runs of the same code, 14 and then 6 of 20 trials cheaper with
    collab)."""
    tests = []
    for st in states:
        a, b = runs[(st, "collab")], runs[(st, "independent")]
        for key, what in (("converged_episode", "episodes until optimal and staying so"),
                          ("settled_episode", "episodes until the greedy path settles")):
            t = convergence_test(a, b, episodes, key)
            censored = not any(np.isfinite(x[key]) for c in (a, b) for x in c["rows"])
            tests.append(dict(state=st, measure=what, **t,
                              read_as=CENSORED_BOTH if censored else "test"))
        ka = [x["kernel_ms_per_episode"] for x in a["rows"]]
        kb = [x["kernel_ms_per_episode"] for x in b["rows"]]
        d = np.subtract(ka, kb)
        tests.append(dict(state=st, measure="kernel ms per episode", median_a=float(np.median(ka)),
                          median_b=float(np.median(kb)), mean_diff=float(d.mean()),
                          a_faster=int((d < 0).sum()), b_faster=int((d > 0).sum()),
                          p=float("nan"), read_as=TIMING_NOISE))
    real = [t for t in tests if t["read_as"] == "test"]
    for t in tests:
        if t["read_as"] != "test":
            t["p"] = float("nan")
        t["p_holm"] = float("nan")
    holm(real, mark=False)  # one family: the real tests only
    return tests


def _study2_figures(run: ReportRun, runs: dict, conds, checks: int) -> None:
    """``reward_curves.png``, ``heatmaps.png``, ``layout.png``."""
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


def _study2_report(run: ReportRun, runs: dict, rows, tests, trials: int, episodes: int,
                   checks: int, py_ms: float, py_us_move: float, py_episodes: int) -> list[str]:
    """``report.md``'s header and text."""
    quick, seed = run.quick, run.seed
    task = runs[("distances", "collab")]["task"]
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
    real = [t for t in tests if t["read_as"] == "test"]
    shown = [t for t in tests if t["read_as"] != "test"]
    ttable = md_table(["state", "measure", "collab median", "independent median",
                       "mean difference", "trials collab lower", "trials independent lower",
                       "p (Wilcoxon)", "p (Holm)"],
                      [[t["state"], t["measure"], t["median_a"], t["median_b"], t["mean_diff"],
                        t["a_faster"], t["b_faster"],
                        *((fmt_p(t["p"]), fmt_p(t["p_holm"])) if t["read_as"] == "test"
                          else ("not tested", "not tested"))]
                       for t in tests])
    get = {(r["state"], r["condition"]): r for r in rows}
    lo, hi = PAPER_STUDY2_MS_PER_EPISODE
    k = int(np.flatnonzero(task.mv_geom[:, 3] == 1)[0])
    sig = [t for t in real if t["p_holm"] < SIGNIFICANCE]
    main_tests = [t for t in real if t["state"] == "distances"]
    finding = "; ".join(
        f"{t['measure']}: collab median {fmt(t['median_a'], 0)}"
        f" vs independent {fmt(t['median_b'], 0)} "
        f"(Holm p = {fmt_p(t['p_holm'])}, "
        + ("collab faster" if t["p_holm"] < SIGNIFICANCE and t["mean_diff"] < 0 else
           "independent faster" if t["p_holm"] < SIGNIFICANCE else "no significant difference")
        + ")" for t in main_tests) or "no measure could be tested"
    untested = " ".join(
        f"{t['measure'][0].upper() + t['measure'][1:]} with the `{t['state']}` state: "
        f"{t['read_as']}." for t in shown)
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
signed-rank, two-sided; Holm over the {len(real)} tests of this report; the
{len(shown)} rows marked "not tested" are uninformative by construction, as said below
the table, and are shown for their medians only):

{ttable}

With the study's state: {finding}. {len(sig)} of {len(real)} tests are significant at
{fmt(SIGNIFICANCE, 2)} after Holm. {untested}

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
    return [head, text]
