"""The text of rescue-behaviors' ``report.md``: scenarios, results, headroom, paired
tests, learning, civilians, our ordering of the behaviours beside the study's and,
from this run's numbers, why no learned selector beats the best fixed behaviour when
none does (:func:`behaviors_md`). Every number in the prose is computed from the run,
read from the configuration, or one of the study's statements held below
(:data:`SEED_BEST`, :data:`SEED_WORST`)."""

from __future__ import annotations

import numpy as np

from mjrescue.envs.rescue.behaviors import BEHAVIORS
from mjrescue.envs.rescue.scenarios import FEATURES

from ..presets.rescue import RESCUE_DQN
from . import rescue_trials as rt
from .rescue_trials import (BOOTSTRAP, DISCRIMINATING_SHARE, LA_SEED0, PPO_SEED0,
                            Q_ONLINE_EPSILON, SIGNIFICANCE, SUITE_LEARNED, SUITE_SB3,
                            SUITE_SEED0)
from .toolkit import fmt, fmt_p, md_table

# The seed's reading of its Figs. 1-2 (it prints no numbers): best and worst behaviour.
SEED_BEST, SEED_WORST = "most-dangerous", "smallest"


def behaviors_md(run, B, cfg, S, table, by, tests, order, usage, curves, trained, Fva,
                 ev, noise_stats) -> list[str]:
    """The parts of rescue-behaviors' ``report.md``, every number from this run."""
    n_b = len(BEHAVIORS)
    best = order[0]
    head = _header(run, B, cfg, S, table)
    scen = _scenarios_md(cfg, S)
    res = _results_table(table)
    head_room = _headroom_md(B, by, best, ev, usage, len(S["eval"]))
    t_md, verdict, winners = _verdict(tests, best, by)
    learning, best_val, oracle_val = _learning_md(B, cfg, S, curves, Fva)
    why = _why_md(B, S, by, tests, best, curves, best_val, oracle_val, usage, noise_stats,
                  ev, winners)
    civ_txt = _civilians_md(tests, by, best)
    rb = [t for t in tests if t["vs"] == "random-behavior"]
    paper_claim = any(t["significant"] and t["mean_difference"] < 0 for t in rb)
    order_md = md_table(["rank", "ours (fewest fiery buildings first)", "mean", "the study"],
                        [[i + 1, f"`{n}`", fmt(by[n]["fiery_buildings_mean"], 1),
                          "best" if n == SEED_BEST else ("worst" if n == SEED_WORST else "")]
                         for i, n in enumerate(order)])
    return [
        head, scen,
        "## Results\n\nMeans, medians and quartiles over the evaluation scenarios "
        "(`results.csv`; every episode `per_scenario.csv`). Fiery buildings: ordinary "
        "buildings fire-damaged at the last cycle (fieryness 1-3, 5-8); burnt civilians: "
        "inside a burning building at some cycle; `oracle`: per scenario the best fixed "
        "behaviour. Figures: `ecdf_fiery.png` (ECDF), `distributions.png` (violins of every "
        "controller, fiery buildings and civilians alive), `fire_over_time.png` (fiery "
        "buildings per cycle, median and quartile band).",
        res, head_room,
        f"## Paired tests\n\nEvery controller against the best fixed behaviour `{best}` "
        "(fiery buildings and civilians alive), and every learned selector against random "
        "behaviours (the study's claim), over the same scenarios: mean difference (negative: "
        "fewer; for civilians alive positive: more), its 95% bootstrap CI "
        "(scipy.stats.bootstrap, percentile, "
        f"{BOOTSTRAP['n_resamples']} resamples), wins/losses (scenarios better / worse), "
        "two-sided Wilcoxon signed-rank p and Holm-corrected p over all "
        f"{len(tests)} tests (statsmodels multipletests), `tests.csv`.",
        t_md, verdict,
        "The study's claim that learned selection beats random behaviours "
        + ("holds for " + ", ".join(f"`{t['controller']}`" for t in rb
                                    if t["significant"] and t["mean_difference"] < 0)
           if paper_claim else "does NOT hold for any learned selector")
        + " here (Holm-corrected).",
        learning, why, civ_txt,
        "Share of decisions per behaviour (`behavior_use.csv`):",
        md_table(["controller", *BEHAVIORS], [[n, *u] for n, u in usage.items()],
                 cell=lambda v: fmt(v, 2)),
        f"## Our ordering of the {n_b} behaviours beside the study's\n\n"
        f"The study reports `{SEED_BEST}` best and `{SEED_WORST}` worst (its figures carry "
        "no numbers). " + _match_sentence(order),
        order_md,
        "## Where we differ from the paper",
        "\n".join([
            f"- The map is generated (a grid of blocks with {cfg.n_buildings} buildings), not "
            "the study's map; the fire model is the ResQ simulator of today's RCRS "
            "re-implemented (`mjrescue.envs.rescue.fire`), with 2010-era brigade constants.",
            "- Scenarios are screened for spread with no brigade (the study used one scenario, "
            "not described); the study's averages cannot be compared number for number.",
            "- 'Difficulty' and 'danger' are our definitions (`mjrescue.envs.rescue.behaviors`).",
            "- Q-learning state, rewards R[i] and Res_a are our reading of eq. 1 (documented in "
            "`mjrescue.agents.rescue.learners`); the L_RP penalty update is the standard one "
            "(the study prints the cases swapped).",
            f"- Brigades decide every {cfg.decision_period} cycles; civilians stay in their "
            "buildings (`teams=False`).",
            "- PPO, DQN, the context selector, the lookahead, the oracle and the noise "
            "replicates are not in the study.",
        ]),
    ]


