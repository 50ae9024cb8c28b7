"""Behavior-based formation control after Balch & Arkin (1998), and Algorithm 2.

Four motor schemas produce one force vector each per robot; their sum is the
behavior-based force ``F_bb`` (in units of the robot's control, i.e. a vector of
norm 1 drives the robot at its terminal speed). The formation env
(:mod:`mjrescue.envs.formation.env`) adds a learned residual ``F_rl`` to it with the
study's Algorithm 2 (:func:`combine_forces`).

Schemas (``d`` below is a distance in metres; gains are dimensionless)
=========================  ==================================================
move-to-goal               constant magnitude ``goal_gain`` towards the goal
maintain-formation-        towards the robot's slot, magnitude
position                   ``formation_gain * z(d)`` with the zones
                           ``z = 0`` for ``d <= dead_zone``,
                           ``z = (d - dead_zone) / (controlled_zone - dead_zone)``
                           up to ``controlled_zone``, ``z = 1`` beyond
                           (ballistic zone)
avoid-obstacle             away from every obstacle (circle or border wall)
                           whose surface gap ``g`` is inside the sphere of
                           influence ``obstacle_sphere``:
                           ``obstacle_gain * (S - g) / (S - R)`` for
                           ``R < g <= S``, ``obstacle_gain * inside_gain``
                           for ``g <= R`` (Balch & Arkin: infinite there),
                           0 beyond ``S``; summed over obstacles
avoid-neighbor-collision   the same form against the other robots, with
                           ``neighbor_gain``, ``neighbor_sphere``,
                           ``neighbor_margin``
=========================  ==================================================

The default gains and zones are ours (Balch & Arkin's were for a different
scale, and the study only says it adjusted theirs); they were chosen so that the
line of three crosses the seed's 11 % obstacle field with ~2 % obstacle contact
(see ``docs/results/formation``). ``goal_gain = 0.5`` leaves head-room under
Algorithm 2's unit norm, so a residual can at most double the cruise speed, as
the study's PPO did (549 -> 277 iterations).

Formations (slot offsets in the formation frame: ``x`` along the heading
from the reference point to the goal, ``y`` to its left; zero mean)
    ``line``     robots side by side, orthogonal to the heading (the study's);
    ``column``   one behind the other along the heading, robot 0 in front;
    ``wedge``    robot 0 at the apex, the others alternately right/left behind
                 it at 45 degrees;
    ``diamond``  robots evenly spaced on the perimeter of a square turned 45
                 degrees (robot 0 at the front corner); four robots give
                 Balch & Arkin's diamond.

References (where the slots hang)
    ``unit-center``  the mean position of the active robots (the study's);
    ``leader``       robot 0's position (robot 0 keeps no formation);
    ``neighbor``     robot ``i`` keeps its offset to robot ``i - 1``
                     (robot 0 keeps no formation).

Slots are fixed by robot id (as in the study); ``assignment="hungarian"``
re-assigns robots to slots each step by the Hungarian algorithm
(:func:`scipy.optimize.linear_sum_assignment` on the distances), which the study
left out (unit-center reference only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


FORMATIONS = ("line", "column", "wedge", "diamond")
REFERENCES = ("unit-center", "leader", "neighbor")
ASSIGNMENTS = ("fixed", "hungarian")


@dataclass(frozen=True)
class BBParams:
    """Gains and zones of the behavior-based controller (metres, dimensionless gains)."""

    goal_gain: float = 0.5
    """Magnitude of move-to-goal."""
    formation_gain: float = 1.0
    """Magnitude of maintain-formation-position in its ballistic zone."""
    dead_zone: float = 0.05
    """Slot distance (m) under which maintain-formation is 0."""
    controlled_zone: float = 1.0
    """Slot distance (m) where maintain-formation reaches its full gain."""
    obstacle_gain: float = 0.5
    """Gain of avoid-obstacle."""
    obstacle_sphere: float = 0.4
    """Sphere of influence S of obstacles: surface gap (m) beyond which avoid-obstacle is 0."""
    obstacle_margin: float = 0.0
    """Safety margin R (m): inside it avoid-obstacle is at ``inside_gain``."""
    neighbor_gain: float = 1.0
    """Gain of avoid-neighbor-collision."""
    neighbor_sphere: float = 0.4
    """Sphere of influence (surface gap, m) of the other robots."""
    neighbor_margin: float = 0.05
    """Safety margin (m) to the other robots."""
    inside_gain: float = 10.0
    """Magnitude factor inside a safety margin (Balch & Arkin: infinite)."""

    def __post_init__(self) -> None:
        for f in ("goal_gain", "formation_gain", "obstacle_gain", "neighbor_gain",
                  "dead_zone", "obstacle_margin", "neighbor_margin"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"BBParams.{f} must be a finite number >= 0, got {v!r}")
        if not self.controlled_zone > self.dead_zone:
            raise ValueError("BBParams.controlled_zone must be > dead_zone")
        if not self.obstacle_sphere > self.obstacle_margin:
            raise ValueError("BBParams.obstacle_sphere must be > obstacle_margin")
        if not self.neighbor_sphere > self.neighbor_margin:
            raise ValueError("BBParams.neighbor_sphere must be > neighbor_margin")
        if not (math.isfinite(self.inside_gain) and self.inside_gain >= 1):
            raise ValueError("BBParams.inside_gain must be >= 1")


# ------------------------------------------------------------------ geometry
def formation_offsets(formation: str, n: int, spacing: float) -> np.ndarray:
    """Slot offsets ``(n, 2)`` in the formation frame (x forward, y left), zero mean."""
    if formation not in FORMATIONS:
        raise ValueError(f"formation={formation!r}; valid: {', '.join(FORMATIONS)}")
    i = np.arange(n, dtype=np.float64)
    if formation == "line":
        off = np.stack([np.zeros(n), ((n - 1) / 2 - i) * spacing], axis=1)
    elif formation == "column":
        off = np.stack([-i * spacing, np.zeros(n)], axis=1)
    elif formation == "wedge":
        k = np.ceil(i / 2)
        side = np.where(i % 2 == 1, -1.0, 1.0)
        c = spacing / math.sqrt(2.0)
        off = np.stack([-k * c, side * k * c], axis=1)
    else:  # diamond: perimeter of a square of side `spacing` turned 45 degrees
        h = spacing / math.sqrt(2.0)
        corners = np.array([[h, 0.0], [0.0, -h], [-h, 0.0], [0.0, h], [h, 0.0]])
        s = 4 * spacing * i / n  # arc length from the front corner, clockwise
        seg = np.minimum((s // spacing).astype(int), 3)
        t = (s - seg * spacing) / spacing
        off = corners[seg] + t[:, None] * (corners[seg + 1] - corners[seg])
    return off - off.mean(axis=0)


def _frame(heading: np.ndarray) -> np.ndarray:
    """Rotation ``(2, 2)`` whose columns are the heading and its left normal."""
    n = np.linalg.norm(heading)
    d = heading / n if n > 1e-9 else np.array([1.0, 0.0])
    return np.array([[d[0], -d[1]], [d[1], d[0]]])


def slot_positions(pos: np.ndarray, goal: np.ndarray, offsets: np.ndarray,
                   reference: str = "unit-center", active: np.ndarray | None = None,
                   assignment: str = "fixed") -> tuple[np.ndarray, np.ndarray]:
    """Desired positions ``(n, 2)`` and a mask of robots that keep formation.

    Inactive robots (``active`` False) are left out of the unit centre and get no
    slot (their row is their own position, mask False).
    """
    pos = np.asarray(pos, dtype=np.float64)
    n = len(pos)
    act = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    if reference not in REFERENCES:
        raise ValueError(f"reference={reference!r}; valid: {', '.join(REFERENCES)}")
    if assignment not in ASSIGNMENTS:
        raise ValueError(f"assignment={assignment!r}; valid: {', '.join(ASSIGNMENTS)}")
    slots = pos.copy()
    keeps = act.copy()
    if not act.any():
        return slots, keeps
    if reference == "unit-center":
        ref = pos[act].mean(axis=0)
        R = _frame(goal - ref)
        world = ref + (R @ offsets.T).T
        if assignment == "hungarian":
            from scipy.optimize import linear_sum_assignment  # (0.5 s to import: when used)

            idx = np.flatnonzero(act)
            cost = np.linalg.norm(pos[idx, None, :] - world[None, :, :], axis=2)
            rows, cols = linear_sum_assignment(cost)
            slots[idx[rows]] = world[cols]
        else:
            slots[act] = world[act]
    elif reference == "leader":
        lead = 0 if act[0] else int(np.flatnonzero(act)[0])
        R = _frame(goal - pos[lead])
        world = pos[lead] + (R @ (offsets - offsets[lead]).T).T
        slots[act] = world[act]
        keeps[lead] = False
        slots[lead] = pos[lead]
    else:  # neighbor
        for i in range(n):
            if not act[i]:
                continue
            prev = [j for j in range(i - 1, -1, -1) if act[j]]
            if not prev:
                keeps[i] = False
                continue
            j = prev[0]
            R = _frame(goal - pos[j])
            slots[i] = pos[j] + R @ (offsets[i] - offsets[j])
    return slots, keeps


# ------------------------------------------------------------------- schemas
def move_to_goal(pos: np.ndarray, goal: np.ndarray, gain: float) -> np.ndarray:
    d = np.asarray(goal, dtype=np.float64)[None, :] - pos
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return gain * np.divide(d, n, out=np.zeros_like(d), where=n > 1e-9)


def maintain_formation(pos: np.ndarray, slots: np.ndarray, keeps: np.ndarray,
                       p: BBParams) -> np.ndarray:
    d = slots - pos
    dist = np.linalg.norm(d, axis=1, keepdims=True)
    z = np.clip((dist - p.dead_zone) / (p.controlled_zone - p.dead_zone), 0.0, 1.0)
    unit = np.divide(d, dist, out=np.zeros_like(d), where=dist > 1e-9)
    out = p.formation_gain * z * unit
    out[~np.asarray(keeps, dtype=bool)] = 0.0
    return out


def repulsion_magnitude(gap: np.ndarray, sphere: float, margin: float, gain: float,
                        inside_gain: float) -> np.ndarray:
    """Balch & Arkin's avoid magnitude for surface gaps ``gap`` (m)."""
    gap = np.asarray(gap, dtype=np.float64)
    lin = (sphere - gap) / (sphere - margin)
    mag = np.where(gap > sphere, 0.0, np.where(gap > margin, lin, inside_gain))
    return gain * mag


