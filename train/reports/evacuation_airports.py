"""``mjrescue reproduce evacuation-airports``: the multi-agent evacuation study's three
airport terminals (study 2's text: two agents, a threat moving at random): how soon the
greedy route converges to the BFS optimum with and without collaboration, the learner
picked among candidates fixed before the runs (:data:`AIRPORT_CANDIDATES`,
:func:`airport_pick`), reward curves and heat maps.

Trials are :func:`~mjrescue.train.reports.evacuation.convergence_trial`, cached in
``DIR/.trials`` until the report is written.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from mjrescue.agents.evacuation.tabular import QConfig
from mjrescue.models.evacuation.layouts import AIRPORTS

from .evacuation import (
    CONDITION_SHARING,
    CSV,
    SIGNIFICANCE,
    STUDY2_Q,
    TAIL_DIVISOR,
    _layouts_figure,
    _num,
    _rewards,
    _rooms,
    _rules,
    _study_header,
    _trial_seed,
    convergence_test,
    run_convergence,
)
from .stats import holm
from .toolkit import ReportRun, fmt, fmt_p, md_table, pyplot, study_report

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
    """The candidates (collab) on every terminal, the pick, then collab, independent and
    summary at the pick; one :class:`ReportRun`."""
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
    # the pick was made on trials 0 .. var_trials - 1: the main conditions run the trials
    # after them, so every number of the first table is out of sample
    runs = run_convergence(specs, trials, pick_f * episodes, checks, seed, run=run,
                           first_trial=var_trials)
    episodes_main = pick_f * episodes
    variants = {v: (q, tk) for v, (q, tk, _, _) in AIRPORT_CANDIDATES.items()}
    s = SimpleNamespace(trials=trials, episodes=episodes, checks=checks, var_trials=var_trials,
                        max_steps=max_steps, conds=conds, vruns=vruns, cand_share=cand_share,
                        pick=pick, pick_q=pick_q, pick_departs=pick_departs, runs=runs,
                        episodes_main=episodes_main, variants=variants, quick=quick, seed=seed)
    rows, vrows, tests = _airport_tables(run, s)
    _airport_figures(run, s)
    run.write_report(_airport_report(run, s, rows, vrows, tests))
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


def _airport_summary(r) -> dict:
    """One condition's (or candidate's) row: route, convergence, exits, reward."""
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


def _airport_tables(run: ReportRun, s: SimpleNamespace) -> tuple[list, list, list]:
    """``results.csv``, ``variants.csv``, ``curves.csv`` and ``tests.csv`` (Wilcoxon, Holm
    over the terminals); returns the rows of results, variants and tests."""
    runs, vruns, conds, pick, variants = s.runs, s.vruns, s.conds, s.pick, s.variants
    trials, checks, episodes_main = s.trials, s.checks, s.episodes_main
    rows = [dict(layout=a, condition=c, sharing=CONDITION_SHARING[c],
                 **_airport_summary(runs[(a, c)])) for a in AIRPORTS for c in conds]
    run.write_csv("results.csv", rows, tuple(rows[0]), **CSV)
    vrows = [dict(layout=a, variant=v, alpha=q.alpha, alpha_decay=q.alpha_decay,
                  eps_decay=q.eps_decay, q_init=q.q_init,
                  rules=tk.get("rules", "restart"), obs=tk.get("obs", "distance"),
                  departs=AIRPORT_CANDIDATES[v][3], picked=v == pick,
                  **_airport_summary(vruns[(a, v)]))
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
    holm(tests, mark=False)
    run.write_csv("tests.csv", tests, tuple(tests[0]), **CSV)
    return rows, vrows, tests


def _airport_figures(run: ReportRun, s: SimpleNamespace) -> None:
    """``reward_curves.png``, ``layouts.png``, ``heatmaps.png``."""
    runs, conds, checks = s.runs, s.conds, s.checks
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


def _airport_report(run: ReportRun, s: SimpleNamespace, rows, vrows, tests) -> list[str]:
    """``report.md``'s header and text."""
    runs, cand_share, pick, variants = s.runs, s.cand_share, s.pick, s.variants
    trials, episodes, checks, var_trials = s.trials, s.episodes, s.checks, s.var_trials
    max_steps, episodes_main, pick_q, quick, seed = (s.max_steps, s.episodes_main, s.pick_q,
                                                     s.quick, s.seed)
    tasks = {a: runs[(a, "collab")]["task"] for a in AIRPORTS}
    first = tasks[AIRPORTS[0]]
    head = _study_header(
        run, "Multi-agent evacuation, study 2: three airport terminals",
        budget=f"{len(AIRPORT_CANDIDATES)} learner candidates x {var_trials} trials per "
               f"terminal (collab), then {trials} trials x {episodes_main} episodes per "
               f"terminal x condition at the picked one, {first.n_agents} agents, at most "
               f"{max_steps} moves per episode, the greedy route checked {checks} times "
               f"per trial{' (QUICK run)' if quick else ''}",
        seeds=f"trial k uses seed {_trial_seed(seed, 0)} + k (chunk c: + 100003 c); the "
              f"candidates run trials 0-{var_trials - 1}, the main conditions at the pick "
              f"trials {var_trials}-{var_trials + trials - 1}, none of which the pick was "
              "made on (out of sample)",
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
    return [head, _airport_text(s, rows, vrows, tests, first, table, ttable, vtable)]


def _airport_text(s: SimpleNamespace, rows, vrows, tests, first, table, ttable,
                  vtable) -> str:
    """The report's text below its header: the route, convergence, the learner's pick."""
    runs, vruns, cand_share, pick = s.runs, s.vruns, s.cand_share, s.pick
    trials, episodes, checks, var_trials = s.trials, s.episodes, s.checks, s.var_trials
    episodes_main, pick_q, pick_departs = s.episodes_main, s.pick_q, s.pick_departs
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
{", ".join(f"{fmt(v, pct=True)} ({a})" for a, v in share.items())} of trials
{runs[(AIRPORTS[0], "collab")]["first_trial"]}-{runs[(AIRPORTS[0], "collab")]["first_trial"] + trials - 1},
none of which the learner was picked on: the target of
{fmt(AIRPORT_TARGET, pct=True)} in every terminal {"is met" if met else "is **not** met"}
out of sample (on its own {var_trials} trials the pick reached
{", ".join(f"{fmt(cand_share[pick][a], pct=True)} ({a})" for a in AIRPORTS)}).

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
trials per condition, trials {var_trials}-{var_trials + trials - 1}: new ones, so that the
pick's numbers are not those it was picked for.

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
    return text