def _header(run, B, cfg, S, table) -> str:
    """The title and the run's provenance: budget, seeds and the map."""
    n_b = len(BEHAVIORS)
    n_ev = len(S["eval"])
    return run.header(
        "rescue-behaviors: behaviour selection in the rescue city (fire-brigade study)",
        budget=(f"{n_ev} evaluation scenarios x {len(table)} controllers, {cfg.n_cycles} "
                f"cycles; {len(S['screened'])} candidate scenarios screened; training: "
                f"Q-learning (paper) {B['q_off']} + {B['q_on']} simulations, automata (paper) "
                f"{B['la']}; suite learners {B['suite_episodes']} episodes on "
                f"{len(S['train'])} training scenarios; context selector "
                f"{len(S['train'])} x {n_b} episodes; PPO {B['suite_ppo_steps']} agent-steps"
                f"{' (QUICK run)' if run.quick else ''}"),
        seeds=(f"scenario suite {SUITE_SEED0 + run.seed} (candidate i: "
               f"default_rng([{SUITE_SEED0 + run.seed}, i])); paper-protocol training "
               f"{rt.seeds_text(run.seed, False)}, automata "
               f"{rt.seed_range(LA_SEED0, run.seed, 1)[0]}..; "
               f"PPO {PPO_SEED0 + run.seed}"),
        extra=[f"map: the study's ({cfg.n_buildings} buildings, {cfg.n_civilians} civilians, "
               f"{cfg.n_ignitions} ignition points, {cfg.n_brigades} fire brigades, "
               f"{cfg.n_cycles} cycles), map seed {cfg.map_seed}; brigades decide every "
               f"{cfg.decision_period} cycles; RCRS rules: 3-of-4 radiating walls, refuges "
               f"only (2010 refill rules), the misc simulator's civilian damage"])