def avoid_obstacles(pos: np.ndarray, radius: float, circles: np.ndarray,
                    circle_radius: np.ndarray | float, arena: tuple[float, float] | None,
                    p: BBParams) -> np.ndarray:
    """Repulsion from circular obstacles and the four border walls of ``[0, W] x [0, H]``."""
    pos = np.asarray(pos, dtype=np.float64)
    out = np.zeros_like(pos)
    circles = np.asarray(circles, dtype=np.float64).reshape(-1, 2)
    if len(circles):
        rad = np.broadcast_to(np.asarray(circle_radius, dtype=np.float64), (len(circles),))
        d = pos[:, None, :] - circles[None, :, :]
        dist = np.linalg.norm(d, axis=2)
        gap = dist - rad[None, :] - radius
        mag = repulsion_magnitude(gap, p.obstacle_sphere, p.obstacle_margin, p.obstacle_gain,
                                  p.inside_gain)
        unit = np.divide(d, dist[..., None], out=np.zeros_like(d), where=dist[..., None] > 1e-9)
        out += (mag[..., None] * unit).sum(axis=1)
    if arena is not None:
        W, H = arena
        for axis, lo, hi in ((0, 0.0, W), (1, 0.0, H)):
            g_lo = pos[:, axis] - lo - radius
            g_hi = hi - pos[:, axis] - radius
            out[:, axis] += repulsion_magnitude(g_lo, p.obstacle_sphere, p.obstacle_margin,
                                                p.obstacle_gain, p.inside_gain)
            out[:, axis] -= repulsion_magnitude(g_hi, p.obstacle_sphere, p.obstacle_margin,
                                                p.obstacle_gain, p.inside_gain)
    return out


