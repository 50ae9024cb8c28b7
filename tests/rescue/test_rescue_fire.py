"""The ResQ fire model against a plain numpy reference written from its docstring.

``_reference_cycle`` restates the cycle (burn, cool, air, exchange, radiation, cool)
from the constants and rules listed in ``envs/rescue/fire.py``'s docstring, with
whole-array operations where the compiled kernel loops (the 8-neighbour air update
as a padded sum instead of the kernel's bounding box and separable sums), so a wrong
sign, constant, branch or index in either one shows as a difference. The constants
of the model are pinned to the values that docstring quotes from ResQ and RCRS.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp

from mjrescue.envs.rescue.fire import (
    FireModel,
    FireParams,
    burn_curve,
    isolated_building,
)

C_M = {0: 1.1, 1: 1.0, 2: 1.5}  # heat capacity per m³: wood, steel, concrete
F_M = {0: 2400.0, 1: 800.0, 2: 350.0}  # fuel per m³


def _cool(p, E, fuel, water, cap, infl):
    burning = infl & (E / cap >= p.ignition) & (fuel > 0)
    coef = np.where(burning, p.water_coefficient, p.water_coefficient * p.gamma)
    live = (water > 0) & (E > 0)
    effect = np.where(live, np.minimum(water * coef, np.where(live, E, 0.0)), 0.0)
    used = np.where(live, effect / coef, 0.0)
    water = water - used
    water = np.where(water < 1e-9, 0.0, water)
    return E - effect, water


def _reference_cycle(m: FireModel, rate, W, C):
    """One cycle of the docstring's rules on copies of ``m``'s state; returns them."""
    p = m.p
    E, fuel, water = m.energy.copy(), m.fuel.copy(), m.water.copy()
    burnt, air = m.burnt_energy.copy(), m.air.copy()
    cap, infl = m.capacity, m.inflammable
    # burn
    T = E / cap
    on = infl & (T >= p.ignition) & (fuel > 0)
    share = np.where(on, T / 1000.0 * fuel / m.fuel0 * rate, 0.0)
    c = np.where(on, np.minimum(m.fuel0 * np.maximum(share, p.min_burn), fuel), 0.0)
    E, fuel, burnt = E + c, fuel - c, burnt + c
    fuel = np.where(fuel < 1e-9 * m.fuel0, 0.0, fuel)
    E, water = _cool(p, E, fuel, water, cap, infl)
    # air: each cell -> (a + (mean of its 8 neighbours - a) * air_to_air) * energy_loss
    pad = np.pad(air, 1)
    nb = sum(pad[1 + dx:1 + dx + air.shape[0], 1 + dy:1 + dy + air.shape[1]]
             for dx in (-1, 0, 1) for dy in (-1, 0, 1) if (dx, dy) != (0, 0))
    air = np.maximum((air + (nb / 8.0 - air) * p.air_to_air) * p.energy_loss, 0.0)
    # building <-> air, building after building; 5000 mm cells
    flat = air.reshape(-1)
    for i in range(m.n):
        row = C.getrow(i)
        d = 0.0
        for cell, cover in zip(row.indices, row.data):
            tr = (flat[cell] - E[i] / cap[i]) * cover * p.air_to_building * 5000.0
            d += tr
            flat[cell] -= tr / (p.air_cell_heat_capacity * 5000.0)
        E[i] += d
    # radiation: min(energy, (T + 293)^4 wall_area 0.011 sigma), shared by W's rows
    sigma = 5.6704e-8
    rad = np.minimum(np.maximum(E, 0.0),
                     (E / cap + 293.0) ** 4 * m.wall_area * p.radiation_coefficient * sigma)
    E = E - rad + W.T @ rad
    E, water = _cool(p, E, fuel, water, cap, infl)
    return E, fuel, water, burnt, air


def _town(params=None, nx=8, ny=7, seed=0):
    """Five buildings of every kind on an 8 x 7 air grid, covering cells in the middle
    and on the grid's edges; radiation weights with some rays lost."""
    rng = np.random.default_rng(seed)
    n = 5
    cover = np.zeros((n, nx * ny))
    cells = [[(3, 3), (3, 4), (4, 3)], [(0, 0), (0, 1)], [(nx - 1, ny - 1), (nx - 2, ny - 1)],
             [(5, 2)], [(2, 5), (2, 6)]]
    for i, cs in enumerate(cells):
        for x, y in cs:
            cover[i, x * ny + y] = rng.uniform(0.2, 1.0)
    W = rng.uniform(0, 0.2, (n, n)) * (rng.random((n, n)) < 0.7)
    np.fill_diagonal(W, 0.0)
    m = FireModel([120.0, 80.0, 60.0, 200.0, 50.0], [2, 1, 3, 1, 2], [0, 0, 1, 2, 0],
                  [30.0, 24.0, 20.0, 40.0, 21.0], [True, True, True, True, False],
                  sp.csr_matrix(W), sp.csr_matrix(cover), (nx, ny), params)
    return m, sp.csr_matrix(W), sp.csr_matrix(cover)


