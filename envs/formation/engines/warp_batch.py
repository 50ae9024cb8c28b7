"""Many formation copies on one Warp device: MuJoCo Warp physics, Warp task kernels.

:class:`WarpFormation` holds the device state of ``K`` copies of one
:class:`~mjrescue.envs.formation.env.FormationParallelEnv` (MuJoCo Warp's ``Model``
and ``Data`` with ``nworld = K``, the task's arrays) and runs one env step for
all of them as a fixed sequence of launches (:mod:`.warp_kernels`): Algorithm 2
into ``ctrl``, ``frame_skip`` MuJoCo Warp steps, sensing, the rest of the task
step, resets. On a CUDA device the sequence is captured once into a CUDA graph and
replayed. Nothing in a step goes through the host; the arrays it leaves (``obs``,
``rew``, ``done``) are shared with torch through :func:`warp.to_torch` (DLPack, no
copy).

Episodes start on the host: the env's own ``reset`` draws them (so start poses,
layouts and observations at reset are the C backend's), and their state is
*staged* on the device (:meth:`WarpFormation.stage`); a copy whose episode ends
takes its staged state in the :func:`~.warp_kernels.reset` kernel within the same
step. A world without random draws (fixed layout, fixed start and goal: the
study's experiments 1-8, 10, 11) stages once, for good.

Which configs: those :func:`mjrescue.envs.formation.engines.batch.supported` covers (the
unit-center reference with fixed slots, planar slide-joint robots) with the
numba sensor's geoms (spheres, cylinders, boxes).

The package is optional (``pip install 'mjrescue[warp]'``): MuJoCo Warp of the same
minor release as MuJoCo (:func:`mjrescue.envs.warp_support.warp_pair_problem` checks
the pair at import). MuJoCo Warp 4.2 resolves a contact's parameters as C
MuJoCo does (the higher-priority geom's ``solref``; ``contact_params`` in
``mujoco_warp/_src/collision_core.py``), so the C model goes to the device as it is.
"""

from __future__ import annotations

import warnings

import numpy as np

from ...warp_support import warp_pair_problem

_problem = warp_pair_problem()
if _problem is not None:
    raise ImportError(_problem)

import mujoco_warp as mjw  # noqa: E402
import warp as wp  # noqa: E402

from . import warp_kernels as K_
from ..env import DISCRETE_FORCES
from ..task import B_INFO_F_BB, METRICS, STEP_TERMS, episode_layout


def available_devices() -> list[str]:
    """Warp's devices on this machine (``"cpu"``, ``"cuda:0"``, ...)."""
    wp.init()
    return [str(d) for d in wp.get_devices()]


