"""The evacuation grid model on hand-built scenes: every mask, cell, move and distance
below is worked out by hand from the rules in ``models/evacuation/grid.py``'s
docstring (a cell is what its centre lies in; 8 moves, no corner cutting; BFS
distances to the exits)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mjrescue.models.evacuation.grid import (
    DX,
    DY,
    UNREACHABLE,
    distance_map,
    in_rect,
    rasterize,
    rect_fits,
    rect_offset,
    safe_moves,
    try_move,
)
from mjrescue.models.scene import (
    AgentStart,
    Arena,
    BoxObstacle,
    CircleObstacle,
    Exit,
    Scene,
    Threat,
    ThreatMotion,
    Wall,
)


def _cells(mask) -> set[tuple[int, int]]:
    ys, xs = np.nonzero(mask)
    return {(int(x), int(y)) for x, y in zip(xs, ys)}


def _scene(**kw) -> Scene:
    kw.setdefault("exits", (Exit("e", 5.5, 5.5),))
    kw.setdefault("agents", (AgentStart("agent_0", 0.5, 5.5),))
    return Scene("t", Arena(kw.pop("w", 6.0), kw.pop("h", 6.0)), **kw)


# ------------------------------------------------------------------- rasterize
def test_walls_block_the_cells_whose_centre_they_cover():
    diag = Wall("d", 0.5, 0.5, 3.5, 3.5, thickness=0.2)
    assert _cells(rasterize(_scene(walls=(diag,))).blocked) == {(0, 0), (1, 1), (2, 2), (3, 3)}
    down = Wall("v", 4.5, 3.5, 4.5, 1.5, thickness=1.0)  # drawn downwards, ends inclusive
    assert _cells(rasterize(_scene(walls=(down,))).blocked) == {(4, 1), (4, 2), (4, 3)}
    wide = Wall("h", 1.5, 2.5, 2.5, 2.5, thickness=2.0)  # centres 1 m off the axis: inside
    assert _cells(rasterize(_scene(walls=(wide,))).blocked) == {
        (x, y) for x in (1, 2) for y in (1, 2, 3)}
    thin = Wall("h", 1.5, 2.5, 2.5, 2.5, thickness=1.9)
    assert _cells(rasterize(_scene(walls=(thin,))).blocked) == {(1, 2), (2, 2)}


def test_boxes_are_rotated_rectangles():
    flat = BoxObstacle("b", 2.5, 2.5, 1.5, 0.4)
    assert _cells(rasterize(_scene(boxes=(flat,))).blocked) == {(1, 2), (2, 2), (3, 2)}
    upright = BoxObstacle("b", 2.5, 2.5, 1.5, 0.4, yaw=math.pi / 2)
    assert _cells(rasterize(_scene(boxes=(upright,))).blocked) == {(2, 1), (2, 2), (2, 3)}
    ne = BoxObstacle("b", 3.0, 3.0, 1.5, 0.3, yaw=math.pi / 4)  # a bar along the diagonal
    assert _cells(rasterize(_scene(boxes=(ne,))).blocked) == {(2, 2), (3, 3)}
    nw = BoxObstacle("b", 3.0, 3.0, 1.5, 0.3, yaw=-math.pi / 4)
    assert _cells(rasterize(_scene(boxes=(nw,))).blocked) == {(2, 3), (3, 2)}
    edge = BoxObstacle("b", 2.0, 2.0, 0.5, 0.5)  # centres on its edges count
    assert _cells(rasterize(_scene(boxes=(edge,))).blocked) == {(1, 1), (1, 2), (2, 1), (2, 2)}
    assert _cells(rasterize(_scene(boxes=(BoxObstacle("b", 2.0, 2.5, 0.5, 0.5),))).blocked) \
        == {(1, 2), (2, 2)}


def test_circles_include_their_rim():
    c = CircleObstacle("c", 1.5, 1.5, 1.0)
    assert _cells(rasterize(_scene(circles=(c,))).blocked) == {
        (1, 1), (0, 1), (2, 1), (1, 0), (1, 2)}
    c = CircleObstacle("c", 3.0, 3.0, 0.8)  # centres at 0.707: the four around (3, 3)
    assert _cells(rasterize(_scene(circles=(c,))).blocked) == {(2, 2), (2, 3), (3, 2), (3, 3)}


def test_static_threat_core_and_danger_ring():
    t = Threat("t", 2.5, 3.0, half_x=0.5, half_y=1.0, danger_margin=1.0)
    g = rasterize(_scene(threats=(t,)))
    assert _cells(g.core) == {(2, 2), (2, 3)}
    assert _cells(g.danger) == {(x, y) for x in (1, 2, 3) for y in (1, 2, 3, 4)}
    assert not g.blocked.any() and g.moving == ()
    np.testing.assert_array_equal(g.passable(), ~g.danger)
    g = rasterize(_scene(threats=(Threat("t", 2.5, 3.0, 0.5, 1.0, danger_margin=0.0),),
                         boxes=(BoxObstacle("b", 0.5, 0.5, 0.5, 0.5),)))
    assert _cells(g.danger) == _cells(g.core) == {(2, 2), (2, 3)}
    assert _cells(~g.passable()) == {(2, 2), (2, 3), (0, 0)}


def test_moving_threats_become_cell_records():
    path = ThreatMotion("path", waypoints=((2.0, 2.5), (5.0, 3.5)))
    t = Threat("p", 2.0, 2.5, half_x=1.0, half_y=0.5, danger_margin=2.0, motion=path)
    r = Threat("r", 4.0, 1.0, half_x=0.2, half_y=0.9, danger_margin=0.4,
               motion=ThreatMotion("random"))
    g = rasterize(_scene(threats=(t, r), w=8.0))
    assert not g.core.any() and not g.danger.any()
    p, q = g.moving
    assert (p.name, p.x, p.y, p.w, p.h, p.margin, p.kind) == ("p", 1, 2, 2, 1, 2, "path")
    # lower-left cells (1, 2) -> (4, 3) -> back, one cell a step
    np.testing.assert_array_equal(p.path, [[1, 2], [2, 2], [3, 3], [4, 3], [3, 3], [2, 2]])
    assert p.path.dtype == np.int64
    assert (q.name, q.x, q.y, q.w, q.h, q.margin, q.kind) == ("r", 4, 0, 1, 2, 0, "random")
    assert q.path.shape == (0, 2)
    closed = ThreatMotion("path", waypoints=((2.0, 2.5), (2.0, 4.5), (2.0, 2.5)))
    g = rasterize(_scene(threats=(Threat("p", 2.0, 2.5, 1.0, 0.5, motion=closed),)))
    np.testing.assert_array_equal(g.moving[0].path, [[1, 2], [1, 3], [1, 4], [1, 3]])
    still = ThreatMotion("path", waypoints=((2.0, 2.5), (2.0, 2.5)))
    g = rasterize(_scene(threats=(Threat("p", 2.0, 2.5, 1.0, 0.5, motion=still),)))
    np.testing.assert_array_equal(g.moving[0].path, [[1, 2]])


def test_half_metre_cells():
    scene = Scene("h", Arena(3.0, 2.0),
                  boxes=(BoxObstacle("b", 0.75, 1.75, 0.2, 0.2),),
                  threats=(Threat("m", 2.0, 1.25, 0.5, 0.25, danger_margin=1.0,
                                  motion=ThreatMotion("random")),),
                  exits=(Exit("e", 2.75, 1.75, 0.25, 0.25),),
                  agents=(AgentStart("agent_0", 1.3, 0.6),))
    g = rasterize(scene, cell=0.5)
    assert (g.nx, g.ny, g.n_cells, g.cell) == (6, 4, 24, 0.5)
    assert _cells(g.blocked) == {(1, 3)}
    assert _cells(g.exits) == {(5, 3)}
    assert tuple(g.starts[0]) == (2, 1)
    m = g.moving[0]
    assert (m.x, m.y, m.w, m.h, m.margin) == (3, 2, 2, 1, 2)
    assert g.cell_of(1.26, 0.74) == (2, 1)
    assert g.cell_of(-3.0, 99.0) == (0, 3)
    assert g.cell_of(99.0, -0.1) == (5, 0)
    assert g.centre(2, 1) == (1.25, 0.75)
    assert g.centre(0, 3) == (0.25, 1.75)


def test_exits_starts_and_target():
    scene = _scene(exits=(Exit("a", 0.5, 5.5), Exit("b", 5.5, 4.5)),
                   agents=(AgentStart("agent_0", 6.0, 6.0), AgentStart("agent_1", 0.0, 2.9),
                           AgentStart("agent_2", -1.0, 3.0)))
    g = rasterize(scene)
    assert _cells(g.exits) == {(0, 5), (5, 4)}
    assert g.target == (0, 5)  # the top row first
    np.testing.assert_array_equal(g.starts, [[5, 5], [0, 2], [0, 3]])
    assert g.starts.dtype == np.int64
    g = rasterize(_scene(exits=(Exit("a", 4.5, 5.5), Exit("b", 5.5, 5.5), Exit("c", 5.5, 0.5))))
    assert g.target == (5, 5)  # then the right end
    big = rasterize(_scene(exits=(Exit("a", 2.0, 1.0, half_x=1.0, half_y=0.5),)))
    assert _cells(big.exits) == {(1, 0), (2, 0), (1, 1), (2, 1)}
    assert g.n_cells == 36


def test_rasterize_errors():
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="cell must be > 0"):
            rasterize(_scene(), cell=bad)
    with pytest.raises(ValueError, match="whole number"):
        rasterize(_scene(h=4.5))
    with pytest.raises(ValueError, match="whole number"):
        rasterize(_scene(w=4.5))
    with pytest.raises(ValueError, match="whole number"):
        rasterize(_scene(), cell=4.0)
    g = rasterize(_scene(w=4.5, h=4.5, exits=(Exit("e", 3.75, 3.75),)), cell=1.5)
    assert (g.nx, g.ny) == (3, 3) and _cells(g.exits) == {(2, 2)}
    assert tuple(g.starts[0]) == (0, 2)
    with pytest.raises(ValueError, match="no exit covers a cell centre"):
        rasterize(_scene(exits=(Exit("e", 0.2, 0.2, 0.2, 0.2),)))
    g = rasterize(_scene(exits=()))
    assert not g.exits.any()
    with pytest.raises(ValueError, match=r"a start cell \(1, 2\) is blocked"):
        rasterize(_scene(agents=(AgentStart("agent_0", 1.9, 2.1),),
                         boxes=(BoxObstacle("b", 1.5, 2.5, 0.3, 0.3),)))


# -------------------------------------------------------------------- the moves
def test_try_move_every_direction_and_edge():
    free = np.zeros((3, 3), dtype=bool)
    for a in range(8):
        assert try_move(free, 1, 1, a) == (1 + DX[a], 1 + DY[a])
    assert [(int(DX[a]), int(DY[a])) for a in range(8)] == [
        (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
    wide = np.zeros((2, 4), dtype=bool)  # ny = 2, nx = 4
    assert try_move(wide, 3, 1, 0) == (3, 1)  # east edge
    assert try_move(wide, 3, 1, 2) == (3, 1)  # north edge
    assert try_move(wide, 2, 1, 2) == (2, 1)
    assert try_move(wide, 2, 0, 2) == (2, 1)
    assert try_move(wide, 2, 1, 0) == (3, 1)
    assert try_move(wide, 0, 0, 4) == (0, 0)  # west edge
    assert try_move(wide, 0, 0, 6) == (0, 0)  # south edge
    assert try_move(wide, 1, 1, 5) == (0, 0)
    assert try_move(wide, 3, 0, 3) == (2, 1)


def test_try_move_blocked_cells_and_corners():
    b = np.zeros((3, 3), dtype=bool)
    b[1, 2] = True  # east of the centre
    assert try_move(b, 1, 1, 0) == (1, 1)
    assert try_move(b, 1, 1, 1) == (1, 1)  # NE passes the corner of (2, 1)
    assert try_move(b, 1, 1, 7) == (1, 1)  # SE too
    assert try_move(b, 1, 1, 2) == (1, 2)
    assert try_move(b, 1, 1, 3) == (0, 2)
    b = np.zeros((3, 3), dtype=bool)
    b[2, 1] = True  # north of the centre
    assert try_move(b, 1, 1, 1) == (1, 1)
    assert try_move(b, 1, 1, 3) == (1, 1)
    assert try_move(b, 1, 1, 0) == (2, 1)
    assert try_move(b, 1, 1, 5) == (0, 0)
    b = np.zeros((3, 3), dtype=bool)
    b[2, 2] = True  # the NE cell itself
    assert try_move(b, 1, 1, 1) == (1, 1)
    assert try_move(b, 1, 1, 0) == (2, 1) and try_move(b, 1, 1, 2) == (1, 2)


def test_in_rect_rect_fits_rect_offset():
    # a 2 x 3 rectangle at (2, 3), widened by 1: x in 1..4, y in 2..6
    inside = {(x, y) for x in range(8) for y in range(9) if in_rect(x, y, 2, 3, 2, 3, 1)}
    assert inside == {(x, y) for x in range(1, 5) for y in range(2, 7)}
    inside = {(x, y) for x in range(8) for y in range(9) if in_rect(x, y, 2, 3, 2, 3, 0)}
    assert inside == {(x, y) for x in (2, 3) for y in (3, 4, 5)}
    b = np.zeros((4, 5), dtype=bool)  # ny 4, nx 5
    assert rect_fits(b, 3, 2, 2, 2) and rect_fits(b, 0, 0, 5, 4)
    assert not rect_fits(b, 4, 2, 2, 2) and not rect_fits(b, 3, 3, 2, 2)
    assert not rect_fits(b, -1, 0, 2, 2) and not rect_fits(b, 0, -1, 2, 2)
    b[1, 2] = True
    assert not rect_fits(b, 2, 1, 1, 1) and not rect_fits(b, 1, 0, 2, 2)
    assert not rect_fits(b, 2, 0, 1, 2)
    assert rect_fits(b, 3, 0, 2, 4) and rect_fits(b, 0, 2, 5, 2) and rect_fits(b, 0, 0, 2, 4)
    # offset to the nearest cell of the 2 x 3 rectangle at (2, 3)
    assert rect_offset(0, 0, 2, 3, 2, 3) == (2, 3)
    assert rect_offset(7, 9, 2, 3, 2, 3) == (-4, -4)
    assert rect_offset(3, 4, 2, 3, 2, 3) == (0, 0)
    assert rect_offset(2, 5, 2, 3, 2, 3) == (0, 0)
    assert rect_offset(4, 6, 2, 3, 2, 3) == (-1, -1)
    assert rect_offset(1, 2, 2, 3, 2, 3) == (1, 1)


# ---------------------------------------------------------------------- the BFS
def _room():
    """7 x 4 room: a wall at x = 3 (y 0..2), danger around a threat at (5, 1), exit (6, 0).

        y=3  . . . . . . .
        y=2  . . . # d d d
        y=1  . . . # d T d
        y=0  . . . # d d E
    """
    scene = Scene("r", Arena(7.0, 4.0),
                  walls=(Wall("w", 3.5, 0.5, 3.5, 2.5, thickness=1.0),),
                  threats=(Threat("t", 5.5, 1.5, 0.5, 0.5, danger_margin=1.0),),
                  exits=(Exit("e", 6.5, 0.5),),
                  agents=(AgentStart("agent_0", 0.5, 0.5),))
    return rasterize(scene)


def test_safe_moves_drop_blocked_and_dangerous_cells():
    g = _room()
    assert _cells(g.danger) == {(x, y) for x in (4, 5, 6) for y in (0, 1, 2)}
    assert sorted(safe_moves(g, True, 4, 3)) == [(0, 5, 3), (4, 3, 3)]
    assert sorted(safe_moves(g, False, 4, 3)) == [(0, 5, 3), (4, 3, 3), (6, 4, 2), (7, 5, 2)]
    # next to the wall: no move into it, no corner cut past it
    assert sorted(safe_moves(g, True, 2, 1)) == [(2, 2, 2), (3, 1, 2), (4, 1, 1), (5, 1, 0),
                                                 (6, 2, 0)]
    assert list(safe_moves(g, True, 0, 0)) == [(0, 1, 0), (1, 1, 1), (2, 0, 1)]


def test_distance_map_by_hand():
    g = _room()
    d = distance_map(g, avoid_danger=False)
    want = np.array([  # rows y = 0..3
        [8, 8, 8, -1, 2, 1, 0],
        [7, 7, 7, -1, 2, 1, 1],
        [7, 6, 6, -1, 2, 2, 2],
        [7, 6, 5, 4, 3, 3, 3],
    ])
    np.testing.assert_array_equal(d, want)
    assert d.dtype == np.int64
    # avoiding danger, the exit itself is in the ring: nothing is reachable
    np.testing.assert_array_equal(distance_map(g), np.full((4, 7), UNREACHABLE))
    assert UNREACHABLE == -1
    safe = rasterize(Scene("s", Arena(7.0, 4.0),
                           walls=(Wall("w", 3.5, 0.5, 3.5, 2.5, thickness=1.0),),
                           threats=(Threat("t", 5.5, 1.5, 0.5, 0.5, danger_margin=0.0),),
                           exits=(Exit("e", 6.5, 0.5),),
                           agents=(AgentStart("agent_0", 0.5, 0.5),)))
    d = distance_map(safe)
    want = np.array([
        [8, 8, 8, -1, 2, 1, 0],
        [7, 7, 7, -1, 2, -1, 1],
        [7, 6, 6, -1, 3, 2, 2],
        [7, 6, 5, 4, 3, 3, 3],
    ])
    np.testing.assert_array_equal(d, want)
    assert distance_map(safe, False)[1, 5] == 1


def test_distance_map_two_exits_and_a_sealed_cell():
    scene = Scene("two", Arena(5.0, 3.0),
                  boxes=(BoxObstacle("b1", 2.5, 1.0, 0.4, 1.0),),
                  exits=(Exit("a", 0.5, 0.5), Exit("b", 4.5, 2.5)),
                  agents=(AgentStart("agent_0", 0.5, 2.5),))
    g = rasterize(scene)
    assert _cells(g.blocked) == {(2, 0), (2, 1)}
    np.testing.assert_array_equal(distance_map(g), [
        [0, 1, -1, 2, 2],
        [1, 1, -1, 1, 1],
        [2, 2, 2, 1, 0],
    ])


def test_grid_records_are_frozen():
    import dataclasses

    g = _room()
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.nx = 3
    path = ThreatMotion("path", waypoints=((2.0, 2.5), (5.0, 2.5)))
    m = rasterize(_scene(threats=(Threat("p", 2.0, 2.5, 1.0, 0.5, motion=path),))).moving[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.x = 0


def _fresh(s: str) -> str:
    """An equal string that is not the interned literal (as one parsed from a config)."""
    out = "".join(list(s))
    assert out == s and out is not s
    return out


def test_motion_kinds_compare_by_value_not_identity():
    for kind in ("path", "random", "static"):
        wp = ((2.0, 2.5), (5.0, 3.5)) if kind == "path" else ()
        scenes = [_scene(threats=(Threat("p", 2.0, 2.5, 1.0, 0.5,
                                         motion=ThreatMotion(k, waypoints=wp)),), w=8.0)
                  for k in (kind, _fresh(kind))]
        a, b = (rasterize(s) for s in scenes)
        np.testing.assert_array_equal(a.danger, b.danger)
        assert len(a.moving) == len(b.moving) == (0 if kind == "static" else 1)
        for m, n in zip(a.moving, b.moving):
            np.testing.assert_array_equal(m.path, n.path)
            assert m.kind == n.kind


def test_moving_threat_cells_on_half_metre_cells():
    path = ThreatMotion("path", waypoints=((3.0, 2.0), (5.0, 2.0)))
    scene = Scene("h", Arena(8.0, 4.0),
                  threats=(Threat("p", 3.0, 2.0, half_x=1.5, half_y=1.0, danger_margin=0.5,
                                  motion=path),),
                  exits=(Exit("e", 7.75, 3.75, 0.25, 0.25),),
                  agents=(AgentStart("agent_0", 0.25, 0.25),))
    m = rasterize(scene, cell=0.5).moving[0]
    # 3 x 2 m: 6 x 4 cells, lower left (1.5, 1.0) m = cell (3, 2), margin 1 cell
    assert (m.x, m.y, m.w, m.h, m.margin) == (3, 2, 6, 4, 1)
    np.testing.assert_array_equal(m.path, [[3, 2], [4, 2], [5, 2], [6, 2], [7, 2], [6, 2],
                                           [5, 2], [4, 2]])


def test_rect_fits_never_reads_past_the_grid():
    big = np.zeros((8, 5), dtype=bool)  # free rows past the 4-row grid, in the same memory
    b = big[:4]
    assert not rect_fits(b, 3, 3, 2, 2) and not rect_fits(b, 0, 0, 2, 5)
    assert not rect_fits(b, 4, 0, 2, 1) and rect_fits(b, 3, 2, 2, 2)


def test_a_path_drawn_backwards_is_closed_too():
    back = ThreatMotion("path", waypoints=((5.0, 3.5), (2.0, 2.5)))
    g = rasterize(_scene(threats=(Threat("p", 5.0, 3.5, 1.0, 0.5, motion=back),), w=8.0))
    np.testing.assert_array_equal(g.moving[0].path,
                                  [[4, 3], [3, 3], [2, 2], [1, 2], [2, 2], [3, 3]])
