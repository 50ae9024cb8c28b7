"""RoboCup Rescue maps: the GML / scenario / config readers and the map city, on the
project's own small map (``tests/data/rescue_gml/tiny``, written by
``tests/data/rescue_gml/make_tiny_map.py``; its plan is in that file's docstring).

Hand-computed values are in the server's frame: the smallest node is the origin
(every coordinate of the file carries the offset ``(1000.25, 2000.75)``), so the
plan's ``y`` loses the smallest ``y``, 4 m; millimetres are truncated to integers.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from mjrescue.envs.rescue.fire import (
    FireModel,
    FireParams,
    burn_curve,
    isolated_building,
    isolated_footprint,
)
from mjrescue.envs.rescue.sim import REFILL, RescueConfig, RescueSim
from mjrescue.models.builder import prism_mesh
from mjrescue.models.rescue import wall_rays
from mjrescue.models.rescue.gml import (
    MapFormatError,
    read_config,
    read_gml,
    read_scenario,
)
from mjrescue.models.rescue.map_city import clear_memory_caches, load_map_city

TINY = Path(__file__).resolve().parents[1] / "data" / "rescue_gml" / "tiny"


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    """Every test gets its own disk cache and empty in-process tables."""
    monkeypatch.setenv("MJRESCUE_CACHE_DIR", str(tmp_path / "cache"))
    clear_memory_caches()


@pytest.fixture
def tiny():
    return load_map_city(TINY)


def _node(city, gml_id):
    return int(np.flatnonzero(city.node_ids == gml_id)[0])


# ------------------------------------------------------------------ readers
def test_reader_reads_the_server_gml():
    g = read_gml(TINY / "map" / "map.gml")
    assert [b.id for b in g.buildings] == [201, 202, 203, 204]
    assert [r.id for r in g.roads] == [301, 302, 303, 304]
    b1 = g.buildings[0]
    assert (b1.floors, b1.code, b1.importance) == (2, 0, 1)
    assert g.buildings[3].importance == 3
    # the L's apexes, in face order, with the file's offset
    assert g.shape_points(b1) == [(1002.25, 2004.75), (1020.25, 2004.75), (1020.25, 2012.75),
                                  (1010.25, 2012.75), (1010.25, 2020.75), (1002.25, 2020.75)]
    assert b1.neighbours == (None, None, None, None, 301, None)
    # the road on the other side names the building back
    r1 = g.roads[0]
    assert 201 in r1.neighbours and 202 in r1.neighbours and 302 in r1.neighbours


def test_reader_reads_scenario_and_config():
    s = read_scenario(TINY / "map" / "scenario.xml")
    assert s.get("refuge") == (203,) and s.bed_capacity == {203: 7}
    assert s.refill_capacity == {203: 1000}  # the server's default
    assert s.get("civilian") == (201, 201, 202, 303)
    assert s.get("firebrigade") == (301, 303) and s.get("fire") == (201,)
    cfg = read_config(TINY / "config")
    assert cfg["resq-fire.water_capacity"] == "20000"
    assert cfg["resq-fire.burn-rate-average"] == "0.16"  # the comment stripped
    assert cfg["random.seed"] == "3"  # through two !include lines
    assert cfg["gis.map.building-code-placement.random"] == "false"  # a '=' line


def test_config_lines_as_the_server_reads_them(tmp_path):
    (tmp_path / "kernel.cfg").write_text(
        "!include more.cfg\na.b: 1\nlist = x\nlist = y\nlist +: z\n# c: 9\nd : 2 # note\n")
    (tmp_path / "more.cfg").write_text("a.b: 0\ne=5\n")
    cfg = read_config(tmp_path)
    assert cfg == {"a.b": "1", "list": "x y z", "d": "2", "e": "5"}
    (tmp_path / "kernel.cfg").write_text("!include missing.cfg\n")
    with pytest.raises(MapFormatError, match="missing.cfg"):
        read_config(tmp_path)


@pytest.mark.parametrize("text, match", [
    ("<map/>", "not rcr:map"),
    ("<rcr:map xmlns:rcr='urn:roborescue:map:gml'/>", "no rcr:building"),
    ("<rcr:map", "not well-formed"),
])
def test_bad_gml_is_one_clear_line(tmp_path, text, match):
    (tmp_path / "map").mkdir()
    (tmp_path / "map" / "map.gml").write_text(text)
    with pytest.raises(MapFormatError, match=match):
        load_map_city(tmp_path)


def test_missing_folder_says_where_to_get_maps(tmp_path):
    with pytest.raises(MapFormatError, match="rcrs-server"):
        load_map_city(tmp_path / "nowhere")


def test_scenario_roles_must_fit(tmp_path):
    shutil.copytree(TINY, tmp_path / "m")
    p = tmp_path / "m" / "map" / "scenario.xml"
    p.write_text(p.read_text().replace('refuge scenario:location="203"',
                                       'refuge scenario:location="302"'))
    with pytest.raises(MapFormatError, match="refuge at 302, which is a road"):
        load_map_city(tmp_path / "m")


# ------------------------------------------------------------------ geometry
def test_polygon_buildings_area_centre_walls_by_hand(tiny):
    """The L (18 x 16 minus 10 x 8), the triangle with an apex off the millimetre
    grid and the trapezoid, as ``GMLWorldModelCreator`` and ``Building.initWalls``
    compute them."""
    np.testing.assert_array_equal(tiny.gml_ids, [201, 202, 203, 204])
    np.testing.assert_array_equal(tiny.area, [208.0, 140.0, 300.0, 196.0])
    # L: centroid (288 x (11, 12) - 80 x (15, 16)) / 208, then y - 4 m, (int) mm
    assert tiny.bx[0] == int(1968 / 208 * 1000) / 1000
    assert tiny.by[0] == int((2176 / 208 - 4) * 1000) / 1000
    # triangle: area 0.5 x 20 x 14.0009 truncated; centroid of the unrounded corners
    assert tiny.bx[1] == 15.0 and tiny.by[1] == int((22 + 22 + 36.0009) / 3 * 1000) / 1000
    # walls apex to apex, the closing wall radiating but not counted
    tri_side = math.hypot(10.0, 14.0)  # (25, 22) -> (15, 36): the apex truncated to mm
    np.testing.assert_allclose(tiny.wall_perimeter(), [18 + 8 + 10 + 8 + 8, 20 + tri_side,
                                                       20 + 15 + 5 + 10 + 5,
                                                       12 + math.hypot(4, 14) + 16])
    np.testing.assert_allclose(tiny.wall_perimeter(True),
                               [68.0, 20 + 2 * tri_side, 70.0, 42 + math.hypot(4, 14)])
    assert np.sum(tiny.wall_owner == 0) == 6 and not tiny.wall_counted[5]
    fm = FireModel.from_city(tiny, FireParams(**tiny.fire_values))
    np.testing.assert_allclose(fm.wall_area, 3.0 * tiny.wall_perimeter())
    np.testing.assert_allclose(fm.volume, tiny.area * [2, 1, 3, 1] * 3.0)


def test_neighbours_and_road_lengths_by_hand(tiny):
    """Openings join the areas; a step is centroid -> shared-edge midpoint -> centroid."""
    g = tiny.graph.tocoo()
    pairs = {tuple(sorted((int(tiny.node_ids[i]), int(tiny.node_ids[j]))))
             for i, j in zip(g.row, g.col)}
    assert pairs == {(201, 301), (202, 301), (203, 302), (204, 303), (301, 302), (302, 303),
                     (302, 304)}
    # B1 (its centroid) -> midpoint (6, 16) of the door (2..10, 16) -> R1a's centre (15, 19)
    b1 = (int(1968 / 208 * 1000) / 1000, int((2176 / 208 - 4) * 1000) / 1000)
    want = math.hypot(b1[0] - 6, b1[1] - 16) + math.hypot(6 - 15, 16 - 19)
    assert tiny.graph[0, _node(tiny, 301)] == pytest.approx(want, abs=1e-9)
    # R1a (15, 19) -> (30, 19) -> R1b (45, 19): 30 m
    assert tiny.graph[_node(tiny, 301), _node(tiny, 302)] == pytest.approx(30.0)
    assert tiny.access_node.tolist() == [0, 1, 2, 3]
    assert tiny.problems == []


def test_scenario_and_config_reach_the_city(tiny):
    assert tiny.inflammable.tolist() == [True, True, False, True]  # 203 is the refuge
    assert tiny.scene.refuges[0].beds == 7
    assert tiny.refuge_nodes.tolist() == [2]
    assert tiny.hydrant_nodes.tolist() == [_node(tiny, 304)]
    assert tiny.floors.tolist() == [2, 1, 3, 1] and tiny.material.tolist() == [0, 1, 2, 0]
    assert tiny.scenario_civilians(4).tolist() == [0, 0, 1, -1]  # the last on a road
    assert tiny.scenario_civilians(5) is None
    assert tiny.scenario_ignitions(1).tolist() == [0]
    np.testing.assert_array_equal(tiny.start_nodes("firebrigade", 3),
                                  [_node(tiny, 301), _node(tiny, 303), _node(tiny, 301)])
    assert tiny.station_node == _node(tiny, 301)  # no fire station: the first brigade's
    v = tiny.task_values
    assert (v["tank"], v["water_per_cycle"], v["refuge_refill"], v["hydrant_refill"],
            v["hose_reach"]) == (20000.0, 4000.0, 2000.0, 700.0, 40.0)
    assert (v["n_buildings"], v["n_civilians"], v["n_brigades"], v["n_ignitions"]) == (3, 4, 2, 1)
    assert tiny.fire_values["burn_rate_mean"] == 0.16
    # hose reach 40 m from R3's centre: B3 (26 m) and B4 (21 m), not B2 (54 m) nor B1
    r3 = tiny.node_xy[_node(tiny, 304)]
    d = np.hypot(tiny.bx - r3[0], tiny.by - r3[1])
    assert d.round(1).tolist() == [60.5, 54.2, 25.9, 21.2]
    assert tiny.reach[_node(tiny, 304)].toarray().ravel().tolist() == [False, False, True, True]


def test_random_floors_and_codes_follow_gis_cfg(tmp_path):
    shutil.copytree(TINY, tmp_path / "m")
    (tmp_path / "m" / "config" / "gis.cfg").write_text(
        "gis.map.floor-placement.random: true\n"
        "gis.map.floor-placement.random.floor-rate.1: 0\n"
        "gis.map.floor-placement.random.floor-rate.2: 0\n"
        "gis.map.floor-placement.random.floor-rate.3: 5\n"
        "gis.map.building-code-placement.random = true\n"
        "gis.map.building-code-placement.random.code-rate.0=0\n"
        "gis.map.building-code-placement.random.code-rate.1=1\n"
        "gis.map.building-code-placement.random.code-rate.2=0\n")
    c = load_map_city(tmp_path / "m")
    assert c.floors.tolist() == [3, 3, 3, 3] and c.material.tolist() == [1, 1, 1, 1]
    (tmp_path / "m" / "config" / "gis.cfg").write_text("gis.map.floor-placement.random: true\n")
    with pytest.raises(MapFormatError, match="floor-rate.1 is not set"):
        load_map_city(tmp_path / "m")
    # without random placement the GML's floors are capped at gis.map.max-floor
    (tmp_path / "m" / "config" / "gis.cfg").write_text("gis.map.max-floor: 2\n")
    assert load_map_city(tmp_path / "m").floors.tolist() == [2, 1, 2, 1]


def test_air_cells_cover_each_polygon_exactly(tiny):
    C, shape = tiny.cell_cover(5.0)
    # the grid starts at the buildings' smallest apex (2, 0) and ends past (62, 40)
    assert shape == (1 + (62000 - 2000) // 5000, 1 + (40000 - 0) // 5000)
    np.testing.assert_allclose(np.asarray(C.sum(axis=1)).ravel() * 25.0, [208, 140, 300, 196])
    assert C.max() <= 1.0 + 1e-12


# ------------------------------------------------------------------ rays
def test_ray_counts_and_directions_follow_the_server():
    a = np.array([[0.0, 0.0], [0.0, 0.0], [5.0, 5.0]])
    b = np.array([[400.0, 0.0], [401.0, 0.0], [5.0, 5.0]])
    wall, start, end = wall_rays.draw_rays(a, b, 0.0025, 1000.0, seed=1)
    assert np.bincount(wall, minlength=3).tolist() == [1, 2, 0]  # ceil(400 x 0.0025f) = 1
    np.testing.assert_allclose(np.hypot(*(end - start).T), 1000.0)
    assert np.all(start[:, 1] == 0.0) and np.all((start[:, 0] >= 0) & (start[:, 0] <= 401))


def test_nearest_wall_wins_the_own_wall_is_skipped_ties_go_first():
    a = np.array([[0.0, -10.0], [50.0, -10.0], [30.0, -10.0], [20.0, -10.0], [0.0, 15.0]])
    b = np.array([[0.0, 10.0], [50.0, 10.0], [30.0, 10.0], [20.0, 10.0], [100.0, 15.0]])
    wall = np.array([0, 3, 1, 1])
    start = np.array([[0.0, 0.0], [20.0, 0.0], [10.0, 15.0], [50.0, 0.0]])
    end = np.array([[100.0, 0.0], [100.0, 0.0], [90.0, 15.0], [100.0, 0.0]])
    # ray 0 leaves wall 0 and meets 3 before 2; ray 1 leaves 3 (skipped) and meets 2;
    # ray 2 runs along wall 4 (parallel: no crossing); ray 3 meets nothing
    want = [3, 2, -1, -1]
    for cast in (wall_rays.cast_reference, wall_rays.cast):
        assert cast(a, b, wall, start, end).tolist() == want
    # two walls crossing the ray at the same point: the one listed first
    a2 = np.array([[10.0, -5.0], [10.0, -5.0], [0.0, -1.0]])
    b2 = np.array([[10.0, 5.0], [10.0, 5.0], [0.0, 1.0]])
    for cast in (wall_rays.cast_reference, wall_rays.cast):
        got = cast(a2, b2, np.array([2]), np.array([[0.0, 0.0]]), np.array([[20.0, 0.0]]))
        assert got.tolist() == [0]


def test_grid_caster_equals_the_reference(tiny):
    for seed in (0, 1):
        w, s, e = wall_rays.draw_rays(tiny.wall_a, tiny.wall_b, 0.0025, 200_000.0, seed)
        np.testing.assert_array_equal(wall_rays.cast(tiny.wall_a, tiny.wall_b, w, s, e),
                                      wall_rays.cast_reference(tiny.wall_a, tiny.wall_b, w, s, e))
    W = tiny.ray_weights()
    ref = wall_rays.ray_weights(tiny.wall_owner, tiny.wall_a, tiny.wall_b, 4, 0.0025,
                                200_000.0, 0, reference=True)
    np.testing.assert_array_equal(W.toarray(), ref.toarray())
    assert np.all(W.diagonal() == 0) and np.all(np.asarray(W.sum(axis=1)) < 1)
    # the triangle faces the L across a 6 m road: it gets more of the L's rays than the
    # trapezoid 40 m away
    assert W[0, 1] > W[0, 3] > 0


def test_tables_are_cached_on_disk_by_the_map_hash(tmp_path):
    c1 = load_map_city(TINY)
    c1.ray_weights()
    c1.cell_cover(5.0)
    assert not c1.build_info["geometry_cached"] and not c1.build_info["rays_cached"]
    assert load_map_city(TINY).build_info["geometry_cached"] == "memory"
    clear_memory_caches()
    c2 = load_map_city(TINY)
    W = c2.ray_weights()
    assert c2.build_info["geometry_cached"] == c2.build_info["rays_cached"] == "disk"
    np.testing.assert_array_equal(W.toarray(), c1.ray_weights().toarray())
    shutil.copytree(TINY, tmp_path / "m")
    p = tmp_path / "m" / "map" / "map.gml"
    p.write_text(p.read_text().replace("1075.2500", "1076.2500"))  # R3's far corners
    c3 = load_map_city(tmp_path / "m")
    assert not c3.build_info["geometry_cached"] and c3.map_hash != c1.map_hash


# ------------------------------------------------------------------ the fire model
def test_one_building_rules_on_a_polygon_building():
    """The isolated-building checks on polygons: a square footprint is the box model
    bit for bit; the L radiates from 52 m of wall, exchanges with 208 / 25 cells' worth
    of air, burns out when wooden, goes out by itself in steel or concrete, and early
    water saves it."""
    sq = isolated_footprint([(0, 0), (10, 0), (10, 10), (0, 10)])
    box = isolated_building("wood")
    np.testing.assert_array_equal(sq._k_idx, box._k_idx)
    np.testing.assert_allclose(sq._k_val, box._k_val, rtol=0, atol=1e-15)
    Ts, Fs = burn_curve(sq, np.random.default_rng(3), 120)
    Tb, Fb = burn_curve(box, np.random.default_rng(3), 120)
    np.testing.assert_allclose(Ts, Tb, rtol=1e-12)
    np.testing.assert_array_equal(Fs, Fb)
    L = [(0, 0), (18, 0), (18, 8), (8, 8), (8, 16), (0, 16)]
    m = isolated_footprint(L)
    assert m.ground_area[0] == 208.0 and m.wall_area[0] == pytest.approx(52 * 3.0)
    assert isolated_footprint(L, params=FireParams(closing_wall=True)).wall_area[0] == \
        pytest.approx(68 * 3.0)
    assert m._k_val.sum() == pytest.approx(208 / 25 * 0.0015 * 5000.0)
    T, F = burn_curve(m, np.random.default_rng(0), 200)
    assert T.max() > 200 and F[-1] == 8
    for material in ("steel", "concrete"):
        T, F = burn_curve(isolated_footprint(L, material), np.random.default_rng(0), 80)
        out = np.flatnonzero(T < 47.0)
        assert len(out) and np.all(T[out[0]:] < 47.0) and F[-1] == 5
    m.reset()
    m.ignite(0)
    rng = np.random.default_rng(0)
    for t in range(60):
        if t == 3:
            m.add_water([0], [5000.0])
        m.step(rng)
    assert m.fuel[0] / m.fuel0[0] > 0.9 and m.fieryness()[0] == 5


def test_prism_mesh_keeps_the_notch():
    """The L prism encloses 208 m² x 6 m (a convex hull would enclose 288 x 6), every
    face winding outward (positive signed volume)."""
    v, f = prism_mesh([(0, 0), (18, 0), (18, 8), (8, 8), (8, 16), (0, 16)], 6.0)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert volume == pytest.approx(208 * 6.0)
    cw = prism_mesh([(0, 16), (8, 16), (8, 8), (18, 8), (18, 0), (0, 0)], 6.0)
    a, b, c = cw[0][cw[1][:, 0]], cw[0][cw[1][:, 1]], cw[0][cw[1][:, 2]]
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0 == pytest.approx(208 * 6.0)


# ------------------------------------------------------------------ the task
def test_for_map_takes_the_maps_settings_and_overrides():
    cfg = RescueConfig.for_map(str(TINY), n_brigades=3, tank=2500.0)
    assert (cfg.n_buildings, cfg.n_civilians, cfg.water_per_cycle, cfg.hose_reach) == \
        (3, 4, 4000.0, 40.0)
    assert (cfg.n_brigades, cfg.tank) == (3, 2500.0)
    with pytest.raises(ValueError, match="RescueConfig.n_buildings=740 but the map"):
        RescueSim(RescueConfig(map=str(TINY)))


def test_episode_spreads_fire_refills_brigades_and_hurts_civilians():
    sim = RescueSim(RescueConfig.for_map(str(TINY), tank=2000.0, water_per_cycle=1000.0))
    assert sim.fire.p.burn_rate_mean == 0.16  # the map's resq-fire.cfg
    sim.reset(np.random.default_rng(0), brigades=False)
    assert sim.ignited.tolist() == [0] and sim.civ_building.tolist() == [0, 0, 1, -1]
    sim.run(300)
    assert sim.metrics()["fiery_buildings"] >= 2  # B1 set B2 alight
    assert sim.metrics()["burned_civilians"] >= 1 and sim.civ_hp[3] == 10000.0
    sim.reset(np.random.default_rng(0))
    np.testing.assert_array_equal(sim.br_node, sim.city.start_nodes("firebrigade", 2))
    refills, refilling = 0, False
    while not sim.done:
        before = sim.br_water.copy()
        sim.step_cycle()
        refilling |= bool(np.any(sim.br_mode == REFILL))
        up = sim.br_water > before  # only a refill raises a tank
        assert np.all(np.isin(sim.br_node[up], sim.city.refuge_nodes))
        assert np.all(sim.br_water[up] - before[up] <= 2000.0)  # resq-fire.water_refill_rate
        refills += int(up.sum())
    assert refilling and refills >= 2 and sim.water_used > 2 * 2000.0


def test_parallel_env_on_a_map_runs_and_renders():
    from mjrescue.envs import rescue_city_v0

    env = rescue_city_v0.parallel_env(map=str(TINY), render_mode="rgb_array", tank=2000.0,
                                      render_width=160, render_height=120)
    assert env.possible_agents == ["brigade_0", "brigade_1"]
    obs, _ = env.reset(seed=0)
    assert all(o.shape == (51,) and np.all(np.isfinite(o)) for o in obs.values())
    frame = env.render()
    import mujoco

    assert frame.shape == (120, 160, 3) and frame.std() > 0
    g = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, "building_201")
    assert env.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and env.model.nmesh == 8
    steps = 0
    while env.agents:
        env.step({a: 0 for a in env.agents})
        steps += 1
    assert env.sim.done and steps >= 1
    env.close()


def test_map_bench_writes_its_table(tmp_path):
    import json

    from mjrescue.train.bench import rescue_maps

    out = tmp_path / "bench"
    rescue_maps.main([str(TINY), "--episodes", "1", "--brigades", "2", "--out", str(out)])
    res = json.loads((out / "results.json").read_text())
    assert [r["map"] for r in res["maps"]] == ["generated (study's map)", "tiny"]
    tiny_row = res["maps"][1]
    assert tiny_row["walls"] == 19 and tiny_row["map_sha256"] == load_map_city(TINY).map_hash
    assert tiny_row["cold_build_s"] > 0 and tiny_row["b2_wall_s_mean"] > 0
    report = (out / "report.md").read_text()
    assert "| tiny | 4 | 8 | 19 |" in report and "| generated (study's map) | 745 | 707 |" in report


def test_teams_on_a_map_block_roads_only():
    sim = RescueSim(RescueConfig.for_map(str(TINY), teams=True, blockade_prob=1.0))
    sim.reset(np.random.default_rng(0))
    nb = sim.city.n_buildings
    assert np.all(sim.blocked[:nb] == 0)
    keep = {int(v) for v in (*sim.city.refuge_nodes, sim.city.station_node,
                             *sim.city.hydrant_nodes)}
    assert {int(v) for v in np.flatnonzero(sim.blocked > 0)} == set(range(nb, 8)) - keep
    np.testing.assert_array_equal(sim.po_node, sim.city.start_nodes("policeforce", 1))
    np.testing.assert_array_equal(sim.am_node, sim.city.start_nodes("ambulanceteam", 1))
    sim.run(300)
    assert sim.done


def test_maps_report_finds_map_folders(tmp_path, monkeypatch):
    from mjrescue.train.reports import rescue_maps

    monkeypatch.delenv(rescue_maps.MAPS_ENV, raising=False)
    maps, skipped = rescue_maps.map_folders()
    assert maps == [("generated", None), ("tiny (this project's test map)", str(TINY))]
    shutil.copytree(TINY, tmp_path / "maps" / "alpha")
    (tmp_path / "maps" / "beta" / "map").mkdir(parents=True)  # a scenario without its map
    monkeypatch.setenv(rescue_maps.MAPS_ENV, str(tmp_path / "maps"))
    maps, skipped = rescue_maps.map_folders()
    assert maps[-1] == ("alpha", str((tmp_path / "maps" / "alpha").resolve()))
    assert skipped == ["beta"]
    sim = rescue_maps._sim(str(TINY), 40)
    sc = rescue_maps.map_scenario(sim, 3, 90_000)
    assert sc["civilians"] == [0, 0, 1, -1] and len(sc["ignitions"]) == 1
    assert rescue_maps.map_scenario(sim, 3, 90_000) == sc


@pytest.mark.slow
def test_maps_report_quick(tmp_path, monkeypatch):
    import csv

    from mjrescue.train.reports import rescue_maps

    monkeypatch.delenv(rescue_maps.MAPS_ENV, raising=False)
    m = rescue_maps.run_maps(tmp_path / "r", quick=True)
    with open(tmp_path / "r" / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["map"].split()[0], r["controller"]) for r in rows] == \
        [(m_, c) for m_ in ("generated", "tiny") for c in rescue_maps.CONTROLLERS]
    report = (tmp_path / "r" / "report.md").read_text()
    assert "| tiny (this project's test map) | c48074ff33b3 |" in report
    assert m["maps"] == 2
