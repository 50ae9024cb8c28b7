"""The formation task's step as Warp kernels, for many copies on one device.

A port of the compiled single-env step of :mod:`mjrescue.envs.formation.engines.kernels`
(and of the sector sensing of :func:`mjrescue.envs.sensing.cast_rays`) to NVIDIA
Warp, so that :class:`mjrescue.envs.batched.WarpBatchedVecEnv` keeps the whole step
on the device that steps the physics with MuJoCo Warp. Operation by operation the
same arithmetic as the numba kernels, with two differences:

- **float32** throughout, the precision of MuJoCo Warp's state (``qpos``, ``qvel``
  are float32 arrays there), where the numba kernels run in float64;
- every robot is active for the whole episode: in formation the group ends its
  episode together (:mod:`mjrescue.envs.formation.engines.batch` says why), so the
  ``active`` masks of the numba kernels are all ones and left out.

Kernels, in launch order of one env step (``w`` a copy, ``i`` a robot):

- :func:`controls` ``(w, i)``: box clipping of the action, the study's Algorithm 2
  (``combine_forces``: clip ``F_bb`` and ``F_rl`` to norm 1, add, clip to norm 1),
  the motor command into MuJoCo Warp's ``ctrl``;
- MuJoCo Warp's ``step`` (``frame_skip`` times);
- :func:`sense` ``(w, i)``: the robot's 8 sectors (or thin rays) against every sensed
  geom, the poses of the robots taken from the new ``qpos`` (slide joints: ``xpos =
  body_pos + qpos - qpos0``, as :func:`mjrescue.envs.formation.engines.batch._post_copy`),
  the obstacles' and walls' from the episode's start (they do not move);
- :func:`post` ``(w)``: behaviour vectors (the four schemas of Balch and Arkin and
  their sum ``F_bb``), touching, formation displacement, reward terms, running
  sums, observations, the physics check, and at the episode's last step the
  terminal observation and the episode metrics;
- :func:`reset` ``(w)``: copies whose episode ended take their next episode's
  state (prepared on the host by the env's own ``reset``) on the device.

Held to the C backend by ``tests/formation/test_warp_backend.py``.
"""

from __future__ import annotations

import warp as wp

from ... import base as _base
from .. import task as _task

# no per-module load messages on stdout (warp-lang >= 1.20: log_level; before: quiet)
if hasattr(wp, "LOG_WARNING"):
    wp.config.log_level = max(getattr(wp.config, "log_level", 0), wp.LOG_WARNING)
else:  # pragma: no cover
    wp.config.quiet = True

#: observation components before the sensors: four behaviour vectors of 2 (task.O_SENSORS)
_NB = wp.constant(_task.O_SENSORS)
#: the named layouts of mjrescue.envs.formation.task (Warp kernels read module constants)
B_AVOID_NEIGHBOR = wp.constant(_task.B_AVOID_NEIGHBOR)
B_AVOID_OBSTACLE = wp.constant(_task.B_AVOID_OBSTACLE)
B_F_CONTROL = wp.constant(_task.B_F_CONTROL)
B_INFO_F_BB = wp.constant(_task.B_INFO_F_BB)
B_INFO_F_CONTROL = wp.constant(_task.B_INFO_F_CONTROL)
B_MAINTAIN_FORMATION = wp.constant(_task.B_MAINTAIN_FORMATION)
B_MOVE_TO_GOAL = wp.constant(_task.B_MOVE_TO_GOAL)
B_SLOTS = wp.constant(_task.B_SLOTS)
B_TOTAL = wp.constant(_task.B_TOTAL)
COLLISION = wp.constant(_task.COLLISION)
DISTANCE_TO_GOAL = wp.constant(_task.DISTANCE_TO_GOAL)
FD_MEAN = wp.constant(_task.FD_MEAN)
FD_SUM = wp.constant(_task.FD_SUM)
FORMATION_DISPLACEMENT = wp.constant(_task.FORMATION_DISPLACEMENT)
F_AGENT_RADIUS = wp.constant(_task.F_AGENT_RADIUS)
F_ARENA_SIZE = wp.constant(_task.F_ARENA_SIZE)
F_GOAL_RADIUS = wp.constant(_task.F_GOAL_RADIUS)
F_K_ARG = wp.constant(_task.F_K_ARG)
F_K_FD = wp.constant(_task.F_K_FD)
F_K_GRG = wp.constant(_task.F_K_GRG)
F_K_OC = wp.constant(_task.F_K_OC)
F_OBSTACLE_RADIUS = wp.constant(_task.F_OBSTACLE_RADIUS)
F_X_HI = wp.constant(_task.F_X_HI)
F_X_LO = wp.constant(_task.F_X_LO)
F_Y_HI = wp.constant(_task.F_Y_HI)
F_Y_LO = wp.constant(_task.F_Y_LO)
M_AVG_FORMATION_DISPLACEMENT = wp.constant(_task.M_AVG_FORMATION_DISPLACEMENT)
M_EPISODE_LENGTH = wp.constant(_task.M_EPISODE_LENGTH)
M_MEAN_REWARD = wp.constant(_task.M_MEAN_REWARD)
M_OBSTACLE_COLLISION_FREQUENCY = wp.constant(_task.M_OBSTACLE_COLLISION_FREQUENCY)
M_PATH_RATIO = wp.constant(_task.M_PATH_RATIO)
M_SUCCESS = wp.constant(_task.M_SUCCESS)
REACHED_GOAL = wp.constant(_task.REACHED_GOAL)
REWARD = wp.constant(_task.REWARD)
REWARD_ARG = wp.constant(_task.REWARD_ARG)
REWARD_FD = wp.constant(_task.REWARD_FD)
REWARD_GRG = wp.constant(_task.REWARD_GRG)
REWARD_OC = wp.constant(_task.REWARD_OC)
#: envs/base.py's fault codes
FAULT_NONFINITE = wp.constant(_base.FAULT_NONFINITE)
FAULT_LEFT_WORLD = wp.constant(_base.FAULT_LEFT_WORLD)


