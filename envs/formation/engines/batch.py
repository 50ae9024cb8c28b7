"""The formation task's step for many copies at once, compiled.

Used by :class:`mjrescue.envs.batched.BatchedVecEnv` for
:class:`~mjrescue.envs.formation.env.FormationParallelEnv` copies whose config it
covers (:func:`supported`: the unit-center reference with fixed slots, the
study's set-up, any formation shape, residual or not, Box or Discrete). A step is
two compiled calls around the batched physics:

- :func:`batch_controls`: the single env's :func:`~.kernels.controls_kernel`
  (finite check and box clipping of the actions, the study's Algorithm 2, the
  motor commands) for every copy, writing the rollout's control rows;
- :func:`batch_post` (or :func:`batch_post_all`: the copies over numba's threads
  with ``prange``, from :data:`PARALLEL_FROM` copies when the VecEnv has threads):
  for every copy, the poses the single env senses from (those of the state before
  the last physics step, computed with MuJoCo's own arithmetic for the slide joints),
  then the single env's :func:`~.kernels.post_physics_kernel` (rays, behaviour
  vectors, touching, formation displacement, rewards, running sums, observations,
  the goal distance among them where the config observes it) on
  the copy's rows of the batch's arrays.

So each copy runs the very kernels of the single env on the same inputs, and
``tests/platform/test_batched.py`` checks the trajectories against single envs (equal to
the bit where no contact is made; with contacts the cold-started solver, see
:mod:`mjrescue.envs.batched`, agrees to its tolerance). What is left in Python is
the VecEnv API: SB3's per-agent info dicts (none with ``step_infos=False``), episode
ends and resets.

In formation every robot of a copy ends its episode at the same step (the group
reaches the goal, or the time limit), so no slot ever sits idle. Between resets
the copies' Python attributes (``behaviors``, ``travelled``, ...) are not kept up
to date; their ``MjData`` (``qpos``, ``qvel``, ``time``) and step count are.
"""

from __future__ import annotations

import math
import os
import threading
import time
import warnings

import mujoco
import numba
import numpy as np

from ...base import (_BAD_WARNING_IDS, FAULT_LEFT_WORLD, FAULT_NONFINITE, expected_times,
                    outside_world)
from ...calls import address_table, f64s
from ..env import DISCRETE_FORCES, FormationParallelEnv
from ..task import (B_F_CONTROL, B_INFO_F_BB, B_INFO_F_CONTROL, B_TOTAL, REWARD, STEP_TERMS,
                   episode_layout, episode_metrics, step_info)
from . import choose
from .kernels import controls_kernel, post_physics_kernel
from .single import engine_reference

_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
#: copies from which the post-physics kernel spreads the copies over threads
PARALLEL_FROM = 16

# numba's threading layer for batch_post_all, unless the user chose one: ``workqueue``
# (numba's own). Its default on Linux, OpenMP (GNU), busy-waits for the other threads
# of a parallel region, and on a machine whose cores other processes hold that wait
# costs more than the work: at 64 copies, medians of 15 interleaved rounds under a
# load average of 15 on 2 cores, 1449 us per copy-step with OpenMP against 224 us
# serial and 102 us with workqueue (1024 copies: 197, 149 and 113 us). The layer is
# process-wide and chosen at the first parallel call; nothing else in mjrescue runs
# one. Workqueue is not safe to enter from two threads at once: _PARALLEL_LOCK
# serializes the calls.
if not os.environ.get("NUMBA_THREADING_LAYER") and numba.config.THREADING_LAYER == "default":
    numba.config.THREADING_LAYER = "workqueue"
_PARALLEL_LOCK = threading.Lock()


def supported(env) -> bool:
    """Whether the batched engines cover this env (:func:`.choose`'s ``batch``; else
    the copies' own hooks run)."""
    if not isinstance(env, FormationParallelEnv):
        return False
    return choose(env, engine_reference(type(env))).batch