def _scenarios_md(cfg, S) -> str:
    """How the suites were screened and drawn."""
    n_ev = len(S["eval"])
    n_triv = len(S["trivial"])
    trivial = [S["base"][i]["fiery_buildings"] for i in S["trivial"]]
    return (f"## Scenarios\n\nCandidates are drawn in index order (ignitions: "
            f"{cfg.n_ignitions} distinct ordinary buildings; civilians: {cfg.n_civilians} "
            f"buildings, both uniform) and each is first run with no brigade for "
            f"{cfg.n_cycles} cycles. A scenario **discriminates** when, left alone, at "
            f"least {fmt(DISCRIMINATING_SHARE, pct=True)} of the ordinary buildings "
            f"({fmt(S['threshold'], 0)}) are fire-damaged at cycle {cfg.n_cycles}. Of "
            f"{len(S['screened'])} candidates, {len(S['screened']) - n_triv} discriminate "
            f"and {n_triv} are **trivial** (reported apart: no-brigade fiery buildings "
            + (f"median {fmt(np.median(trivial), 0)}, max {fmt(max(trivial), 0)}"
               if n_triv else "none") +
            f"). The first {n_ev} discriminating candidates form the evaluation suite, the next "
            f"{len(S['val'])} the validation suite (learning curves) and the next "
            f"{len(S['train'])} the training suite. Every controller plays every evaluation "
            f"scenario with the same random generator (paired). `scenarios.csv` lists them all."
            + (f" QUICK run: {S['padded']} suite places filled with the fiercest trivial "
               f"candidates." if S["padded"] else ""))


def _results_table(table) -> str:
    """Means, medians and quartiles per controller."""
    return md_table(["controller", "fiery buildings mean", "median [IQR]", "burnt civilians",
                     "civilians alive mean", "median", "RSL21 score"],
                   [[r["controller"], fmt(r["fiery_buildings_mean"], 1),
                      f"{fmt(r['fiery_buildings_median'], 0)} [{fmt(r['fiery_buildings_q1'], 0)}-"
                      f"{fmt(r['fiery_buildings_q3'], 0)}]", fmt(r["burned_civilians_mean"], 1),
                      fmt(r["alive_civilians_mean"], 1), fmt(r["alive_civilians_median"], 0),
                      fmt(r["score_rsl21_mean"], 2)] for r in table])


def _headroom_md(B, by, best, ev, usage, n_ev: int) -> str:
    """What the hindsight oracle and the lookahead gain over the best fixed behaviour."""
    n_b = len(BEHAVIORS)
    nb = by["no-brigades"]["fiery_buildings_mean"]
    orc = by["oracle"]["fiery_buildings_mean"]
    bf = by[best]["fiery_buildings_mean"]
    la = by["lookahead"]["fiery_buildings_mean"]
    spread = [max(ev[b][i]["fiery_buildings"] for b in BEHAVIORS)
              - min(ev[b][i]["fiery_buildings"] for b in BEHAVIORS) for i in range(n_ev)]
    return (
        f"## Headroom\n\nWith no brigade the evaluation scenarios end with {fmt(nb, 1)} fiery "
        f"buildings on average; the best fixed behaviour (`{best}`, chosen on these very "
        f"scenarios: a baseline favoured by hindsight) {fmt(bf, 1)}. The **hindsight oracle** "
        f"(per scenario the best of the {n_b} behaviours, each run to the end) reaches "
        f"{fmt(orc, 1)}: a selector that picks one behaviour per scenario could gain at most "
        f"{fmt(bf - orc, 1)} fiery buildings ({fmt((bf - orc) / max(bf, 1e-9), pct=True)}) over "
        f"`{best}`. The **per-decision greedy lookahead** (every {B['lookahead_every']} cycles "
        f"all brigades take the behaviour that does best over the next "
        f"{B['lookahead_horizon']} cycles, rolled out from a snapshot of the whole state, its "
        f"random generator included, so each trial sees the noise the played cycles will "
        f"see: a hindsight bound, not a controller that could run live; the planner that "
        f"plans on noise of its own is in the rescue-planner report) "
        f"reaches {fmt(la, 1)}. Per scenario, the {n_b} behaviours end between "
        f"{fmt(np.min(spread), 0)} and {fmt(np.max(spread), 0)} fiery buildings apart (median "
        f"{fmt(np.median(spread), 0)}), against {fmt(nb - bf, 1)} between no brigade and "
        f"`{best}` on average. "
        f"The oracle picks (`behavior_use.csv`): "
        + ", ".join(f"{b} {fmt(usage['oracle'][i], 2)}" for i, b in enumerate(BEHAVIORS)) + ".")


