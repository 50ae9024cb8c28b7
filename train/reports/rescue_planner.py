"""The rescue-planner report (``mjrescue reproduce rescue-planner``): a lookahead planner
that does not peek at the future noise, and a selector that imitates it from the
brigades' observations alone.

On the scenario suites of rescue-behaviors (the same screening, the same evaluation,
validation and training scenarios):

1. **The no-peek planner** (:func:`~mjrescue.agents.rescue.learners.run_lookahead`,
   ``peek=False``): every 25 cycles each of the eight behaviours is rolled out for 50
   cycles on noise of the planner's own (the same draws for every candidate), the
   cheapest applied to every brigade; a model-predictive controller a live commander
   with the true state and the simulator could run. Its one open choice, the number of
   noise draws per candidate (:data:`SAMPLES`), is picked on the validation scenarios
   by the planner's own objective (lowest mean cost; ties: fewer draws), then
   evaluated on the evaluation scenarios. The peeking lookahead (rollouts on the
   episode's own generator: a hindsight bound) runs beside it.
2. **The imitation selector** (:mod:`mjrescue.agents.rescue.imitation`): behaviour
   cloning on the planner's per-decision costs, then DAgger rounds (the selector
   plays, the planner labels the states it reaches), on the training scenarios; the
   labels use one noise draw per candidate (an unbiased estimate of each behaviour's
   cost, which the regression averages); the round is picked on the validation
   scenarios (lowest mean cost; ties: the earlier round), then evaluated.

Tests: each against ``nearest`` (the best fixed behaviour of rescue-behaviors) on the
evaluation scenarios, paired (common random numbers), two-sided Wilcoxon, Holm over
the family; the share of the planner's mean gain over ``nearest`` the selector keeps.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from mjrescue.agents.rescue.imitation import ImitationSelector, labelled_episode
from mjrescue.agents.rescue.learners import ContextSelector, FixedBehavior, run_episode, \
    run_lookahead
from mjrescue.envs.rescue.scenarios import episode_rng
from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

from ..presets import rescue as _presets  # noqa: F401  (the presets, registered)
from ..runio import atomic_write_text
from . import rescue_trials as rt
from .toolkit import ReportRun, Trial, csv_text, fmt, fmt_p, md_table, study_report

#: Noise draws per candidate tried for the no-peek planner.
SAMPLES = (1, 2, 4)
COST_WEIGHT = 10.0
METRICS = ("fiery_buildings", "burned_civilians")


def _budget(quick: bool) -> dict:
    B = rt.budget(quick)
    B.update(rounds=1 if quick else 2, samples=SAMPLES[:2] if quick else SAMPLES)
    return B


_SIMS: dict = {}


def _sim(n_cycles: int) -> RescueSim:
    cfg = RescueConfig(n_cycles=n_cycles)
    if cfg not in _SIMS:
        _SIMS[cfg] = RescueSim(cfg)
    return _SIMS[cfg]


def _cost(m: dict) -> float:
    return float(m["fiery_buildings"] + COST_WEIGHT * m["burned_civilians"])


def _selector(state: dict | None) -> ImitationSelector | None:
    if state is None:
        return None
    sel = ImitationSelector(every=state["every"])
    sel.model = ContextSelector(mean=np.array(state["mean"]), scale=np.array(state["scale"]),
                                coef=np.array(state["coef"]))
    return sel


def episode_trial(params: dict, seed: int) -> dict:
    """One evaluation episode on ``params["scenario"]`` of ``nearest``, the lookahead
    (``peek``, ``samples``) or an imitation selector (``selector``: its state)."""
    B = params["B"]
    sim, sc, kind = _sim(B["n_cycles"]), params["scenario"], params["kind"]
    t = time.time()
    decisions = 0
    if kind == "nearest":
        m = run_episode(sim, FixedBehavior(0), episode_rng(sc), scenario=sc)
    elif kind == "lookahead":
        m, chosen = run_lookahead(sim, episode_rng(sc), sc, every=B["lookahead_every"],
                                  horizon=B["lookahead_horizon"], peek=params["peek"],
                                  planner_seed=[sc["suite_seed"], sc["index"], 5],
                                  samples=params["samples"])
        decisions = len(chosen)
    else:
        m = run_episode(sim, _selector(params["selector"]), episode_rng(sc), scenario=sc)
    wall = time.time() - t
    return {"scenario": sc["index"], **{k: m[k] for k in METRICS}, "cost": _cost(m),
            "wall_s": wall, "decisions": decisions}


def label_trial(params: dict, seed: int) -> dict:
    """One training episode of DAgger round ``params["round"]``: the planner labels the
    states that the round's player (round 0: the planner itself) reaches."""
    B, sc, r = params["B"], params["scenario"], params["round"]
    sim = _sim(B["n_cycles"])
    _, X, C = labelled_episode(sim, sc, np.random.default_rng([sc["suite_seed"], sc["index"],
                                                               6, r]),
                               planner_seed=[sc["suite_seed"], sc["index"], 7, r],
                               selector=_selector(params["selector"]),
                               every=B["lookahead_every"], horizon=B["lookahead_horizon"],
                               civilian_weight=COST_WEIGHT)
    return {"X": X.tolist(), "C": C.tolist()}