@wp.func
def _rep(gap: float, sphere: float, margin: float, gain: float, inside: float) -> float:
    # behaviors.py:repulsion_magnitude (kernels._rep)
    out = gain * inside
    if gap > sphere:
        out = 0.0
    elif gap > margin:
        out = gain * ((sphere - gap) / (sphere - margin))
    return out


@wp.func
def _clip_norm(x: float, y: float, limit: float) -> wp.vec2:
    # behaviors.py:clip_norm for one 2-vector (kernels._clip_norm2)
    n = wp.sqrt(x * x + y * y)
    out = wp.vec2(x, y)
    if n > limit:
        s = limit / wp.max(n, 1e-12)
        out = wp.vec2(x * s, y * s)
    return out


@wp.func
def _clip(x: float, lo: float, hi: float) -> float:
    return wp.min(wp.max(x, lo), hi)


@wp.kernel(enable_backward=False)
def controls(act: wp.array2d(dtype=float), lo: wp.array(dtype=float),
             hi: wp.array(dtype=float), residual: int, beh: wp.array4d(dtype=float),
             agent_ctrl: wp.array2d(dtype=int), ctrl: wp.array2d(dtype=float), n: int):
    """Algorithm 2 (kernels.controls_kernel): ``act (K n, 2)`` the residual forces,
    ``beh[w, B_TOTAL]`` this copy's ``F_bb``; writes ``f_control`` into
    ``beh[w, B_F_CONTROL]`` and
    the motor commands (``f_control`` clipped to [-1, 1]) into ``ctrl``."""
    w, i = wp.tid()
    s = w * n + i
    fx = _clip(act[s, 0], lo[0], hi[0])
    fy = _clip(act[s, 1], lo[1], hi[1])
    u = _clip_norm(fx, fy, 1.0)
    if residual != 0:
        b = _clip_norm(beh[w, B_TOTAL, i, 0], beh[w, B_TOTAL, i, 1], 1.0)
        u = _clip_norm(b[0] + u[0], b[1] + u[1], 1.0)
    beh[w, B_F_CONTROL, i, 0] = u[0]
    beh[w, B_F_CONTROL, i, 1] = u[1]
    ctrl[w, agent_ctrl[i, 0]] = _clip(u[0], -1.0, 1.0)
    ctrl[w, agent_ctrl[i, 1]] = _clip(u[1], -1.0, 1.0)


# ------------------------------------------------------------------ sensing
@wp.func
def _quad(a: float, b: float, c: float) -> float:
    # smallest t >= 0 of a t^2 + 2 b t + c = 0, else -1 (sensing._quad, MuJoCo's ray_quad)
    out = -1.0
    det = b * b - a * c
    if det >= 1e-15 and a >= 1e-15:
        det = wp.sqrt(det)
        x1 = (-b - det) / a
        x2 = (-b + det) / a
        if x1 >= 0.0:
            out = x1
        elif x2 >= 0.0:
            out = x2
    return out