def _compare(m, W, C, rng_seed, cycles, water_at=()):
    rng_a = np.random.default_rng(rng_seed)
    rng_b = np.random.default_rng(rng_seed)
    for t in range(cycles):
        for when, idx, amount in water_at:
            if when == t:
                m.add_water(idx, amount)
        rate = rng_b.normal(m.p.burn_rate_mean, m.p.burn_rate_sd, m.n)
        want = _reference_cycle(m, rate, W, C)
        m.step(rng_a)
        for name, got, ref in zip(("energy", "fuel", "water", "burnt", "air"),
                                  (m.energy, m.fuel, m.water, m.burnt_energy, m.air), want):
            np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-9,
                                       err_msg=f"{name} at cycle {t}")


def test_cycle_equals_the_reference_from_ignition_to_burn_out():
    m, W, C = _town()
    m.ignite([0, 2, 4])  # 4 is not inflammable: stays cold
    assert m.energy[4] == 0.0
    _compare(m, W, C, 1, 80, water_at=[(5, [2, 3], [40.0, 30.0]), (9, [0, 0], [5.0, 7.0])])
    assert m.burning().sum() < 4 and (m.fuel < m.fuel0).sum() >= 2
    assert m.air.max() > 0 and m.water.max() >= 0


def test_cycle_equals_the_reference_with_other_constants():
    p = FireParams(air_to_air=0.6, energy_loss=0.9, min_burn=0.02, water_coefficient=15.0,
                   gamma=0.5, air_to_building=0.003, radiation_coefficient=0.02,
                   burn_rate_mean=0.3, burn_rate_sd=0.05)
    m, W, C = _town(p, seed=3)
    m.ignite([1, 3])
    m.energy[0] = m.capacity[0] * 40.0  # hot, not burning: water cools it at gamma
    m.fuel[1] = 1e-3 * m.fuel0[1]  # almost burnt out: the last fuel goes
    _compare(m, W, C, 7, 40, water_at=[(0, [0], [1e4]), (2, [1, 3], [3.0, 1e5])])


def test_air_box_at_the_edges_and_in_the_middle():
    for cells in ([(0, 0)], [(7, 6)], [(3, 3)], [(0, 6), (7, 0)], [(3, 0), (4, 6)]):
        m, W, C = _town()
        for x, y in cells:
            m.air[x, y] = 500.0 + 10 * x + y
        _compare(m, W, C, 2, 6)