def avoid_neighbors(pos: np.ndarray, radius: float, active: np.ndarray | None,
                    p: BBParams) -> np.ndarray:
    pos = np.asarray(pos, dtype=np.float64)
    n = len(pos)
    act = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    d = pos[:, None, :] - pos[None, :, :]
    dist = np.linalg.norm(d, axis=2)
    gap = dist - 2 * radius
    mag = repulsion_magnitude(gap, p.neighbor_sphere, p.neighbor_margin, p.neighbor_gain,
                              p.inside_gain)
    mask = act[:, None] & act[None, :] & ~np.eye(n, dtype=bool)
    mag = np.where(mask, mag, 0.0)
    unit = np.divide(d, dist[..., None], out=np.zeros_like(d), where=dist[..., None] > 1e-9)
    out = (mag[..., None] * unit).sum(axis=1)
    out[~act] = 0.0
    return out


BEHAVIORS = ("move_to_goal", "maintain_formation", "avoid_obstacle", "avoid_neighbor")


def behavior_vectors(pos, goal, *, radius, circles, circle_radius, arena, offsets,
                     params: BBParams, reference="unit-center", assignment="fixed",
                     active=None) -> dict[str, np.ndarray]:
    """Every schema's vector ``(n, 2)``, the slots, and their sum ``"total"`` (= F_bb)."""
    pos = np.asarray(pos, dtype=np.float64)
    act = np.ones(len(pos), dtype=bool) if active is None else np.asarray(active, dtype=bool)
    slots, keeps = slot_positions(pos, goal, offsets, reference, act, assignment)
    out = {
        "move_to_goal": move_to_goal(pos, goal, params.goal_gain),
        "maintain_formation": maintain_formation(pos, slots, keeps, params),
        "avoid_obstacle": avoid_obstacles(pos, radius, circles, circle_radius, arena, params),
        "avoid_neighbor": avoid_neighbors(pos, radius, act, params),
    }
    return combine_behaviors(out, act, slots, keeps)