@wp.func
def _ray_geom(gtype: int, size: wp.vec3, lp: wp.vec3, lu: wp.vec3) -> float:
    # sensing._ray_geom: sphere (2), cylinder along local z (5), box (6)
    best = float(-1.0)
    if gtype == 2:
        r = size[0]
        best = _quad(wp.dot(lu, lu), wp.dot(lp, lu), wp.dot(lp, lp) - r * r)
    elif gtype == 5:
        r = size[0]
        h = size[1]
        if wp.abs(lu[2]) > 1e-15:  # caps
            for k in range(2):
                side = float(2 * k - 1)
                t = (side * h - lp[2]) / lu[2]
                if t >= 0.0:
                    x = lp[0] + t * lu[0]
                    y = lp[1] + t * lu[1]
                    if x * x + y * y <= r * r and (best < 0.0 or t < best):
                        best = t
        t = _quad(lu[0] * lu[0] + lu[1] * lu[1], lp[0] * lu[0] + lp[1] * lu[1],
                  lp[0] * lp[0] + lp[1] * lp[1] - r * r)
        if t >= 0.0 and wp.abs(lp[2] + t * lu[2]) <= h and (best < 0.0 or t < best):
            best = t
    elif gtype == 6:  # slab test
        tmin = float(-1e30)
        tmax = float(1e30)
        miss = bool(False)
        for k in range(3):
            o = lp[k]
            u = lu[k]
            s = size[k]
            if wp.abs(u) < 1e-15:
                if o < -s or o > s:
                    miss = True
            else:
                t1 = (-s - o) / u
                t2 = (s - o) / u
                if t1 > t2:
                    tt = t1
                    t1 = t2
                    t2 = tt
                tmin = wp.max(tmin, t1)
                tmax = wp.min(tmax, t2)
        if not miss and tmax >= tmin and tmax >= 0.0:
            best = tmax
            if tmin >= 0.0:
                best = tmin
    return best


@wp.func
def _nearest_point(gtype: int, size: wp.vec3, lp: wp.vec3) -> wp.vec3:
    # sensing._nearest_point (geom frame)
    out = wp.vec3(_clip(lp[0], -size[0], size[0]), _clip(lp[1], -size[1], size[1]),
                  _clip(lp[2], -size[2], size[2]))
    if gtype == 2:
        r = size[0]
        d = wp.length(lp)
        s = 1.0
        if d > r:
            s = r / d
        out = lp * s
    elif gtype == 5:
        r = size[0]
        d = wp.sqrt(lp[0] * lp[0] + lp[1] * lp[1])
        s = 1.0
        if d > r:
            s = r / d
        out = wp.vec3(lp[0] * s, lp[1] * s, _clip(lp[2], -size[1], size[1]))
    return out


@wp.func
def _agent_xpos(qpos: wp.array2d(dtype=float), w: int, j: int, agent_body: wp.array(dtype=int),
                agent_qpos: wp.array2d(dtype=int), body_pos: wp.array(dtype=wp.vec3),
                qpos0: wp.array(dtype=float)) -> wp.vec3:
    # the robot body's position as mj_kinematics computes it for two slide joints
    bp = body_pos[agent_body[j]]
    ax = agent_qpos[j, 0]
    ay = agent_qpos[j, 1]
    return wp.vec3(bp[0] + (qpos[w, ax] - qpos0[ax]), bp[1] + (qpos[w, ay] - qpos0[ay]), bp[2])


@wp.func
def _fold(dist: wp.array4d(dtype=float), gid: wp.array4d(dtype=int), w: int, i: int, k: int,
          c: int, t: float, g: int):
    if dist[w, i, k, c] < 0.0 or t < dist[w, i, k, c]:
        dist[w, i, k, c] = t
        gid[w, i, k, c] = g


