"""The ResQ Freiburg fire model (as in the RoboCup Rescue server), vectorized over buildings.

Constants are the ResQ code's and those of the RCRS configuration ``resq-fire.cfg``
(listed below; the tunable ones are the fields of :class:`FireParams`); the cycle order
is ResQ's ``Simulator.step``::

    refill, extinguish requests   (done by the caller: water arrives in ``water_in``)
    burn      fuel -> energy in every burning building
    cool      water cooling
    update    the 5 m air grid: each cell -> 0.86 x (mean of its 8 neighbours)
    exchange  building <-> air cells, then radiation split by the wall-ray weights
    cool      water cooling again

Per building ``i`` (SI-like units of the ResQ code):

- ``volume = ground_area x floors x 3 m``; ``capacity = volume x c_m`` with heat
  capacity per m³ ``c_m`` wood 1.1, steel 1.0, concrete 1.5; initial fuel
  ``volume x f_m`` with ``f_m`` wood 2400, steel 800, concrete 350;
- ``T = energy / capacity``; ignition temperature 47 for all; igniting sets
  ``energy = capacity x 47 x 1.5`` (T = 70.5);
- burning while ``T >= 47`` and fuel > 0: each cycle
  ``fuel0 x max(0.005, T/1000 x fuel/fuel0 x N(0.15, 0.02))`` of fuel becomes energy;
- water cooling: each unit of water removes 20 energy from a burning building
  (fieryness 1-3) and 20 x 0.2 = 4 from any other, never more than its energy;
  water not used stays for the next cooling;
- air exchange: per covered cell ``dT x 0.0015 x 5000 x cover`` energy flows into the
  building (``5000`` is ResQ's cell size in mm, ``cover`` the share of the cell the
  footprint covers), and the cell's temperature changes by that over its heat
  capacity ``0.004 x 5000``;
- radiation: ``min(energy, (T + 293)^4 x wall_area x 0.011 x 5.67e-8)`` leaves the
  building; building ``j`` receives the share ``W[i, j]`` of the rays cast from
  ``i``'s walls that hit ``j`` first (:func:`mjrescue.models.rescue.city.wall_ray_weights`),
  the rest is lost. ``wall_area = walls x 3 m`` (ResQ counts one floor height) over the
  walls the server counts: ``firesimulator/world/Building.java``, ``initWalls`` adds
  ``FLOOR_HEIGHT * 1000 * w.length`` to ``totalWallArea`` for each wall from the first
  apex to the last, then appends the closing wall (last apex back to the first) to
  ``walls`` without adding its area: 3 of the 4 walls of a rectangle
  (``FireParams.closing_wall=True`` counts all four, our earlier rule).

Fieryness (0-8): 0 unburnt; 1 heating, 2 burning, 3 inferno (burning with fuel
>= 66 %, 33-66 %, < 33 %); 4 water damage (never burned, watered); 5/6/7 minor /
moderate / severe damage (extinguished, fuel >= 66 %, 33-66 %, < 33 %); 8 burnt out.

The cycle runs as one numba kernel, building after building where ResQ does.
Where we differ from ResQ: fuel is float64, the cover share is exact instead of an
integer percentage, the burn-rate noise is drawn once per building per cycle from
the caller's generator, and wind stays off (as in current RCRS code).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp

HEAT_CAPACITY = np.array([1.1, 1.0, 1.5])  # wood, steel, concrete, per m³
FUEL_DENSITY = np.array([2400.0, 800.0, 350.0])
IGNITION = 47.0
FLOOR_HEIGHT = 3.0
STEFAN_BOLTZMANN = 5.6704e-8


@dataclass(frozen=True)
class FireParams:
    """Constants of the ResQ fire model (defaults: the RCRS ``resq-fire.cfg``)."""

    ignition: float = IGNITION
    """Ignition temperature, °C (all materials)."""
    ignite_factor: float = 1.5
    """Igniting sets the temperature to ``ignite_factor x ignition``."""
    burn_rate_mean: float = 0.15
    """Mean of the Gaussian burn-rate factor."""
    burn_rate_sd: float = 0.02
    """Standard deviation of the burn-rate factor (``burn-rate-variance`` in RCRS)."""
    min_burn: float = 0.005
    """Smallest share of the initial fuel burnt per cycle while burning."""
    water_coefficient: float = 20.0
    """Energy removed per unit of water from a burning building."""
    gamma: float = 0.2
    """Factor on ``water_coefficient`` for buildings that are not burning."""
    air_to_building: float = 0.0015
    """Building-air heat flow coefficient."""
    air_to_air: float = 1.0
    """Air-to-air flow coefficient (1: each cell takes its neighbours' mean)."""
    energy_loss: float = 0.86
    """Factor applied to every air cell each cycle."""
    air_cell_heat_capacity: float = 0.004
    """Per mm of cell size: a 5 m cell holds ``0.004 x 5000`` energy per °C."""
    radiation_coefficient: float = 0.011
    """Radiation coefficient on the Stefan-Boltzmann law."""
    cell_size: float = 5.0
    """Air cell size, metres."""
    closing_wall: bool = False
    """Count the closing wall in a building's radiating wall area. The server
    (``firesimulator/world/Building.java``, ``initWalls``: ``totalWallArea`` sums the
    walls from the first apex to the last only) leaves it out: 3 of 4 walls."""
    heat_capacity: tuple[float, float, float] = (1.1, 1.0, 1.5)
    """Heat capacity per m³ of wood, steel frame, reinforced concrete
    (``resq-fire.wooden_capacity``, ``steel_capacity``, ``concrete_capacity``)."""
    fuel_density: tuple[float, float, float] = (2400.0, 800.0, 350.0)
    """Fuel per m³ of wood, steel frame, reinforced concrete (``resq-fire.wooden_energy``,
    ``steel_energy``, ``concrete_energy``)."""

    def __post_init__(self) -> None:
        for name in ("ignition", "ignite_factor", "water_coefficient", "cell_size",
                     "air_cell_heat_capacity"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"FireParams.{name} must be > 0, got {v!r}")
        for name in ("burn_rate_sd", "min_burn", "gamma", "air_to_building", "air_to_air",
                     "energy_loss", "radiation_coefficient", "burn_rate_mean"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"FireParams.{name} must be >= 0, got {v!r}")
        for name in ("heat_capacity", "fuel_density"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not (np.all(np.isfinite(v)) and np.all(v > 0)):
                raise ValueError(f"FireParams.{name} must be 3 numbers > 0 (wood, steel, "
                                 f"concrete), got {getattr(self, name)!r}")


@numba.njit(cache=True)
def _fire_cycle(energy, fuel, fuel0, water, capacity, inflammable, rad_k, burnt, rate,
                air, buf, nx, ny, k_ptr, k_idx, k_val, w_ptr, w_idx, w_val, rad, ignition,
                min_burn, water_coef, gamma, air_to_air, energy_loss,
                air_cap):  # pragma: no cover - compiled
    n = energy.shape[0]
    # burn
    for i in range(n):
        T = energy[i] / capacity[i]
        if inflammable[i] and T >= ignition and fuel[i] > 0.0:
            f = T / 1000.0 * (fuel[i] / fuel0[i]) * rate[i]
            if f < min_burn:
                f = min_burn
            c = fuel0[i] * f
            if c > fuel[i]:
                c = fuel[i]
            energy[i] += c
            fuel[i] -= c
            if fuel[i] < 1e-9 * fuel0[i]:
                fuel[i] = 0.0
            burnt[i] += c
    _water_cooling(energy, fuel, water, capacity, inflammable, ignition, water_coef, gamma)
    # air grid: every cell -> (a + (mean8 - a) * air_to_air) * energy_loss, >= 0,
    # cells outside the map count as 0; only the box around non-zero cells can change
    x0, x1, y0, y1 = nx, -1, ny, -1
    for x in range(nx):
        for y in range(ny):
            if air[x * ny + y] != 0.0:
                if x < x0:
                    x0 = x
                if x > x1:
                    x1 = x
                if y < y0:
                    y0 = y
                if y > y1:
                    y1 = y
    if x1 >= 0:
        x0 = max(x0 - 1, 0)
        x1 = min(x1 + 1, nx - 1)
        y0 = max(y0 - 1, 0)
        y1 = min(y1 + 1, ny - 1)
        # separable 3x3 box sum: rows first into buf, then columns
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                v = air[x * ny + y]
                if y > 0:
                    v += air[x * ny + y - 1]
                if y < ny - 1:
                    v += air[x * ny + y + 1]
                buf[x * ny + y] = v
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                s = buf[x * ny + y]
                if x > 0:
                    s += buf[(x - 1) * ny + y]
                if x < nx - 1:
                    s += buf[(x + 1) * ny + y]
                # rows x0-1 / x1+1 of buf hold zeros or stale values: recompute them
                if x == x0 and x > 0:
                    s -= buf[(x - 1) * ny + y]
                    s += _row3(air, x - 1, y, ny)
                if x == x1 and x < nx - 1:
                    s -= buf[(x + 1) * ny + y]
                    s += _row3(air, x + 1, y, ny)
                a = air[x * ny + y]
                s -= a
                v = (a + (s / 8.0 - a) * air_to_air) * energy_loss
                # the new values go to the second half of buf until the box is done
                buf[nx * ny + x * ny + y] = v if v > 0.0 else 0.0
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                air[x * ny + y] = buf[nx * ny + x * ny + y]
    # building <-> air, building after building as in ResQ's exchangeWithAir
    for i in range(n):
        d = 0.0
        for q in range(k_ptr[i], k_ptr[i + 1]):
            c = k_idx[q]
            tr = (air[c] - energy[i] / capacity[i]) * k_val[q]
            d += tr
            air[c] -= tr / air_cap
        energy[i] += d
    # radiation, computed for all buildings first, then shared
    for i in range(n):
        T = energy[i] / capacity[i] + 293.0
        r = T * T * T * T * rad_k[i]
        e = energy[i] if energy[i] > 0.0 else 0.0
        rad[i] = r if r < e else e
    for i in range(n):
        for q in range(w_ptr[i], w_ptr[i + 1]):
            energy[w_idx[q]] += rad[i] * w_val[q]
        energy[i] -= rad[i]
    _water_cooling(energy, fuel, water, capacity, inflammable, ignition, water_coef, gamma)


@numba.njit(cache=True, inline="always")
def _row3(air, x, y, ny):  # pragma: no cover - compiled
    v = air[x * ny + y]
    if y > 0:
        v += air[x * ny + y - 1]
    if y < ny - 1:
        v += air[x * ny + y + 1]
    return v


@numba.njit(cache=True)
def _water_cooling(energy, fuel, water, capacity, inflammable, ignition, water_coef,
                   gamma):  # pragma: no cover - compiled
    for i in range(energy.shape[0]):
        if water[i] <= 0.0:
            continue
        burning = inflammable[i] and energy[i] / capacity[i] >= ignition and fuel[i] > 0.0
        coef = water_coef if burning else water_coef * gamma
        dE = energy[i]
        if dE <= 0.0:
            continue
        effect = water[i] * coef
        used = water[i]
        if effect > dE:
            pc = dE / effect
            effect *= pc
            used *= pc
        water[i] -= used
        if water[i] < 1e-9:
            water[i] = 0.0
        energy[i] -= effect


@numba.njit(cache=True)
def _fieryness(energy, capacity, fuel, fuel0, watered, inflammable, ignition,
               out):  # pragma: no cover - compiled
    for i in range(energy.shape[0]):
        if not inflammable[i]:
            out[i] = 0
            continue
        share = fuel[i] / fuel0[i]
        damage = 1 if share >= 0.66 else (2 if share >= 0.33 else 3)
        if energy[i] / capacity[i] >= ignition and fuel[i] > 0:
            out[i] = damage
        elif fuel[i] >= fuel0[i]:
            out[i] = 4 if watered[i] else 0
        elif fuel[i] <= 0:
            out[i] = 8
        else:
            out[i] = damage + 4


class FireModel:
    """Fire state of every building and air cell, stepped one cycle at a time.

    Build with :meth:`from_city` (a generated map) or directly from arrays. State
    arrays (length ``n`` buildings): ``energy``, ``fuel``, ``water`` (water waiting
    in the building), ``watered`` (ever watered); ``air`` is the ``(nx, ny)`` grid.
    """

    def __init__(self, ground_area, floors, material, perimeter, inflammable,
                 weights: sp.spmatrix, cover: sp.spmatrix, grid_shape: tuple[int, int],
                 params: FireParams | None = None):
        self.p = params or FireParams()
        self.ground_area = np.asarray(ground_area, dtype=float)
        self.floors = np.asarray(floors, dtype=float)
        self.material = np.asarray(material, dtype=np.int64)
        self.n = len(self.ground_area)
        self.volume = self.ground_area * self.floors * FLOOR_HEIGHT
        self.capacity = self.volume * np.asarray(self.p.heat_capacity, dtype=float)[self.material]
        self.fuel0 = self.volume * np.asarray(self.p.fuel_density, dtype=float)[self.material]
        self.wall_area = np.asarray(perimeter, dtype=float) * FLOOR_HEIGHT
        self.inflammable = np.asarray(inflammable, dtype=bool)
        self._rad_k = self.wall_area * self.p.radiation_coefficient * STEFAN_BOLTZMANN
        Wm = sp.csr_matrix(weights)
        Wm.sort_indices()
        self._w_ptr, self._w_idx = Wm.indptr.astype(np.int64), Wm.indices.astype(np.int64)
        self._w_val = Wm.data.astype(np.float64)
        C = sp.csr_matrix(cover)
        self.grid_shape = tuple(int(v) for v in grid_shape)
        k = self.p.air_to_building * self.p.cell_size * 1000.0  # cover x SAMPLE_SIZE (mm)
        C.sort_indices()
        # per building: flat cell ids and energy per °C exchanged with each (cover x k)
        self._k_ptr, self._k_idx = C.indptr.astype(np.int64), C.indices.astype(np.int64)
        self._k_val = (C.data * k).astype(np.float64)
        self._rad = np.zeros(self.n)
        self._air_cap = self.p.air_cell_heat_capacity * self.p.cell_size * 1000.0
        self.reset()

    @classmethod
    def from_city(cls, city, params: FireParams | None = None, weights=None, model=None):
        """The model of a city's buildings: a generated city
        (:class:`mjrescue.models.rescue.city.City`) or a RoboCup Rescue map
        (:class:`mjrescue.models.rescue.map_city.MapCity`); the city gives the ground
        areas, the radiating wall lengths (``wall_perimeter``), the air-cell cover
        (``cell_cover``) and the ray shares (``ray_weights``)."""
        params = params or FireParams()
        C, shape = city.cell_cover(params.cell_size)
        if weights is None:
            weights = city.ray_weights(model=model)
        perim = city.wall_perimeter(params.closing_wall)
        return cls(city.area, city.floors, city.material, perim, city.inflammable, weights, C,
                   shape, params)

    # -- state --------------------------------------------------------------
    def reset(self) -> None:
        self.energy = np.zeros(self.n)
        self.fuel = self.fuel0.copy()
        self.water = np.zeros(self.n)
        self.watered = np.zeros(self.n, dtype=bool)
        self.air = np.zeros(self.grid_shape)
        self._air_buf = np.zeros(2 * self.grid_shape[0] * self.grid_shape[1])
        self.burnt_energy = np.zeros(self.n)

    @property
    def temperature(self) -> np.ndarray:
        return self.energy / self.capacity

    def ignite(self, idx) -> None:
        idx = np.atleast_1d(np.asarray(idx, dtype=np.int64))
        idx = idx[self.inflammable[idx]]
        self.energy[idx] = self.capacity[idx] * self.p.ignition * self.p.ignite_factor

    def burning(self) -> np.ndarray:
        """Buildings on fire (fieryness 1-3)."""
        return (self.temperature >= self.p.ignition) & (self.fuel > 0) & self.inflammable

    def fieryness(self) -> np.ndarray:
        """Fieryness 0-8 of every building (see the module docstring); the compiled
        :func:`_fieryness`, equal to :meth:`fieryness_reference` (``tests/rescue/test_rescue.py``)."""
        out = np.empty(self.n, dtype=np.int8)
        _fieryness(self.energy, self.capacity, self.fuel, self.fuel0, self.watered,
                   self.inflammable, self.p.ignition, out)
        return out

    def fieryness_reference(self) -> np.ndarray:
        """:meth:`fieryness` in numpy (the definition the compiled one repeats)."""
        T = self.temperature
        share = self.fuel / self.fuel0
        damage = np.where(share >= 0.66, 1, np.where(share >= 0.33, 2, 3))
        f = damage + 4  # extinguished: 5/6/7
        f = np.where(self.fuel <= 0, 8, f)
        f = np.where(self.fuel >= self.fuel0, np.where(self.watered, 4, 0), f)
        burn = (T >= self.p.ignition) & (self.fuel > 0)
        f = np.where(burn, damage, f)  # burning: 1/2/3
        return np.where(self.inflammable, f, 0).astype(np.int8)

    def add_water(self, idx, amount) -> None:
        idx = np.asarray(idx, dtype=np.int64)
        amount = np.asarray(amount, dtype=float)
        np.add.at(self.water, idx, amount)
        self.watered[idx[amount > 0]] = True

    # -- one cycle ------------------------------------------------------------
    def step(self, rng: np.random.Generator) -> None:
        """One ResQ cycle after the extinguish requests (burn, cool, air, exchange, cool)."""
        p = self.p
        rate = rng.normal(p.burn_rate_mean, p.burn_rate_sd, self.n)
        _fire_cycle(self.energy, self.fuel, self.fuel0, self.water, self.capacity,
                    self.inflammable, self._rad_k, self.burnt_energy, rate,
                    self.air.reshape(-1), self._air_buf, self.grid_shape[0],
                    self.grid_shape[1], self._k_ptr, self._k_idx, self._k_val,
                    self._w_ptr, self._w_idx, self._w_val, self._rad, p.ignition, p.min_burn,
                    p.water_coefficient, p.gamma, p.air_to_air, p.energy_loss, self._air_cap)


def isolated_building(material: str = "wood", size: float = 10.0, floors: int = 1,
                      params: FireParams | None = None, grid_cells: int = 20) -> FireModel:
    """One ``size x size`` building alone in a ``grid_cells``² air grid (calibration)."""
    p = params or FireParams()
    code = {"wood": 0, "steel": 1, "concrete": 2}[material]
    n = grid_cells
    L = n * p.cell_size
    x0, x1 = L / 2 - size / 2, L / 2 + size / 2
    edges = np.arange(n + 1) * p.cell_size
    ov = np.clip(np.minimum(x1, edges[1:]) - np.maximum(x0, edges[:-1]), 0, None) / p.cell_size
    cov = np.outer(ov, ov).reshape(1, -1)
    walls = (4 if p.closing_wall else 3) * size
    return FireModel([size * size], [floors], [code], [walls], [True],
                     sp.csr_matrix((1, 1)), sp.csr_matrix(cov), (n, n), p)


def isolated_footprint(footprint, material: str = "wood", floors: int = 1,
                       params: FireParams | None = None, grid_cells: int = 20) -> FireModel:
    """One polygon building alone in a ``grid_cells``² air grid, as a RoboCup Rescue map's
    building is modelled (:mod:`mjrescue.models.rescue.map_city`): ground area the
    server's integer m² of the unrounded millimetre polygon, radiating walls apex to
    apex without the closing wall (unless ``params.closing_wall``) on the millimetre
    apexes, exact cell cover of the polygon. ``footprint``: ``(x, y)`` corners in
    metres in the order the map lists them; the polygon's bounding box is centred in
    the grid."""
    from shapely.geometry import Polygon

    from mjrescue.models.rescue.map_city import building_walls, polygon_cover

    p = params or FireParams()
    code = {"wood": 0, "steel": 1, "concrete": 2}[material]
    pts = np.asarray(footprint, dtype=float)
    n = grid_cells
    L = n * p.cell_size
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    if np.any(hi - lo > L):
        raise ValueError(f"footprint spans {hi - lo} m; the {n} x {n} grid is {L} m wide")
    pts = pts - (lo + hi) / 2.0 + L / 2.0
    apex = np.floor(pts * 1000.0).astype(np.int64)
    _, a, b, counted = building_walls(apex, np.array([0, len(apex)]), 1)
    length = np.hypot(*(b - a).T) / 1000.0
    walls = float(length[counted | p.closing_wall].sum())
    x, y = (np.asarray(footprint, dtype=float) * 1000.0).T  # the unrounded millimetres
    area = float(int(abs(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) / 2.0 * 1e-6))
    cov = polygon_cover([Polygon(apex / 1000.0)], p.cell_size, (0.0, 0.0), (n, n))
    return FireModel([area], [floors], [code], [walls], [True], sp.csr_matrix((1, 1)), cov,
                     (n, n), p)


def burn_curve(model: FireModel, rng: np.random.Generator, cycles: int,
               ignite: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Temperature and fieryness of building ``ignite`` over ``cycles`` cycles after ignition."""
    model.reset()
    model.ignite(ignite)
    T, F = np.empty(cycles), np.empty(cycles, dtype=np.int8)
    for t in range(cycles):
        model.step(rng)
        T[t] = model.temperature[ignite]
        F[t] = model.fieryness()[ignite]
    return T, F