def _verdict(tests, best, by) -> tuple[str, str, list[dict]]:
    """The paired tests' table, the verdict on the learned selectors against the best
    fixed behaviour, and the learned selectors that beat it (significant, fewer)."""
    orc = by["oracle"]["fiery_buildings_mean"]
    bf = by[best]["fiery_buildings_mean"]
    la = by["lookahead"]["fiery_buildings_mean"]
    fam = [t for t in tests]
    t_md = md_table(["controller", "vs", "measure", "mean diff", "95% CI", "wins/losses", "p",
                     "p (Holm)", "Holm < 0.05"], [rt.test_row(t) for t in fam])
    learned_vs_best = [t for t in tests if t["controller"] in SUITE_LEARNED and t["vs"] == best
                       and t["metric"] == "fiery_buildings"]
    winners = [t for t in learned_vs_best if t["significant"] and t["mean_difference"] < 0]
    top = min(learned_vs_best, key=lambda t: t["mean_difference"])
    if winners:
        w = min(winners, key=lambda t: t["mean_difference"])
        verdict = (f"A learned selector beats the best fixed behaviour: `{w['controller']}` "
                   f"ends with {fmt(-w['mean_difference'], 1)} fewer fiery buildings than "
                   f"`{best}` (95% CI [{fmt(-w['ci_high'], 1)}, {fmt(-w['ci_low'], 1)}], "
                   f"better on {w['wins']} and worse on {w['losses']} of {w['n']} scenarios, "
                   f"Holm-corrected p = {fmt_p(w['p_holm'])}).")
    else:
        verdict = (f"**No learned selector beats the best fixed behaviour** at the "
                   f"{fmt(SIGNIFICANCE, pct=True)} level after Holm correction. The closest, "
                   f"`{top['controller']}`, differs by {fmt(top['mean_difference'], 1)} fiery "
                   f"buildings (95% CI [{fmt(top['ci_low'], 1)}, {fmt(top['ci_high'], 1)}], "
                   f"Holm p = {fmt_p(top['p_holm'])}), against a hindsight headroom of "
                   f"{fmt(bf - orc, 1)} (oracle) and {fmt(bf - la, 1)} (lookahead).")
    return t_md, verdict, winners