@wp.kernel(enable_backward=False)
def sense(qpos: wp.array2d(dtype=float), agent_body: wp.array(dtype=int),
          agent_qpos: wp.array2d(dtype=int), body_pos: wp.array(dtype=wp.vec3),
          qpos0: wp.array(dtype=float), geom_pos: wp.array(dtype=wp.vec3),
          geom_agent: wp.array(dtype=int), geoms: wp.array(dtype=int),
          chan: wp.array(dtype=int), gtype: wp.array(dtype=int),
          gsize: wp.array(dtype=wp.vec3), gbody: wp.array(dtype=int),
          grbound: wp.array(dtype=float), gxpos0: wp.array2d(dtype=wp.vec3),
          gxmat0: wp.array2d(dtype=wp.mat33), vec: wp.array(dtype=wp.vec3),
          bvec: wp.array(dtype=wp.vec3), cutoff: float, radius: float, sensor_range: float,
          sector: int, dist: wp.array4d(dtype=float), gid: wp.array4d(dtype=int),
          power: wp.array4d(dtype=float)):
    """Robot ``i`` of copy ``w``: sensing.cast_rays (sector or ray mode)."""
    w, i = wp.tid()
    R = vec.shape[0]
    for r in range(R):
        for c in range(2):
            dist[w, i, r, c] = -1.0
            gid[w, i, r, c] = -1
            power[w, i, r, c] = 0.0
    p = _agent_xpos(qpos, w, i, agent_body, agent_qpos, body_pos, qpos0)
    for k in range(geoms.shape[0]):
        g = geoms[k]
        if gbody[g] == agent_body[i]:
            continue
        cen = gxpos0[w, g]
        j = geom_agent[g]
        if j >= 0:
            cen = _agent_xpos(qpos, w, j, agent_body, agent_qpos, body_pos, qpos0) + geom_pos[g]
        if wp.length(p - cen) - grbound[g] > cutoff:
            continue
        c = chan[k]
        Rm = gxmat0[w, g]
        Rt = wp.transpose(Rm)
        lp = Rt * (p - cen)
        if sector != 0:
            # 1. the geom's point nearest to the robot centre, in its direction's sector
            q = _nearest_point(gtype[g], gsize[g], lp)
            off = cen + Rm * q - p
            t = wp.length(off)
            if t <= cutoff:
                ux = off[0]
                uy = off[1]
                if t < 1e-12:
                    ux = cen[0] - p[0]
                    uy = cen[1] - p[1]
                best = float(-2.0)
                kk = int(0)
                for r in range(R):
                    dot = ux * vec[r][0] + uy * vec[r][1]
                    if dot > best:
                        best = dot
                        kk = r
                _fold(dist, gid, w, i, kk, c, t, g)
            # 2. the first hits of the two boundary rays (boundary j: sectors j, j + 1)
            for jb in range(R):
                t = _ray_geom(gtype[g], gsize[g], lp, Rt * bvec[jb])
                if t >= 0.0 and t <= cutoff:
                    _fold(dist, gid, w, i, jb, c, t, g)
                    _fold(dist, gid, w, i, (jb + 1) % R, c, t, g)
        else:
            for r in range(R):
                t = _ray_geom(gtype[g], gsize[g], lp, Rt * vec[r])
                if t >= 0.0 and t <= cutoff:
                    _fold(dist, gid, w, i, r, c, t, g)
    for r in range(R):
        for c in range(2):
            d = dist[w, i, r, c]
            if d >= 0.0:
                gap = wp.max(d - radius, 0.0)
                power[w, i, r, c] = _clip(1.0 - gap / sensor_range, 0.0, 1.0)


# ------------------------------------------------------- the rest of the step
@wp.func
def _pos(qpos: wp.array2d(dtype=float), w: int, i: int,
         agent_qpos: wp.array2d(dtype=int)) -> wp.vec2:
    return wp.vec2(qpos[w, agent_qpos[i, 0]], qpos[w, agent_qpos[i, 1]])


@wp.func
def _fault(w: int, qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float),
           agent_qpos: wp.array2d(dtype=int), fprm: wp.array(dtype=float),
           time: wp.array(dtype=float), fault_at: wp.array2d(dtype=float)) -> int:
    # the fault contract of envs/base.py: the state check, then the world check (robot,
    # position and time of a FAULT_LEFT_WORLD into fault_at[w])
    code = int(0)
    for j in range(qpos.shape[1]):
        if not wp.isfinite(qpos[w, j]):
            code = FAULT_NONFINITE
    for j in range(qvel.shape[1]):
        if not wp.isfinite(qvel[w, j]):
            code = FAULT_NONFINITE
    if code == 0:
        for i in range(agent_qpos.shape[0]):
            p = _pos(qpos, w, i, agent_qpos)
            if code == 0 and (p[0] < fprm[F_X_LO] or p[1] < fprm[F_Y_LO] or
                              p[0] > fprm[F_X_HI] or p[1] > fprm[F_Y_HI]):
                code = FAULT_LEFT_WORLD
                fault_at[w, 0] = float(i)
                fault_at[w, 1] = p[0]
                fault_at[w, 2] = p[1]
                fault_at[w, 3] = time[w]
    return code


@wp.func
def _truncated(w: int, n: int, terms: wp.array3d(dtype=float), obs: wp.array2d(dtype=float),
               rew: wp.array(dtype=float), done: wp.array(dtype=int),
               term_obs: wp.array2d(dtype=float)):
    # a physics fault's outputs: truncated, zero rewards and observations
    for i in range(n):
        s = w * n + i
        rew[s] = 0.0
        done[s] = 1
        for t in range(terms.shape[2]):
            terms[w, i, t] = 0.0
        for t in range(obs.shape[1]):
            obs[s, t] = 0.0
            term_obs[s, t] = 0.0