def test_constants_are_resq_and_rcrs():
    p = FireParams()
    assert (p.ignition, p.ignite_factor, p.burn_rate_mean, p.burn_rate_sd, p.min_burn) == \
        (47.0, 1.5, 0.15, 0.02, 0.005)
    assert (p.water_coefficient, p.gamma, p.air_to_building, p.air_to_air, p.energy_loss) == \
        (20.0, 0.2, 0.0015, 1.0, 0.86)
    assert (p.air_cell_heat_capacity, p.radiation_coefficient, p.cell_size) == \
        (0.004, 0.011, 5.0)
    assert p.closing_wall is False
    m, _, _ = _town()
    vol = np.array([120.0 * 2, 80.0, 60.0 * 3, 200.0, 50.0 * 2]) * 3.0
    mat = [0, 0, 1, 2, 0]
    np.testing.assert_allclose(m.volume, vol)
    np.testing.assert_allclose(m.capacity, vol * [C_M[k] for k in mat])
    np.testing.assert_allclose(m.fuel0, vol * [F_M[k] for k in mat])
    np.testing.assert_allclose(m.wall_area, [90.0, 72.0, 60.0, 120.0, 63.0])
    np.testing.assert_allclose(m.temperature, 0.0)
    m.ignite([0, 1, 4])
    np.testing.assert_allclose(m.temperature, [70.5, 70.5, 0, 0, 0])
    np.testing.assert_array_equal(m.burning(), [True, True, False, False, False])
    m.energy[1] = m.capacity[1] * 47.0
    m.fuel[0] = 0.0
    np.testing.assert_array_equal(m.burning(), [False, True, False, False, False])
    m.energy[1] = m.capacity[1] * 46.99
    assert not m.burning()[1]


def test_water_cooling_by_hand():
    m, W, C = _town(FireParams(energy_loss=0.0, air_to_building=0.0,
                               radiation_coefficient=0.0, min_burn=0.0, burn_rate_mean=0.0,
                               burn_rate_sd=0.0))
    m.ignite([0])  # burning: 20 per unit of water, twice a cycle
    m.energy[1] = 100.0  # not burning: 4 per unit
    m.energy[3] = 50.0
    m.add_water([0, 1, 3, 2], [1.0, 10.0, 100.0, 5.0])  # 2: no energy, keeps its water
    e0 = m.energy.copy()
    m.step(np.random.default_rng(0))
    np.testing.assert_allclose(m.energy[[0, 1, 3, 2]], [e0[0] - 20.0, 100.0 - 40.0, 0.0, 0.0])
    np.testing.assert_allclose(m.water[[0, 1, 3, 2]], [0.0, 0.0, 100.0 - 50.0 / 4, 5.0])
    m.add_water([1], [20.0])  # 60 energy left: 15 units of water used, 5 kept
    m.step(np.random.default_rng(0))
    assert m.energy[1] == pytest.approx(0.0, abs=1e-12)
    assert m.water[1] == pytest.approx(5.0)
    np.testing.assert_array_equal(m.watered, [True, True, True, True, False])
    m.add_water([4, 4], [0.0, 0.0])
    assert not m.watered[4]


def test_burning_rate_by_hand():
    p = FireParams(energy_loss=0.0, air_to_building=0.0, radiation_coefficient=0.0,
                   burn_rate_sd=0.0)
    m, _, _ = _town(p)
    m.ignite([0, 3])
    m.fuel[3] = 0.5 * m.fuel0[3]
    e0 = m.energy.copy()
    m.step(np.random.default_rng(0))
    # T = 70.5: 70.5 / 1000 x 1 x 0.15 = 0.010575 of the fuel; 0.0052875 for half a tank
    burn0 = m.fuel0[0] * 0.010575
    np.testing.assert_allclose(m.energy[0] - e0[0], burn0)
    np.testing.assert_allclose(m.fuel0[0] - m.fuel[0], burn0)
    np.testing.assert_allclose(m.burnt_energy[0], burn0)
    np.testing.assert_allclose(m.energy[3] - e0[3], m.fuel0[3] * 0.0052875)
    p = FireParams(energy_loss=0.0, air_to_building=0.0, radiation_coefficient=0.0,
                   burn_rate_sd=0.0, burn_rate_mean=0.01)
    m, _, _ = _town(p)
    m.ignite([0])
    m.step(np.random.default_rng(0))  # 0.0007 < min_burn: 0.5 % of the fuel burns
    np.testing.assert_allclose(m.burnt_energy[0], 0.005 * m.fuel0[0])


