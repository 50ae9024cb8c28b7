"""Batched physics for SB3: many copies of a physical task stepped per call.

:class:`BatchedVecEnv` is a :class:`~mjrescue.envs.vec.ParallelVecEnv` (same
slots, seeds, ``terminal_observation`` / ``TimeLimit.truncated`` and episode
statistics) over ``n_copies`` copies of one
:class:`~mjrescue.envs.base.PhysicalParallelEnv` task, formation or evacuation::

    from stable_baselines3 import PPO
    from mjrescue.envs import formation_v0
    from mjrescue.envs.batched import BatchedVecEnv

    venv = BatchedVecEnv(formation_v0.parallel_env, n_copies=64)
    PPO("MlpPolicy", venv).learn(100_000)

What changes against ``ParallelVecEnv`` is *how* a step runs:

1. actions become controls: the task's own ``_apply_actions`` per copy, or, on
   the vectorized formation path, the same validation, Algorithm 2 and clipping
   for all copies at once;
2. **one** ``mujoco.rollout.rollout`` call advances all copies by ``frame_skip``
   physics steps in C threads (``nstep = frame_skip``, a persistent thread pool,
   one thread per core); controls, applied forces and mocap poses are held over
   the step (``control_spec = mjSTATE_USER``);
3. sensing, observations and rewards: formation copies run the single env's own
   compiled task kernels (rays through :func:`mjrescue.envs.sensing.cast_rays`,
   behaviours, rewards, observations) on their rows of the batch's arrays, in
   chunks on threads (:mod:`mjrescue.envs.formation.batch`, where
   :func:`~mjrescue.envs.formation.batch.supported` says it covers the config);
   otherwise the rays of all robots of all copies are cast in **one** call of
   :func:`~mjrescue.envs.sensing.cast_rays` and each copy runs its own hooks
   (``_finish_step``) on the batched physics, which is exact for any task (the
   physical evacuation scene with its moving threats runs this way).
   :attr:`BatchedVecEnv.vectorized` tells which.

Same trajectories as the single env
    Each copy's ``MjData`` ends the step as the single env's would: ``qpos``,
    ``qvel``, ``time`` and mocap poses of the last physics step, body and geom
    poses of the one before (``mj_step`` runs kinematics *before* integrating, so
    the single env senses from those). One difference is left: ``rollout`` does
    not hand back the constraint solver's warm start, so every env step starts
    the solver cold (``qacc_warmstart = 0``); without contacts the trajectories
    are bit-identical, with contacts they agree to the solver's tolerance (in
    ``tests/test_batched.py``, robots pushing into obstacles, they came out
    identical too).

Copies share one ``MjModel`` (the task mutates only visual fields of it per
episode, e.g. the goal site, which :meth:`get_images` sets per copy); each has
its own ``MjData`` and generator. Physics faults (non-finite state, or MuJoCo's
automatic reset after a diverging step, seen as a jump in ``time`` since
``rollout`` does not return MuJoCo's warning counters) truncate the copy's
episode with ``info["physics_error"]`` as in the single env.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout

from .base import PhysicalParallelEnv, expected_times
from .sensing import cast_rays
from .vec import ParallelVecEnv

_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
#: held over the ``frame_skip`` physics steps: controls, applied forces, mocap poses
_USER = mujoco.mjtState.mjSTATE_USER


class _Precomputed:
    """Stands in for a copy's :class:`RaySensor`: hands out the batched result of
    this step once (``fresh``), and senses by itself otherwise (e.g. at reset)."""

    def __init__(self, sensor, powers: np.ndarray, dist: np.ndarray, geomid: np.ndarray):
        self._sensor = sensor
        self.powers, self.dist, self.geomid = powers, dist, geomid
        self.fresh = False

    def sense(self, data, active=None) -> np.ndarray:
        if self.fresh:
            self.fresh = False
            return self.powers.copy()
        p = self._sensor.sense(data, active)
        self.dist[...] = self._sensor.dist
        self.geomid[...] = self._sensor.geomid
        return p

    def __getattr__(self, name):
        return getattr(self._sensor, name)


class BatchedVecEnv(ParallelVecEnv):
    """``n_copies`` copies of ``make_parallel()`` as one parameter-sharing VecEnv.

    ``make_parallel`` builds the first copy; the others are deep copies of it that
    share its ``MjModel`` (one compile, however many copies). ``nthread``
    (default: the CPU count) threads run ``mujoco.rollout``; ``vectorized``
    (default True) uses the compiled formation step where it covers the copies.
    """

    def __init__(self, make_parallel: Callable[[], PhysicalParallelEnv], n_copies: int,
                 nthread: int | None = None, vectorized: bool = True):
        if not isinstance(n_copies, int) or n_copies < 1:
            raise ValueError(f"n_copies must be an integer >= 1, got {n_copies!r}")
        first = make_parallel()
        if not isinstance(first, PhysicalParallelEnv):
            raise ValueError("BatchedVecEnv needs a PhysicalParallelEnv (a MuJoCo task)")
        copies = [first]
        for _ in range(n_copies - 1):
            e = copy.deepcopy(first, memo={id(first.model): first.model})
            e._np_random = None  # own entropy-seeded generator unless reset with a seed
            copies.append(e)
        super().__init__([lambda e=e: e for e in copies])
        self.model = first.model
        self.frame_skip = first.frame_skip
        self.nthread = int(nthread or os.cpu_count() or 1)
        self._thread_data = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self.nstate = mujoco.mj_stateSize(self.model, _SPEC)
        K = self.n_copies
        self._state0 = np.zeros((K, self.nstate))
        self._ctrl = np.zeros((K, 1, mujoco.mj_stateSize(self.model, _USER)))
        self._traj = np.zeros((K, self.frame_skip, self.nstate))
        self._warm = np.zeros((K, self.model.nv))
        s = first.sensor
        n, R = len(s.agent_body), s.n_rays
        self._pnt = np.zeros((K, n, 3))
        self._active = np.ones((K, n), dtype=bool)
        self._gxpos = np.zeros((K, self.model.ngeom, 3))
        self._gxmat = np.zeros((K, self.model.ngeom, 9))
        self._dist = np.full((K, n, R, 2), -1.0)
        self._gid = np.full((K, n, R, 2), -1, dtype=np.int32)
        self._pow = np.zeros((K, n, R, 2))
        self._sensor = s
        self._batched_rays = s.backend == "numba"
        for c, e in enumerate(self.envs):
            if self._batched_rays:
                e.sensor = _Precomputed(e.sensor, self._pow[c], self._dist[c], self._gid[c])
            e.step = self._finisher(c)
        self._errors: list[str | None] = [None] * K
        self._fast = None
        if vectorized:
            from .formation import batch as formation_batch

            if formation_batch.supported(first) and self._batched_rays:
                self._fast = formation_batch.FormationBatch(self)

    def _finisher(self, c: int):
        def step(actions):  # physics already advanced by step_wait
            return self.envs[c]._finish_step(self._errors[c])
        return step

    # ---------------------------------------------------------------- physics
    def _physics(self) -> None:
        m = self.model
        live_copies = []
        for c, env in enumerate(self.envs):
            live = env.agents
            acts = {}
            for a in live:
                act = self._actions[c * self.n_agents + self.agents.index(a)]
                acts[a] = int(act) if self._discrete else act
            env._apply_actions(acts)
            mujoco.mj_getState(m, env.data, self._state0[c], _SPEC)
            mujoco.mj_getState(m, env.data, self._ctrl[c, 0], _USER)
            live_copies.append(c)
        self.rollout_all()
        t_expected = expected_times(self._state0, self.frame_skip * m.opt.timestep)
        lag = self._traj[:, -2] if self.frame_skip > 1 else self._state0
        if self.envs[0].kinematics_after_step:  # the task senses the new state
            lag = self._traj[:, -1]
        for c, env in enumerate(self.envs):
            d = env.data
            final = self._traj[c, -1]
            # kinematics of the state before the last physics step, as mj_step leaves it
            # (or of the new state, see kinematics_after_step)
            mujoco.mj_setState(m, d, lag[c], _SPEC)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_setState(m, d, final, _SPEC)
            self._errors[c] = self._physics_error(env, final[0], t_expected[c])
            if self._batched_rays:
                self._pnt[c] = d.xpos[self._sensor.agent_body]
                self._active[c] = env.active
                self._gxpos[c] = d.geom_xpos
                self._gxmat[c] = d.geom_xmat
        if self._batched_rays:
            s = self._sensor
            cast_rays(self._pnt, self._active, s.agent_body, s.directions, s.geoms, s.chan,
                      s.gtype, s.gsize, s.gbody, s.grbound, self._gxpos, self._gxmat, s.cutoff,
                      s.radius, s.sensor_range, self._dist, self._gid, self._pow, s.sector,
                      s.boundaries)
            for e in self.envs:
                e.sensor.fresh = True

    def rollout_all(self) -> None:
        """Advance every copy by ``frame_skip`` physics steps: ``_state0`` -> ``_traj``."""
        rollout.rollout(self.model, self._thread_data, self._state0, self._ctrl,
                        nstep=self.frame_skip, control_spec=_USER, initial_warmstart=self._warm,
                        state=self._traj, persistent_pool=True)

    @staticmethod
    def _physics_error(env: PhysicalParallelEnv, t: float, t_expected: float) -> str | None:
        if not abs(t - t_expected) <= 1e-6 * max(1.0, abs(t_expected)):  # NaN: bad input
            return (f"MuJoCo reset the state after a diverging step "
                    f"(t={t:.3f}s, expected {t_expected:.3f}s)")
        d = env.data
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return f"non-finite state at t={t:.3f}s"
        return None

    # ------------------------------------------------------------ VecEnv API
    @property
    def vectorized(self) -> bool:
        """Whether observations and rewards come from the vectorized task step."""
        return self._fast is not None

    def _reset_copy(self, c: int, seed: int | None = None) -> list[dict]:
        out = super()._reset_copy(c, seed)
        if getattr(self, "_fast", None) is not None:
            self._fast.load(c)
        return out

    def step_wait(self):
        if self._fast is not None:
            return self._fast.step(self._actions)
        self._physics()
        return super().step_wait()

    def get_images(self):
        frames = []
        for e in self.envs:
            mujoco.mj_forward(e.model, e.data)
            if hasattr(e, "_goal_site") and hasattr(e, "goal"):
                e.model.site_pos[e._goal_site(), :2] = e.goal  # shared model: this copy's goal
            frames.append(e.render_frame())
        return frames

    def close(self) -> None:
        if self._fast is not None:
            self._fast.close()
        super().close()


def make_batched_vec_env(make_parallel: Callable[[], PhysicalParallelEnv], n_copies: int = 1,
                         **kwargs: Any) -> BatchedVecEnv:
    """``n_copies`` batched copies of ``make_parallel()`` (see :class:`BatchedVecEnv`)."""
    return BatchedVecEnv(make_parallel, n_copies, **kwargs)