@wp.func
def _behaviours(w: int, qpos: wp.array2d(dtype=float), agent_qpos: wp.array2d(dtype=int),
                offsets: wp.array(dtype=wp.vec2), prm: wp.array(dtype=float),
                fprm: wp.array(dtype=float), M: int, ep: wp.array2d(dtype=float),
                beh: wp.array4d(dtype=float), keeps: wp.array2d(dtype=int)):
    # the behaviour vectors (kernels._bb_core; every robot active) into beh's rows of
    # task.BLOCK, with the infos' copies of f_control and f_bb
    n = agent_qpos.shape[0]
    o_circ = 2  # (task.EPISODE_ARRAYS: goal, circles, ...)
    goal = wp.vec2(ep[w, 0], ep[w, 1])
    rx = float(0.0)
    ry = float(0.0)
    for i in range(n):
        p = _pos(qpos, w, i, agent_qpos)
        rx = rx + p[0]
        ry = ry + p[1]
    ref = wp.vec2(rx / float(n), ry / float(n))
    h = goal - ref
    hn = wp.length(h)
    d0 = 1.0
    d1 = 0.0
    if hn > 1e-9:
        d0 = h[0] / hn
        d1 = h[1] / hn
    r_a = fprm[F_AGENT_RADIUS]
    r_o = fprm[F_OBSTACLE_RADIUS]
    L = fprm[F_ARENA_SIZE]
    for i in range(n):
        keeps[w, i] = 1
        ox = offsets[i][0]
        oy = offsets[i][1]
        beh[w, B_SLOTS, i, 0] = ref[0] + (d0 * ox + (-d1) * oy)
        beh[w, B_SLOTS, i, 1] = ref[1] + (d1 * ox + d0 * oy)
    for i in range(n):
        p = _pos(qpos, w, i, agent_qpos)
        # move to goal
        dg = goal - p
        nn = wp.length(dg)
        m2g = wp.vec2(0.0, 0.0)
        if nn > 1e-9:
            m2g = wp.vec2(prm[0] * (dg[0] / nn), prm[0] * (dg[1] / nn))
        # maintain formation
        ds = wp.vec2(beh[w, B_SLOTS, i, 0], beh[w, B_SLOTS, i, 1]) - p
        dist = wp.length(ds)
        z = _clip((dist - prm[2]) / (prm[3] - prm[2]), 0.0, 1.0)
        mf = wp.vec2(0.0, 0.0)
        if dist > 1e-9:
            mf = wp.vec2(prm[1] * z * (ds[0] / dist), prm[1] * z * (ds[1] / dist))
        # avoid obstacles: circles, then the walls of [0, L] x [0, L]
        sx = float(0.0)
        sy = float(0.0)
        for k in range(M):
            dx = p[0] - ep[w, o_circ + 2 * k]
            dy = p[1] - ep[w, o_circ + 2 * k + 1]
            dist = wp.sqrt(dx * dx + dy * dy)
            mag = _rep(dist - r_o - r_a, prm[5], prm[6], prm[4], prm[10])
            if dist > 1e-9:
                sx = sx + mag * (dx / dist)
                sy = sy + mag * (dy / dist)
        sx = sx + _rep(p[0] - 0.0 - r_a, prm[5], prm[6], prm[4], prm[10])
        sx = sx - _rep(L - p[0] - r_a, prm[5], prm[6], prm[4], prm[10])
        sy = sy + _rep(p[1] - 0.0 - r_a, prm[5], prm[6], prm[4], prm[10])
        sy = sy - _rep(L - p[1] - r_a, prm[5], prm[6], prm[4], prm[10])
        ao = wp.vec2(sx, sy)
        # avoid neighbours
        nx = float(0.0)
        ny = float(0.0)
        for j in range(n):
            if j != i:
                dq = p - _pos(qpos, w, j, agent_qpos)
                dist = wp.length(dq)
                mag = _rep(dist - 2.0 * r_a, prm[8], prm[9], prm[7], prm[10])
                if dist > 1e-9:
                    nx = nx + mag * (dq[0] / dist)
                    ny = ny + mag * (dq[1] / dist)
        an = wp.vec2(nx, ny)
        tot = ((m2g + mf) + ao) + an
        for c in range(2):
            beh[w, B_MOVE_TO_GOAL, i, c] = m2g[c]
            beh[w, B_MAINTAIN_FORMATION, i, c] = mf[c]
            beh[w, B_AVOID_OBSTACLE, i, c] = ao[c]
            beh[w, B_AVOID_NEIGHBOR, i, c] = an[c]
            beh[w, B_TOTAL, i, c] = tot[c]
            beh[w, B_INFO_F_CONTROL, i, c] = beh[w, B_F_CONTROL, i, c]
            beh[w, B_INFO_F_BB, i, c] = tot[c]


