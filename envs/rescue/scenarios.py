"""Scenarios of the rescue city: a map seed, ignition points and civilians, fixed.

Competition scenarios of RoboCup Rescue are made by hand: the organisers place fires
where, left alone, they spread (a scenario where nothing spreads tests nothing). Ours
are drawn the same way and screened by the same test:

1. candidate ``i`` of a suite draws its ignitions (``n_ignitions`` distinct ordinary
   buildings) and its civilians' buildings from ``default_rng([suite_seed, i])``;
2. it runs ``n_cycles`` with no brigade at all (:meth:`RescueSim.reset` with
   ``brigades=False``), the scenario's **no-brigade baseline**;
3. it is **discriminating** when at least ``share`` (a quarter) of the ordinary
   buildings are fire-damaged (fieryness 1-3 or 5-8) at the last cycle, else
   **trivial** (reported apart, never evaluated as if it were a test).

Every episode on scenario ``i`` uses the generator :func:`episode_rng` (the same for
every controller: common random numbers; paired comparisons).

:func:`scenario_features` describes a scenario as a brigade commander sees it at
cycle 0 (the ignitions' floors, material, size, distance from the fire station,
their wooden neighbourhood and spread) for selectors that tell scenarios apart.
"""

from __future__ import annotations

import numpy as np

FEATURES = ("mean_floors", "max_floors", "wood_share", "mean_log_floor_area",
            "min_station_distance", "mean_station_distance", "mean_wood_neighbours",
            "max_wood_neighbours", "ignition_spread")
"""Names of :func:`scenario_features`, each scaled to about [0, 1]."""
NEIGHBOUR_RADIUS = 40.0
"""Metres (centre to centre) within which a wooden building counts as a neighbour."""


def draw_scenario(sim, index: int, suite_seed: int) -> dict:
    """Candidate ``index`` of the suite ``suite_seed`` on ``sim``'s map."""
    cfg = sim.config
    rng = np.random.default_rng([suite_seed, index])
    ign = rng.choice(sim.ordinary, size=cfg.n_ignitions, replace=False)
    civ = rng.choice(sim.ordinary, size=cfg.n_civilians, replace=True)
    return {"index": int(index), "suite_seed": int(suite_seed),
            "ignitions": [int(v) for v in ign], "civilians": [int(v) for v in civ]}


def episode_rng(scenario: dict) -> np.random.Generator:
    """The generator of every episode on ``scenario`` (common random numbers)."""
    return np.random.default_rng([scenario["suite_seed"], scenario["index"], 1])


def reset_kwargs(scenario: dict | None) -> dict:
    if scenario is None:
        return {}
    return {"ignitions": scenario["ignitions"], "civilians": scenario["civilians"]}


_FEAT_CACHE: dict = {}


def scenario_features(city, ignitions) -> np.ndarray:
    """:data:`FEATURES` of a scenario with ``ignitions`` on ``city`` (float64)."""
    ign = np.asarray(ignitions, dtype=np.int64)
    key = (id(city), tuple(int(v) for v in ign))
    if key in _FEAT_CACHE:
        return _FEAT_CACHE[key]
    floors = city.floors[ign].astype(float)
    wood = (city.material[ign] == 0).astype(float)
    fa = city.area[ign] * city.floors[ign]
    d_max = city.road_diameter
    d = city.node_dist[city.station_node][city.access_node[ign]] / d_max
    wood_all = (city.material == 0) & city.inflammable
    dx = city.bx[ign][:, None] - city.bx[None, :]
    dy = city.by[ign][:, None] - city.by[None, :]
    near = (np.hypot(dx, dy) < NEIGHBOUR_RADIUS) & wood_all[None, :]
    near[np.arange(len(ign)), ign] = False
    nb = near.sum(axis=1) / 10.0
    if len(ign) > 1:
        pd = np.hypot(city.bx[ign][:, None] - city.bx[ign][None, :],
                      city.by[ign][:, None] - city.by[ign][None, :])
        spread = pd[np.triu_indices(len(ign), 1)].mean()
    else:
        spread = 0.0
    span = float(np.hypot(np.ptp(city.bx), np.ptp(city.by)))
    f = np.array([floors.mean() / 3.0, floors.max() / 3.0, wood.mean(),
                  np.log1p(fa).mean() / np.log1p(3000.0), d.min(), d.mean(), nb.mean(),
                  nb.max(), spread / span])
    _FEAT_CACHE[key] = f
    return f
