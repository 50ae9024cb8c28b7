"""The formation task's step for many copies at once, in numpy.

Used by :class:`mjrescue.envs.batched.BatchedVecEnv` for
:class:`~mjrescue.envs.formation.FormationParallelEnv` copies whose config it
covers (:func:`supported`: the unit-center reference with fixed slots, the
study's set-up, any formation shape, residual or not, Box or Discrete). It mirrors
``FormationParallelEnv._controls`` / ``_sense`` / ``_evaluate`` / ``_observe`` and
the bookkeeping of :class:`~mjrescue.envs.vec.ParallelVecEnv`, over arrays of
shape ``(copies, agents, ...)``; ``tests/test_batched.py`` checks it against
single envs step by step, so a change to the task shows up there.

In formation every robot of a copy ends its episode at the same step (the group
reaches the goal, or the time limit), so no slot ever sits idle. Between resets
the copies' Python attributes (``behaviors``, ``travelled``, ...) are not kept up
to date; their ``MjData`` is (``qpos``, ``qvel``, ``time``).
"""

from __future__ import annotations

import time
import warnings

import mujoco
import numpy as np

from mjrescue.agents.formation_control import (BEHAVIORS, clip_norm, combine_behaviors,
                                              combine_forces)

from .base import PhysicalParallelEnv
from .formation import DISCRETE_FORCES, OBS_LIMIT, FormationParallelEnv

_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
#: class attributes a subclass may set and still take the vectorized step
_PHYSICS_ATTRS = {"timestep", "frame_skip"}


def supported(env) -> bool:
    """Whether the vectorized step covers this env (else the copies' own hooks run)."""
    if not isinstance(env, FormationParallelEnv):
        return False
    for cls in type(env).__mro__:  # subclasses may change the physics split, nothing else
        if cls is FormationParallelEnv:
            break
        if {k for k in vars(cls) if not k.startswith("__")} - _PHYSICS_ATTRS:
            return False
    c = env.config
    if c.reference != "unit-center" or c.assignment != "fixed":
        return False
    cls = type(env)
    return cls._before_physics is PhysicalParallelEnv._before_physics


def _norm(x: np.ndarray, axis: int = -1, keepdims: bool = False) -> np.ndarray:
    return np.linalg.norm(x, axis=axis, keepdims=keepdims)


def _repulsion(gap, sphere, margin, gain, inside):
    lin = (sphere - gap) / (sphere - margin)
    return gain * np.where(gap > sphere, 0.0, np.where(gap > margin, lin, inside))