@numba.njit(cache=True)
def batch_controls(f_rl, check, lo, hi, beh, active, residual, ctrl, agent_ctrl, u):
    """:func:`controls_kernel` for every copy: ``f_rl (K, n, 2)``, ``beh (K, 9, n, 2)``
    (task.BLOCK's rows: reads the total, writes f_control), ``ctrl (K, 1,
    nuser)`` the rollout's control rows. With ``check``, every copy's actions are
    checked first: returns ``k * n + i`` of the first non-finite one (nothing
    written), else -1."""
    K, n = f_rl.shape[0], f_rl.shape[1]
    if check:
        for k in range(K):
            for i in range(n):
                if active[k, i]:
                    for c in range(2):
                        if not math.isfinite(f_rl[k, i, c]):
                            return k * n + i
    for k in range(K):
        controls_kernel(f_rl[k], check, lo, hi, beh[k, B_TOTAL], active[k], residual,
                        ctrl[k, 0], agent_ctrl, beh[k, B_F_CONTROL], u[k])
    return -1


@numba.njit(cache=True, nogil=True)
def _post_copy(k, final, lag, qpos_at, nq, nv, t_expected, body_pos, qpos0, geom_pos,
               agent_body, agent_geom, agent_qpos, gxpos0, gxmat0, xs, gxpos, active, ep,
               steps, ints, floats, prm, dist, gid, pw, pnt, warn, warn_ids, warn_counts,
               beh, keeps, terms, obs, flags, bounds):
    row = final[k]
    # the fault contract of envs/base.py: the state check, then the world check
    code = 0
    if not abs(row[0] - t_expected[k]) <= 1e-6 * max(1.0, abs(t_expected[k])):
        code = FAULT_NONFINITE
    for j in range(qpos_at, qpos_at + nq + nv):
        if not math.isfinite(row[j]):
            code = FAULT_NONFINITE
    if code == 0:
        for i in range(agent_qpos.shape[0]):
            if active[k, i] and outside_world(row[qpos_at + agent_qpos[i, 0]],
                                              row[qpos_at + agent_qpos[i, 1]], bounds):
                code = FAULT_LEFT_WORLD
                break
    if code != 0:  # physics fault: the caller truncates the episode
        flags[k, 0] = code
        flags[k, 1] = 0
        flags[k, 2] = 0
        obs[k, :, :] = 0.0
        terms[k, :, :] = 0.0
        return
    flags[k, 0] = 0
    steps[k] += 1
    # the poses mj_step leaves in data: kinematics of the state before the last
    # physics step (slide joints along x and y: xpos = body_pos + (qpos - qpos0),
    # geom_xpos = xpos + geom_pos, as mj_kinematics computes them)
    lr = lag[k]
    gx = gxpos[k]
    gx[:, :] = gxpos0[k]
    x = xs[k]
    n = agent_body.shape[0]
    for i in range(n):
        b = agent_body[i]
        g = agent_geom[i]
        qx = lr[qpos_at + agent_qpos[i, 0]]
        qy = lr[qpos_at + agent_qpos[i, 1]]
        x[b, 0] = body_pos[b, 0] + (qx - qpos0[agent_qpos[i, 0]])
        x[b, 1] = body_pos[b, 1] + (qy - qpos0[agent_qpos[i, 1]])
        x[b, 2] = body_pos[b, 2]
        gx[g, 0] = x[b, 0] + geom_pos[g, 0]
        gx[g, 1] = x[b, 1] + geom_pos[g, 1]
        gx[g, 2] = x[b, 2] + geom_pos[g, 2]
    group, last, _ = post_physics_kernel(
        row[qpos_at:qpos_at + nq], x, gx, gxmat0[k], active[k], ep[k], steps[k], ints,
        floats, prm, dist[k:k + 1], gid[k:k + 1], pw[k:k + 1], pnt[k], False, warn, warn_ids,
        warn_counts, row[qpos_at + nq:qpos_at + nq + nv], beh[k], keeps[k], terms[k], obs[k])
    flags[k, 1] = group
    flags[k, 2] = last


@numba.njit(cache=True, nogil=True)
def batch_post(lo, hi, final, lag, qpos_at, nq, nv, t_expected, body_pos, qpos0, geom_pos,
               agent_body, agent_geom, agent_qpos, gxpos0, gxmat0, xs, gxpos, active, ep,
               steps, ints, floats, prm, dist, gid, pw, pnt, warn, warn_ids, warn_counts, beh,
               keeps, terms, obs, flags, bounds):
    """The post-physics step of copies ``lo`` to ``hi - 1`` (see the module doc);
    ``flags (K, 3)`` gets the physics fault's code (0: none, else ``FAULT_*`` of
    :mod:`mjrescue.envs.base`; ``bounds`` :func:`~mjrescue.envs.base.world_bounds`),
    group at goal, last step. :func:`batch_post_all` is the same over all copies on
    threads."""
    for k in range(lo, hi):
        _post_copy(k, final, lag, qpos_at, nq, nv, t_expected, body_pos, qpos0, geom_pos,
                   agent_body, agent_geom, agent_qpos, gxpos0, gxmat0, xs, gxpos, active, ep,
                   steps, ints, floats, prm, dist, gid, pw, pnt, warn, warn_ids, warn_counts,
                   beh, keeps, terms, obs, flags, bounds)


