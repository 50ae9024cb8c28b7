"""The eight fire-brigade target behaviours of BonabRescue 2010 (fire-brigade study).

A behaviour maps the city as a brigade sees it (the whole map: the study widened
the agents' vision to all of it) to one *target*: a burning building (fieryness
1-3). The brigade then drives there on the road graph and extinguishes it.

====  ======================  ======================================================
id    name                    target among the burning buildings
====  ======================  ======================================================
0     ``nearest``             smallest road distance from the brigade
1     ``most-difficult``      largest difficulty (below)
2     ``easiest``             smallest difficulty
3     ``biggest``             largest total floor area (ground area x floors)
4     ``smallest``            smallest total floor area
5     ``most-dangerous``      largest danger (below)
6     ``nearest-civilian``    smallest distance to a building holding a civilian
                              who is alive and not yet burnt (ties: nearest)
7     ``neighbor``            the target of the nearest other brigade (by road)
                              that has one; if none, ``nearest``
(8)   ``random-target``       uniformly random (a baseline, not an action)
====  ======================  ======================================================

**Difficulty** is the water it takes to put the building out now: its thermal
energy over the cooling effect of one unit of water on a burning building,

    difficulty = capacity x T / 20 = (ground_area x floors x 3 m x c_material) x T / 20

so it grows with floors, area, the material's heat capacity (wood 1.1, steel 1.0,
concrete 1.5 per m³) and temperature. The study used floors, area and material;
adding temperature makes "easiest" the one a brigade can finish soonest.

**Danger** (the study used Persia 2006's formula, which it does not print) is the
heat the building sends each cycle into buildings that can still catch fire,
weighted by what there is to lose there:

    danger_i = radiation_i x sum_j W[i, j] x unburnt_j x floor_area_j / mean floor area

with ``radiation_i = (T_i + 293)^4 x wall_area_i x 0.011 x 5.67e-8`` (the fire model's
radiation), ``W`` the wall-ray shares and ``unburnt_j`` 1 for buildings with
fieryness 0 or 4. Ties everywhere break towards the lower road distance, then the
lower building index.
"""

from __future__ import annotations

import numpy as np

BEHAVIORS: tuple[str, ...] = (
    "nearest",
    "most-difficult",
    "easiest",
    "biggest",
    "smallest",
    "most-dangerous",
    "nearest-civilian",
    "neighbor",
)
N_BEHAVIORS = len(BEHAVIORS)
RANDOM_TARGET = 8
"""Behaviour id of the random-target baseline (not part of the action space)."""


def behavior_id(name: str) -> int:
    if name == "random-target":
        return RANDOM_TARGET
    if name not in BEHAVIORS:
        raise ValueError(f"unknown behaviour {name!r}; valid: {', '.join(BEHAVIORS)}, "
                         "random-target")
    return BEHAVIORS.index(name)


def difficulty(sim, idx: np.ndarray) -> np.ndarray:
    """Water units needed to remove the thermal energy of buildings ``idx`` now."""
    fire = sim.fire
    return fire.energy[idx] / fire.p.water_coefficient


def danger(sim, idx: np.ndarray) -> np.ndarray:
    """Heat per cycle sent into unburnt floor area (see the module docstring)."""
    fire = sim.fire
    T = fire.temperature[idx]
    rad = (T + 293.0) ** 4 * fire._rad_k[idx]
    f = sim.fieryness
    unburnt = ((f == 0) | (f == 4)) & fire.inflammable
    value = sim.floor_area * unburnt / sim.mean_floor_area
    return rad * (sim.weights_dense[idx] @ value)


def civilian_distance(sim, idx: np.ndarray) -> np.ndarray:
    """Distance (m) from each building in ``idx`` to the nearest building holding a
    living, not-yet-burnt civilian; ``inf`` if there is none."""
    civ = sim.civ_building[(sim.civ_hp > 0) & ~sim.civ_burned & (sim.civ_building >= 0)]
    if len(civ) == 0:
        return np.full(len(idx), np.inf)
    hb = np.unique(civ)
    city = sim.city
    dx = city.bx[idx][:, None] - city.bx[hb][None, :]
    dy = city.by[idx][:, None] - city.by[hb][None, :]
    return np.sqrt(dx * dx + dy * dy).min(axis=1)


def _pick(score: np.ndarray, dist: np.ndarray, idx: np.ndarray, largest: bool) -> int:
    s = -score if largest else score
    best = np.flatnonzero(s == s.min())
    if len(best) == 1:
        return int(idx[best[0]])
    j = best[np.argmin(dist[best])]  # ties: nearest, then lowest index (argmin's first)
    return int(idx[j])


def select_target(sim, brigade: int, behavior: int, rng: np.random.Generator) -> int:
    """Building index that ``behavior`` picks for ``brigade``; -1 when nothing burns.

    ``sim`` is a :class:`mjrescue.envs.rescue.sim.RescueSim`; per-cycle scores
    (difficulty, danger, civilian distance) are computed once per cycle.
    """
    idx = sim.burning_idx
    if len(idx) == 0:
        return -1
    dist = sim.burning_distance(brigade)
    if behavior == 0:
        return _pick(dist, dist, idx, largest=False)
    if behavior in (1, 2):
        score = sim.cached("difficulty", lambda: difficulty(sim, idx))
        return _pick(score, dist, idx, largest=behavior == 1)
    if behavior in (3, 4):
        return _pick(sim.floor_area[idx], dist, idx, largest=behavior == 3)
    if behavior == 5:
        score = sim.cached("danger", lambda: danger(sim, idx))
        return _pick(score, dist, idx, largest=True)
    if behavior == 6:
        score = sim.cached("civilian_distance", lambda: civilian_distance(sim, idx))
        return _pick(score, dist, idx, largest=False)
    if behavior == 7:
        others = [k for k in range(sim.n_brigades)
                  if k != brigade and sim.br_target[k] >= 0 and sim.is_burning(sim.br_target[k])]
        if others:
            here = sim.br_node[brigade]
            d = sim.city.node_dist[here, sim.br_node[others]]
            k = others[int(np.argmin(d))]
            return int(sim.br_target[k])
        return _pick(dist, dist, idx, largest=False)
    if behavior == RANDOM_TARGET:
        return int(idx[rng.integers(len(idx))])
    raise ValueError(f"behavior must be in 0..{N_BEHAVIORS - 1} or {RANDOM_TARGET}, got {behavior}")


def all_targets(sim, brigade: int, rng: np.random.Generator) -> np.ndarray:
    """The target each of the eight behaviours would pick now (-1 if none)."""
    return np.array([select_target(sim, brigade, b, rng) for b in range(N_BEHAVIORS)])