@wp.func
def _measure(w: int, qpos: wp.array2d(dtype=float), agent_qpos: wp.array2d(dtype=int),
             fprm: wp.array(dtype=float), M: int, ep: wp.array2d(dtype=float),
             beh: wp.array4d(dtype=float), terms: wp.array3d(dtype=float)) -> wp.vec2:
    # FormationTask._evaluate's measurements (touching_obstacle, formation_displacement,
    # the goal distance, the running sums) into terms' columns; returns (group, fd_now)
    n = agent_qpos.shape[0]
    o_circ = 2  # (task.EPISODE_ARRAYS: goal, circles, prev_pos, travelled, touch_steps,
    o_prev = o_circ + 2 * M  # fd_agent_sum, returns, then fd_sum)
    o_trav = o_prev + 2 * n
    o_touch = o_trav + n
    o_fda = o_touch + n
    goal = wp.vec2(ep[w, 0], ep[w, 1])
    r_a = fprm[F_AGENT_RADIUS]
    r_o = fprm[F_OBSTACLE_RADIUS]
    L = fprm[F_ARENA_SIZE]
    tol = 1e-3
    group = int(0)
    fd_now = float(0.0)
    for i in range(n):
        p = _pos(qpos, w, i, agent_qpos)
        dp = p - wp.vec2(ep[w, o_prev + 2 * i], ep[w, o_prev + 2 * i + 1])
        ep[w, o_trav + i] = ep[w, o_trav + i] + wp.length(dp)
        ep[w, o_prev + 2 * i] = p[0]
        ep[w, o_prev + 2 * i + 1] = p[1]
        dist = wp.length(p - goal)
        touch = int(0)
        for k in range(M):
            dx = p[0] - ep[w, o_circ + 2 * k]
            dy = p[1] - ep[w, o_circ + 2 * k + 1]
            if wp.sqrt(dx * dx + dy * dy) - r_o - r_a <= tol:
                touch = 1
        if p[0] - r_a <= tol or p[0] + r_a >= L - tol or p[1] - r_a <= tol or \
                p[1] + r_a >= L - tol:
            touch = 1
        if touch != 0:
            ep[w, o_touch + i] = ep[w, o_touch + i] + 1.0
        fd = wp.length(wp.vec2(beh[w, B_SLOTS, i, 0], beh[w, B_SLOTS, i, 1]) - p)
        ep[w, o_fda + i] = ep[w, o_fda + i] + fd
        fd_now = fd_now + fd
        reached = int(0)
        if dist <= fprm[F_GOAL_RADIUS]:
            reached = 1
            group = 1
        terms[w, i, DISTANCE_TO_GOAL] = dist
        terms[w, i, FORMATION_DISPLACEMENT] = fd
        terms[w, i, COLLISION] = float(touch)
        terms[w, i, REACHED_GOAL] = float(reached)
    return wp.vec2(float(group), fd_now / float(n))


@wp.func
def _rewards(w: int, n: int, group: int, last: int, fd_total: float,
             fprm: wp.array(dtype=float), o_ret: int, ep: wp.array2d(dtype=float),
             terms: wp.array3d(dtype=float), rew: wp.array(dtype=float),
             done: wp.array(dtype=int)):
    # the reward terms of FormationTask._evaluate (eq. 3.2-3.6) into terms' reward
    # columns, their sum into REWARD, the returns (ep from o_ret) and the slots' rewards
    for i in range(n):
        r_arg = float(0.0)
        if terms[w, i, REACHED_GOAL] > 0.5:
            r_arg = fprm[F_K_ARG]
        r_grg = float(0.0)
        if group != 0:
            r_grg = fprm[F_K_GRG]
        r_oc = float(0.0)
        if terms[w, i, COLLISION] > 0.5:
            r_oc = -fprm[F_K_OC]
        r_fd = float(0.0)
        if last != 0:
            r_fd = -fprm[F_K_FD] * fd_total
        terms[w, i, REWARD_ARG] = r_arg
        terms[w, i, REWARD_GRG] = r_grg
        terms[w, i, REWARD_OC] = r_oc
        terms[w, i, REWARD_FD] = r_fd
        rr = ((r_arg + r_grg) + r_oc) + r_fd
        terms[w, i, REWARD] = rr
        ep[w, o_ret + i] = ep[w, o_ret + i] + rr
        rew[w * n + i] = rr
        done[w * n + i] = last


