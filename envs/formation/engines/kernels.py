"""Compiled behaviour vectors for one formation env (the single env's hot spot).

:func:`behavior_vectors_compiled` returns what
:func:`mjrescue.envs.formation.behaviors.behavior_vectors` returns for the
unit-center reference with fixed slots (the study's set-up), from one numba call
instead of some forty small numpy calls. :func:`fast_behavior_vectors` takes the
original's arguments and hands the cases the kernel does not cover (leader and
neighbor references, Hungarian slots) to it; the formation env calls it.
``tests/platform/test_batched.py::test_compiled_behavior_vectors_match_numpy_original`` checks
the kernel against the numpy original on random states (agreement to ~1e-15).

The env's whole per-step task code is compiled too, in two calls around the
physics: :func:`controls_kernel` (action clipping, the study's Algorithm 2, the
motor commands written into ``data.ctrl``) and :func:`post_physics_kernel` (ray
sensing through :func:`mjrescue.envs.sensing.cast_rays`, the behaviour vectors,
touching checks, formation displacement, the reward terms, the episode's running
sums and the observations); the single env calls them as
:func:`~.single_kernels.step_controls_kernel` and
:func:`~.single_kernels.step_post_kernel` (:mod:`.single_kernels`: the same operations
with the arrays that stay for an episode handed over as one table of addresses), the
batched step (:mod:`.batch`) as they are. Both repeat the reference's arithmetic
operation by operation (sums in numpy's order): :func:`controls_kernel` that of
:func:`~mjrescue.envs.formation.behaviors.combine_forces` and ``FormationTask._controls``,
:func:`post_physics_kernel` that of ``FormationTask._sense``, ``_evaluate``,
``touching_obstacle``, ``formation_displacement`` and ``_observe``
(:mod:`mjrescue.envs.formation.env`); the reward terms are :func:`_rewards`. So
trajectories stay those of the numpy implementation:
``tests/formation/test_formation_engines.py`` replays a fixture recorded from the numpy code on
every engine.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np

from mjrescue.envs.formation.behaviors import BEHAVIORS, behavior_vectors

from ...base import FAULT_LEFT_WORLD, _state_check, outside_world
from ...calls import _b_at, _f32_at, _f64_at, _i32_at
from ..task import (B_AVOID_NEIGHBOR, B_AVOID_OBSTACLE, B_F_CONTROL, B_INFO_F_BB,
                    B_INFO_F_CONTROL, B_MAINTAIN_FORMATION, B_MOVE_TO_GOAL, B_SLOTS, B_TOTAL,
                    COLLISION, DISTANCE_TO_GOAL, F_AGENT_RADIUS, F_ARENA_SIZE, F_BOUNDS,
                    F_GOAL_RADIUS, F_K_ARG, F_K_FD, F_K_GRG, F_K_OC, F_OBSTACLE_RADIUS, FD_FINAL,
                    FD_MEAN, FORMATION_DISPLACEMENT, O_SENSORS, REACHED_GOAL, REWARD, REWARD_ARG,
                    REWARD_FD, REWARD_GRG, REWARD_OC, TASK_FLOATS)
from ...sensing import cast_rays
from . import covers




@numba.njit(cache=True, inline="always")
def _rep(gap, sphere, margin, gain, inside):
    # behaviors.py:repulsion_magnitude for one gap (held equal by
    # tests/platform/test_batched.py::test_compiled_behavior_vectors_match_numpy_original)
    if gap > sphere:
        return 0.0
    if gap > margin:
        return gain * ((sphere - gap) / (sphere - margin))
    return gain * inside


@numba.njit(cache=True)
def _bb_kernel(pos, goal, act, radius, circles, circle_radius, W, H, offsets, prm, out):
    # behaviors.py:behavior_vectors (slot_positions for the unit-center reference with
    # fixed slots, the four schemas, combine_behaviors); returns the formation flags
    keeps = np.empty(pos.shape[0], dtype=np.bool_)
    _bb_core(pos, goal, act, radius, circles, circle_radius, W, H, offsets, prm, out, keeps)
    return keeps


@numba.njit(cache=True)
def _bb_core(pos, goal, act, radius, circles, circle_radius, W, H, offsets, prm, out, keeps):
    # _bb_kernel writing the formation flags into ``keeps (n,)`` (bool, or float: 1.0
    # and 0.0) instead of a new array; in one loop; held equal by
    # tests/platform/test_batched.py::test_compiled_behavior_vectors_match_numpy_original
    # prm: goal_gain, formation_gain, dead_zone, controlled_zone, obstacle_gain,
    #      obstacle_sphere, obstacle_margin, neighbor_gain, neighbor_sphere,
    #      neighbor_margin, inside_gain
    n = pos.shape[0]
    m2g, mf = out[B_MOVE_TO_GOAL], out[B_MAINTAIN_FORMATION]
    ao, an, slots = out[B_AVOID_OBSTACLE], out[B_AVOID_NEIGHBOR], out[B_SLOTS]
    cnt = 0
    rx = 0.0
    ry = 0.0
    for i in range(n):
        if act[i]:
            cnt += 1
            rx += pos[i, 0]
            ry += pos[i, 1]
    for i in range(n):
        keeps[i] = False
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
        # avoid obstacles: circles, then the walls of [0, W] x [0, H]. A circle whose
        # gap is beyond obstacle_sphere adds 0 * (unit vector), which leaves the sum
        # as it is (it starts at +0.0, and x + (+-0.0) == x bit for bit): such circles
        # are skipped on their squared distance, with a margin far above rounding
        sx = 0.0
        sy = 0.0
        far = circle_radius + radius + prm[5] + 1e-6
        far2 = far * far
        for k in range(circles.shape[0]):
            dx, dy = px - circles[k, 0], py - circles[k, 1]
            d2 = dx * dx + dy * dy
            if d2 > far2:
                continue
            dist = math.sqrt(d2)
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
    tot = out[B_TOTAL]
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
    res["total"] = out[B_TOTAL]
    res["slots"] = out[B_SLOTS]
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


# ------------------------------------------------------------ the env's step
# ------------------------------------------------------------ the env's step
@numba.njit(cache=True, inline="always")
def _check_view(a, size):
    if not a.flags.c_contiguous or a.size != size:
        raise ValueError("a view needs a contiguous array of its size")


@numba.njit(cache=True, inline="always")
def _f64_2d(a, r, c):
    _check_view(a, r * c)
    return numba.carray(_f64_at(a.ctypes.data), (r, c))


@numba.njit(cache=True, inline="always")
def _f64_3d(a, b, r, c):
    _check_view(a, b * r * c)
    return numba.carray(_f64_at(a.ctypes.data), (b, r, c))


@numba.njit(cache=True, inline="always")
def _i32_2d(a, r, c):
    _check_view(a, r * c)
    return numba.carray(_i32_at(a.ctypes.data), (r, c))


@numba.njit(cache=True, inline="always")
def _b_2d(a, r, c):
    _check_view(a, r * c)
    return numba.carray(_b_at(a.ctypes.data), (r, c))


@numba.njit(cache=True, inline="always")
def _f32_2d(a, r, c):
    _check_view(a, r * c)
    return numba.carray(_f32_at(a.ctypes.data), (r, c))


@numba.njit(cache=True)
def _clip_norm2(x, y, limit):
    # envs/formation/behaviors.py:clip_norm for one 2-vector, same operations (held
    # equal through controls_kernel by tests/formation/test_formation_speed.py, see the module doc)
    n = math.sqrt(x * x + y * y)
    if n > limit:
        s = limit / max(n, 1e-12)
        return x * s, y * s
    return x * 1.0, y * 1.0


@numba.njit(cache=True, inline="always")
def algorithm2(bx, by, fx, fy, residual):
    """The study's Algorithm 2 for one robot (``behaviors.combine_forces``): clip
    F_bb ``(bx, by)`` and F_rl ``(fx, fy)`` to norm 1, add, clip the sum to norm 1;
    without ``residual`` F_rl alone, clipped. Returns F_control."""
    if residual:
        bx, by = _clip_norm2(bx, by, 1.0)
        rx, ry = _clip_norm2(fx, fy, 1.0)
        return _clip_norm2(bx + rx, by + ry, 1.0)
    return _clip_norm2(fx, fy, 1.0)


@numba.njit(cache=True)
def _clip1(x):
    # np.clip(x, -1, 1) (NaN stays NaN)
    if x < -1.0:
        return -1.0
    if x > 1.0:
        return 1.0
    return x


@numba.njit(cache=True)
def _np_sum(a, k):
    # numpy's add.reduce over a[:k] (contiguous): sequential below 8 terms, else
    # its pairwise sum with 8 accumulators (blocks up to 128 terms)
    if k < 8:
        res = 0.0
        for i in range(k):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[0], a[1], a[2], a[3]
    r4, r5, r6, r7 = a[4], a[5], a[6], a[7]
    i = 8
    while i < k - (k % 8):
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < k:
        res += a[i]
        i += 1
    return res


@numba.njit(cache=True)
def controls_kernel(f_rl, check, lo, hi, f_bb, active, residual, ctrl, agent_ctrl, f_control,
                    u):
    """Algorithm 2 for every robot; writes ``f_control``, the motor commands ``u``
    (``f_control`` clipped to [-1, 1], 0 for inactive robots) and ``ctrl[agent_ctrl]``.

    ``f_rl (n, 2)`` the residual forces (rows of inactive robots are ignored);
    with ``check`` they are raw continuous actions: each active row must be finite
    (else the row's index is returned and nothing is written) and is clipped to
    the box ``[lo, hi]`` in place. Returns -1 on success.
    """
    n = f_rl.shape[0]
    if check:
        for i in range(n):
            if active[i]:
                for c in range(2):
                    if not math.isfinite(f_rl[i, c]):
                        return i
        for i in range(n):
            for c in range(2):
                f_rl[i, c] = min(max(f_rl[i, c], lo[c]), hi[c])
    for i in range(n):
        if not active[i]:
            ux, uy = 0.0, 0.0
        else:
            ux, uy = algorithm2(f_bb[i, 0], f_bb[i, 1], f_rl[i, 0], f_rl[i, 1], residual)
        f_control[i, 0] = ux
        f_control[i, 1] = uy
        if active[i]:
            u[i, 0] = _clip1(ux)
            u[i, 1] = _clip1(uy)
        else:
            u[i, 0] = 0.0
            u[i, 1] = 0.0
        ctrl[agent_ctrl[i, 0]] = u[i, 0]
        ctrl[agent_ctrl[i, 1]] = u[i, 1]
    return -1


#: the header of :func:`pack_static`'s ``ints``: its first ``INTS_HEADER`` entries
INTS_HEADER = 9


def pack_static(agent_qpos, agent_body, directions, geoms, chan, gtype, gsize, gbody, grbound,
                cutoff, ray_radius, sensor_range, offsets, fprm, max_steps, fd_mode,
                n_obstacles, sector=False, boundaries=None, goal_distance=False):
    """The fixed arguments of :func:`post_physics_kernel` in two flat arrays (one int32,
    one float64): a compiled call pays per argument, about 0.1 us each. ``ints`` starts
    with its header of :data:`INTS_HEADER` entries: ``n``, ``R``, the sensed geoms, the
    geoms, ``max_steps``, ``fd_mode``, the obstacles, ``sector`` and ``goal_distance``
    (the observation's goal-distance slot, ``FormationConfig.observe_goal_distance``)."""
    n, R, Gs, G = len(agent_body), len(directions), len(geoms), len(gtype)
    if boundaries is None:
        boundaries = np.zeros((R, 3))
    ints = np.concatenate([[n, R, Gs, G, max_steps, int(fd_mode), n_obstacles, int(sector),
                            int(goal_distance)],
                           np.asarray(agent_qpos).ravel(), agent_body, geoms, chan, gtype,
                           gbody]).astype(np.int32)
    floats = np.concatenate([[cutoff, ray_radius, sensor_range],
                             np.asarray(directions, dtype=np.float64).ravel(),
                             np.asarray(boundaries, dtype=np.float64).ravel(),
                             np.asarray(gsize, dtype=np.float64).ravel(), grbound,
                             np.asarray(offsets, dtype=np.float64).ravel(), fprm])
    return ints, floats.astype(np.float64)


@numba.njit(cache=True)
def post_physics_kernel(qpos, xpos, geom_xpos, geom_xmat, active, ep, steps, ints, floats, prm,
                        dist4, gid4, pow4, pnt, check, warnings, warning_ids, warning_counts,
                        qvel, beh, keeps_out, terms, obs):
    """Everything of one formation env step after the physics (see the module doc).

    Arguments: the state of this step (``data``'s ``qpos``, ``xpos``,
    ``geom_xpos``, ``geom_xmat``; ``active``; ``ep``, the episode's goal, obstacles
    and running sums in the layout of ``mjrescue.envs.formation.env._episode_layout``;
    the step count), what is fixed per env (:func:`pack_static`'s ``ints`` and
    ``floats``: indices, the sensor's arrays, ``fprm``, the
    :data:`~mjrescue.envs.formation.task.TASK_FLOATS`; the
    behaviour gains ``prm``
    of :func:`_params`, read-only as for :func:`behavior_vectors_compiled`; the
    sensor's buffers ``dist4``, ``gid4``, ``pow4`` and ``pnt``), the physics check's
    arrays, then the outputs.

    Updates the sensor buffers (``pow4`` holds the powers) and the running sums in
    ``ep`` in place, and writes ``beh (9, n, 2)``, the rows of
    :data:`~mjrescue.envs.formation.task.BLOCK` before ``keeps`` (the four behaviour
    vectors, total and slots; the infos' copies of f_control, set by the caller in
    ``B_F_CONTROL``, and of the total); ``keeps_out (n,)``; ``terms (n,
    len(STEP_TERMS))``, a row of :data:`~mjrescue.envs.formation.task.STEP_TERMS` a
    robot; the observations ``obs (n, D)`` float32 in the layout of
    :data:`~mjrescue.envs.formation.task.OBSERVATION` (``D`` =
    :func:`~mjrescue.envs.formation.task.observation_size`). Returns ``(group, last,
    code)``: any robot reached the goal, the episode's last step, the physics check's code.
    (Outputs are passed in, not returned: numba's boxing of each returned array
    costs about a microsecond.)

    With ``check`` it first runs the base env's physics-fault checks
    (:func:`mjrescue.envs.base._state_check` on ``warnings``, ``qpos``, ``qvel``, then
    the world check against the bounds of ``fprm`` (:data:`~.task.TASK_FLOATS`):
    ``FAULT_LEFT_WORLD``); on a fault (code != 0) it returns at once, changing
    nothing but ``warning_counts``.
    """
    n = active.shape[0]
    return _post_core(qpos, xpos, geom_xpos, geom_xmat, active, ep, steps, ints, floats, prm,
                      dist4, gid4, pow4, pnt, check, warnings, warning_ids, warning_counts,
                      qvel, beh, keeps_out, terms, obs, np.empty((n, 2)), np.empty(n), -1,
                      True)


@numba.njit(cache=True)
def _post_core(qpos, xpos, geom_xpos, geom_xmat, active, ep, steps, ints, floats, prm, dist4,
               gid4, pow4, pnt, check, warnings, warning_ids, warning_counts, qvel, beh,
               keeps, terms, obs, pos, fd_act, agent, evaluate):
    # post_physics_kernel with its scratch arrays given: the positions ``pos (n, 2)``
    # and ``fd_act (n,)``; the formation flags go into ``keeps (n,)`` (bool, or float:
    # 1.0 and 0.0). With ``agent >= 0`` only robot ``agent``'s observation is made,
    # into ``obs[0]``. Without ``evaluate`` (a reset's state: FormationParallelEnv's
    # ``_sense`` and ``_observe``) the evaluation is left out: ``ep``'s running sums,
    # ``terms`` and beh's info rows (7, 8) are not written, and it returns
    # ``(False, False, 0)``
    if check:
        code = _state_check(warnings, warning_ids, warning_counts, qpos, qvel)
        if code != 0:
            return False, False, code
    # (int64 sizes; the int32 slices keep the sensor's arrays' types, so the ray
    # kernel compiled for RaySensor.sense is reused, not compiled again)
    n, R, Gs, G = np.int64(ints[0]), np.int64(ints[1]), np.int64(ints[2]), np.int64(ints[3])
    # fd_mode: 0 the episode's last iteration (eq. 3.5), 1 mean, 2 sum over iterations
    max_steps, fd_mode, M = np.int64(ints[4]), ints[5], np.int64(ints[6])
    sector = ints[7] != 0
    goal_distance = ints[8] != 0
    goal = ep[0:2]
    o = 2
    circles = _f64_2d(ep[o:o + 2 * M], M, 2)
    o += 2 * M
    prev_pos = _f64_2d(ep[o:o + 2 * n], n, 2)
    o += 2 * n
    travelled = ep[o:o + n]
    o += n
    touch_steps = ep[o:o + n]
    o += n
    fd_agent_sum = ep[o:o + n]
    o += n
    returns = ep[o:o + n]
    o += n
    fd_sum = ep[o:o + 1]
    o = INTS_HEADER
    agent_qpos = _i32_2d(ints[o:o + 2 * n], n, 2)
    o += 2 * n
    agent_body = ints[o:o + n]
    o += n
    geoms = ints[o:o + Gs]
    o += Gs
    chan = ints[o:o + Gs]
    o += Gs
    gtype = ints[o:o + G]
    o += G
    gbody = ints[o:o + G]
    cutoff, ray_radius, sensor_range = floats[0], floats[1], floats[2]
    o = 3
    directions = _f64_2d(floats[o:o + 3 * R], R, 3)
    o += 3 * R
    boundaries = _f64_2d(floats[o:o + 3 * R], R, 3)
    o += 3 * R
    gsize = _f64_2d(floats[o:o + 3 * G], G, 3)
    o += 3 * G
    grbound = floats[o:o + G]
    o += G
    offsets = _f64_2d(floats[o:o + 2 * n], n, 2)
    o += 2 * n
    fprm = floats[o:o + len(TASK_FLOATS)]
    if check:  # the world check (envs/base.py's fault contract): nothing written yet
        bounds = fprm[F_BOUNDS:F_BOUNDS + 4]
        for i in range(n):
            if active[i] and outside_world(qpos[agent_qpos[i, 0]], qpos[agent_qpos[i, 1]],
                                           bounds):
                return False, False, FAULT_LEFT_WORLD
    # ray sensing (RaySensor.sense)
    for i in range(n):
        b = agent_body[i]
        pnt[0, i, 0] = xpos[b, 0]
        pnt[0, i, 1] = xpos[b, 1]
        pnt[0, i, 2] = xpos[b, 2]
    cast_rays(pnt, _b_2d(active, 1, n), agent_body, directions, geoms, chan, gtype, gsize,
              gbody, grbound, _f64_3d(geom_xpos, 1, G, 3), _f64_3d(geom_xmat, 1, G, 9),
              cutoff, ray_radius, sensor_range, dist4, gid4, pow4, sector, boundaries)
    powers = pow4[0]
    # positions and the behaviour vectors (FormationParallelEnv._sense)
    for i in range(n):
        pos[i, 0] = qpos[agent_qpos[i, 0]]
        pos[i, 1] = qpos[agent_qpos[i, 1]]
    r_a, r_o, L = fprm[F_AGENT_RADIUS], fprm[F_OBSTACLE_RADIUS], fprm[F_ARENA_SIZE]
    _bb_core(pos, goal, active, r_a, circles, r_o, L, L, offsets, prm, beh, keeps)
    if not evaluate:
        _observe_rows(beh, powers, pos, goal, L, goal_distance, obs, n, R, agent)
        return False, False, 0
    for i in range(n):  # the infos' copies: f_control and f_bb
        for c in range(2):
            beh[B_INFO_F_CONTROL, i, c] = beh[B_F_CONTROL, i, c]
            beh[B_INFO_F_BB, i, c] = beh[B_TOTAL, i, c]
    # evaluation (FormationTask._evaluate, touching_obstacle, formation_displacement)
    group, cnt = _measure(pos, active, keeps, beh, goal, circles, prev_pos, travelled,
                          touch_steps, fd_agent_sum, fprm, fd_act, terms)
    fd_now = 0.0
    if cnt > 0:
        fd_now = _np_sum(fd_act, cnt) / cnt
        fd_sum[0] += fd_now
    last = group or steps >= max_steps
    if fd_mode == FD_FINAL:
        fd_total = fd_now
    elif fd_mode == FD_MEAN:
        fd_total = fd_sum[0] / steps
    else:
        fd_total = fd_sum[0]
    _rewards(terms, active, group, last, fd_total, fprm, returns)
    _observe_rows(beh, powers, pos, goal, L, goal_distance, obs, n, R, agent)
    return group, last, 0


@numba.njit(cache=True, inline="always")
def _measure(pos, active, keeps, beh, goal, circles, prev_pos, travelled, touch_steps,
             fd_agent_sum, fprm, fd_act, terms):
    # FormationTask._evaluate's measurements (touching_obstacle,
    # formation_displacement, the goal distance, the running sums), into terms'
    # columns DISTANCE_TO_GOAL, FORMATION_DISPLACEMENT, COLLISION and REACHED_GOAL
    # (0/1); the active robots' slot distances into fd_act. Returns (group, count of
    # active robots)
    n = pos.shape[0]
    r_a, r_o, L = fprm[F_AGENT_RADIUS], fprm[F_OBSTACLE_RADIUS], fprm[F_ARENA_SIZE]
    goal_radius = fprm[F_GOAL_RADIUS]
    tol = 1e-3
    cnt = 0
    group = False
    for i in range(n):
        px, py = pos[i, 0], pos[i, 1]
        if active[i]:
            dx, dy = px - prev_pos[i, 0], py - prev_pos[i, 1]
            travelled[i] += math.sqrt(dx * dx + dy * dy)
        prev_pos[i, 0] = px
        prev_pos[i, 1] = py
        dx, dy = px - goal[0], py - goal[1]
        dist = math.sqrt(dx * dx + dy * dy)
        t = False
        near = r_o + r_a + tol + 1e-6  # beyond it a circle is surely not touched
        near2 = near * near
        for k in range(circles.shape[0]):
            dx, dy = px - circles[k, 0], py - circles[k, 1]
            d2 = dx * dx + dy * dy
            if d2 <= near2 and math.sqrt(d2) - r_o - r_a <= tol:
                t = True
                break
        if (px - r_a <= tol) or (px + r_a >= L - tol) or (py - r_a <= tol) or \
                (py + r_a >= L - tol):
            t = True
        t = t and active[i]
        if t:
            touch_steps[i] += 1.0
        fd = 0.0
        if keeps[i]:
            dx, dy = beh[B_SLOTS, i, 0] - px, beh[B_SLOTS, i, 1] - py
            fd = math.sqrt(dx * dx + dy * dy)
        fd_agent_sum[i] += fd
        if active[i]:
            fd_act[cnt] = fd
            cnt += 1
        reached = (dist <= goal_radius) and active[i]
        group = group or reached
        terms[i, DISTANCE_TO_GOAL] = dist
        terms[i, FORMATION_DISPLACEMENT] = fd
        terms[i, COLLISION] = 1.0 if t else 0.0
        terms[i, REACHED_GOAL] = 1.0 if reached else 0.0
    return group, cnt


@numba.njit(cache=True, inline="always")
def _rewards(terms, active, group, last, fd_total, fprm, returns):
    # the reward terms of FormationTask._evaluate (eq. 3.2-3.6) into terms' reward
    # columns, their sum into REWARD and the returns (0 for a robot that left)
    k_arg, k_grg, k_oc, k_fd = fprm[F_K_ARG], fprm[F_K_GRG], fprm[F_K_OC], fprm[F_K_FD]
    for i in range(terms.shape[0]):
        r_arg = k_arg if terms[i, REACHED_GOAL] != 0.0 else 0.0
        r_grg = k_grg if group else 0.0
        r_oc = -k_oc if terms[i, COLLISION] != 0.0 else 0.0
        r_fd = -k_fd * fd_total if last else 0.0
        terms[i, REWARD_ARG] = r_arg
        terms[i, REWARD_GRG] = r_grg
        terms[i, REWARD_OC] = r_oc
        terms[i, REWARD_FD] = r_fd
        if active[i]:
            r = ((r_arg + r_grg) + r_oc) + r_fd
            terms[i, REWARD] = r
            returns[i] += r
        else:
            terms[i, REWARD] = 0.0


@numba.njit(cache=True, inline="always")
def _observe_rows(beh, powers, pos, goal, L, goal_distance, obs, n, R, agent):
    # observations (FormationTask._observe, in task.OBSERVATION's layout): every robot's
    # into obs[i], or with agent >= 0 robot agent's alone into obs[0]. The behaviour
    # vectors, the sensors from O_SENSORS, with goal_distance the distance from the
    # robot's centre (pos) to the goal / L right after them (the sum and the root of
    # FormationTask.goal_distances, as _measure's), the id last
    D = O_SENSORS + 2 * R + (1 if goal_distance else 0) + 1
    if obs.shape[1] != D:
        raise ValueError("the observation array does not fit the observation's layout")
    idv = max(n - 1, 1)
    for i in range(n):
        if agent >= 0 and i != agent:
            continue
        j = 0 if agent >= 0 else i
        for k in range(4):
            obs[j, 2 * k] = _clip_obs(np.float32(beh[k, i, 0]))
            obs[j, 2 * k + 1] = _clip_obs(np.float32(beh[k, i, 1]))
        for r in range(R):
            obs[j, O_SENSORS + 2 * r] = _clip_obs(np.float32(powers[i, r, 0]))
            obs[j, O_SENSORS + 2 * r + 1] = _clip_obs(np.float32(powers[i, r, 1]))
        if goal_distance:
            dx, dy = pos[i, 0] - goal[0], pos[i, 1] - goal[1]
            obs[j, O_SENSORS + 2 * R] = _clip_obs(np.float32(math.sqrt(dx * dx + dy * dy) / L))
        obs[j, D - 1] = _clip_obs(np.float32(i / idv))


@numba.njit(cache=True)
def _clip_obs(v):
    # np.clip(float32 observation, -10, 10)
    if v < -10.0:
        return np.float32(-10.0)
    if v > 10.0:
        return np.float32(10.0)
    return v
