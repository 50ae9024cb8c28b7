"""The formation behaviours on hand-built cases: every value below is worked out by
hand from the module's docstring (Balch & Arkin's schemas, the slot geometry,
Algorithm 2), so a wrong sign, zone, gain or reference fails."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mjrescue.envs.formation.behaviors import (
    BBParams,
    _frame,
    avoid_neighbors,
    avoid_obstacles,
    behavior_vectors,
    clip_norm,
    combine_forces,
    formation_offsets,
    maintain_formation,
    move_to_goal,
    repulsion_magnitude,
    slot_positions,
)

R2 = math.sqrt(2.0)


def _centred(a):
    a = np.asarray(a, dtype=float)
    return a - a.mean(axis=0)


# ------------------------------------------------------------------ formations
def test_line_and_column_offsets():
    np.testing.assert_allclose(formation_offsets("line", 3, 2.0),
                               [[0, 2], [0, 0], [0, -2]], atol=1e-12)
    np.testing.assert_allclose(formation_offsets("line", 2, 1.0), [[0, 0.5], [0, -0.5]],
                               atol=1e-12)
    np.testing.assert_allclose(formation_offsets("column", 3, 2.0),
                               [[2, 0], [0, 0], [-2, 0]], atol=1e-12)


def test_wedge_offsets():
    c = 2.0 / R2  # spacing 2 along the 45-degree arms
    # robot 0 at the apex; 1 right behind it, 2 left, 3 right again, 4 left (y is left)
    raw = [[0, 0], [-c, -c], [-c, c], [-2 * c, -2 * c], [-2 * c, 2 * c]]
    np.testing.assert_allclose(formation_offsets("wedge", 4, 2.0), _centred(raw[:4]),
                               atol=1e-12)
    np.testing.assert_allclose(formation_offsets("wedge", 5, 2.0), _centred(raw), atol=1e-12)


def test_diamond_offsets_walk_the_perimeter():
    h = 1 / R2
    eight = [[h, 0], [h / 2, -h / 2], [0, -h], [-h / 2, -h / 2], [-h, 0], [-h / 2, h / 2],
             [0, h], [h / 2, h / 2]]
    np.testing.assert_allclose(formation_offsets("diamond", 8, 1.0), eight, atol=1e-12)
    three = [[h, 0], [-h / 3, -2 * h / 3], [-h / 3, 2 * h / 3]]
    np.testing.assert_allclose(formation_offsets("diamond", 3, 1.0), _centred(three),
                               atol=1e-12)
    h3 = 3 / R2
    np.testing.assert_allclose(formation_offsets("diamond", 4, 3.0),
                               [[h3, 0], [0, -h3], [-h3, 0], [0, h3]], atol=1e-12)


def test_unknown_formation_reference_assignment():
    with pytest.raises(ValueError, match="formation='ring'"):
        formation_offsets("ring", 3, 1.0)
    off = formation_offsets("line", 2, 1.0)
    with pytest.raises(ValueError, match="reference='centre'"):
        slot_positions(np.zeros((2, 2)), np.ones(2), off, "centre")
    with pytest.raises(ValueError, match="assignment='greedy'"):
        slot_positions(np.zeros((2, 2)), np.ones(2), off, assignment="greedy")


def test_frame():
    np.testing.assert_allclose(_frame(np.array([0.0, 2.0])), [[0, -1], [1, 0]], atol=1e-12)
    np.testing.assert_allclose(_frame(np.array([-3.0, 0.0])), [[-1, 0], [0, -1]], atol=1e-12)
    np.testing.assert_allclose(_frame(np.array([3.0, 4.0])), [[0.6, -0.8], [0.8, 0.6]])
    np.testing.assert_array_equal(_frame(np.zeros(2)), np.eye(2))
    np.testing.assert_array_equal(_frame(np.array([1e-10, 0.0])), np.eye(2))


# ------------------------------------------------------------------------ slots
def test_unit_centre_slots_skip_inactive_robots():
    pos = np.array([[0.0, 1.0], [7.0, 7.0], [2.0, -1.0]])
    goal = np.array([1.0, 5.0])  # straight up from the centre (1, 0) of robots 0 and 2
    off = formation_offsets("line", 3, 1.0)  # y offsets 1, 0, -1: left, centre, right
    slots, keeps = slot_positions(pos, goal, off, "unit-center", np.array([1, 0, 1], bool))
    # heading +y: "left" is -x
    np.testing.assert_allclose(slots, [[0.0, 0.0], [7.0, 7.0], [2.0, 0.0]], atol=1e-12)
    np.testing.assert_array_equal(keeps, [True, False, True])
    pos = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, -1.0]])
    slots, keeps = slot_positions(pos, np.array([1.0, 10.0]), off, "unit-center")
    np.testing.assert_allclose(slots, [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], atol=1e-12)
    assert keeps.all()


def test_no_active_robot_keeps_nothing():
    pos = np.array([[0.0, 1.0], [2.0, 3.0]])
    off = formation_offsets("line", 2, 1.0)
    for ref in ("unit-center", "leader", "neighbor"):
        slots, keeps = slot_positions(pos, np.zeros(2), off, ref, np.zeros(2, bool))
        np.testing.assert_array_equal(slots, pos)
        assert not keeps.any()
        assert slots is not pos


def test_leader_reference_with_the_first_robot_inactive():
    pos = np.array([[9.0, 9.0], [0.0, 0.0], [5.0, 5.0]])
    off = formation_offsets("column", 3, 1.0)  # x offsets 1, 0, -1
    goal = np.array([0.0, 4.0])  # heading +y from robot 1, the leader now
    slots, keeps = slot_positions(pos, goal, off, "leader", np.array([0, 1, 1], bool))
    np.testing.assert_array_equal(keeps, [False, False, True])
    np.testing.assert_allclose(slots, [[9, 9], [0, 0], [0, -1]], atol=1e-12)
    slots, keeps = slot_positions(pos, goal, off, "leader")  # robot 0 leads, heading
    h = (goal - pos[0]) / np.linalg.norm(goal - pos[0])
    np.testing.assert_allclose(slots[0], pos[0])
    np.testing.assert_allclose(slots[1], pos[0] - h)
    np.testing.assert_allclose(slots[2], pos[0] - 2 * h)
    np.testing.assert_array_equal(keeps, [False, True, True])


def test_neighbor_reference_skips_inactive_robots():
    pos = np.array([[0.0, 0.0], [3.0, 3.0], [0.0, -5.0]])
    off = formation_offsets("line", 3, 1.0)  # y offsets 1, 0, -1
    goal = np.array([10.0, 0.0])
    slots, keeps = slot_positions(pos, goal, off, "neighbor", np.array([1, 0, 1], bool))
    np.testing.assert_array_equal(keeps, [False, False, True])
    # robot 2 hangs on robot 0 (robot 1 is out) with offset off[2] - off[0] = (0, -2)
    np.testing.assert_allclose(slots, [[0, 0], [3, 3], [0, -2]], atol=1e-12)
    slots, keeps = slot_positions(pos, np.array([0.0, 10.0]), off, "neighbor",
                                  np.array([0, 1, 1], bool))
    np.testing.assert_array_equal(keeps, [False, False, True])
    h = np.array([-3.0, 7.0]) / math.hypot(3, 7)  # heading of robot 1 to the goal
    left = np.array([-h[1], h[0]])
    np.testing.assert_allclose(slots[2], pos[1] - left)


def test_hungarian_assigns_only_active_robots():
    off = formation_offsets("line", 3, 1.0)
    goal = np.array([10.0, 0.0])
    pos = np.array([[0.3, -1.2], [50.0, 50.0], [-0.3, 1.2]])
    act = np.array([1, 0, 1], bool)
    slots, keeps = slot_positions(pos, goal, off, assignment="hungarian", active=act)
    # centre (0, 0): slots (0, 1), (0, 0), (0, -1); robot 0 takes (0, -1), robot 2 (0, 1)
    np.testing.assert_allclose(slots, [[0, -1], [50, 50], [0, 1]], atol=1e-12)
    np.testing.assert_array_equal(keeps, act)
    pos = np.array([[0.2, -1.0], [-0.1, 1.1], [-0.1, -0.1]])  # centre (0, 0)
    slots, _ = slot_positions(pos, goal, off, assignment="hungarian")
    np.testing.assert_allclose(slots, [[0, -1], [0, 1], [0, 0]], atol=1e-12)
    fixed, _ = slot_positions(pos, goal, off)
    np.testing.assert_allclose(fixed, [[0, 1], [0, 0], [0, -1]], atol=1e-12)


# ---------------------------------------------------------------------- schemas
def test_move_to_goal_values():
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0 + 1e-12]])
    f = move_to_goal(pos, np.array([3.0, 4.0]), 2.0)
    np.testing.assert_allclose(f, [[1.2, 1.6], [0.0, 0.0], [0.0, 0.0]], atol=1e-12)


def test_maintain_formation_values():
    p = BBParams(dead_zone=0.1, controlled_zone=0.6, formation_gain=2.0)
    pos = np.zeros((5, 2))
    u = np.array([0.6, 0.8])
    slots = np.array([0.35 * u, 0.1 * u, 0.6 * u, 5 * u, 0.35 * u])
    f = maintain_formation(pos, slots, np.array([1, 1, 1, 1, 0], bool), p)
    np.testing.assert_allclose(f, [1.0 * u, 0 * u, 2 * u, 2 * u, 0 * u], atol=1e-12)
    f = maintain_formation(pos, np.zeros((5, 2)), np.ones(5, bool), p)
    np.testing.assert_array_equal(f, 0.0)


def test_repulsion_magnitude_zones():
    gap = np.array([-1.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7])
    mag = repulsion_magnitude(gap, sphere=0.5, margin=0.1, gain=2.0, inside_gain=10.0)
    np.testing.assert_allclose(mag, [20, 20, 20, 1.5, 1.0, 0.0, 0.0], atol=1e-12)


P1 = BBParams(obstacle_sphere=1.0, obstacle_margin=0.1, obstacle_gain=1.0, inside_gain=10.0)


def test_avoid_obstacles_sums_circles_of_their_own_radius():
    circles = np.array([[1.0, 0.0], [0.0, -0.8], [30.0, 30.0]])
    f = avoid_obstacles(np.zeros((1, 2)), 0.1, circles, np.array([0.3, 0.2, 1.0]), None, P1)
    # gaps 0.6 and 0.5: (1 - 0.6) / 0.9 away in -x, (1 - 0.5) / 0.9 away in +y
    np.testing.assert_allclose(f, [[-0.4 / 0.9, 0.5 / 0.9]], atol=1e-12)
    f = avoid_obstacles(np.zeros((1, 2)), 0.1, circles[:2], 0.3, None, P1)
    np.testing.assert_allclose(f, [[-0.4 / 0.9, 0.6 / 0.9]], atol=1e-12)
    # a robot at a circle's centre gets no direction from it
    f = avoid_obstacles(np.array([[1.0, 0.0]]), 0.1, circles[:1], 0.3, None, P1)
    np.testing.assert_array_equal(f, 0.0)
    f = avoid_obstacles(np.zeros((2, 2)), 0.1, np.zeros((0, 2)), 0.3, None, P1)
    np.testing.assert_array_equal(f, 0.0)


def test_avoid_obstacles_border_walls():
    pos = np.array([[0.5, 7.6], [9.7, 0.3], [5.0, 4.0]])
    f = avoid_obstacles(pos, 0.1, np.zeros((0, 2)), 0.3, (10.0, 8.0), P1)
    # robot 0: left wall gap 0.4 pushes +x, top wall gap 0.3 pushes -y
    # robot 1: right wall gap 0.2 pushes -x, bottom wall gap 0.2 pushes +y
    np.testing.assert_allclose(f, [[0.6 / 0.9, -0.7 / 0.9], [-0.8 / 0.9, 0.8 / 0.9],
                                   [0.0, 0.0]], atol=1e-12)
    both = avoid_obstacles(pos[:1], 0.1, np.array([[0.5, 8.6]]), 0.6, (10.0, 8.0), P1)
    # the circle above (gap 0.3) adds to the top wall's push
    np.testing.assert_allclose(both, [[0.6 / 0.9, -1.4 / 0.9]], atol=1e-12)


def test_avoid_neighbors_values_and_inactive_robots():
    p = BBParams(neighbor_sphere=0.4, neighbor_margin=0.05, neighbor_gain=2.0)
    pos = np.array([[0.0, 0.0], [0.5, 0.0], [0.25, 0.0], [0.0, 0.3]])
    act = np.array([1, 1, 0, 1], bool)
    f = avoid_neighbors(pos, 0.1, act, p)
    # 0-1 gap 0.3: 2 (0.4 - 0.3) / 0.35; 0-3 gap 0.1: 2 (0.4 - 0.1) / 0.35; 1-3 gap 0.38
    a, b = 2 * 0.1 / 0.35, 2 * 0.3 / 0.35
    gap13 = math.hypot(0.5, 0.3) - 0.2
    c = 2 * (0.4 - gap13) / 0.35
    u13 = np.array([0.5, -0.3]) / math.hypot(0.5, 0.3)
    np.testing.assert_allclose(f[0], [-a, -b], atol=1e-12)
    np.testing.assert_allclose(f[1], [a, 0] + c * u13, atol=1e-12)
    np.testing.assert_array_equal(f[2], 0.0)
    np.testing.assert_allclose(f[3], [0, b] - c * u13, atol=1e-12)
    inside = avoid_neighbors(np.array([[0.0, 0.0], [0.22, 0.0]]), 0.1, None, p)
    np.testing.assert_allclose(inside, [[-2 * p.inside_gain, 0], [2 * p.inside_gain, 0]])
    same = avoid_neighbors(np.zeros((2, 2)), 0.1, None, p)  # no direction: no push
    np.testing.assert_array_equal(same, 0.0)


def test_behavior_vectors_sum_and_inactive_robots():
    pos = np.array([[1.0, 1.0], [1.4, 1.0], [3.0, 3.0]])
    act = np.array([1, 1, 0], bool)
    off = formation_offsets("line", 3, 1.0)
    kw = dict(radius=0.1, circles=np.array([[1.0, 1.6]]), circle_radius=0.2,
              arena=(10.0, 10.0), offsets=off, params=BBParams())
    out = behavior_vectors(pos, np.array([8.0, 1.0]), active=act, **kw)
    parts = ("move_to_goal", "maintain_formation", "avoid_obstacle", "avoid_neighbor")
    np.testing.assert_allclose(out["total"], sum(out[k] for k in parts), atol=1e-12)
    for k in parts + ("total",):
        np.testing.assert_array_equal(out[k][2], 0.0, err_msg=k)
    for k in parts:
        assert np.abs(out[k][:2]).sum() > 0, k
    np.testing.assert_array_equal(out["keeps"], act)
    np.testing.assert_array_equal(out["slots"][2], pos[2])
    p = BBParams()
    np.testing.assert_allclose(out["move_to_goal"][:2], [[p.goal_gain, 0]] * 2, atol=1e-12)
    alone = behavior_vectors(pos, np.array([8.0, 1.0]), **kw)
    assert np.abs(alone["total"][2]).sum() > 0
    assert alone["keeps"].all()


# ------------------------------------------------------------------- parameters
@pytest.mark.parametrize("field", ["goal_gain", "formation_gain", "obstacle_gain",
                                   "neighbor_gain", "dead_zone", "obstacle_margin",
                                   "neighbor_margin"])
def test_bb_params_nonnegative_fields(field):
    BBParams(**{field: 0.0})
    BBParams(**{field: 0})
    for bad in (-0.01, math.nan, math.inf, "1"):
        with pytest.raises(ValueError, match=f"BBParams.{field} "):
            BBParams(**{field: bad})


def test_bb_params_zones_and_inside_gain():
    BBParams(inside_gain=1.0)
    for kw, msg in [(dict(controlled_zone=0.05), "controlled_zone"),
                    (dict(dead_zone=1.0), "controlled_zone"),
                    (dict(obstacle_sphere=0.0), "obstacle_sphere"),
                    (dict(obstacle_margin=0.4), "obstacle_sphere"),
                    (dict(neighbor_sphere=0.05), "neighbor_sphere"),
                    (dict(neighbor_margin=0.4), "neighbor_sphere"),
                    (dict(inside_gain=0.99), "inside_gain"),
                    (dict(inside_gain=math.inf), "inside_gain"),
                    (dict(inside_gain=math.nan), "inside_gain")]:
        with pytest.raises(ValueError, match=msg):
            BBParams(**kw)
    BBParams(controlled_zone=0.06, obstacle_sphere=0.01, neighbor_sphere=0.06)


# ------------------------------------------------------------------ Algorithm 2
def test_clip_norm_limit_and_batches():
    np.testing.assert_allclose(clip_norm(np.array([3.0, 4.0]), 2.0), [1.2, 1.6])
    np.testing.assert_allclose(clip_norm(np.array([0.6, 0.8])), [0.6, 0.8])  # norm 1
    np.testing.assert_array_equal(clip_norm(np.zeros(2)), [0.0, 0.0])
    np.testing.assert_array_equal(clip_norm(np.zeros(2), 0.0), [0.0, 0.0])
    f = clip_norm(np.array([[[3.0, 4.0], [0.3, 0.4]]]), 1.0)
    np.testing.assert_allclose(f, [[[0.6, 0.8], [0.3, 0.4]]])
    assert clip_norm([[6, 8]]).dtype == np.float64
    np.testing.assert_allclose(combine_forces(np.array([[0.0, 3.0]]), np.array([[0.0, 0.2]])),
                               [[0.0, 1.0]])
    np.testing.assert_allclose(combine_forces(np.array([[0.3, 0.0]]), np.array([[0.0, -4.0]])),
                               [[0.3 / math.hypot(0.3, 1), -1 / math.hypot(0.3, 1)]])


def test_bb_params_are_frozen():
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        BBParams().goal_gain = 1.0


def _fresh(s: str) -> str:
    """An equal string that is not the interned literal (as one parsed from a config)."""
    out = "".join(list(s))
    assert out == s and out is not s
    return out


def test_names_compare_by_value_not_identity():
    pos = np.array([[0.2, -1.0], [-0.1, 1.1], [-0.1, -0.1]])
    goal = np.array([10.0, 3.0])
    for kind in ("line", "column", "wedge", "diamond"):
        np.testing.assert_array_equal(formation_offsets(_fresh(kind), 3, 1.0),
                                      formation_offsets(kind, 3, 1.0))
    off = formation_offsets("wedge", 3, 1.0)
    for ref in ("unit-center", "leader", "neighbor"):
        for asg in ("fixed", "hungarian"):
            want = slot_positions(pos, goal, off, ref, assignment=asg)
            got = slot_positions(pos, goal, off, _fresh(ref), assignment=_fresh(asg))
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