def behavior_vectors(pos, goal, act, *, radius, circles, circle_radius, arena, offsets, p):
    """``behavior_vectors`` of :mod:`mjrescue.agents.formation_control` for ``(K, n, 2)``
    positions (unit-center reference, fixed slots)."""
    K, n, _ = pos.shape
    cnt = act.sum(axis=1)
    any_act = cnt > 0
    ref = (pos * act[..., None]).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    # the single env takes pos[act].mean(axis=0): same numbers when all are active
    full = act.all(axis=1)
    ref[full] = pos[full].mean(axis=1)
    h = goal - ref
    hn = _norm(h)
    ok = hn > 1e-9
    d = np.where(ok[:, None], h / np.where(ok, hn, 1.0)[:, None], np.array([1.0, 0.0]))
    world = np.empty_like(pos)
    # R = [[d0, -d1], [d1, d0]]; world = ref + R @ offset (as (R @ offsets.T).T)
    world[..., 0] = d[:, None, 0] * offsets[None, :, 0] + (-d[:, None, 1]) * offsets[None, :, 1]
    world[..., 1] = d[:, None, 1] * offsets[None, :, 0] + d[:, None, 0] * offsets[None, :, 1]
    world += ref[:, None, :]
    keeps = act & any_act[:, None]
    slots = np.where(keeps[..., None], world, pos)

    dg = goal[:, None, :] - pos
    ng = _norm(dg, keepdims=True)
    m2g = p.goal_gain * np.divide(dg, ng, out=np.zeros_like(dg), where=ng > 1e-9)

    ds = slots - pos
    dist = _norm(ds, keepdims=True)
    z = np.clip((dist - p.dead_zone) / (p.controlled_zone - p.dead_zone), 0.0, 1.0)
    unit = np.divide(ds, dist, out=np.zeros_like(ds), where=dist > 1e-9)
    mf = p.formation_gain * z * unit
    mf[~keeps] = 0.0

    ao = np.zeros_like(pos)
    if circles.shape[1]:
        dc = pos[:, :, None, :] - circles[:, None, :, :]
        dcn = _norm(dc)
        gap = dcn - circle_radius - radius
        mag = _repulsion(gap, p.obstacle_sphere, p.obstacle_margin, p.obstacle_gain,
                         p.inside_gain)
        u = np.divide(dc, dcn[..., None], out=np.zeros_like(dc), where=dcn[..., None] > 1e-9)
        ao += (mag[..., None] * u).sum(axis=2)
    W, H = arena
    for axis, hi in ((0, W), (1, H)):
        g_lo = pos[..., axis] - 0.0 - radius
        g_hi = hi - pos[..., axis] - radius
        ao[..., axis] += _repulsion(g_lo, p.obstacle_sphere, p.obstacle_margin,
                                    p.obstacle_gain, p.inside_gain)
        ao[..., axis] -= _repulsion(g_hi, p.obstacle_sphere, p.obstacle_margin,
                                    p.obstacle_gain, p.inside_gain)

    dn = pos[:, :, None, :] - pos[:, None, :, :]
    dnn = _norm(dn)
    mag = _repulsion(dnn - 2 * radius, p.neighbor_sphere, p.neighbor_margin, p.neighbor_gain,
                     p.inside_gain)
    mask = act[:, :, None] & act[:, None, :] & ~np.eye(n, dtype=bool)[None]
    mag = np.where(mask, mag, 0.0)
    u = np.divide(dn, dnn[..., None], out=np.zeros_like(dn), where=dnn[..., None] > 1e-9)
    an = (mag[..., None] * u).sum(axis=2)
    an[~act] = 0.0

    out = {"move_to_goal": m2g, "maintain_formation": mf, "avoid_obstacle": ao,
           "avoid_neighbor": an}
    return combine_behaviors(out, act, slots, keeps)


