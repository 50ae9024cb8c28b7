"""Compiled behaviour vectors for one formation env (the single env's hot spot).

:func:`behavior_vectors_compiled` returns what
:func:`mjrescue.agents.formation_control.behavior_vectors` returns for the
unit-center reference with fixed slots (the study's set-up), from one numba call
instead of some forty small numpy calls. :func:`fast_behavior_vectors` takes the
original's arguments and hands the cases the kernel does not cover (leader and
neighbor references, Hungarian slots) to it; the formation env calls it.
``tests/test_batched.py`` checks the kernel against the numpy original on random
states (agreement to ~1e-15).
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np

from mjrescue.agents.formation_control import BEHAVIORS, behavior_vectors


def covers(reference: str, assignment: str) -> bool:
    return reference == "unit-center" and assignment == "fixed"


@numba.njit(cache=True, inline="always")
def _rep(gap, sphere, margin, gain, inside):
    if gap > sphere:
        return 0.0
    if gap > margin:
        return gain * ((sphere - gap) / (sphere - margin))
    return gain * inside


@numba.njit(cache=True)
def _bb_kernel(pos, goal, act, radius, circles, circle_radius, W, H, offsets, prm, out):
    # prm: goal_gain, formation_gain, dead_zone, controlled_zone, obstacle_gain,
    #      obstacle_sphere, obstacle_margin, neighbor_gain, neighbor_sphere,
    #      neighbor_margin, inside_gain
    n = pos.shape[0]
    m2g, mf, ao, an, slots = out[0], out[1], out[2], out[3], out[5]
    cnt = 0
    rx = 0.0
    ry = 0.0
    for i in range(n):
        if act[i]:
            cnt += 1
            rx += pos[i, 0]
            ry += pos[i, 1]
    keeps = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        slots[i, 0] = pos[i, 0]
        slots[i, 1] = pos[i, 1]
    if cnt > 0:
        rx /= cnt
        ry /= cnt
        hx, hy = goal[0] - rx, goal[1] - ry
        hn = math.sqrt(hx * hx + hy * hy)
        if hn > 1e-9:
            d0, d1 = hx / hn, hy / hn
        else:
            d0, d1 = 1.0, 0.0
        for i in range(n):
            if act[i]:
                keeps[i] = True
                ox, oy = offsets[i, 0], offsets[i, 1]
                slots[i, 0] = rx + (d0 * ox + (-d1) * oy)
                slots[i, 1] = ry + (d1 * ox + d0 * oy)
    for i in range(n):
        px, py = pos[i, 0], pos[i, 1]
        # move to goal
        dx, dy = goal[0] - px, goal[1] - py
        nn = math.sqrt(dx * dx + dy * dy)
        if nn > 1e-9:
            m2g[i, 0] = prm[0] * (dx / nn)
            m2g[i, 1] = prm[0] * (dy / nn)
        else:
            m2g[i, 0] = 0.0
            m2g[i, 1] = 0.0
        # maintain formation
        mf[i, 0] = 0.0
        mf[i, 1] = 0.0
        if keeps[i]:
            dx, dy = slots[i, 0] - px, slots[i, 1] - py
            dist = math.sqrt(dx * dx + dy * dy)
            z = (dist - prm[2]) / (prm[3] - prm[2])
            z = min(max(z, 0.0), 1.0)
            if dist > 1e-9:
                mf[i, 0] = prm[1] * z * (dx / dist)
                mf[i, 1] = prm[1] * z * (dy / dist)
        # avoid obstacles: circles, then the walls of [0, W] x [0, H]
        sx = 0.0
        sy = 0.0
        for k in range(circles.shape[0]):
            dx, dy = px - circles[k, 0], py - circles[k, 1]
            dist = math.sqrt(dx * dx + dy * dy)
            mag = _rep(dist - circle_radius - radius, prm[5], prm[6], prm[4], prm[10])
            if dist > 1e-9:
                sx += mag * (dx / dist)
                sy += mag * (dy / dist)
        ao[i, 0] = sx
        ao[i, 1] = sy
        ao[i, 0] += _rep(px - 0.0 - radius, prm[5], prm[6], prm[4], prm[10])
        ao[i, 0] -= _rep(W - px - radius, prm[5], prm[6], prm[4], prm[10])
        ao[i, 1] += _rep(py - 0.0 - radius, prm[5], prm[6], prm[4], prm[10])
        ao[i, 1] -= _rep(H - py - radius, prm[5], prm[6], prm[4], prm[10])
        # avoid neighbours
        sx = 0.0
        sy = 0.0
        if act[i]:
            for j in range(n):
                if j == i or not act[j]:
                    continue
                dx, dy = px - pos[j, 0], py - pos[j, 1]
                dist = math.sqrt(dx * dx + dy * dy)
                mag = _rep(dist - 2 * radius, prm[8], prm[9], prm[7], prm[10])
                if dist > 1e-9:
                    sx += mag * (dx / dist)
                    sy += mag * (dy / dist)
        an[i, 0] = sx
        an[i, 1] = sy
    tot = out[4]
    for i in range(n):
        for c in range(2):
            if act[i]:
                tot[i, c] = ((m2g[i, c] + mf[i, c]) + ao[i, c]) + an[i, c]
            else:
                tot[i, c] = 0.0
                m2g[i, c] = 0.0
                mf[i, c] = 0.0
                ao[i, c] = 0.0
                an[i, c] = 0.0
    return keeps


@functools.lru_cache(maxsize=64)
def _params(p) -> np.ndarray:
    a = np.array([p.goal_gain, p.formation_gain, p.dead_zone, p.controlled_zone,
                  p.obstacle_gain, p.obstacle_sphere, p.obstacle_margin, p.neighbor_gain,
                  p.neighbor_sphere, p.neighbor_margin, p.inside_gain], dtype=np.float64)
    a.flags.writeable = False
    return a


def behavior_vectors_compiled(pos, goal, *, radius, circles, circle_radius, arena, offsets,
                              params, active=None) -> dict[str, np.ndarray]:
    """Same keys and values as ``behavior_vectors`` (unit-center, fixed slots)."""
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    n = len(pos)
    act = np.ones(n, dtype=bool) if active is None else np.ascontiguousarray(active, dtype=bool)
    out = np.empty((6, n, 2))
    circ = np.ascontiguousarray(np.asarray(circles, dtype=np.float64).reshape(-1, 2))
    W, H = arena
    keeps = _bb_kernel(pos, np.asarray(goal, dtype=np.float64), act, float(radius), circ,
                       float(circle_radius), float(W), float(H),
                       np.ascontiguousarray(offsets, dtype=np.float64), _params(params), out)
    res = {b: out[k] for k, b in enumerate(BEHAVIORS)}
    res["total"] = out[4]
    res["slots"] = out[5]
    res["keeps"] = keeps
    return res


def fast_behavior_vectors(pos, goal, *, radius, circles, circle_radius, arena, offsets, params,
                          reference="unit-center", assignment="fixed", active=None):
    """Drop-in for ``behavior_vectors``: the kernel where it covers the case."""
    if covers(reference, assignment) and np.ndim(circle_radius) == 0 and arena is not None:
        return behavior_vectors_compiled(pos, goal, radius=radius, circles=circles,
                                         circle_radius=circle_radius, arena=arena,
                                         offsets=offsets, params=params, active=active)
    return behavior_vectors(pos, goal, radius=radius, circles=circles,
                            circle_radius=circle_radius, arena=arena, offsets=offsets,
                            params=params, reference=reference, assignment=assignment,
                            active=active)