def test_radiation_by_hand():
    W = np.zeros((3, 3))
    W[0, 1], W[0, 2] = 0.25, 0.5  # a quarter of building 0's rays reach 1, half reach 2
    p = FireParams(air_to_building=0.0, min_burn=0.0, burn_rate_mean=0.0, burn_rate_sd=0.0)
    m = FireModel([100.0, 100.0, 100.0], [1, 1, 1], [1, 1, 1], [10.0, 10.0, 10.0],
                  [True, True, True], sp.csr_matrix(W), sp.csr_matrix((3, 4)), (2, 2), p)
    m.energy[:] = [m.capacity[0] * 300.0, 0.0, 1e-6]
    m.step(np.random.default_rng(0))
    r = 593.0 ** 4 * 30.0 * 0.011 * 5.6704e-8
    r2 = min(1e-6, 293.0 ** 4 * 30.0 * 0.011 * 5.6704e-8)
    np.testing.assert_allclose(m.energy, [90000.0 - r, 0.25 * r,
                                          1e-6 - r2 + 0.5 * r], rtol=1e-12)


def test_air_exchange_by_hand():
    p = FireParams(radiation_coefficient=0.0, energy_loss=1.0, air_to_air=0.0,
                   min_burn=0.0, burn_rate_mean=0.0, burn_rate_sd=0.0)
    cover = np.zeros((1, 4))
    cover[0, 1] = 0.5  # cell (0, 1) of a 2 x 2 grid, half covered
    m = FireModel([10.0], [1], [0], [10.0], [True], sp.csr_matrix((1, 1)),
                  sp.csr_matrix(cover), (2, 2), p)
    m.air[0, 1] = 100.0
    m.energy[0] = m.capacity[0] * 20.0
    m.step(np.random.default_rng(0))
    tr = (100.0 - 20.0) * 0.5 * 0.0015 * 5000.0  # 300 energy into the building
    assert m.energy[0] == pytest.approx(33.0 * 20.0 + tr)
    assert m.air[0, 1] == pytest.approx(100.0 - tr / 20.0)
    np.testing.assert_array_equal(m.air[[0, 1, 1], [0, 0, 1]], 0.0)


def test_isolated_building_cover_and_walls():
    m = isolated_building("steel", size=7.0, floors=2)
    assert m.grid_shape == (20, 20) and m.n == 1
    assert m.material[0] == 1 and m.floors[0] == 2.0 and m.ground_area[0] == 49.0
    assert m.wall_area[0] == pytest.approx(3 * 7.0 * 3.0)
    cov = {int(c): v for c, v in zip(m._k_idx, m._k_val)}
    k = 0.0015 * 5000.0
    assert cov == pytest.approx({9 * 20 + 9: 0.49 * k, 9 * 20 + 10: 0.49 * k,
                                 10 * 20 + 9: 0.49 * k, 10 * 20 + 10: 0.49 * k})
    four = isolated_building("concrete", size=10.0, params=FireParams(closing_wall=True),
                             grid_cells=10)
    assert four.grid_shape == (10, 10) and four.material[0] == 2
    assert four.wall_area[0] == pytest.approx(120.0)
    assert four._k_val.sum() == pytest.approx(4 * k)
    assert isolated_building("wood").material[0] == 0
    with pytest.raises(KeyError):
        isolated_building("glass")


def test_burn_curve_restarts_the_model():
    m = isolated_building("wood")
    m.energy[0], m.fuel[0] = 1e9, 1.0
    T, F = burn_curve(m, np.random.default_rng(0), 5)
    assert T.shape == F.shape == (5,) and F.dtype == np.int8
    m2 = isolated_building("wood")
    m2.ignite(0)
    rng = np.random.default_rng(0)
    for t in range(5):
        m2.step(rng)
        assert T[t] == m2.temperature[0] and F[t] == m2.fieryness()[0]


def test_fieryness_codes_by_hand():
    p = FireParams()
    n = 12
    m = FireModel(np.full(n, 10.0), np.ones(n), np.zeros(n, int), np.full(n, 10.0),
                  [True] * 11 + [False], sp.csr_matrix((n, n)), sp.csr_matrix((n, 1)),
                  (1, 1), p)
    f0, hot = m.fuel0[0], m.capacity[0] * 47.0
    rows = [  # energy, fuel share, watered -> code
        (0.0, 1.0, False, 0), (0.0, 1.0, True, 4), (hot, 1.0, False, 1), (hot, 0.66, False, 1),
        (hot, 0.5, True, 2), (hot, 0.33, False, 2), (hot, 0.1, False, 3),
        (hot * 0.99, 0.66, False, 5), (0.0, 0.4, True, 6), (0.0, 0.32, False, 7),
        (hot, 0.0, False, 8), (hot, 0.5, True, 0)]
    for i, (e, share, w, _code) in enumerate(rows):
        m.energy[i], m.fuel[i], m.watered[i] = e, share * f0, w
    want = [r[3] for r in rows]
    np.testing.assert_array_equal(m.fieryness(), want)
    np.testing.assert_array_equal(m.fieryness_reference(), want)
    assert m.fieryness().dtype == np.int8 == m.fieryness_reference().dtype