def _state(sel: ImitationSelector) -> dict:
    return {"every": sel.every, "mean": sel.model.mean.tolist(),
            "scale": sel.model.scale.tolist(), "coef": sel.model.coef.tolist()}


def _episodes(run, B, kind, scenarios, tag, **extra) -> list[dict]:
    trials = [Trial(f"{tag}/scenario={sc['index']}", dict(B=B, kind=kind, scenario=sc, **extra),
                    sc["index"]) for sc in scenarios]
    return run.trials(episode_trial, trials, desc=tag)


def _dagger(run, B, S) -> list[dict]:
    X, C, rounds, state = [], [], [], None
    for r in range(B["rounds"] + 1):
        trials = [Trial(f"label/round={r}/scenario={sc['index']}",
                        dict(B=B, scenario=sc, round=r, selector=state), sc["index"])
                  for sc in S["train"]]
        for res in run.trials(label_trial, trials, desc=f"DAgger round {r}"):
            X += res["X"]
            C += res["C"]
        sel = ImitationSelector(every=B["lookahead_every"]).fit(np.array(X), np.array(C))
        state = _state(sel)
        val = _episodes(run, B, "imitation", S["val"], f"val/imitation/round={r}",
                        selector=state)
        rounds.append({"round": r, "decisions": len(X), "state": state,
                       "val_cost": float(np.mean([v["cost"] for v in val]))})
    return rounds


@study_report("rescue-planner", "rescue city: a lookahead planner that does not peek at the "
              "future noise, and a selector that imitates it (behaviour cloning, DAgger) "
              "from the brigades' observations alone, against nearest")