@wp.func
def _observe(w: int, n: int, beh: wp.array4d(dtype=float), power: wp.array4d(dtype=float),
             qpos: wp.array2d(dtype=float), agent_qpos: wp.array2d(dtype=int),
             ep: wp.array2d(dtype=float), fprm: wp.array(dtype=float), goal_distance: int,
             obs: wp.array2d(dtype=float)):
    # observations (FormationTask._observe, in task.OBSERVATION's layout): the behaviour
    # vectors, the sensors from _NB, with goal_distance the distance from the robot's
    # centre to the goal / arena_size right after them (kernels._observe_rows), the id last
    R = power.shape[2]
    D = obs.shape[1]
    idv = float(wp.max(n - 1, 1))
    goal = wp.vec2(ep[w, 0], ep[w, 1])  # (task.EPISODE_ARRAYS: the goal first)
    for i in range(n):
        s = w * n + i
        for k in range(4):
            obs[s, 2 * k] = _clip(beh[w, k, i, 0], -10.0, 10.0)
            obs[s, 2 * k + 1] = _clip(beh[w, k, i, 1], -10.0, 10.0)
        for r in range(R):
            obs[s, _NB + 2 * r] = power[w, i, r, 0]
            obs[s, _NB + 2 * r + 1] = power[w, i, r, 1]
        if goal_distance != 0:
            dist = wp.length(_pos(qpos, w, i, agent_qpos) - goal)
            obs[s, _NB + 2 * R] = _clip(dist / fprm[F_ARENA_SIZE], -10.0, 10.0)
        obs[s, D - 1] = float(i) / idv


@wp.func
def _episode_end(w: int, n: int, M: int, group: int, steps: wp.array(dtype=int),
                 straight: wp.array(dtype=float), ep: wp.array2d(dtype=float),
                 obs: wp.array2d(dtype=float), term_obs: wp.array2d(dtype=float),
                 metrics: wp.array3d(dtype=float)):
    # the last step's terminal observations and task.METRICS rows (episode_metrics)
    o_trav = 2 + 2 * M + 2 * n  # (task.EPISODE_ARRAYS)
    o_touch = o_trav + n
    o_fda = o_touch + n
    o_ret = o_fda + n
    T = float(wp.max(steps[w], 1))
    for i in range(n):
        s = w * n + i
        for t in range(obs.shape[1]):
            term_obs[s, t] = obs[s, t]
        metrics[w, i, M_SUCCESS] = float(group)
        metrics[w, i, M_PATH_RATIO] = ep[w, o_trav + i] / wp.max(straight[w], 1e-9)
        metrics[w, i, M_OBSTACLE_COLLISION_FREQUENCY] = ep[w, o_touch + i] / T
        metrics[w, i, M_AVG_FORMATION_DISPLACEMENT] = ep[w, o_fda + i] / T
        metrics[w, i, M_EPISODE_LENGTH] = float(steps[w])
        metrics[w, i, M_MEAN_REWARD] = ep[w, o_ret + i] / T


@wp.kernel(enable_backward=False)
def post(qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float),
         agent_qpos: wp.array2d(dtype=int), offsets: wp.array(dtype=wp.vec2),
         prm: wp.array(dtype=float), fprm: wp.array(dtype=float), n_obstacles: int,
         max_steps: int, fd_mode: int, goal_distance: int, power: wp.array4d(dtype=float),
         ep: wp.array2d(dtype=float), steps: wp.array(dtype=int),
         straight: wp.array(dtype=float), beh: wp.array4d(dtype=float),
         keeps: wp.array2d(dtype=int), terms: wp.array3d(dtype=float),
         obs: wp.array2d(dtype=float), rew: wp.array(dtype=float),
         flags: wp.array2d(dtype=int), done: wp.array(dtype=int),
         term_obs: wp.array2d(dtype=float), metrics: wp.array3d(dtype=float),
         time: wp.array(dtype=float), fault_at: wp.array2d(dtype=float)):
    """Copy ``w``: kernels.post_physics_kernel after the sensing (behaviour vectors,
    evaluation, rewards, observations), the physics checks of envs/base.py's fault
    contract (non-finite ``qpos`` / ``qvel``, then a robot outside the world bounds of
    ``fprm``, task.TASK_FLOATS: the code in ``flags[w, 0]``, robot, position and time
    of a FAULT_LEFT_WORLD in ``fault_at (K, 4)``; the episode truncated with zero
    observations) and, on the episode's last step, ``term_obs`` and ``metrics (K, n,
    len(task.METRICS))``. ``flags (K, 3)``: physics fault, group at goal, last step;
    ``done (K n)``: the slots' SB3 dones. ``goal_distance`` (0 or 1): the observation
    has the goal-distance slot (``FormationConfig.observe_goal_distance``)."""
    w = wp.tid()
    n = agent_qpos.shape[0]
    M = n_obstacles
    code = _fault(w, qpos, qvel, agent_qpos, fprm, time, fault_at)
    steps[w] = steps[w] + 1
    if code != 0:  # physics fault: truncated, zero observations (batch._post_copy)
        flags[w, 0] = code
        flags[w, 1] = 0
        flags[w, 2] = 0
        _truncated(w, n, terms, obs, rew, done, term_obs)
        return
    flags[w, 0] = 0
    _behaviours(w, qpos, agent_qpos, offsets, prm, fprm, M, ep, beh, keeps)
    gf = _measure(w, qpos, agent_qpos, fprm, M, ep, beh, terms)
    group = int(gf[0])
    fd_now = gf[1]
    o_fds = 2 + 2 * M + 6 * n  # (task.EPISODE_ARRAYS: fd_sum, the last element)
    ep[w, o_fds] = ep[w, o_fds] + fd_now
    last = int(0)
    if group != 0 or steps[w] >= max_steps:
        last = 1
    fd_total = fd_now
    if fd_mode == FD_MEAN:
        fd_total = ep[w, o_fds] / float(steps[w])
    elif fd_mode == FD_SUM:
        fd_total = ep[w, o_fds]
    _rewards(w, n, group, last, fd_total, fprm, o_fds - n, ep, terms, rew, done)
    _observe(w, n, beh, power, qpos, agent_qpos, ep, fprm, goal_distance, obs)
    flags[w, 1] = group
    flags[w, 2] = last
    if last != 0:
        _episode_end(w, n, M, group, steps, straight, ep, obs, term_obs, metrics)