def combine_behaviors(out: dict, act: np.ndarray, slots: np.ndarray,
                      keeps: np.ndarray) -> dict:
    """Sum the four behaviour vectors into ``out["total"]``, zero inactive robots,
    and attach the slots (the numpy path of the single env)."""
    total = sum(out[b] for b in BEHAVIORS)
    total[~act] = 0.0
    for b in BEHAVIORS:
        out[b][~act] = 0.0
    out["total"] = total
    out["slots"] = slots
    out["keeps"] = keeps
    return out


# --------------------------------------------------------------- Algorithm 2
def clip_norm(f: np.ndarray, limit: float = 1.0) -> np.ndarray:
    """Scale the last axis of ``f`` down to norm ``limit`` where it is longer."""
    f = np.asarray(f, dtype=np.float64)
    n = np.linalg.norm(f, axis=-1, keepdims=True)
    scale = np.where(n > limit, limit / np.maximum(n, 1e-12), 1.0)
    return f * scale


def combine_forces(f_bb: np.ndarray, f_rl: np.ndarray) -> np.ndarray:
    """The study's Algorithm 2: clip F_bb to norm 1, clip F_rl to norm 1, add, clip the sum.

    The study writes ``clip(F, -1, 1)`` under ``if ||F|| > 1``; we read it as a
    rescale to norm 1 (an element-wise clip would leave norms up to sqrt 2).
    """
    return clip_norm(clip_norm(f_bb) + clip_norm(f_rl))