@numba.njit(cache=True, nogil=True)
def sync_copies(tab, final, qpos_at, nq, nv):
    """Each copy's ``qpos`` and ``qvel`` (arrays ``k`` and ``K + k`` of the address
    table ``tab``, :func:`~mjrescue.envs.calls.address_table`) from its row of the
    rollout's ``final`` states (FULLPHYSICS: time, qpos, qvel, ...)."""
    K = final.shape[0]
    for k in range(K):
        q = f64s(tab, k)
        v = f64s(tab, K + k)
        for j in range(nq):
            q[j] = final[k, qpos_at + j]
        for j in range(nv):
            v[j] = final[k, qpos_at + nq + j]


@numba.njit(cache=True, nogil=True, parallel=True)
def batch_post_all(final, lag, qpos_at, nq, nv, t_expected, body_pos, qpos0, geom_pos,
                   agent_body, agent_geom, agent_qpos, gxpos0, gxmat0, xs, gxpos, active, ep,
                   steps, ints, floats, prm, dist, gid, pw, pnt, warn, warn_ids, warn_counts,
                   beh, keeps, terms, obs, flags, bounds):
    """:func:`batch_post` of every copy in one call, the copies spread over numba's
    threads (``prange``; :func:`numba.set_num_threads` sets how many). Each copy reads
    and writes only its own rows (the shared arguments are read-only: ``warn`` and its
    ids are unused by the post-physics kernel without its physics check), so the
    result is the serial loop's whatever the threads."""
    for k in numba.prange(final.shape[0]):
        _post_copy(k, final, lag, qpos_at, nq, nv, t_expected, body_pos, qpos0, geom_pos,
                   agent_body, agent_geom, agent_qpos, gxpos0, gxmat0, xs, gxpos, active, ep,
                   steps, ints, floats, prm, dist, gid, pw, pnt, warn, warn_ids, warn_counts,
                   beh, keeps, terms, obs, flags, bounds)