def _learning_md(B, cfg, S, curves, Fva) -> tuple[str, float, float]:
    """What was tried and the learning curves on the validation suite; also the best
    fixed behaviour's and the oracle's validation means."""
    n_b = len(BEHAVIORS)
    best_val = Fva.mean(axis=0).min() if len(Fva) else float("nan")
    oracle_val = Fva.min(axis=1).mean() if len(Fva) else float("nan")
    curve_names = ("qlearning-suite", "automata-suite", "context", *SUITE_SB3)
    curve_txt = "; ".join(
        f"`{ln}` ({next(r['unit'] for r in curves if r['learner'] == ln)}) "
        + ", ".join(f"{r['budget']}: {fmt(r['val_fiery_mean'], 1)}"
                    for r in curves if r["learner"] == ln)
        for ln in curve_names if any(r["learner"] == ln for r in curves))
    learning = (
        "## Learning\n\nWhat was tried (all settings fixed in `mjrescue.train.reports.rescue` "
        "before the run; every candidate is in the tables):\n\n"
        f"- `qlearning`, `automata`: the study's Q-learning (eq. 1; offline {B['q_off']}, "
        f"online {B['q_on']} simulations) and L_RP automata ({B['la']} simulations) as "
        "written, trained on drawn (unscreened) scenarios as the study did;\n"
        f"- `qlearning-suite`, `automata-suite`: the same learners trained for "
        f"{B['suite_episodes']} episodes on the training suite (epsilon {Q_ONLINE_EPSILON} for "
        "Q-learning, sampling for the automata), evaluated greedy;\n"
        f"- `context`: one behaviour per scenario from its features at cycle 0 "
        f"({', '.join(FEATURES)}), a ridge regression per behaviour of the episode's cost "
        f"(fiery buildings + {fmt(cfg.civilian_penalty, 0)} x burnt civilians) fitted on "
        f"{len(S['train'])} training scenarios x {n_b} behaviours (a contextual bandit with "
        "full feedback);\n"
        f"- `ppo-suite`: SB3 PPO ({B['suite_ppo_steps']} agent-steps, parameter-shared over "
        "the brigades) on the training suite, the env's observation plus the scenario's "
        "features;\n"
        f"- `dqn-suite`: SB3 DQN ({B['suite_dqn_steps']} agent-steps, the `rescue-dqn` "
        f"preset's settings: replay buffer {RESCUE_DQN['buffer_size']}, epsilon-greedy over "
        f"the first {fmt(RESCUE_DQN['exploration_fraction'], pct=True)} of the steps, target "
        f"network every {RESCUE_DQN['target_update_interval']} steps), the same observation, "
        "parameter sharing and reward scaling as PPO.\n\n"
        f"Learning curves on the validation suite ({len(S['val'])} scenarios, "
        f"`learning_curves.png`, `learning_curves.csv`; mean fiery buildings; best fixed "
        f"behaviour there {fmt(best_val, 1)}, oracle {fmt(oracle_val, 1)}): {curve_txt}. "
        "Training episodes (running means of the episodes each learner trained on): "
        "`training_episodes.png`.")
    return learning, best_val, oracle_val


def _civilians_md(tests, by, best) -> str:
    """Civilians alive, and the learned selectors against the best fixed behaviour."""
    civ = [t for t in tests if t["metric"] == "alive_civilians" and t["controller"] in
           (*SUITE_LEARNED, "lookahead", "oracle", "no-brigades", "random-behavior")]
    return ("## Civilians\n\nCivilians alive at the end are measured on their own (the "
            "server's damage model: random fire injuries each cycle inside a burning "
            "building, noisy growth; a burnt civilian need not die). Alive on average: "
            + ", ".join(f"`{n}` {fmt(by[n]['alive_civilians_mean'], 1)}"
                        for n in ("no-brigades", best, "random-behavior", "oracle",
                                  "lookahead")) + ". Against "
            f"`{best}` (paired, Holm, in the table above): "
            + "; ".join(f"`{t['controller']}` {fmt(t['mean_difference'], 1)} "
                        f"[{fmt(t['ci_low'], 1)}, {fmt(t['ci_high'], 1)}], Holm p "
                        f"{fmt_p(t['p_holm'])}" for t in civ) + ".")


#: A learning curve counts as flat when its last two checkpoints differ by at most this
#: share of the validation headroom (best fixed behaviour minus oracle).
FLAT_SHARE = 0.25
#: A learner "settled on" a behaviour when it picks it in at least this share of decisions.
SETTLED_SHARE = 0.95