def run_planner(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                address: str | None = None, run: ReportRun | None = None, **_ignored) -> dict:
    B = _budget(quick)
    sim = _sim(B["n_cycles"])
    S = rt.build_suites(run, sim, B, seed, parallel=True)
    val = {k: _episodes(run, B, "lookahead", S["val"], f"val/planner/samples={k}", peek=False,
                        samples=k) for k in B["samples"]}
    val_cost = {k: float(np.mean([v["cost"] for v in rows])) for k, rows in val.items()}
    k_best = min(B["samples"], key=lambda k: (val_cost[k], k))
    rounds = _dagger(run, B, S)
    best = min(rounds, key=lambda r: (r["val_cost"], r["round"]))
    ev = {"nearest": _episodes(run, B, "nearest", S["eval"], "eval/nearest"),
          "planner": _episodes(run, B, "lookahead", S["eval"], f"eval/planner/samples={k_best}",
                               peek=False, samples=k_best),
          "peeking lookahead": _episodes(run, B, "lookahead", S["eval"], "eval/peek",
                                         peek=True, samples=1),
          "imitation": _episodes(run, B, "imitation", S["eval"],
                                 f"eval/imitation/round={best['round']}",
                                 selector=best["state"])}
    tests = []
    for name in ("planner", "imitation"):
        for metric in METRICS:
            t = rt.paired([r[metric] for r in ev[name]], [r[metric] for r in ev["nearest"]],
                          seed)
            tests.append({"controller": name, "vs": "nearest", "metric": metric, **t})
    rt.holm(tests)
    mean = {n: {m: float(np.mean([r[m] for r in rows])) for m in (*METRICS, "cost")}
            for n, rows in ev.items()}
    gain = {m: mean["nearest"][m] - mean["planner"][m] for m in (*METRICS, "cost")}
    kept = {m: ((mean["nearest"][m] - mean["imitation"][m]) / gain[m] if gain[m] else np.nan)
            for m in gain}
    per_decision = float(np.sum([r["wall_s"] for r in ev["planner"]])
                         / max(1, np.sum([r["decisions"] for r in ev["planner"]])))
    rows = [{"controller": n, **r} for n, rs in ev.items() for r in rs]
    atomic_write_text(run.path("per_scenario.csv"),
                      csv_text(rows, ["controller", "scenario", *METRICS, "cost", "wall_s",
                                      "decisions"], **rt.CSV))
    atomic_write_text(run.path("tests.csv"), csv_text(tests, list(tests[0]), **rt.CSV))
    atomic_write_text(run.path("selection.csv"), csv_text(
        [{"what": "planner", "choice": f"samples={k}", "val_cost": c}
         for k, c in val_cost.items()]
        + [{"what": "imitation", "choice": f"round={r['round']} ({r['decisions']} decisions)",
            "val_cost": r["val_cost"]} for r in rounds], ["what", "choice", "val_cost"],
        **rt.CSV))
    metrics = {"planner_samples": float(k_best), "imitation_round": float(best["round"]),
               "planner_seconds_per_decision": per_decision,
               **{f"{n.replace(' ', '_')}_{m}_mean": v for n, d in mean.items()
                  for m, v in d.items()},
               **{f"imitation_gain_kept_{m}": v for m, v in kept.items()},
               **{f"{t['controller']}_{t['metric']}_p_holm": t["p_holm"] for t in tests}}
    parts = [run.header("Rescue city: a planner that does not peek, and its imitation",
                        budget=f"{len(S['eval'])} evaluation, {len(S['val'])} validation, "
                               f"{len(S['train'])} training scenarios; planner every "
                               f"{B['lookahead_every']} cycles, horizon "
                               f"{B['lookahead_horizon']}; DAgger {B['rounds']} rounds",
                        seeds=f"suite seed {rt.SUITE_SEED0 + seed}; common random numbers "
                              "per scenario"),
             _text(B, S, val_cost, k_best, rounds, best, mean, tests, kept, per_decision)]
    run.write_report(parts)
    return metrics


def _text(B, S, val_cost, k_best, rounds, best, mean, tests, kept, per_decision) -> str:
    sel_rows = [[f"planner, {k} noise draw(s) per candidate", v] for k, v in val_cost.items()]
    sel_rows += [[f"imitation after round {r['round']} ({r['decisions']} labelled decisions)",
                  r["val_cost"]] for r in rounds]
    mrows = [[n, d["fiery_buildings"], d["burned_civilians"], d["cost"]] for n, d in mean.items()]
    trows = [[t["controller"], t["metric"].replace("_", " "), fmt(t["mean_difference"], 1),
              f"[{fmt(t['ci_low'], 1)}, {fmt(t['ci_high'], 1)}]", f"{t['wins']}/{t['losses']}",
              fmt_p(t["p"]), fmt_p(t["p_holm"]), "yes" if t["significant"] else "no"]
             for t in tests]
    return "\n".join([
        "## Choices, on the validation scenarios", "",
        md_table(["candidate", "mean cost (fiery + 10 x burnt civilians)"], sel_rows), "",
        f"Picked: the planner with {k_best} draw(s); the imitation selector of round "
        f"{best['round']}.", "",
        "## On the evaluation scenarios", "",
        md_table(["controller", "fiery buildings", "burnt civilians", "cost"], mrows), "",
        f"The planner takes {fmt(per_decision, 2)} s per decision here (8 candidates x "
        f"{k_best} rollout(s) of {B['lookahead_horizon']} cycles); the imitation selector "
        "acts from the observation alone. The peeking lookahead is a hindsight bound, not a "
        "controller.", "",
        md_table(["controller", "measure", "minus nearest", "95 % CI", "wins/losses", "p",
                  "Holm p", "significant"], trows), "",
        f"Share of the planner's mean gain over nearest the imitation selector keeps: "
        f"{fmt(kept['fiery_buildings'], 2)} in fiery buildings, "
        f"{fmt(kept['cost'], 2)} in cost.", "",
        "What the selector sees and what it cannot: the brigades' mean observation and the "
        "scenario's features (module docstring of mjrescue.agents.rescue.imitation); the "
        "planner also uses the fire's exact state and a simulator.",
    ])