class FormationBatch:
    """Compiled step of a :class:`BatchedVecEnv` over formation copies."""

    def __init__(self, venv):
        self.v = venv
        e0 = venv.envs[0]
        c = self.c = e0.config
        m = e0.model
        K, n = venv.n_copies, venv.n_agents
        self.K, self.n = K, n
        fs = self.fs = e0._fast()
        fs.bind(e0)
        self.ints, self.floats, self.prm = fs.static.ints, fs.static.floats, fs.prm
        self.discrete, self.residual = fs.discrete, fs.residual
        self.lo, self.hi = fs.lo, fs.hi
        self.agent_ctrl = fs.agent_ctrl
        self.agent_qpos = fs.agent_qpos
        idx = e0.index
        self.agent_body = np.ascontiguousarray(idx.agent_body, dtype=np.int64)
        self.agent_geom = np.ascontiguousarray(idx.agent_geom, dtype=np.int64)
        self.body_pos = np.array(m.body_pos)
        self.qpos0 = np.array(m.qpos0)
        self.geom_pos = np.array(m.geom_pos)
        self.qpos_at = 1  # FULLPHYSICS: time, qpos, qvel, ...
        self.nq, self.nv = m.nq, m.nv
        self.max_steps = int(c.max_steps)
        D = fs.obs_shape[1]
        self.obs = venv._obs.reshape(K, n, D)  # written by the kernel in place
        self.layout, size = episode_layout(n, c.n_obstacles)
        self.ep = np.zeros((K, size))  # the copies' episode arrays, one row each
        self.steps = np.zeros(K, dtype=np.int64)
        self.active = np.ones((K, n), dtype=bool)
        self.beh = np.zeros((K, B_INFO_F_BB + 1, n, 2))  # task.BLOCK's rows before keeps
        self.keeps = np.zeros((K, n), dtype=bool)
        self.terms = np.zeros((K, n, len(STEP_TERMS)))
        self.flags = np.zeros((K, 3), dtype=np.int64)
        self.bounds = np.ascontiguousarray(fs.fprm[8:12])
        self.f_rl = np.zeros((K, n, 2))
        self.u = np.zeros((K, n, 2))
        self.straight = np.zeros(K)
        self.gxpos0 = np.zeros((K, m.ngeom, 3))
        self.gxmat0 = np.zeros((K, m.ngeom, 9))
        self.xs = np.zeros((K, m.nbody, 3))
        self.pnt = np.zeros((K, 1, n, 3))
        # numba's threads for the post-physics step: at most the VecEnv's and numba's
        self.nthread = max(1, min(venv.nthread, K, numba.config.NUMBA_NUM_THREADS))
        self.parallel = K >= PARALLEL_FROM and self.nthread > 1
        # the physics check's arguments of post_physics_kernel, of the single env's types
        # (one compiled version); unused with check=False: the batch checks time and
        # finiteness itself, since rollout returns no warning counters
        self._warn = (np.zeros_like(e0._views().warnings), _BAD_WARNING_IDS[:0],
                      e0._warning_counts()[:0])
        # the copies' qpos and qvel as one table (sync_copies); the views it points into
        # are kept here. Where the model's FULLPHYSICS state is more than time, qpos and
        # qvel (actuator activations, history), each copy gets mj_setState instead
        self._sync_fast = mujoco.mj_stateSize(m, _SPEC) == 1 + m.nq + m.nv
        self._datas = [e.data for e in venv.envs]
        self._sync_views = [d.qpos for d in self._datas] + [d.qvel for d in self._datas]
        self._sync_tab = address_table(self._sync_views,
                                       [np.dtype(np.float64)] * len(self._sync_views))

    def close(self) -> None:
        pass

    # -------------------------------------------------------------- episodes
    def load(self, k: int) -> None:
        """Take copy ``k``'s freshly reset episode into the arrays."""
        e = self.v.envs[k]
        self.ep[k] = e._ep
        self.active[k] = e.active
        self.steps[k] = 0
        self.straight[k] = e.straight_distance
        self.beh[k, B_TOTAL] = e.behaviors["total"]
        self.gxpos0[k] = e.data.geom_xpos
        self.gxmat0[k] = e.data.geom_xmat
        m = e.model
        mujoco.mj_getState(m, e.data, self.v._state0[k], _SPEC)
        mujoco.mj_getState(m, e.data, self.v._ctrl[k, 0], mujoco.mjtState.mjSTATE_USER)

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray):
        v, K, n = self.v, self.K, self.n
        acts = np.asarray(actions).reshape(K, n, -1)
        if self.discrete:
            a = acts.reshape(K, n).astype(np.int64)
            if a.min() < 0 or a.max() > 4:
                raise ValueError(f"discrete actions must be integers in [0, 4], got {a}")
            f_rl = self.f_rl
            f_rl[...] = DISCRETE_FORCES[a]
        else:
            if acts.shape[-1] != 2:
                raise ValueError(f"continuous actions must have 2 components per robot, got "
                                 f"shape {np.shape(actions)}")
            f_rl = acts.astype(np.float64)  # a copy: clipped in place
        bad_slot = batch_controls(f_rl, not self.discrete, self.lo, self.hi, self.beh,
                                  self.active, self.residual, v._ctrl, self.agent_ctrl, self.u)
        if bad_slot >= 0:
            k, i = divmod(bad_slot, n)
            raise ValueError(f"actions have NaN or infinite values (slot {bad_slot}: copy {k}, "
                             f"agent {v.agents[i]!r})")

        m = v.model
        t_expected = expected_times(v._state0, v.frame_skip * m.opt.timestep)
        v.rollout_all()
        final = v._traj[:, -1]
        lag = v._traj[:, -2] if v.frame_skip > 1 else v._state0  # overwritten below
        if v.envs[0].kinematics_after_step:  # the single env senses the new state
            lag = final
        wn, wi, wc = self._warn
        args = (final, lag, self.qpos_at, self.nq, self.nv, t_expected, self.body_pos,
                self.qpos0, self.geom_pos, self.agent_body, self.agent_geom, self.agent_qpos,
                self.gxpos0, self.gxmat0, self.xs, v._gxpos, self.active, self.ep, self.steps,
                self.ints, self.floats, self.prm, v._dist, v._gid, v._pow, self.pnt, wn, wi,
                wc, self.beh, self.keeps, self.terms, self.obs, self.flags, self.bounds)
        if self.parallel:  # the copies spread over numba's threads, in one call
            with _PARALLEL_LOCK:
                numba.set_num_threads(self.nthread)
                batch_post_all(*args)
        else:
            batch_post(0, K, *args)
        v._state0[:] = final
        # every copy's MjData follows: qpos and qvel in one compiled call, time and the
        # step count as attributes (mj_setState per copy cost more than the physics)
        if self._sync_fast:
            sync_copies(self._sync_tab, final, self.qpos_at, self.nq, self.nv)
            for d, t in zip(self._datas, final[:, 0].tolist()):
                d.time = t
        else:
            for d, row in zip(self._datas, final):
                mujoco.mj_setState(m, d, row, _SPEC)
        for e, st in zip(v.envs, self.steps.tolist()):
            e.steps = st
        flags = self.flags
        bad, group, last = flags[:, 0] != 0, flags[:, 1] != 0, flags[:, 2] != 0
        last = last & ~bad

        # episode ends and the VecEnv's bookkeeping, ParallelVecEnv's rules
        N = v.num_envs
        terms = self.terms
        r = terms[..., REWARD]
        rews = r.reshape(N).astype(np.float32)
        trunc = ((self.steps >= self.max_steps) & ~group) | bad
        term = group & ~bad
        dones = np.repeat(term | trunc, n)
        v._returns += r.reshape(N)
        v._lengths += 1
        if v.step_infos:
            # the per-agent info values as Python objects, converted once for all copies
            # into flat lists (indexing numpy scalars or rows one by one cost more than
            # the physics at 1024 copies, and nested lists feed the garbage collector);
            # f_control and f_bb are row views of this step's own fresh copies
            t = terms.reshape(N, -1).tolist()  # a row of task.STEP_TERMS per robot slot
            f_ctl = list(np.array(self.beh[:, B_INFO_F_CONTROL]).reshape(N, 2))  # fresh: a
            f_bb = list(np.array(self.beh[:, B_INFO_F_BB]).reshape(N, 2))  # view would change
            infos = [step_info(t[s], f_bb[s], f_ctl[s]) for s in range(N)]
            for inf in infos:
                inf["active"] = True
        else:
            infos = [{} for _ in range(N)]
        ended = np.flatnonzero(bad | last).tolist()
        if ended:
            codes = flags[:, 0].tolist()
            envs = v.envs
            for k in ended:
                e = envs[k]
                if codes[k] != 0:
                    err = e._left_world() if codes[k] == FAULT_LEFT_WORLD else None
                    err = err or (f"non-finite state or MuJoCo reset after a diverging step "
                                  f"at t={final[k, 0]:.3f}s")
                    warnings.warn(f"{type(e).__name__}: physics error, episode truncated: "
                                  f"{err}", RuntimeWarning, stacklevel=3)
                    mujoco.mj_resetData(m, e.data)
                    mujoco.mj_forward(m, e.data)
                    for s in range(k * n, k * n + n):
                        infos[s] = {"physics_error": err, "active": True}
                else:
                    success = bool(group[k])
                    for i in range(n):
                        infos[k * n + i]["episode_metrics"] = self._metrics(k, i, success)
                self._end_copy(k, infos, term[k], trunc[k])
        return v._obs.copy(), rews, dones, infos

    def _metrics(self, k: int, i: int, success: bool) -> dict:
        lay, ep = self.layout, self.ep[k]

        def at(name):
            return float(ep[lay[name][0] + i])
        return episode_metrics(success, int(self.steps[k]), at("travelled"),
                               float(self.straight[k]), at("touch_steps"), at("fd_agent_sum"),
                               at("returns"))

    def _end_copy(self, k: int, infos: list[dict], term, trunc) -> None:
        v, n = self.v, self.n
        sl = slice(k * n, (k + 1) * n)
        metrics = []
        for i in range(n):
            s = k * n + i
            inf = infos[s]
            inf["terminal_observation"] = np.array(v._obs[s])
            inf["TimeLimit.truncated"] = bool(trunc) and not bool(term)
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