class FormationBatch:
    """Vectorized step of a :class:`BatchedVecEnv` over formation copies."""

    def __init__(self, venv):
        self.v = venv
        e0 = venv.envs[0]
        c = self.c = e0.config
        K, n = venv.n_copies, venv.n_agents
        self.K, self.n = K, n
        self.offsets = e0.offsets
        self.radius = c.agent_radius
        self.L = c.arena_size
        self.nu = e0.model.nu
        self.agent_ctrl = e0.index.agent_ctrl  # (n, 2) ctrl ids
        self.agent_qpos = e0.index.agent_qpos
        self.agent_qvel = e0.index.agent_qvel
        self.agent_geom = e0.index.agent_geom
        self.qpos_at = 1  # FULLPHYSICS: time, qpos, qvel, ...
        self.qvel_at = 1 + e0.model.nq
        self.obs_dim = e0._obs_spaces[e0.possible_agents[0]].shape[0]
        self.M = c.n_obstacles
        self.pos = np.zeros((K, n, 2))
        self.goal = np.zeros((K, 2))
        self.circles = np.zeros((K, self.M, 2))
        self.active = np.ones((K, n), dtype=bool)
        self.prev_pos = np.zeros((K, n, 2))
        self.travelled = np.zeros((K, n))
        self.touch_steps = np.zeros((K, n))
        self.fd_agent_sum = np.zeros((K, n))
        self.fd_sum = np.zeros(K)
        self.returns_env = np.zeros((K, n))
        self.steps = np.zeros(K, dtype=np.int64)
        self.straight = np.zeros(K)
        self.total = np.zeros((K, n, 2))
        self.behav = None
        self.gxpos0 = np.zeros((K, e0.model.ngeom, 3))
        self.gxmat0 = np.zeros((K, e0.model.ngeom, 9))
        self.agent_z = np.zeros((K, n))

    # -------------------------------------------------------------- episodes
    def load(self, k: int) -> None:
        """Take copy ``k``'s freshly reset episode into the arrays."""
        e = self.v.envs[k]
        self.pos[k] = e.positions()
        self.goal[k] = e.goal
        self.circles[k] = np.asarray(e.circles).reshape(-1, 2)
        self.active[k] = e.active
        self.prev_pos[k] = e._prev_pos
        self.travelled[k] = 0.0
        self.touch_steps[k] = 0.0
        self.fd_agent_sum[k] = 0.0
        self.fd_sum[k] = 0.0
        self.returns_env[k] = 0.0
        self.steps[k] = 0
        self.straight[k] = e.straight_distance
        self.total[k] = e.behaviors["total"]
        self.gxpos0[k] = e.data.geom_xpos
        self.gxmat0[k] = e.data.geom_xmat
        self.agent_z[k] = e.data.geom_xpos[self.agent_geom, 2]
        m = e.model
        mujoco.mj_getState(m, e.data, self.v._state0[k], _SPEC)
        mujoco.mj_getState(m, e.data, self.v._ctrl[k, 0], mujoco.mjtState.mjSTATE_USER)

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray):
        v, c, K, n = self.v, self.c, self.K, self.n
        acts = np.asarray(actions).reshape(K, n, -1)
        if c.discrete:
            a = acts.reshape(K, n).astype(np.int64)
            if a.min() < 0 or a.max() > 4:
                raise ValueError(f"discrete actions must be integers in [0, 4], got {a}")
            f_rl = DISCRETE_FORCES[a]
        else:
            f_rl = acts.astype(np.float64)
            if not np.isfinite(f_rl).all():
                raise ValueError("actions have NaN or infinite values")
            f_rl = np.minimum(np.maximum(f_rl, -1.0), 1.0)
        u = combine_forces(self.total, f_rl) if c.residual else clip_norm(f_rl)
        u[~self.active] = 0.0
        f_control = u
        u = np.clip(u, -1.0, 1.0)
        u[~self.active] = 0.0
        v._ctrl[:, 0, self.agent_ctrl[:, 0]] = u[..., 0]
        v._ctrl[:, 0, self.agent_ctrl[:, 1]] = u[..., 1]

        m = v.model
        t0 = v._state0[:, 0].copy()
        v.rollout_all()
        final = v._traj[:, -1]
        lag = v._traj[:, -2] if v.frame_skip > 1 else v._state0
        t_expected = t0 + v.frame_skip * m.opt.timestep
        qp = final[:, self.qpos_at:self.qpos_at + m.nq]
        qv = final[:, self.qvel_at:self.qvel_at + m.nv]
        bad = ~(np.isfinite(qp).all(axis=1) & np.isfinite(qv).all(axis=1))
        bad |= np.abs(final[:, 0] - t_expected) > 1e-6 * np.maximum(1.0, np.abs(t_expected))
        v._state0[:] = final
        pos = qp[:, self.agent_qpos]  # (K, n, 2)
        lag_pos = lag[:, self.qpos_at:self.qpos_at + m.nq][:, self.agent_qpos]
        self.steps += 1

        # sensing from the poses of the state before the last physics step
        s = v._sensor
        v._gxpos[:] = self.gxpos0
        v._gxmat[:] = self.gxmat0
        v._gxpos[:, self.agent_geom, :2] = lag_pos
        v._pnt[..., :2] = lag_pos
        v._pnt[..., 2] = self.agent_z
        from .sensing import cast_rays

        cast_rays(v._pnt, self.active, s.agent_body, s.directions, s.geoms, s.chan, s.gtype,
                  s.gsize, s.gbody, s.grbound, v._gxpos, v._gxmat, s.cutoff, s.radius,
                  s.sensor_range, v._dist, v._gid, v._pow)
        act = self.active.copy()
        b = behavior_vectors(pos, self.goal, act, radius=c.agent_radius, circles=self.circles,
                             circle_radius=c.obstacle_radius, arena=(self.L, self.L),
                             offsets=self.offsets, p=c.bb)
        self.total = b["total"]

        # evaluate
        step_len = _norm(pos - self.prev_pos)
        self.travelled += np.where(act, step_len, 0.0)
        self.prev_pos = pos.copy()
        dist = _norm(pos - self.goal[:, None, :])
        tol = 1e-3
        touch = np.zeros((K, n), dtype=bool)
        if self.M:
            dc = _norm(pos[:, :, None, :] - self.circles[:, None, :, :])
            touch |= (dc - c.obstacle_radius - c.agent_radius <= tol).any(axis=2)
        touch |= ((pos - c.agent_radius <= tol) | (pos + c.agent_radius >= self.L - tol)).any(2)
        touch &= act
        self.touch_steps += touch
        fd = np.where(b["keeps"], _norm(b["slots"] - pos), 0.0)
        self.fd_agent_sum += fd
        cnt = act.sum(axis=1)
        fd_mean = np.where(cnt > 0, (fd * act).sum(axis=1) / np.maximum(cnt, 1), 0.0)
        full = act.all(axis=1)
        fd_mean[full] = fd[full].mean(axis=1)
        self.fd_sum += fd_mean
        reached = (dist <= c.goal_radius) & act
        group = reached.any(axis=1)
        last = group | (self.steps >= c.max_steps)
        fd_total = self.fd_sum if c.fd_reduction == "sum" else self.fd_sum / self.steps
        r_arg = np.where(reached, c.k_arg, 0.0)
        r_grg = np.where(group, c.k_grg, 0.0)[:, None] * np.ones((1, n))
        r_oc = np.where(touch, -c.k_oc, 0.0)
        r_fd = np.where(last, -c.k_fd * fd_total, 0.0)[:, None] * np.ones((1, n))
        r = r_arg + r_grg + r_oc + r_fd
        self.returns_env += r
        limit = self.steps >= c.max_steps
        trunc = (limit[:, None] & ~group[:, None]) | bad[:, None]
        trunc = np.broadcast_to(trunc, (K, n))
        term = np.broadcast_to(group[:, None], (K, n)) & ~bad[:, None]
        r = np.where(bad[:, None], 0.0, r)

        # observations
        o = np.empty((K, n, self.obs_dim))
        for k, name in enumerate(BEHAVIORS):
            o[..., 2 * k:2 * k + 2] = b[name]
        nb = 2 * len(BEHAVIORS)
        o[..., nb:-1] = v._pow.reshape(K, n, -1)
        o[..., -1] = np.arange(n) / max(n - 1, 1)
        obs = np.clip(o.astype(np.float32), -OBS_LIMIT, OBS_LIMIT)
        obs[bad] = 0.0
        self.pos = pos

        # sync the copies' data and bookkeeping, ParallelVecEnv's rules
        N = v.num_envs
        rews = r.reshape(N).astype(np.float32)
        dones = (term | trunc).reshape(N).copy()
        v._returns += r.reshape(N)
        v._lengths += 1
        v._obs[:] = obs.reshape(N, -1)
        infos: list[dict] = []
        # the per-agent info values as Python objects, converted once for all copies
        # (indexing numpy scalars one by one cost more than the physics at 1024 copies);
        # f_bb / f_control rows are views of this step's own fresh arrays
        f_bb = b["total"].copy()
        f_ctl = np.array(f_control, dtype=np.float64, copy=True)
        l_arg, l_grg, l_oc, l_fd = r_arg.tolist(), r_grg.tolist(), r_oc.tolist(), r_fd.tolist()
        l_touch, l_reached, l_dist, l_disp = touch.tolist(), reached.tolist(), dist.tolist(), \
            fd.tolist()
        l_bad, l_last, l_steps = bad.tolist(), last.tolist(), self.steps.tolist()
        envs = v.envs
        for k in range(K):
            e = envs[k]
            mujoco.mj_setState(m, e.data, final[k], _SPEC)
            e.steps = l_steps[k]
            if l_bad[k]:
                err = (f"non-finite state or MuJoCo reset after a diverging step at "
                       f"t={final[k, 0]:.3f}s")
                warnings.warn(f"{type(e).__name__}: physics error, episode truncated: {err}",
                              RuntimeWarning, stacklevel=3)
                mujoco.mj_resetData(m, e.data)
                mujoco.mj_forward(m, e.data)
                for i in range(n):
                    infos.append({"physics_error": err, "active": True})
                self._end_copy(k, infos, term[k], trunc[k])
                continue
            a_arg, a_grg, a_oc, a_fd = l_arg[k], l_grg[k], l_oc[k], l_fd[k]
            a_touch, a_reached, a_dist, a_disp = l_touch[k], l_reached[k], l_dist[k], l_disp[k]
            for i in range(n):
                inf = {
                    "reward_arg": a_arg[i], "reward_grg": a_grg[i],
                    "reward_oc": a_oc[i], "reward_fd": a_fd[i],
                    "collision": a_touch[i], "reached_goal": a_reached[i],
                    "distance_to_goal": a_dist[i],
                    "formation_displacement": a_disp[i],
                    "f_bb": f_bb[k, i], "f_control": f_ctl[k, i],
                    "active": True,
                }
                if l_last[k]:
                    inf["episode_metrics"] = self._metrics(k, i, bool(group[k]))
                infos.append(inf)
            if l_last[k]:
                self._end_copy(k, infos, term[k], trunc[k])
        return v._obs.copy(), rews, dones, infos

    def _metrics(self, k: int, i: int, success: bool) -> dict:
        T = max(int(self.steps[k]), 1)
        out = {
            "success": float(success),
            "path_ratio": float(self.travelled[k, i] / max(self.straight[k], 1e-9)),
            "obstacle_collision_frequency": float(self.touch_steps[k, i] / T),
            "avg_formation_displacement": float(self.fd_agent_sum[k, i] / T),
            "episode_length": float(self.steps[k]),
            "mean_reward": float(self.returns_env[k, i] / T),
        }
        if success:
            out["iterations_to_goal"] = float(self.steps[k])
        return out

    def _end_copy(self, k: int, infos: list[dict], term, trunc) -> None:
        v, n = self.v, self.n
        sl = slice(k * n, (k + 1) * n)
        metrics = []
        for i in range(n):
            s = k * n + i
            inf = infos[s]
            inf["terminal_observation"] = np.array(v._obs[s])
            inf["TimeLimit.truncated"] = bool(trunc[i]) and not bool(term[i])
            if "episode_metrics" in inf:
                metrics.append(inf["episode_metrics"])
        ep = {"r": float(np.mean(v._returns[sl])), "l": int(v._lengths[k]),
              "t": round(time.time() - v._t0, 6)}
        for key in sorted({kk for mm in metrics for kk in mm}):
            ep[key] = float(np.mean([mm[key] for mm in metrics if key in mm]))
        infos[k * n]["episode"] = ep
        e = v.envs[k]
        e.agents = []
        e.active[:] = False
        reset_infos = v._reset_copy(k)
        for i in range(n):
            infos[k * n + i]["reset_info"] = reset_infos[i]