@wp.kernel(enable_backward=False)
def reset(flags: wp.array2d(dtype=int), force: int, qpos: wp.array2d(dtype=float),
          qvel: wp.array2d(dtype=float), qacc_warmstart: wp.array2d(dtype=float),
          time: wp.array(dtype=float), mocap_pos: wp.array2d(dtype=wp.vec3),
          mocap_quat: wp.array2d(dtype=wp.quat), ep: wp.array2d(dtype=float),
          beh: wp.array4d(dtype=float), gxpos0: wp.array2d(dtype=wp.vec3),
          gxmat0: wp.array2d(dtype=wp.mat33), obs: wp.array2d(dtype=float),
          steps: wp.array(dtype=int), straight: wp.array(dtype=float),
          s_qpos: wp.array2d(dtype=float), s_qvel: wp.array2d(dtype=float),
          s_time: wp.array(dtype=float), s_mocap_pos: wp.array2d(dtype=wp.vec3),
          s_mocap_quat: wp.array2d(dtype=wp.quat), s_ep: wp.array2d(dtype=float),
          s_total: wp.array3d(dtype=float), s_gxpos0: wp.array2d(dtype=wp.vec3),
          s_gxmat0: wp.array2d(dtype=wp.mat33), s_obs: wp.array2d(dtype=float),
          s_straight: wp.array(dtype=float)):
    """Copies whose episode ended (``flags[w, 0]`` or ``flags[w, 2]``; every copy with
    ``force``) start the next one: the staged state ``s_*`` of the env's ``reset``
    (``qpos``, ``qvel``, time, mocap poses, episode arrays, ``F_bb``, geom poses,
    observations), the solver started cold as after ``mj_resetData``."""
    w = wp.tid()
    if force == 0 and flags[w, 0] == 0 and flags[w, 2] == 0:
        return
    for j in range(qpos.shape[1]):
        qpos[w, j] = s_qpos[w, j]
    for j in range(qvel.shape[1]):
        qvel[w, j] = s_qvel[w, j]
        qacc_warmstart[w, j] = 0.0
    time[w] = s_time[w]
    for j in range(mocap_pos.shape[1]):
        mocap_pos[w, j] = s_mocap_pos[w, j]
        mocap_quat[w, j] = s_mocap_quat[w, j]
    for j in range(ep.shape[1]):
        ep[w, j] = s_ep[w, j]
    n = s_total.shape[1]
    for i in range(n):
        beh[w, B_TOTAL, i, 0] = s_total[w, i, 0]
        beh[w, B_TOTAL, i, 1] = s_total[w, i, 1]
    for g in range(gxpos0.shape[1]):
        gxpos0[w, g] = s_gxpos0[w, g]
        gxmat0[w, g] = s_gxmat0[w, g]
    for i in range(n):
        s = w * n + i
        for t in range(obs.shape[1]):
            obs[s, t] = s_obs[s, t]
    steps[w] = 0
    straight[w] = s_straight[w]
