"""Batched physics for SB3: many copies of a physical task stepped per call.

:class:`BatchedVecEnv` is a :class:`~mjrescue.envs.vec.ParallelVecEnv` (same
slots, seeds, ``terminal_observation`` / ``TimeLimit.truncated`` and episode
statistics) over ``n_copies`` copies of one
:class:`~mjrescue.envs.base.PhysicalParallelEnv` task, formation or evacuation::

    from stable_baselines3 import PPO
    from mjrescue.envs import formation_v1
    from mjrescue.envs.batched import BatchedVecEnv

    venv = BatchedVecEnv(formation_v1.parallel_env, n_copies=64)
    PPO("MlpPolicy", venv).learn(100_000)

What changes against ``ParallelVecEnv`` is *how* a step runs:

1. actions become controls: the task's own ``_apply_actions`` per copy, or, on
   the vectorized formation path, the same validation, Algorithm 2 and clipping
   for all copies at once;
2. **one** ``mujoco.rollout.rollout`` call advances all copies by ``frame_skip``
   physics steps (``nstep = frame_skip``; in C threads of a persistent thread pool,
   one per core, from :attr:`BatchedVecEnv.THREADS_FROM` copies); controls, applied
   forces and mocap poses are held over the step (``control_spec = mjSTATE_USER``);
3. sensing, observations and rewards: formation copies run the single env's own
   compiled task kernels (rays through :func:`mjrescue.envs.sensing.cast_rays`,
   behaviours, rewards, observations) on their rows of the batch's arrays, in
   one compiled call over threads (:mod:`mjrescue.envs.formation.engines.batch`, where
   :func:`~mjrescue.envs.formation.engines.batch.supported` says it covers the config);
   otherwise the rays of all robots of all copies are cast in **one** call of
   :func:`~mjrescue.envs.sensing.cast_rays` and each copy runs its own hooks
   (``_finish_step``) on the batched physics, which is exact for any task (the
   physical evacuation scene with its moving threats runs this way).
   :attr:`BatchedVecEnv.vectorized` tells which.

Same trajectories as the single env
    Each copy's ``MjData`` ends the step as the single env's would: ``qpos``,
    ``qvel``, ``time`` and mocap poses of the last physics step, and the body and
    geom poses the single env senses from. Those are the task's choice
    (:attr:`~mjrescue.envs.base.PhysicalParallelEnv.kinematics_after_step`): the
    formation env runs ``mj_kinematics`` after its physics and senses the new state;
    a task that does not (the physical evacuation) senses the poses ``mj_step``
    leaves, those of the state before the last physics step (MuJoCo's ``mj_step``
    computes kinematics *before* integrating; MuJoCo's documentation, "Simulation
    pipeline"). The batch recomputes the kinematics of that same state for each
    copy after the rollout. One difference is left: ``rollout`` does
    not hand back the constraint solver's warm start, so every env step starts
    the solver cold (``qacc_warmstart = 0``); without contacts the trajectories
    are bit-identical, with contacts they agree to the solver's tolerance (in
    ``tests/platform/test_batched.py``, robots pushing into obstacles, they came out
    identical too).

Back ends
    ``backend="mujoco"`` (the default) is all of the above: C MuJoCo through
    ``mujoco.rollout`` and the compiled task kernels on the CPU.
    ``backend="warp"`` (formation only, ``pip install 'mjrescue[warp]'``) gives a
    :class:`WarpBatchedVecEnv`: MuJoCo Warp steps the copies and the task step runs
    as Warp kernels on ``device`` (``"cuda:0"``, or Warp's ``"cpu"``), see
    :mod:`mjrescue.envs.formation.engines.warp_batch`.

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
import time
import warnings
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .base import FAULT_LEFT_WORLD, PhysicalParallelEnv, expected_times, left_world_text
from .formation.task import B_INFO_F_BB, B_INFO_F_CONTROL, metrics_from_row, step_info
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
    share its ``MjModel`` (one compile, however many copies). ``nthread`` threads run
    ``mujoco.rollout`` and the compiled task step (default: the CPU count from
    :data:`THREADS_FROM` copies on, else one: for a few copies the threads' hand-offs
    cost more than the work, and much more while other processes hold the cores; one
    thread runs the physics in the calling thread); ``vectorized`` (default True) uses
    the compiled formation step where it covers the copies. ``step_infos=False``
    (compiled formation step only) leaves out the per-step info of every robot (its
    reward terms, forces, ``active``): the infos of a slot are then empty except at
    its episode's end (``episode_metrics``, ``terminal_observation``,
    ``TimeLimit.truncated``, ``reset_info``, ``episode``), which is all SB3 and the
    trainer read. ``backend`` is ``"mujoco"`` (this class) or ``"warp"``, which
    returns a :class:`WarpBatchedVecEnv` (it takes ``device`` too).
    """

    #: the back ends (see the module doc)
    BACKENDS = ("mujoco", "warp")
    #: copies from which the default ``nthread`` is the CPU count (see the class doc)
    THREADS_FROM = 32

    def __new__(cls, *args, **kwargs):
        backend = kwargs.get("backend", args[4] if len(args) > 4 else "mujoco")
        if backend not in cls.BACKENDS:
            raise ValueError(f"backend={backend!r}; valid: {', '.join(cls.BACKENDS)}")
        if backend == "warp" and not issubclass(cls, WarpBatchedVecEnv):
            cls = WarpBatchedVecEnv
        return super().__new__(cls)

    def __init__(self, make_parallel: Callable[[], PhysicalParallelEnv], n_copies: int,
                 nthread: int | None = None, vectorized: bool = True, backend: str = "mujoco",
                 *, step_infos: bool = True):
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
        self.step_infos = bool(step_infos)
        default = (os.cpu_count() or 1) if n_copies >= self.THREADS_FROM else 1
        self.nthread = int(nthread or default)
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
        self._models = [self.model] * K
        self._sensordata = np.empty((K, self.frame_skip, self.model.nsensordata))
        self._fast = None
        if vectorized:
            from .formation.engines import batch as formation_batch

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
            # kinematics of the state the single env senses: the new state with
            # kinematics_after_step, else the one before the last physics step (as
            # mj_step leaves it)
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
            for e, err in zip(self.envs, self._errors):
                # (a faulted step senses nothing: its reset senses by itself)
                e.sensor.fresh = err is None

    def rollout_all(self) -> None:
        """Advance every copy by ``frame_skip`` physics steps: ``_state0`` -> ``_traj``.

        One thread: MuJoCo's rollout in the calling thread, its argument checks skipped
        (every array is the batch's own, of the shapes rollout checks, made once); more:
        its persistent thread pool."""
        if self.nthread == 1 and self.frame_skip == 1:
            rollout.rollout(self._models, self._thread_data, self._state0, self._ctrl,
                            nstep=1, control_spec=_USER, initial_warmstart=self._warm,
                            state=self._traj, sensordata=self._sensordata, skip_checks=True)
            return
        rollout.rollout(self.model, self._thread_data, self._state0, self._ctrl,
                        nstep=self.frame_skip, control_spec=_USER, initial_warmstart=self._warm,
                        state=self._traj, persistent_pool=self.nthread > 1)

    @staticmethod
    def _physics_error(env: PhysicalParallelEnv, t: float, t_expected: float) -> str | None:
        if not abs(t - t_expected) <= 1e-6 * max(1.0, abs(t_expected)):  # NaN: bad input
            return (f"MuJoCo reset the state after a diverging step "
                    f"(t={t:.3f}s, expected {t_expected:.3f}s)")
        d = env.data
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return f"non-finite state at t={t:.3f}s"
        return env._left_world()  # (the fault contract of envs/base.py)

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