class WarpFormation:
    """Device state and step of ``n_copies`` formation copies (see the module doc).

    ``env`` is a reset copy of the task: its model, config and sensor define the
    batch. ``device`` is a Warp device name (default: Warp's default device,
    ``cuda:0`` where there is one). ``nconmax`` / ``njmax`` are MuJoCo Warp's
    contact and constraint capacities per copy (defaults: every robot touching
    three other geoms).
    """

    def __init__(self, env, n_copies: int, device: str | None = None,
                 nconmax: int | None = None, njmax: int | None = None):
        wp.init()
        names = [str(d) for d in wp.get_devices()]
        if device is not None and str(device) not in names and device != "cuda":
            raise ValueError(f"Warp device {device!r} not found; this machine has: "
                             f"{', '.join(names)}")
        self.device = wp.get_device(device)
        c = env.config
        mjm = env.model
        n, Kc = env.n, int(n_copies)
        self.K, self.n = Kc, n
        self.frame_skip = int(env.frame_skip)
        self.discrete = bool(c.discrete)
        fs = env._fast()
        fs.bind(env)
        s = env.sensor
        R = s.n_rays
        self.D = int(fs.obs_shape[1])
        self.layout, self.ep_size = episode_layout(n, c.n_obstacles)
        nconmax = int(nconmax or 3 * n + 4)
        njmax = int(njmax or 4 * nconmax)
        dev = self.device
        f32 = np.float32

        def arr(a, dtype=float):
            return wp.array(np.ascontiguousarray(a), dtype=dtype, device=dev)

        def zeros(shape, dtype=float):
            return wp.zeros(shape, dtype=dtype, device=dev)

        with wp.ScopedDevice(dev):
            self.m = mjw.put_model(mjm)
            self.d = mjw.make_data(mjm, nworld=Kc, nconmax=nconmax, njmax=njmax)
        idx = env.index
        geom_agent = np.full(mjm.ngeom, -1, dtype=np.int32)
        geom_agent[np.asarray(idx.agent_geom)] = np.arange(n, dtype=np.int32)
        self.agent_body = arr(np.asarray(idx.agent_body, np.int32), int)
        self.agent_qpos = arr(np.asarray(idx.agent_qpos, np.int32), int)
        self.agent_ctrl = arr(np.asarray(idx.agent_ctrl, np.int32), int)
        self.body_pos = arr(mjm.body_pos.astype(f32), wp.vec3)
        self.qpos0 = arr(mjm.qpos0.astype(f32))
        self.geom_pos = arr(mjm.geom_pos.astype(f32), wp.vec3)
        self.geom_agent = arr(geom_agent, int)
        self.geoms = arr(s.geoms.astype(np.int32), int)
        self.chan = arr(s.chan.astype(np.int32), int)
        self.gtype = arr(s.gtype.astype(np.int32), int)
        self.gsize = arr(s.gsize.astype(f32), wp.vec3)
        self.gbody = arr(s.gbody.astype(np.int32), int)
        self.grbound = arr(s.grbound.astype(f32))
        self.vec = arr(s.directions.astype(f32), wp.vec3)
        self.bvec = arr(s.boundaries.astype(f32), wp.vec3)
        self.sensor = (float(s.cutoff), float(s.radius), float(s.sensor_range), int(s.sector))
        self.offsets = arr(fs.offsets.astype(f32), wp.vec2)
        self.prm = arr(np.asarray(fs.prm, f32))
        self.fprm = arr(fs.fprm.astype(f32))
        self.lo, self.hi = arr(fs.lo.astype(f32)), arr(fs.hi.astype(f32))
        self.residual = int(fs.residual)
        self.task = (int(c.n_obstacles), int(c.max_steps), int(fs.fd_mode),
                     int(fs.goal_distance))
        G, nq, nv, nmocap = mjm.ngeom, mjm.nq, mjm.nv, mjm.nmocap
        N = Kc * n
        # the step's inputs and outputs
        self.act = zeros((N, 2))
        self.obs = zeros((N, self.D))
        self.rew = zeros(N)
        self.done = zeros(N, int)
        self.flags = zeros((Kc, 3), int)
        self.fault_at = zeros((Kc, 4))  # robot, x, y, time of a FAULT_LEFT_WORLD
        self.terms = zeros((Kc, n, len(STEP_TERMS)))
        self.term_obs = zeros((N, self.D))
        self.metrics = zeros((Kc, n, len(METRICS)))
        # the task's state
        self.beh = zeros((Kc, B_INFO_F_BB + 1, n, 2))  # task.BLOCK's rows before keeps
        self.keeps = zeros((Kc, n), int)
        self.ep = zeros((Kc, self.ep_size))
        self.steps = zeros(Kc, int)
        self.straight = zeros(Kc)
        self.gxpos0 = zeros((Kc, G), wp.vec3)
        self.gxmat0 = zeros((Kc, G), wp.mat33)
        self.dist = zeros((Kc, n, R, 2))
        self.gid = zeros((Kc, n, R, 2), int)
        self.power = zeros((Kc, n, R, 2))
        # the next episode of every copy (see stage)
        self.s_qpos, self.s_qvel, self.s_time = zeros((Kc, nq)), zeros((Kc, nv)), zeros(Kc)
        self.s_mocap_pos = zeros((Kc, nmocap), wp.vec3)
        self.s_mocap_quat = zeros((Kc, nmocap), wp.quat)
        self.s_ep = zeros((Kc, self.ep_size))
        self.s_total = zeros((Kc, n, 2))
        self.s_gxpos0 = zeros((Kc, G), wp.vec3)
        self.s_gxmat0 = zeros((Kc, G), wp.mat33)
        self.s_obs = zeros((N, self.D))
        self.s_straight = zeros(Kc)
        self._torch = {}
        self._graph = None
        self._stepped = False
        self._forces = DISCRETE_FORCES.astype(f32)

    # ------------------------------------------------------------- episodes
    @staticmethod
    def snapshot(env, obs: dict) -> dict[str, np.ndarray]:
        """The state of ``env`` just after its ``reset`` (``obs`` its observations), in
        the rows :meth:`stage` takes."""
        d = env.data
        snap = {"qpos": d.qpos, "qvel": d.qvel, "time": np.array([d.time]),
                "mocap_pos": d.mocap_pos, "mocap_quat": d.mocap_quat, "ep": env._ep,
                "total": env.behaviors["total"], "gxpos0": d.geom_xpos,
                "gxmat0": d.geom_xmat.reshape(-1, 3, 3),
                "obs": np.stack([obs[a] for a in env.possible_agents]),
                "straight": np.array([env.straight_distance])}
        # copies: the env's arrays change with its next reset
        return {k: np.array(v, dtype=np.float32) for k, v in snap.items()}

    def stage(self, rows: np.ndarray, snaps: list[dict]) -> None:
        """Stage the next episode of copies ``rows`` (one :meth:`snapshot` each)."""
        rows = np.asarray(rows, dtype=np.int64)
        if len(rows) == 0:
            return
        if len(snaps) == 1 and len(rows) > 1:  # one episode for all: broadcast on the device
            self._stage_broadcast(rows, snaps[0])
            return
        t = self.torch_views("s_")
        import torch

        idx = torch.as_tensor(rows, device=t["s_qpos"].device)
        for key in ("qpos", "qvel", "time", "mocap_pos", "mocap_quat", "ep", "total",
                    "gxpos0", "gxmat0", "straight"):
            vals = np.stack([np.asarray(sn[key], dtype=np.float32) for sn in snaps])
            dst = t["s_" + key]
            vals = torch.as_tensor(vals.reshape((len(rows),) + tuple(dst.shape[1:])))
            dst[idx] = vals.to(dst.device)
        obs = np.stack([sn["obs"] for sn in snaps]).astype(np.float32)  # (r, n, D)
        dst = t["s_obs"].view(self.K, self.n, self.D)
        dst[idx] = torch.as_tensor(obs).to(dst.device)

    def _stage_broadcast(self, rows: np.ndarray, snap: dict) -> None:
        import torch

        t = self.torch_views("s_")
        idx = torch.as_tensor(rows, device=t["s_qpos"].device)
        for key in ("qpos", "qvel", "time", "mocap_pos", "mocap_quat", "ep", "total",
                    "gxpos0", "gxmat0", "straight"):
            dst = t["s_" + key]
            row = torch.as_tensor(snap[key]).reshape(tuple(dst.shape[1:])).to(dst.device)
            dst[idx] = row.expand((len(rows),) + tuple(dst.shape[1:]))
        dst = t["s_obs"].view(self.K, self.n, self.D)
        dst[idx] = torch.as_tensor(snap["obs"]).to(dst.device).expand(len(rows), self.n, self.D)

    def start_all(self) -> None:
        """Every copy takes its staged episode now (the VecEnv's ``reset``)."""
        self._reset(force=1)

    # ----------------------------------------------------------------- step
    def set_actions(self, actions: np.ndarray) -> None:
        """Copy the slots' actions (``(K n, 2)`` forces, or ``(K n,)`` discrete indices
        in [0, 4]) to the device."""
        a = np.asarray(actions)
        if self.discrete:
            a = self._forces[a.reshape(-1).astype(np.int64)]
        self._torch_act().copy_(_as_torch(np.ascontiguousarray(a, dtype=np.float32)))

    def step(self) -> None:
        """One env step of every copy, on the device (no host synchronization)."""
        if self._graph:
            wp.capture_launch(self._graph)
            return
        if self.device.is_cuda and self._stepped and self._graph is None:
            # kernels loaded by the first step: capture the sequence once
            try:
                with wp.ScopedCapture(device=self.device) as cap:
                    self._launch()
            except Exception as err:  # e.g. a driver without graph support: stay eager
                warnings.warn(f"CUDA graph capture failed ({err}); stepping without one",
                              RuntimeWarning, stacklevel=2)
                self._graph = False
            else:
                self._graph = cap.graph
                wp.capture_launch(self._graph)
                return
        self._launch()
        self._stepped = True

    def _launch(self) -> None:
        d, m, dev = self.d, self.m, self.device
        Kc, n = self.K, self.n
        wp.launch(K_.controls, dim=(Kc, n), device=dev,
                  inputs=[self.act, self.lo, self.hi, self.residual, self.beh,
                          self.agent_ctrl, d.ctrl, n])
        for _ in range(self.frame_skip):
            mjw.step(m, d)
        cutoff, radius, rng, sector = self.sensor
        wp.launch(K_.sense, dim=(Kc, n), device=dev,
                  inputs=[d.qpos, self.agent_body, self.agent_qpos, self.body_pos, self.qpos0,
                          self.geom_pos, self.geom_agent, self.geoms, self.chan, self.gtype,
                          self.gsize, self.gbody, self.grbound, self.gxpos0, self.gxmat0,
                          self.vec, self.bvec, cutoff, radius, rng, sector, self.dist,
                          self.gid, self.power])
        n_obst, max_steps, fd_mode, goal_distance = self.task
        wp.launch(K_.post, dim=Kc, device=dev,
                  inputs=[d.qpos, d.qvel, self.agent_qpos, self.offsets, self.prm, self.fprm,
                          n_obst, max_steps, fd_mode, goal_distance, self.power, self.ep,
                          self.steps, self.straight, self.beh, self.keeps, self.terms,
                          self.obs, self.rew, self.flags, self.done, self.term_obs,
                          self.metrics, d.time, self.fault_at])
        self._reset(force=0)

    def _reset(self, force: int) -> None:
        d = self.d
        wp.launch(K_.reset, dim=self.K, device=self.device,
                  inputs=[self.flags, force, d.qpos, d.qvel, d.qacc_warmstart, d.time,
                          d.mocap_pos, d.mocap_quat, self.ep, self.beh, self.gxpos0,
                          self.gxmat0, self.obs, self.steps, self.straight, self.s_qpos,
                          self.s_qvel, self.s_time, self.s_mocap_pos, self.s_mocap_quat,
                          self.s_ep, self.s_total, self.s_gxpos0, self.s_gxmat0, self.s_obs,
                          self.s_straight])

    # ---------------------------------------------------------------- torch
    def torch_views(self, prefix: str = "") -> dict:
        """torch tensors sharing the device arrays whose names start with ``prefix``
        (DLPack through :func:`warp.to_torch`: no copy; vectors as trailing dims)."""
        out = {}
        for k, v in vars(self).items():
            if k.startswith(prefix) and isinstance(v, wp.array):
                if k not in self._torch:
                    self._torch[k] = wp.to_torch(v)
                out[k] = self._torch[k]
        return out

    def _torch_act(self):
        return self.torch_views("act")["act"]

    def sync(self) -> None:
        wp.synchronize_device(self.device)


def _as_torch(a: np.ndarray):
    import torch

    return torch.from_numpy(a)