@pytest.mark.parametrize("name", ["ignition", "ignite_factor", "water_coefficient",
                                  "cell_size", "air_cell_heat_capacity"])
def test_positive_params(name):
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match=f"FireParams.{name} must be > 0"):
            FireParams(**{name: bad})
    FireParams(**{name: 1e-6})


@pytest.mark.parametrize("name", ["burn_rate_sd", "min_burn", "gamma", "air_to_building",
                                  "air_to_air", "energy_loss", "radiation_coefficient",
                                  "burn_rate_mean"])
def test_nonnegative_params(name):
    FireParams(**{name: 0.0})
    for bad in (-1e-9, math.nan, math.inf):
        with pytest.raises(ValueError, match=f"FireParams.{name} must be >= 0"):
            FireParams(**{name: bad})


def test_reset_clears_the_state():
    m, W, C = _town()
    m.ignite([0])
    m.add_water([1], [3.0])
    m.air[2, 2] = 9.0
    m.step(np.random.default_rng(0))
    m.reset()
    for a in (m.energy, m.water, m.air, m.burnt_energy):
        np.testing.assert_array_equal(a, 0.0)
    np.testing.assert_array_equal(m.fuel, m.fuel0)
    assert not m.watered.any() and m.air.shape == (8, 7)
    assert m.fuel is not m.fuel0


def test_fire_params_are_frozen():
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        FireParams().ignition = 50.0


def test_air_update_after_the_hot_area_shrinks():
    """The kernel's air box reuses a buffer; a box smaller than the last one must not
    pick up the buffer's stale sums (the air is set by hand between the cycles)."""
    m, W, C = _town()
    m.air[:] = 50.0 + np.arange(56.0).reshape(8, 7)
    _compare(m, W, C, 2, 1)
    m.air[:] = 0.0
    m.air[4, 3] = 300.0
    _compare(m, W, C, 3, 2)
    m.air[:] = 0.0
    m.air[1, 5] = 80.0
    m.air[6, 1] = 20.0
    _compare(m, W, C, 4, 2)


def test_a_speck_of_fuel_or_water_is_zeroed():
    p = FireParams(energy_loss=0.0, air_to_building=0.0, radiation_coefficient=0.0,
                   burn_rate_mean=0.0, burn_rate_sd=0.0)  # burns min_burn of the fuel
    m, _, _ = _town(p)
    m.ignite([0])
    m.fuel[0] = 0.005 * m.fuel0[0] * (1 + 1e-12)  # leaves 1e-12 of it after the cycle
    m.step(np.random.default_rng(0))
    assert m.fuel[0] == 0.0
    p = FireParams(energy_loss=0.0, air_to_building=0.0, radiation_coefficient=0.0,
                   burn_rate_mean=0.0, burn_rate_sd=0.0, min_burn=0.0)
    m, _, _ = _town(p)
    m.energy[1] = 4.0 * 10.0 * (1 - 1e-13)  # not burning: 10 units of water, a speck left
    m.add_water([1], [10.0])
    m.step(np.random.default_rng(0))
    assert m.water[1] == 0.0 and m.energy[1] == 0.0


def test_extinguished_with_a_little_fuel_left_is_not_burnt_out():
    m = isolated_building("wood")
    m.fuel[0] = 0.5  # of 720 000: extinguished, severe damage
    np.testing.assert_array_equal(m.fieryness(), [7])
    np.testing.assert_array_equal(m.fieryness_reference(), [7])
    m.fuel[0] = 0.0
    np.testing.assert_array_equal(m.fieryness(), [8])
