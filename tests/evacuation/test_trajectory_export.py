"""The JuPedSim SQLite export read back row by row: positions, the orientation (the unit
velocity, whose sign follows the motion), frames of robots that left, metadata, the
walkable area."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from mjrescue.envs.trajectory_io import walkable_area_wkt, write_jupedsim_sqlite


def _rows(path):
    con = sqlite3.connect(path)
    try:
        traj = con.execute("SELECT frame, id, pos_x, pos_y, ori_x, ori_y FROM trajectory_data "
                           "ORDER BY frame, id").fetchall()
        meta = dict(con.execute("SELECT key, value FROM metadata").fetchall())
        geo = con.execute("SELECT hash, wkt FROM geometry").fetchall()
        frames = con.execute("SELECT frame, geometry_hash FROM frame_data ORDER BY frame"
                             ).fetchall()
    finally:
        con.close()
    return traj, meta, geo, frames


def test_orientation_is_the_unit_velocity_with_its_sign(tmp_path):
    """Robot 0 walks +x then -y; robot 1 stands, then walks -x and leaves (NaN)."""
    pos = np.array([[[1.0, 5.0], [4.0, 4.0]],
                    [[1.5, 5.0], [4.0, 4.0]],
                    [[2.0, 5.0], [3.0, 4.0]],
                    [[2.0, 4.0], [np.nan, np.nan]]])
    path = write_jupedsim_sqlite(tmp_path / "t.sqlite", pos, fps=10.0,
                                 walkable_wkt="POLYGON ((0 0, 10 0, 10 10, 0 10, 0 0))",
                                 metadata={"scene": "room"})
    traj, meta, geo, frames = _rows(path)
    want = [(0, 0, 1.0, 5.0, 1.0, 0.0), (0, 1, 4.0, 4.0, 1.0, 0.0),   # standing: (1, 0)
            (1, 0, 1.5, 5.0, 1.0, 0.0), (1, 1, 4.0, 4.0, 1.0, 0.0),
            (2, 0, 2.0, 5.0, 1.0, 0.0), (2, 1, 3.0, 4.0, -1.0, 0.0),  # walking -x
            (3, 0, 2.0, 4.0, 0.0, -1.0)]                              # walking -y; 1 left
    assert len(traj) == len(want)
    for got, w in zip(traj, want):
        assert got[:2] == w[:2]
        assert got[2:] == pytest.approx(w[2:], abs=1e-12)
    assert meta["version"] == "2" and float(meta["fps"]) == 10.0 and meta["scene"] == "room"
    assert len(geo) == 1 and geo[0][1].startswith("POLYGON")
    assert frames == [(f, geo[0][0]) for f in range(4)]


def test_diagonal_motion_is_a_unit_vector(tmp_path):
    pos = np.array([[[0.0, 0.0]], [[0.3, -0.4]]])
    path = write_jupedsim_sqlite(tmp_path / "d.sqlite", pos, fps=5.0,
                                 walkable_wkt="POLYGON ((0 0, 1 0, 1 1, 0 0))")
    traj, *_ = _rows(path)
    assert traj[1][4:] == pytest.approx((0.6, -0.8))


def test_walkable_area_leaves_out_walls_boxes_circles_and_static_threats():
    from mjrescue.models.evacuation.layouts import get_layout
    from shapely import wkt as swkt

    scene = get_layout("simple")
    area = swkt.loads(walkable_area_wkt(scene))
    ar = scene.arena
    assert area.area < ar.width * ar.height
    for t in scene.threats:
        if t.motion.kind == "static":
            assert not area.contains(swkt.loads(f"POINT ({t.x} {t.y})"))
    assert area.contains(swkt.loads(f"POINT ({scene.agents[0].x} {scene.agents[0].y})"))


def test_bad_input_is_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match="frames, agents, 2"):
        write_jupedsim_sqlite(tmp_path / "x.sqlite", np.zeros((3, 2)), 10.0, "POLYGON EMPTY")
    with pytest.raises(ValueError, match="fps must be > 0"):
        write_jupedsim_sqlite(tmp_path / "x.sqlite", np.zeros((3, 1, 2)), 0.0, "POLYGON EMPTY")


def test_walkable_area_point_by_point():
    """A hand-built scene: a wall cuts a 2 m strip off the right (the smaller part is
    dropped), a box, a box turned by 45 degrees, a circle and a static threat's core are
    holes; a moving threat is not."""
    from types import SimpleNamespace as NS

    from shapely import wkt as swkt
    from shapely.geometry import Point

    still = NS(kind="static")
    scene = NS(arena=NS(width=10.0, height=10.0),
               walls=[NS(x0=8.0, y0=0.0, x1=8.0, y1=10.0, thickness=0.1)],
               boxes=[NS(x=2.0, y=2.0, half_x=0.5, half_y=0.5, yaw=0.0),
                      NS(x=2.0, y=5.0, half_x=0.5, half_y=0.5, yaw=np.pi / 4)],
               circles=[NS(x=5.0, y=7.0, radius=1.0)],
               threats=[NS(x=5.0, y=2.0, half_x=1.0, half_y=0.5, motion=still),
                        NS(x=2.0, y=8.0, half_x=0.5, half_y=0.5, motion=NS(kind="path"))])
    area = swkt.loads(walkable_area_wkt(scene))
    assert area.geom_type == "Polygon"
    holes = [(1.51, 1.51), (2.49, 2.49), (1.51, 2.49), (2.49, 1.51),  # the box's corners
             (2.65, 5.0), (2.0, 5.65),                                # the turned box's tips
             (5.0, 7.0), (5.0, 7.95),                                 # the circle
             (4.05, 2.0), (5.95, 2.0), (5.0, 2.45), (5.0, 1.55),      # the threat's core
             (8.0, 5.0), (9.0, 5.0)]                                  # the wall, the strip
    free = [(1.45, 2.0), (2.55, 2.0), (2.0, 1.45), (2.0, 2.55),
            (2.45, 5.45), (1.55, 4.55),                               # outside the diamond
            (5.0, 8.05), (3.95, 2.0), (5.0, 2.55), (2.0, 8.0), (7.9, 5.0)]
    for p in holes:
        assert not area.contains(Point(p)), p
    for p in free:
        assert area.contains(Point(p)), p


def test_geometry_hash_is_stable(tmp_path):
    """The geometry's key is the first 8 bytes of its WKT's BLAKE2b, modulo 2^62 (the same
    in every process, unlike Python's ``hash``)."""
    import hashlib

    wkt = "POLYGON ((0 0, 4 0, 4 3, 0 0))"
    want = int.from_bytes(hashlib.blake2b(wkt.encode(), digest_size=8).digest(),
                          "big") % (2 ** 62)
    for k in range(2):
        path = write_jupedsim_sqlite(tmp_path / f"h{k}.sqlite", np.zeros((2, 1, 2)), 10.0, wkt)
        _, _, geo, frames = _rows(path)
        assert geo == [(want, wkt)] and {h for _, h in frames} == {want}