def _why_md(B, S, by, tests, best, curves, best_val, oracle_val, usage, noise_stats, ev,
            winners) -> str:
    """Why no learned selector beats the best fixed behaviour (or, when one does, what the
    learners made of the headroom), in numbers of this run."""
    n_b = len(BEHAVIORS)
    bf, orc = by[best]["fiery_buildings_mean"], by["oracle"]["fiery_buildings_mean"]
    la = by["lookahead"]["fiery_buildings_mean"]
    head = bf - orc
    runs = noise_stats["runs"]
    g = noise_stats["gain"]
    k = runs.shape[1]
    n_gain, n_lo, n_hi = -g["mean_difference"], -g["ci_high"], -g["ci_low"]
    share = n_gain / head if head > 0 else float("nan")
    n_range = float(np.median(runs.max(axis=1) - runs.min(axis=1)))
    b_range = float(np.median([max(ev[b][i]["fiery_buildings"] for b in BEHAVIORS)
                               - min(ev[b][i]["fiery_buildings"] for b in BEHAVIORS)
                               for i in range(len(runs))]))
    title = (f"## Why no learned selector beats `{best}`" if not winners else
             "## Headroom and what the learners made of it")
    how = "mostly" if share >= 0.5 else ("partly" if share > 0 else "not")
    parts = [title, (
        f"**1. The headroom, and how much of it is noise.** The hindsight oracle ends "
        f"{fmt(head, 1)} fiery buildings below `{best}` "
        f"({fmt(head / max(bf, 1e-9), pct=True)} of its mean) and the lookahead "
        f"{fmt(bf - la, 1)}; both choose with the episode's own future random numbers in "
        f"view. The same hindsight choice among {k} runs of `{best}` alone, runs that differ "
        f"only in their random numbers (burn rates, civilians' damage; "
        f"`noise_replicates.csv`), gains {fmt(n_gain, 1)} fiery buildings (95% bootstrap CI "
        f"[{fmt(n_lo, 1)}, {fmt(n_hi, 1)}], descriptive, not in the test family): "
        f"{fmt(share, pct=True)} of the oracle's headroom ({how} noise, then). Per scenario "
        f"the {k} noise runs "
        f"of `{best}` end a median {fmt(n_range, 0)} fiery buildings apart, the {n_b} "
        f"behaviours {fmt(b_range, 0)}. A selector sees the scenario, not its future noise: "
        f"what the oracle gains beyond a pick of lucky noise, about "
        f"{fmt(head - n_gain, 1)} fiery buildings here (a rough measure, the two gains do "
        f"not add), is what knowing the right behaviour could be worth.")]
    hv = best_val - oracle_val

    def cap(v):
        return fmt((best_val - v) / hv, pct=True) if hv > 0 else "n/a"

    ctx = [r for r in curves if r["learner"] == "context"]
    if ctx:
        v = ctx[-1]["val_fiery_mean"]
        little = not (hv > 0 and (best_val - v) / hv >= 0.5)
        parts.append(
            ("**2. A scenario's features say little about which behaviour wins.** "
             if little else "**2. What a scenario's features tell.** ") + f"`context` "
            f"sees every training scenario's features at cycle 0 and the outcome of every "
            f"behaviour there (full feedback, {ctx[-1]['budget']} scenarios x {n_b} "
            f"behaviours); on the validation suite it ends with {fmt(v, 1)} fiery buildings "
            f"against {fmt(best_val, 1)} for the best fixed behaviour and {fmt(oracle_val, 1)} "
            f"for the oracle: {cap(v)} of the validation headroom (negative: worse than the "
            f"best fixed behaviour). Its curve over training scenarios: "
            + ", ".join(f"{r['budget']}: {fmt(r['val_fiery_mean'], 1)}" for r in ctx) + ".")
    rows, deltas = [], []
    for ln in ("qlearning-suite", "automata-suite", "context", *SUITE_SB3):
        c = [r for r in curves if r["learner"] == ln]
        if not c:
            continue
        last = c[-1]["val_fiery_mean"]
        d = abs(last - c[-2]["val_fiery_mean"]) if len(c) > 1 else float("nan")
        deltas.append(d)
        rows.append(f"`{ln}` {fmt(last, 1)} after {c[-1]['budget']} {c[-1]['unit']} ({cap(last)} "
                    f"of the headroom; last two checkpoints {fmt(d, 1)} apart)")
    finite = [d for d in deltas if np.isfinite(d)]
    flat = bool(finite) and hv > 0 and max(finite) <= FLAT_SHARE * hv
    below = [r for r in curves if r["val_fiery_mean"] < best_val]
    parts.append(
        ("**3. The learners end at or above the best fixed behaviour.** " if not below else
         "**3. The learning curves.** ") + "On the validation suite: " + "; ".join(rows) + ". "
        + (f"Every curve is flat at its budget: the last two checkpoints differ by at most "
           f"{fmt(max(finite), 1)}, within {fmt(FLAT_SHARE, pct=True)} of the validation "
           f"headroom ({fmt(hv, 1)})." if flat else
           f"Not every curve is flat at its budget (the last two checkpoints differ by up to "
           f"{fmt(max(finite) if finite else float('nan'), 1)} against a validation headroom of "
           f"{fmt(hv, 1)}): a larger budget might still move them.")
        + (" No checkpoint of any learner is below the best fixed behaviour on the validation "
           "suite." if not below else
           f" {len(below)} of {len(curves)} checkpoints are below it (best: "
           f"`{min(below, key=lambda r: r['val_fiery_mean'])['learner']}` "
           f"{fmt(min(r['val_fiery_mean'] for r in below), 1)}), none by a margin the "
           "evaluation suite confirms (section Paired tests)." if not winners else "."))
    n_beh = len(BEHAVIORS)
    sb3 = [(n, BEHAVIORS[int(np.argmax(usage[n][:n_beh]))], float(np.max(usage[n][:n_beh])))
           for n in SUITE_SB3 if n in usage]
    if sb3:
        settled = [(n, b) for n, b, u in sb3 if u >= SETTLED_SHARE]
        on_best = [n for n, b in settled if b == best]
        other = [(n, b) for n, b in settled if b != best]
        parts.append(
            (f"**4. The deep learners settle on `{best}`.** " if len(on_best) == len(sb3) else
             "**4. What the deep learners pick.** ") + "Each one's most picked behaviour "
            "and its share of the decisions on the evaluation suite: "
            + ", ".join(f"`{n}` `{b}` {fmt(u, pct=True)}" for n, b, u in sb3) + ". "
            + (f"{' and '.join(f'`{n}`' for n in on_best)} learned the best fixed behaviour "
               "itself: with no signal in the observation that tells when another behaviour "
               "does better, that is the best a learner without the future noise can do. "
               if on_best else "")
            + ("".join(f"`{n}` settled on `{b}`, not on the best fixed behaviour. "
                       for n, b in other))
            + (f"None of them picks one behaviour in {fmt(SETTLED_SHARE, pct=True)} of its "
               "decisions or more." if not settled else ""))
    learned = [t for t in tests if t["controller"] in SUITE_LEARNED and t["vs"] == best
               and t["metric"] == "fiery_buildings"]
    parts.append(
        f"**5. On the evaluation suite** ({len(runs)} scenarios), each learned selector minus "
        f"`{best}` (fiery buildings, mean and 95% CI, Holm p): "
        + "; ".join(f"`{t['controller']}` {fmt(t['mean_difference'], 1)} "
                    f"[{fmt(t['ci_low'], 1)}, {fmt(t['ci_high'], 1)}], {fmt_p(t['p_holm'])}"
                    for t in learned) + ".")
    return "\n\n".join(parts)


def _match_sentence(order: list[str]) -> str:
    best, worst = order[0] == SEED_BEST, order[-1] == SEED_WORST
    if best and worst:
        return "The ordering matches the seed's at both ends."
    if worst:
        return (f"The ordering matches the seed's at the worst end (`{SEED_WORST}` last) but "
                f"not at the best end (`{SEED_BEST}` is not first).")
    if best:
        return (f"The ordering matches the seed's at the best end (`{SEED_BEST}` first) but "
                f"not at the worst end (`{SEED_WORST}` is not last).")
    return "The ordering does not match the seed's at either end."


