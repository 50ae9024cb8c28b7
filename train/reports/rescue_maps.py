"""The rescue-maps report (``mjrescue reproduce rescue-maps``): the fire-brigade behaviours
on RoboCup Rescue's own maps, beside the generated city.

Maps: the generated city (the study's 740 buildings), the project's small GML map
(``tests/data/rescue_gml/tiny``) and every folder of ``$MJRESCUE_RCRS_MAPS`` that holds
a ``map/map.gml`` (point it at the ``maps`` folder of a checkout of
github.com/roborescue/rcrs-server; ``$MJRESCUE_RCRS_SOURCE`` may say which commit, for
the report's header). Each map runs its competition set-up as
:meth:`~mjrescue.envs.rescue.sim.RescueConfig.for_map` reads it: the scenario's
civilians, brigades and start areas, the map's water and fire settings.

Scenarios, per map, by the rule of the generated suite
(:mod:`mjrescue.envs.rescue.scenarios`): candidate ``i`` draws ``n_ignitions`` (3, or
as many as the scenario names) distinct ordinary buildings from
``default_rng([suite_seed, i])``; a map whose ``scenario.xml`` names fires has them as
candidate 0 (the server's maps name none: their fires are set at the competition); on a
RoboCup Rescue map the civilians stay where the scenario puts them, on the generated
city they are drawn after the fires, as ``draw_scenario`` does. A candidate
*discriminates* when with no brigade at least a quarter of the ordinary buildings are
fire-damaged at the last cycle; the first :data:`N_SCENARIOS` that do are the map's
suite (the others are reported as trivial). Every controller plays every scenario of
its map with the scenario's generator (common random numbers).

Controllers: no brigades, the eight fixed behaviours, and the planner baseline of
rescue-planner (:func:`~mjrescue.agents.rescue.learners.run_lookahead` with
``peek=False``: every 25 cycles each behaviour rolled out 50 cycles on noise of the
planner's own, one draw per candidate, the cheapest applied). Measures: fiery buildings
(ever on fire), burnt civilians and RoboCup's scores (legacy and RSL21) at the last
cycle. Tests: each controller against ``nearest`` on fiery buildings, per map, paired
two-sided Wilcoxon, Holm over the report's family. Build and episode times per map come
from :func:`mjrescue.train.bench.rescue_maps.time_map` in this process.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np

from mjrescue.agents.rescue.learners import FixedBehavior, run_episode, run_lookahead
from mjrescue.envs.rescue.behaviors import BEHAVIORS
from mjrescue.envs.rescue.scenarios import draw_scenario, episode_rng
from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

from ..runio import atomic_write_text
from . import rescue_trials as rt
from .rescue_trials import CSV, DISCRIMINATING_SHARE
from .toolkit import ReportRun, Trial, csv_text, fmt, fmt_p, md_table, study_report

MAPS_ENV = "MJRESCUE_RCRS_MAPS"
SOURCE_ENV = "MJRESCUE_RCRS_SOURCE"
TINY = Path(__file__).resolve().parents[2] / "tests" / "data" / "rescue_gml" / "tiny"
CONTROLLERS = ("no-brigades", *BEHAVIORS, "planner")
SUITE_SEED0 = 90_000
#: Discriminating scenarios per map (the full run).
N_SCENARIOS = 20
PLANNER = dict(every=25, horizon=50, samples=1)
MEASURES = ("fiery_buildings", "burned_civilians", "score_legacy", "score_rsl21")


def _budget(quick: bool) -> dict:
    if quick:
        return dict(n_cycles=40, scenarios=2, screen_batch=4, max_candidates=4)
    return dict(n_cycles=300, scenarios=N_SCENARIOS, screen_batch=20, max_candidates=100)


def map_folders() -> tuple[list[tuple[str, str | None]], list[str]]:
    """``([(name, folder or None for the generated city)], [folders without a map])``."""
    maps: list[tuple[str, str | None]] = [("generated", None)]
    if (TINY / "map" / "map.gml").is_file():
        maps.append(("tiny (this project's test map)", str(TINY)))
    skipped = []
    root = os.environ.get(MAPS_ENV)
    if root:
        for d in sorted(p for p in Path(root).iterdir() if p.is_dir()):
            if (d / "map" / "map.gml").is_file():
                maps.append((d.name, str(d.resolve())))
            else:
                skipped.append(d.name)
    return maps, skipped


_SIMS: dict = {}


def _slug(folder: str | None) -> str:
    return "generated" if folder is None else Path(folder).name


def _sim(folder: str | None, n_cycles: int) -> RescueSim:
    key = (folder, n_cycles)
    if key not in _SIMS:
        cfg = RescueConfig.for_map(folder, n_cycles=n_cycles) if folder else \
            RescueConfig(n_cycles=n_cycles)
        _SIMS[key] = RescueSim(cfg)
    return _SIMS[key]


def map_scenario(sim: RescueSim, index: int, suite_seed: int) -> dict:
    """Candidate ``index`` of the suite (see the module docstring)."""
    if not sim.config.map:
        return draw_scenario(sim, index, suite_seed)
    rng = np.random.default_rng([suite_seed, index])
    ign = rng.choice(sim.ordinary, size=sim.config.n_ignitions, replace=False)
    own = sim.city.scenario_ignitions(sim.config.n_ignitions)
    if index == 0 and own is not None:  # the scenario's own fires come first
        ign = own
    civ = sim.city.scenario_civilians(sim.config.n_civilians)
    return {"index": int(index), "suite_seed": int(suite_seed),
            "ignitions": [int(v) for v in ign], "civilians": [int(v) for v in civ]}


def map_trial(params: dict, seed: int) -> dict:
    """One episode of ``params["controller"]`` on ``params["scenario"]`` of the map
    ``params["map"]`` (``None``: the generated city)."""
    sim = _sim(params["map"], params["n_cycles"])
    sc = params["scenario"]
    rng = episode_rng(sc)
    name = params["controller"]
    t, c = time.perf_counter(), time.process_time()
    if name == "no-brigades":
        m = run_episode(sim, None, rng, scenario=sc)
    elif name == "planner":
        m, _ = run_lookahead(sim, rng, sc, every=PLANNER["every"], horizon=PLANNER["horizon"],
                             peek=False, planner_seed=[sc["suite_seed"], sc["index"], 7],
                             samples=PLANNER["samples"])
    else:
        m = run_episode(sim, FixedBehavior(BEHAVIORS.index(name)), rng, scenario=sc)
    return {**m, "wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - c}


def _suite(run: ReportRun, folder, sim, B, seed, parallel) -> dict:
    threshold = DISCRIMINATING_SHARE * len(sim.ordinary)
    cands, base = [], []
    while len(cands) < B["max_candidates"]:
        start = len(cands)
        batch = [map_scenario(sim, i, SUITE_SEED0 + seed)
                 for i in range(start, min(start + B["screen_batch"], B["max_candidates"]))]
        trials = [Trial(f"{_slug(folder)}/screen/{sc['index']}",
                        {"map": folder, "controller": "no-brigades",
                         "n_cycles": B["n_cycles"], "scenario": sc}, sc["index"])
                  for sc in batch]
        base += run.trials(map_trial, trials, local=not parallel, desc="screening")
        cands += batch
        if sum(r["fiery_buildings"] >= threshold for r in base) >= B["scenarios"]:
            break
    disc = [i for i, r in enumerate(base) if r["fiery_buildings"] >= threshold]
    padded = max(0, B["scenarios"] - len(disc))
    if padded:  # not enough spread: fill with the fiercest trivial ones (said in the report)
        rest = sorted(set(range(len(base))) - set(disc), key=lambda i: -base[i]["fiery_buildings"])
        disc += rest[:padded]
    chosen = disc[:B["scenarios"]]
    return {"scenarios": [cands[i] for i in chosen], "base": [base[i] for i in chosen],
            "screened": len(cands), "discriminating": len(disc) - padded, "padded": padded,
            "threshold": threshold}


@study_report("rescue-maps", "rescue city on RoboCup Rescue's own maps: fixed behaviours, no "
              "brigades and the planner baseline on each map's competition set-up and "
              "screened fires, RoboCup's score, build and episode times, beside the "
              "generated city")
def run_maps(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
             address: str | None = None, run: ReportRun | None = None, **_ignored) -> dict:
    from mjrescue.train.bench.rescue_maps import time_map

    B = _budget(quick)
    parallel = not quick
    maps, skipped = map_folders()
    facts, results, per, tests = [], {}, [], []
    for name, folder in maps:
        sim = _sim(folder, B["n_cycles"])
        cfg = sim.config
        timing = time_map(folder, 0, (cfg.n_brigades,))
        S = _suite(run, folder, sim, B, seed, parallel)
        trials = [Trial(f"{_slug(folder)}/{c}/{sc['index']}",
                        {"map": folder, "controller": c, "n_cycles": B["n_cycles"],
                         "scenario": sc}, sc["index"])
                  for c in CONTROLLERS[1:] for sc in S["scenarios"]]
        rows = run.trials(map_trial, trials, local=not parallel, desc=f"{name}: controllers")
        res = {"no-brigades": S["base"]}
        for t, r in zip(trials, rows):
            res.setdefault(t.params["controller"], []).append(r)
        results[name] = res
        city = sim.city
        facts.append({
            "map": name, "buildings": int(len(city.ordinary)), "areas": int(len(city.node_xy)),
            "civilians": cfg.n_civilians, "brigades": cfg.n_brigades, "tank": cfg.tank,
            "water_per_cycle": cfg.water_per_cycle, "hose_reach": cfg.hose_reach,
            "refuges": int(len(city.refuge_nodes)), "hydrants": int(len(city.hydrant_nodes)),
            "sha256": getattr(city, "map_hash", "")[:12] or "-",
            "cold_build_s": timing["cold_build_s"], "warm_build_s": timing["warm_build_s"],
            "scene_s": timing["scene_compile_s"],
            "episode_cpu_s": float(np.mean([r["cpu_s"] for r in res["nearest"]])),
            "screened": S["screened"], "discriminating": S["discriminating"],
            "padded": S["padded"]})
        for c in CONTROLLERS:
            for sc, r in zip(S["scenarios"], res[c]):
                per.append({"map": name, "controller": c, "scenario": sc["index"],
                            **{k: r[k] for k in MEASURES}})
        for i, c in enumerate(CONTROLLERS):
            if c == "nearest":
                continue
            tests.append({"map": name, "controller": c, "vs": "nearest",
                          "metric": "fiery_buildings",
                          **rt.paired([r["fiery_buildings"] for r in res[c]],
                                      [r["fiery_buildings"] for r in res["nearest"]],
                                      run.seed + 13 * len(tests) + i)})
    rt.holm(tests)
    table = []
    for f in facts:
        res = results[f["map"]]
        for c in CONTROLLERS:
            row = {"map": f["map"], "controller": c}
            for k in MEASURES:
                row[f"{k}_mean"] = float(np.mean([r[k] for r in res[c]]))
            table.append(row)
    cols = ["map", "controller", *[f"{k}_mean" for k in MEASURES]]
    atomic_write_text(run.path("results.csv"), csv_text(table, cols, **CSV))
    atomic_write_text(run.path("per_scenario.csv"), csv_text(
        per, ["map", "controller", "scenario", *MEASURES], **CSV))
    atomic_write_text(run.path("maps.csv"), csv_text(facts, list(facts[0]), **CSV))
    atomic_write_text(run.path("tests.csv"), csv_text(tests, [
        "map", "controller", "vs", "metric", "n", "mean_difference", "ci_low", "ci_high",
        "wins", "losses", "p", "p_holm", "significant"], **CSV))
    run.write_report(_markdown(run, B, facts, table, tests, skipped))
    shutil.rmtree(run.cache_dir, ignore_errors=True)
    out = {"wall_time_s": run.wall(), "maps": len(facts)}
    for r in table:
        if r["controller"] in ("nearest", "no-brigades", "planner"):
            key = f"{r['map'].split()[0]}_{r['controller']}_fiery_mean"
            out[key] = r["fiery_buildings_mean"]
    return out


def _markdown(run, B, facts, table, tests, skipped) -> list[str]:
    source = os.environ.get(SOURCE_ENV) or "not given"
    root = os.environ.get(MAPS_ENV)
    extra = [f"maps: the generated city, this project's test map and "
             + (f"the map folders under `${MAPS_ENV}` ({len(facts) - 2} with a `map/map.gml`"
                + (f"; without one, so left out: {', '.join(skipped)}" if skipped else "")
                + f"); their source: {source}" if root else
                f"no RoboCup Rescue maps (`${MAPS_ENV}` unset)")]
    head = run.header("rescue-maps: the rescue city on RoboCup Rescue's own maps",
                      budget=f"{B['scenarios']} discriminating scenarios per map (screened "
                             f"from at most {B['max_candidates']} candidates), "
                             f"{B['n_cycles']} cycles, {len(CONTROLLERS)} controllers",
                      seeds=f"suite seed {SUITE_SEED0} + --seed; each scenario's own "
                            "episode generator for every controller",
                      extra=extra)
    intro = ("Each RoboCup Rescue map runs its competition set-up (`RescueConfig.for_map`: "
             "the scenario's civilians, brigades and their start areas, the map's water "
             "and fire settings from `config/*.cfg`); the fires are drawn and screened as "
             "on the generated city, since the maps' `scenario.xml` files name none. "
             "How the map is read, rule by rule: `mjrescue.models.rescue.map_city`. "
             "Scenario rule, controllers and tests: the module docstring of "
             "`mjrescue.train.reports.rescue_maps`.")
    mt = md_table(
        ["map", "`map.gml` SHA-256", "ordinary buildings", "areas", "civilians", "brigades",
         "tank", "water / cycle", "hose reach m", "cold build s", "warm build s", "scene s",
         f"{B['n_cycles']} cycles CPU s (nearest)", "screened / discriminating"],
        [[f["map"], f["sha256"], f["buildings"], f["areas"], f["civilians"], f["brigades"],
          f"{f['tank']:g}", f"{f['water_per_cycle']:g}", f"{f['hose_reach']:g}",
          fmt(f["cold_build_s"]), fmt(f["warm_build_s"]), fmt(f["scene_s"]),
          fmt(f["episode_cpu_s"]),
          f"{f['screened']} / {f['discriminating']}"
          + (f" ({f['padded']} trivial added)" if f["padded"] else "")] for f in facts])
    times = ("Build: the task as the env builds it (GML parse, geometry, road graph, wall "
             "rays, air cells, fire model); cold with an empty disk cache, warm with the "
             "cache the cold build filled. The episode time is the CPU time of the "
             "`nearest` episodes (trials ran on a process pool beside other jobs).")
    rt_rows = [[r["map"], r["controller"], fmt(r["fiery_buildings_mean"]),
                fmt(r["burned_civilians_mean"]), fmt(r["score_legacy_mean"]),
                fmt(r["score_rsl21_mean"])] for r in table]
    res = md_table(["map", "controller", "fiery buildings", "burnt civilians",
                    "score (legacy)", "score (RSL21)"], rt_rows)
    tt = md_table(["map", "controller", "mean difference (fiery, vs nearest)", "95 % CI",
                   "wins / losses", "p", "p (Holm)"],
                  [[t["map"], t["controller"], fmt(t["mean_difference"]),
                    f"[{fmt(t['ci_low'])}, {fmt(t['ci_high'])}]", f"{t['wins']} / {t['losses']}",
                    fmt_p(t["p"]), fmt_p(t["p_holm"])] for t in tests])
    return [head, intro, "## Maps", mt, times, "## Results (means over each map's scenarios)",
            res, "## Against `nearest` (fiery buildings; fewer is better: a negative "
            "difference favours the controller)", tt,
            "Files: `results.csv` (means), `per_scenario.csv`, `maps.csv`, `tests.csv`."]