class WarpBatchedVecEnv(BatchedVecEnv):
    """``BatchedVecEnv(..., backend="warp")``: formation copies on a Warp device.

    The VecEnv of :class:`BatchedVecEnv` (slots, seeds, ``terminal_observation``,
    ``TimeLimit.truncated``, the ``episode`` statistics and the per-robot infos of the
    C backend) over :class:`mjrescue.envs.formation.engines.warp_batch.WarpFormation`: MuJoCo
    Warp steps the physics and Warp kernels run the whole task step on ``device``
    (a Warp device name, default Warp's default: ``cuda:0`` where there is a GPU).

    Only one host copy of the task exists (:attr:`template`, ``envs[0]``): it draws
    every copy's episodes with that copy's own generator (a world without random
    draws draws once), and ``get_attr`` / ``set_attr`` / ``env_method`` reach it for
    every slot. So 64k copies cost device memory, not 64k Python envs.

    Observations: ``step`` and ``reset`` return numpy copies, as SB3's VecEnv API
    wants (on Warp's CPU device a memory copy, on a GPU a device-to-host one).
    :meth:`step_tensors` is the path without a host copy: torch tensors that share
    the device's arrays (DLPack), for a torch learner on the same device.
    ``step_infos=False`` leaves out the per-step reward terms of every robot (the
    ``episode``, ``terminal_observation`` and ``TimeLimit.truncated`` infos stay),
    which at thousands of copies cost more host time than the device step.

    Precision: MuJoCo Warp runs in float32, the C backend in float64; trajectories
    agree to float32 rounding without contacts and to a looser bound with them
    (``tests/formation/test_warp_backend.py`` states both).
    """

    def __init__(self, make_parallel: Callable[[], PhysicalParallelEnv], n_copies: int,
                 nthread: int | None = None, vectorized: bool = True, backend: str = "warp",
                 device: str | None = None, step_infos: bool = True):
        if not isinstance(n_copies, int) or n_copies < 1:
            raise ValueError(f"n_copies must be an integer >= 1, got {n_copies!r}")
        from .formation.engines import batch as formation_batch

        first = make_parallel()
        if not formation_batch.supported(first):
            raise ValueError("backend='warp' covers the formation task with the unit-center "
                             "reference, fixed slots and the numba sensor only; use "
                             "backend='mujoco'")
        from .formation.engines.warp_batch import WarpFormation

        self.template = first
        self.envs = [first]
        self.agents = list(first.possible_agents)
        self.n_agents = len(self.agents)
        self.n_copies = n_copies
        a0 = self.agents[0]
        VecEnv.__init__(self, n_copies * self.n_agents, first.observation_space(a0),
                        first.action_space(a0))
        self.render_mode = getattr(first, "render_mode", None)
        self._discrete = first.config.discrete
        self.model = first.model
        self.frame_skip = first.frame_skip
        self.step_infos = bool(step_infos)
        c = first.config
        #: whether episodes differ (random layouts or start/goal): then each copy keeps a
        #: generator and its next episode is drawn on the host when one ends
        self.random_episodes = bool(c.random_obstacles or c.random_start_goal)
        self._gens: list = [None] * n_copies
        self._staged_infos: list[list[dict]] = [[{}] * self.n_agents] * n_copies
        self.batch = WarpFormation(first, n_copies, device=device)
        self.device = str(self.batch.device)
        self._actions = None
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(n_copies, dtype=np.int64)
        self._t0 = time.time()
        self._fast = None

    # ------------------------------------------------------------- episodes
    def _draw(self, c: int, seed: int | None = None):
        """Copy ``c``'s next episode, drawn by the template with ``c``'s generator."""
        e = self.template
        e._np_random = self._gens[c]
        obs, infos = e.reset(seed=seed)
        self._gens[c] = e._np_random
        snap = self.batch.snapshot(e, obs)
        return snap, [dict(infos.get(a, {})) for a in self.agents]

    def reset(self):
        K = self.n_copies
        seeds = [self._seeds[c * self.n_agents] if self._seeds else None for c in range(K)]
        rows = np.arange(K)
        if self.random_episodes:
            now = [self._draw(c, seeds[c]) for c in range(K)]
            self.batch.stage(rows, [s for s, _ in now])
            self.batch.start_all()
            self.reset_infos = [inf for _, infos in now for inf in infos]
            nxt = [self._draw(c) for c in range(K)]
            self.batch.stage(rows, [s for s, _ in nxt])
            self._staged_infos = [infos for _, infos in nxt]
        else:  # every episode of every copy is this one
            snap, infos = self._draw(0, seeds[0])
            self.batch.stage(rows, [snap])
            self.batch.start_all()
            self.reset_infos = infos * K
            self._staged_infos = [infos] * K
        self._returns[:] = 0.0
        self._lengths[:] = 0
        self._reset_seeds()
        self._reset_options()
        return self.batch.obs.numpy().copy()

    # ----------------------------------------------------------------- step
    def _check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions)
        N = self.num_envs
        if self._discrete:
            a = a.reshape(-1)
            if a.shape != (N,) or not np.issubdtype(a.dtype, np.number) or \
                    not np.all((a >= 0) & (a <= 4) & (a == np.round(a))):
                raise ValueError(f"discrete actions must be {N} integers in [0, 4], got {a}")
            return a.astype(np.int64)
        a = a.reshape(N, -1) if a.size == 2 * N else a
        if a.shape != (N, 2):
            raise ValueError(f"continuous actions must have 2 components per robot, got shape "
                             f"{np.shape(actions)}")
        bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
        if len(bad):
            k, i = divmod(int(bad[0]), self.n_agents)
            raise ValueError(f"actions have NaN or infinite values (slot {bad[0]}: copy {k}, "
                             f"agent {self.agents[i]!r})")
        return a

    def step_tensors(self, actions):
        """One step from a torch tensor of actions (``(num_envs, 2)`` forces, or
        ``(num_envs,)`` discrete indices) on any device; returns ``(obs, reward, done)``
        as torch tensors on the Warp device that share its arrays (no copy, valid until
        the next step; ``done`` int32), without building infos. Copies whose episode
        ended have started the next one (their terminal observations:
        ``batch.torch_views("term_obs")``). Bad actions are not checked here."""
        import torch

        b = self.batch
        act = b.torch_views("act")["act"]
        if self._discrete:
            forces = torch.as_tensor(b._forces, device=act.device)
            act.copy_(forces[actions.reshape(-1).to(act.device).long()])
        else:
            act.copy_(actions.reshape(act.shape))
        b.step()
        if self.random_episodes:
            self._restage(np.flatnonzero(b.flags.numpy()[:, [0, 2]].any(axis=1)))
        t = b.torch_views()
        return t["obs"], t["rew"], t["done"]

    def _restage(self, ended: np.ndarray) -> list[list[dict]]:
        """Draw the next episode of copies ``ended`` (theirs just started on the device);
        returns the reset infos of the episodes they started."""
        started = [self._staged_infos[c] for c in ended]
        if self.random_episodes and len(ended):
            nxt = [self._draw(int(c)) for c in ended]
            self.batch.stage(ended, [s for s, _ in nxt])
            for c, (_, infos) in zip(ended, nxt):
                self._staged_infos[c] = infos
        return started

    def step_wait(self):
        b, n, N = self.batch, self.n_agents, self.num_envs
        b.set_actions(self._check_actions(self._actions))
        b.step()
        flags = b.flags.numpy()
        bad, group, last = flags[:, 0] != 0, flags[:, 1] != 0, flags[:, 2] != 0
        ended = np.flatnonzero(bad | last)
        rews = b.rew.numpy().copy()
        obs = b.obs.numpy().copy()
        self._returns += rews
        self._lengths += 1
        trunc = (last & ~group) | bad
        term = group & ~bad
        dones = np.repeat(bad | last, n)
        if self.step_infos:
            t = b.terms.numpy().reshape(N, -1).tolist()  # task.STEP_TERMS rows
            beh = b.beh.numpy()
            f_ctl = list(beh[:, B_INFO_F_CONTROL].astype(np.float64).reshape(N, 2))
            f_bb = list(beh[:, B_INFO_F_BB].astype(np.float64).reshape(N, 2))
            infos = []
            for s in range(N):
                inf = step_info(t[s], f_bb[s], f_ctl[s])
                inf["active"] = True
                infos.append(inf)
        else:
            infos = [{} for _ in range(N)]
        if len(ended):
            term_obs = b.term_obs.numpy()
            metrics = b.metrics.numpy()
            fault_at = b.fault_at.numpy() if bad.any() else None
            started = self._restage(ended)
            for c, reset_infos in zip(ended, started):
                err = self._fault_text(int(flags[c, 0]), fault_at[c]) if bad[c] else None
                self._end_copy(int(c), infos, term_obs, metrics, err,
                               bool(term[c]), bool(trunc[c]), bool(group[c]), reset_infos)
        return obs, rews, dones, infos

    def _fault_text(self, code: int, at: np.ndarray) -> str:
        """``info["physics_error"]`` of a copy's fault code (envs/base.py's contract)."""
        if code == FAULT_LEFT_WORLD:
            i, x, y, t = at.astype(np.float64).tolist()
            return left_world_text(self.agents[int(i)], x, y, t)
        return "non-finite state after a physics step"

    def _end_copy(self, c: int, infos: list[dict], term_obs, metrics, err: str | None,
                  term: bool, trunc: bool, success: bool, reset_infos: list[dict]) -> None:
        n = self.n_agents
        sl = slice(c * n, (c + 1) * n)
        per_agent = []
        bad = err is not None
        if bad:
            warnings.warn(f"{type(self.template).__name__}: physics error, episode truncated: "
                          f"{err}", RuntimeWarning, stacklevel=3)
        for i in range(n):
            s = c * n + i
            if bad:
                infos[s] = {"physics_error": err, "active": True}
            else:
                m = metrics_from_row(metrics[c, i].astype(np.float64).tolist(), success)
                infos[s]["episode_metrics"] = m
                per_agent.append(m)
            infos[s]["terminal_observation"] = np.array(term_obs[s])
            infos[s]["TimeLimit.truncated"] = trunc and not term
            infos[s]["reset_info"] = reset_infos[i]
        ep = {"r": float(np.mean(self._returns[sl])), "l": int(self._lengths[c]),
              "t": round(time.time() - self._t0, 6)}
        for key in sorted({k for m in per_agent for k in m}):
            ep[key] = float(np.mean([m[key] for m in per_agent if key in m]))
        infos[c * n]["episode"] = ep
        self._returns[sl] = 0.0
        self._lengths[c] = 0

    # ------------------------------------------------------------ VecEnv API
    @property
    def vectorized(self) -> bool:
        return True

    def _copies(self, indices) -> list[Any]:
        return [self.template for _ in self._get_indices(indices)]

    def get_images(self):
        """Frames of every copy's current state, rendered by the template."""
        e, m = self.template, self.model
        qpos, qvel = self.batch.d.qpos.numpy(), self.batch.d.qvel.numpy()
        mocap = self.batch.d.mocap_pos.numpy()
        ep = self.batch.ep.numpy()
        lay = self.batch.layout["goal"]
        frames = []
        for c in range(self.n_copies):
            e.data.qpos[:], e.data.qvel[:], e.data.mocap_pos[:] = qpos[c], qvel[c], mocap[c]
            mujoco.mj_forward(m, e.data)
            if hasattr(e, "_goal_site"):
                m.site_pos[e._goal_site(), :2] = ep[c, lay[0]:lay[1]]
            frames.append(e.render_frame())
        return frames

    def close(self) -> None:
        self.template.close()


def make_batched_vec_env(make_parallel: Callable[[], PhysicalParallelEnv], n_copies: int = 1,
                         **kwargs: Any) -> BatchedVecEnv:
    """``n_copies`` batched copies of ``make_parallel()`` (see :class:`BatchedVecEnv`)."""
    return BatchedVecEnv(make_parallel, n_copies, **kwargs)
