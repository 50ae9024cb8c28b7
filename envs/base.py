"""PettingZoo ``ParallelEnv`` base for the physical multi-agent tasks.

A task subclasses :class:`PhysicalParallelEnv` and supplies

required hooks
    ``config_cls``                 a frozen dataclass (see :mod:`mjrescue.envs.config`)
    ``_build_scene()``             the task's :class:`~mjrescue.models.scene.Scene`
                                   (its structure; compiled once per env)
    ``_reset_task(options)``       place robots / obstacles / threats for a new
                                   episode through ``self.data`` (``qpos``,
                                   ``mocap_pos``) -- never a recompile
    ``_observe(i)``                observation of robot ``i`` (a fresh array)
    ``_controls(actions)``         ``(n_agents, 2)`` motor commands in [-1, 1] for
                                   the validated action dict
    ``_evaluate()``                after physics: ``(rewards, terminations, infos)``
                                   dicts for the active agents

optional hooks
    ``_agent_spec()``              the robot's :class:`~mjrescue.models.builder.AgentSpec`
    ``_before_physics()``          e.g. move mocap threats along their path
    ``_observe_all()``             a reset's observations of every active robot, by
                                   agent (default: ``_observe``'s)
    ``_overlays()``                extra drawing for ``render()``
    ``_observation_space()`` / ``_action_space()``

The base owns the MuJoCo model and data, the generator ``self.np_random`` (all
task randomness must come from it), action validation, ``frame_skip`` physics
steps per env step, the time limit (``truncations``), physics-fault containment
(a diverging simulation ends the episode as truncated with
``info["physics_error"]``), removal of agents that finish early (they are parked
outside the arena and leave ``self.agents`` for good), and rendering.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, NamedTuple

import gymnasium
import mujoco
import numba
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from mjrescue.models.builder import AgentSpec, build_scene, scene_xml
from mjrescue.models.scene import Scene

from .config import make_config
from .rendering import HumanViewer, Overlays, SceneRenderer, seen_colour
from .sensing import RaySensor

_BAD_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
)
_BAD_WARNING_IDS = np.array([int(w) for w in _BAD_WARNINGS])

# ---------------------------------------------------------------- physics faults
# One contract for every step path (the numpy hooks below, the compiled single step,
# the batched C step and the Warp step of the formation engines): after the physics,
# first the state check (MuJoCo's instability warnings, bit ``k`` for
# ``_BAD_WARNINGS[k]``; a non-finite ``qpos`` / ``qvel``, FAULT_NONFINITE), then the
# world check (an active robot's centre outside :func:`world_bounds`,
# FAULT_LEFT_WORLD). A fault truncates the episode of every robot with
# ``info["physics_error"]`` (the texts below), zero rewards and observations.
#: a non-finite state, or MuJoCo's own reset after a diverging step
FAULT_NONFINITE = -1
#: an active robot left the walled arena (it passed through a wall)
FAULT_LEFT_WORLD = -2


def world_bounds(arena) -> np.ndarray:
    """``(x_lo, y_lo, x_hi, y_hi)`` of the world a robot's centre may be in: the arena
    and its border walls (``wall_thickness`` beyond each side); infinite without
    border walls (:class:`mjrescue.models.scene.Arena`)."""
    if not arena.border_walls:
        return np.array([-np.inf, -np.inf, np.inf, np.inf])
    m = arena.wall_thickness
    return np.array([-m, -m, arena.width + m, arena.height + m], dtype=np.float64)


def left_world_text(agent: str, x: float, y: float, t: float) -> str:
    """``info["physics_error"]`` of FAULT_LEFT_WORLD, every path's."""
    return (f"robot {agent} left the world at ({x:.3g}, {y:.3g}) m, t={t:.3f}s "
            "(it passed through a wall)")


@numba.njit(cache=True, inline="always")
def outside_world(x, y, bounds) -> bool:
    """Whether a centre ``(x, y)`` lies outside :func:`world_bounds` ``bounds``."""
    return x < bounds[0] or y < bounds[1] or x > bounds[2] or y > bounds[3]


@numba.njit(cache=True)
def _state_check(number, ids, counts, qpos, qvel) -> int:
    """Bit k set: warning ``ids[k]`` grew since ``counts`` (updated in place);
    -1: no warning grew but the state is not finite; 0: fine."""
    grew = 0
    for k in range(ids.shape[0]):
        v = number[ids[k]]
        if v > counts[k]:
            grew |= 1 << k
        counts[k] = v
    if grew:
        return grew
    for x in qpos:
        if not math.isfinite(x):
            return -1
    for x in qvel:
        if not math.isfinite(x):
            return -1
    return 0


def _run(addresses: np.ndarray) -> slice | None:
    """The slice of the addresses ``(n, 2)`` in robot order, where they are one
    unbroken increasing range (each robot's x then y); else ``None``."""
    a = np.asarray(addresses).reshape(-1)
    if a.size and np.array_equal(a, np.arange(a[0], a[0] + a.size)):
        return slice(int(a[0]), int(a[0]) + a.size)
    return None


class DataViews(NamedTuple):
    """Views of an ``MjData``'s arrays, made once (:meth:`PhysicalParallelEnv._views`)."""

    data: mujoco.MjData
    warnings: np.ndarray  # warning.number
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    xpos: np.ndarray
    geom_xpos: np.ndarray
    geom_xmat: np.ndarray


class PhysicalParallelEnv(ParallelEnv):
    """Common machinery of the MuJoCo point-mass tasks (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "human"], "render_fps": 10,
                                "name": "base"}
    config_cls: type = None  # set by subclasses

    #: physics step (s), physics steps per env step (dt = timestep * frame_skip) and
    #: MuJoCo integrator (a name of :data:`mjrescue.models.builder.INTEGRATORS`)
    timestep: float = 0.01
    frame_skip: int = 10
    integrator: str = "implicitfast"
    #: run MuJoCo's kinematics after each env step's physics, so that sensing reads the
    #: poses of the new state (``mj_step`` leaves those of the state before its last
    #: physics step in ``data.xpos``: a lag of one ``timestep``)
    kinematics_after_step: bool = False

    def __init__(self, config=None, *, render_mode: str | None = None, **kwargs):
        if self.config_cls is None:
            raise TypeError(f"{type(self).__name__} must set config_cls")
        self.config = make_config(self.config_cls, config, **kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r}; valid: {self.metadata['render_modes']} or None"
            )
        self.render_mode = render_mode
        self.scene: Scene = self._build_scene()
        self.agent_spec: AgentSpec = self._agent_spec()
        self.model, self.index = build_scene(self.scene, self.agent_spec, timestep=self.timestep,
                                              integrator=self.integrator)
        self._configure_model()
        self.data = mujoco.MjData(self.model)
        self.possible_agents: list[str] = list(self.index.agent_names)
        self.agent_id = {a: i for i, a in enumerate(self.possible_agents)}
        self.n = len(self.possible_agents)
        self.sensor = RaySensor(
            self.model, self.index.agent_body, self.agent_spec.ray_directions(),
            self.agent_spec.radius, self._sensor_range(), mode=self._sensor_mode(),
            agent_geom=self.index.agent_geom,
        )
        obs_space = self._observation_space()
        act_space = self._action_space()
        # PettingZoo's API test wants the same space object on every call.
        self._obs_spaces = {a: obs_space for a in self.possible_agents}
        self._act_spaces = {a: act_space for a in self.possible_agents}
        self.agents: list[str] = []
        self._was_reset = False
        self.active = np.zeros(self.n, dtype=bool)
        self.steps = 0
        self._np_random = None
        self._np_random_seed = None
        self._renderer: SceneRenderer | None = None
        self._viewer: HumanViewer | None = None
        self._parked = np.zeros((self.n, 2))
        self.left_at = np.full((self.n, 2), np.nan)
        """Where each robot stood when it left the episode (NaN while it is in it)."""
        for i in range(self.n):
            self._parked[i] = (-1000.0 - 10.0 * i, -1000.0)

    # ------------------------------------------------------------------ hooks
    def _build_scene(self) -> Scene:
        raise NotImplementedError

    def _configure_model(self) -> None:
        """Set model parameters the scene does not describe (e.g. contact softness)."""

    def _agent_spec(self) -> AgentSpec:
        return AgentSpec()

    def _sensor_range(self) -> float:
        return float(getattr(self.config, "sensor_range", 1.0))

    def _sensor_mode(self) -> str:
        """What one range sensor sees: ``"ray"`` or ``"sector"`` (:class:`RaySensor`)."""
        return str(getattr(self.config, "sensor_model", "ray"))

    def _observation_space(self) -> gymnasium.Space:
        raise NotImplementedError

    def _action_space(self) -> gymnasium.Space:
        return gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def _reset_task(self, options: dict | None) -> None:
        raise NotImplementedError

    def _before_physics(self) -> None:
        pass

    def _controls(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        u = np.zeros((self.n, 2))
        for a, act in actions.items():
            u[self.agent_id[a]] = act
        return u

    def _observe(self, i: int) -> np.ndarray:
        raise NotImplementedError

    def _evaluate(self) -> tuple[dict, dict, dict]:
        raise NotImplementedError

    def _overlays(self) -> Overlays | None:
        return None

    # ------------------------------------------------------------ properties
    @property
    def np_random(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    @property
    def dt(self) -> float:
        """Seconds of simulated time per env step."""
        return self.timestep * self.frame_skip

    def scene_xml(self, separator: str = "-") -> str:
        """The model this env steps as one MJCF document (MuJoCo and ``dm_control.mjcf``).

        :func:`mjrescue.models.builder.scene_xml` of the env's scene and robot, with
        ``model.opt.timestep`` (the physics step ``timestep``; an env step is
        ``frame_skip`` of them), the integrator and the contact parameters set by
        ``_configure_model`` taken from ``self.model``."""
        return scene_xml(self.scene, self.agent_spec, model=self.model, separator=separator)

    def observation_space(self, agent: str) -> gymnasium.Space:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.Space:
        return self._act_spaces[agent]

    @property
    def state_space(self) -> gymnasium.spaces.Box:
        """The space of :meth:`state`: every robot's observation space, concatenated."""
        if getattr(self, "_state_space", None) is None:
            spaces = [self._obs_spaces[a] for a in self.possible_agents]
            self._state_space = gymnasium.spaces.Box(
                np.concatenate([s.low for s in spaces]), np.concatenate([s.high for s in spaces]),
                dtype=spaces[0].dtype)
        return self._state_space

    def state(self) -> np.ndarray:
        """The global state: every robot's observation (those that left too), concatenated
        in agent order, as PettingZoo's MPE envs define it (``simple_env.state``)."""
        if not self._was_reset:
            raise RuntimeError(f"{type(self).__name__}.state() before reset(): call "
                               "reset() first")
        return np.concatenate([self._observe(i) for i in range(len(self.possible_agents))])

    def positions(self) -> np.ndarray:
        """Robot positions ``(n, 2)`` (a copy: fancy indexing copies)."""
        return self.data.qpos[self.index.agent_qpos]

    def velocities(self) -> np.ndarray:
        return self.data.qvel[self.index.agent_qvel]

    def set_positions(self, xy: np.ndarray) -> None:
        self.data.qpos[self.index.agent_qpos] = xy
        self.data.qvel[self.index.agent_qvel] = 0.0

    # ------------------------------------------------------------------- API
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        mujoco.mj_resetData(self.model, self.data)
        self._was_reset = True
        self.agents = list(self.possible_agents)
        self.active[:] = True
        self.left_at[:] = np.nan
        self.steps = 0
        self._reset_task(options)
        mujoco.mj_forward(self.model, self.data)
        self.trail: list[np.ndarray] = [self.positions()] if self.render_mode else []
        self._warn_counts = self._warning_counts()
        self._sense()
        obs = self._observe_all()
        infos = {a: self._reset_info(self.agent_id[a]) for a in self.agents}
        if self.render_mode == "human":
            self._show()
        return obs, infos

    def _observe_all(self) -> dict[str, np.ndarray]:
        """Every active robot's observation (``_observe``), by agent: a reset's."""
        return {a: self._observe(self.agent_id[a]) for a in self.agents}

    def _reset_info(self, i: int) -> dict:
        return {}

    def validate_actions(self, actions: dict[str, Any]) -> dict[str, np.ndarray]:
        """Check one action per active agent; continuous actions are clipped to the box."""
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        extra = sorted(set(actions) - set(self.agents))
        if extra:
            raise ValueError(f"actions given for agents that are not active: {extra}")
        out = {}
        for a in self.agents:
            if a not in actions:
                raise ValueError(f"missing action for agent {a!r}")
            out[a] = validate_action(self._act_spaces[a], actions[a], a)
        return out

    def step(self, actions: dict[str, Any]):
        self._apply_actions(actions)
        mujoco.mj_step(self.model, self.data, self.frame_skip)  # frame_skip steps in one call
        if self.kinematics_after_step:
            mujoco.mj_kinematics(self.model, self.data)
        out = self._finish_step(self._physics_error())
        if self.render_mode == "human":
            self._show()
        return out

    # The two halves of ``step`` around the physics, shared with the batched
    # VecEnv (:mod:`mjrescue.envs.batched`), which steps many copies' physics in
    # one ``mujoco.rollout`` call between them.
    def _apply_actions(self, actions: dict[str, Any]) -> np.ndarray:
        """Validate ``actions``, set ``data.ctrl``; returns the control rows ``(n, 2)``."""
        if not self.agents:
            raise RuntimeError("step() called with no active agents; call reset() first")
        acts = self.validate_actions(actions)
        u = np.clip(self._controls(acts), -1.0, 1.0)
        u[~self.active] = 0.0
        self.data.ctrl[self.index.agent_ctrl] = u
        self._before_physics()
        return u

    def _finish_step(self, error: str | None):
        """Everything after the physics: sensing, rewards, time limit, removals."""
        self.steps += 1
        if self.render_mode:
            self.trail.append(np.where(self.active[:, None], self.positions(), np.nan))
        if error is None:
            self._sense()
            rewards, terms, infos = self._evaluate()
        else:
            warnings.warn(f"{type(self).__name__}: physics error, episode truncated: {error}",
                          RuntimeWarning, stacklevel=3)
            mujoco.mj_resetData(self.model, self.data)
            mujoco.mj_forward(self.model, self.data)
            rewards = {a: 0.0 for a in self.agents}
            terms = {a: False for a in self.agents}
            infos = {a: {"physics_error": error} for a in self.agents}
        limit = self.steps >= self._max_steps()
        truncs = {a: bool(limit or error is not None) and not terms[a] for a in self.agents}
        obs = {}
        for a in self.agents:
            i = self.agent_id[a]
            o = self._observe(i) if error is None else np.zeros(
                self._obs_spaces[a].shape, self._obs_spaces[a].dtype)
            obs[a] = o
        for a in list(self.agents):
            if terms[a] or truncs[a]:
                self._remove(a)
        return obs, rewards, terms, truncs, infos

    def _max_steps(self) -> int:
        return int(getattr(self.config, "max_steps", 1000))

    def _remove(self, agent: str) -> None:
        i = self.agent_id[agent]
        self.agents.remove(agent)
        self.active[i] = False
        self.left_at[i] = self.data.qpos[self.index.agent_qpos[i]]
        self.data.qpos[self.index.agent_qpos[i]] = self._parked[i]
        self.data.qvel[self.index.agent_qvel[i]] = 0.0
        self.data.ctrl[self.index.agent_ctrl[i]] = 0.0
        mujoco.mj_kinematics(self.model, self.data)

    def _remove_all(self) -> None:
        """``_remove`` of every active robot (an episode's end): the same state, with
        the robots' arrays written at once and one ``mj_kinematics`` call after them
        all, instead of one a robot (kinematics depends on the positions alone, so
        the last call's result is the same). Otherwise (a subclass's own ``_remove``,
        robots that left before, addresses that are no range) ``_remove`` robot by
        robot."""
        agents = self.agents
        ix = self.index
        # all of them at once: slices where the addresses are ranges
        if type(self)._remove is PhysicalParallelEnv._remove and len(agents) == self.n:
            runs = self.__dict__.get("_agent_runs")
            if runs is None or runs[0] is not ix:
                runs = self._agent_runs = (ix, *(_run(a) for a in (
                    ix.agent_qpos, ix.agent_qvel, ix.agent_ctrl)))
            if None not in runs:
                agents.clear()
                v = self._views()
                qpos = v.qpos[runs[1]]
                self.active[:] = False
                self.left_at[:] = qpos.reshape(self.n, 2)
                qpos[:] = self._parked.reshape(-1)
                v.qvel[runs[2]] = 0.0
                v.ctrl[runs[3]] = 0.0
                mujoco.mj_kinematics(self.model, v.data)
                return
        for a in list(agents):
            self._remove(a)

    def _sense(self) -> None:
        self.powers = self.sensor.sense(self.data, self.active)

    def _warning_counts(self) -> np.ndarray:
        return self.data.warning.number[_BAD_WARNING_IDS]

    def _views(self) -> DataViews:
        """A :class:`DataViews` of ``self.data``'s arrays, made once (each access of a
        binding property builds a new array object, 0.2-1 us). Made again when
        ``data`` is another object, or when the views were copied away from it (a deep
        copy or a pickle of the env leaves arrays without a base)."""
        v = self.__dict__.get("_data_views")
        d = self.data
        if v is None or v.data is not d or v.warnings.base is None:
            v = self._data_views = DataViews(d, d.warning.number, d.qpos, d.qvel, d.ctrl,
                                             d.xpos, d.geom_xpos, d.geom_xmat)
        return v

    def _physics_error(self) -> str | None:
        v = self._views()
        # one compiled call (about 10 us of small numpy calls before)
        code = _state_check(v.warnings, _BAD_WARNING_IDS, self._warn_counts, v.qpos, v.qvel)
        if code != 0:
            return self._physics_error_text(code)
        return self._left_world()

    def _left_world(self) -> str | None:
        """A robot outside the walled arena (it passed through a wall): an error text."""
        if not self.active.any():
            return None
        b = world_bounds(self.scene.arena)
        p = self.positions()[self.active]
        out = (p[:, 0] < b[0]) | (p[:, 1] < b[1]) | (p[:, 0] > b[2]) | (p[:, 1] > b[3])
        if not out.any():
            return None
        i = int(np.flatnonzero(self.active)[np.argmax(out)])
        x, y = self.positions()[i]
        return left_world_text(self.possible_agents[i], x, y, self.data.time)

    def _physics_error_text(self, code: int) -> str:
        """The message for a fault code (> 0: warnings of :func:`_state_check`,
        FAULT_NONFINITE, FAULT_LEFT_WORLD: read from the current state)."""
        if code == FAULT_LEFT_WORLD:
            return self._left_world() or "a robot left the world"
        if code > 0:
            names = [w.name for k, w in enumerate(_BAD_WARNINGS) if code >> k & 1]
            return f"MuJoCo instability warning {', '.join(names)} at t={self.data.time:.3f}s"
        return f"non-finite state at t={self.data.time:.3f}s"

    # -------------------------------------------------------------- rendering
    def render(self):
        """``rgb_array``: the frame of the current state (:meth:`render_frame`);
        ``human``: the state drawn in a window (:meth:`_show`, which ``reset`` and
        ``step`` also call, as Gymnasium's ``human`` mode asks), returns None."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called with render_mode=None")
            return None
        if self.render_mode == "human":
            self._show()
            return None
        return self.render_frame()

    def _show(self) -> None:
        """``render_mode="human"``: the current state, with the frames' overlays, in the
        window (:class:`~mjrescue.envs.rendering.HumanViewer`, opened on first use)."""
        if self._viewer is None:
            self._viewer = HumanViewer(self.model, self.data,
                                       camera=getattr(self.config, "render_camera", "top"),
                                       fps=self.metadata["render_fps"])
        ov = None
        if getattr(self.config, "render_overlays", True):
            ov = self._overlays() or Overlays()
            self._trail_overlays(ov)
        self._viewer.show(ov)

    def render_frame(self, camera: str | None = None, overlays: bool | None = None) -> np.ndarray:
        """An RGB frame ``(H, W, 3)`` uint8 of the current state."""
        if self._renderer is None:
            w, h = getattr(self.config, "render_size", (640, 480))
            self._renderer = SceneRenderer(self.model, width=w, height=h)
        cam = camera or getattr(self.config, "render_camera", "top")
        show = getattr(self.config, "render_overlays", True) if overlays is None else overlays
        ov = None
        if show:
            ov = self._overlays() or Overlays()
            self._trail_overlays(ov)
        frame = self._renderer.render(self.data, camera=cam, overlays=ov)
        self._last_frame = frame  # (a reference: the legend reads its colours)
        return frame

    def legend(self) -> list:
        """What the colours of this env's frames mean, as :func:`~mjrescue.envs.rendering.
        draw_legend` items: the robots and the task's elements (:meth:`_legend_items`),
        each scene element in the colour the last rendered frame shows it (lighting makes
        a render lighter than the model's ``rgba``), the overlays in their own."""
        items = []
        for label, where, shape in self._legend_items():
            if isinstance(where, str):  # a body, geom or site name: its colour as rendered
                where = self._seen(where)
            items.append((label, tuple(where), shape))
        return items

    def _seen(self, name: str) -> tuple[float, ...]:
        """The rendered colour at the named body, geom or site (its model ``rgba`` when no
        frame was rendered yet)."""
        m, d = self.model, self.data
        for kind, pos, rgba in ((mujoco.mjtObj.mjOBJ_SITE, d.site_xpos, m.site_rgba),
                                (mujoco.mjtObj.mjOBJ_GEOM, d.geom_xpos, m.geom_rgba),
                                (mujoco.mjtObj.mjOBJ_BODY, d.xpos, None)):
            k = mujoco.mj_name2id(m, kind, name)
            if k < 0:
                continue
            frame = getattr(self, "_last_frame", None)
            if frame is not None and self._renderer is not None:
                return seen_colour(frame, self._renderer, pos[k])
            if rgba is not None:
                return tuple(float(v) for v in rgba[k][:3])
        raise KeyError(f"no body, geom or site named {name!r}")

    def _legend_items(self) -> list:
        """``(label, colour or element name, swatch)`` per legend line; the robots here,
        tasks add theirs."""
        g = self.index.agent_geom[0]
        rgba = tuple(float(v) for v in self.model.geom_rgba[g][:3])
        return [("robot (one colour each)", rgba, "disc"),
                ("path so far", rgba, "dots")]

    def _trail_overlays(self, ov: Overlays, every: int = 2) -> None:
        """Trajectories so far: one dotted path per robot, in the robot's colour."""
        trail = getattr(self, "trail", [])
        if len(trail) < 2:
            return
        pts = np.asarray(trail[::every])
        z = 0.02
        for i in range(self.n):
            rgba = tuple(float(c) for c in self.model.geom_rgba[self.index.agent_geom[i]])
            rgba = (rgba[0], rgba[1], rgba[2], 0.6)
            for p in pts[:, i]:
                if np.all(np.isfinite(p)):
                    ov.point(np.array([p[0], p[1], z]), rgba, size=0.25 * self.agent_spec.radius)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if getattr(self, "_viewer", None) is not None:
            self._viewer.close()
            self._viewer = None


def validate_action(space: gymnasium.Space, action: Any, agent: str) -> np.ndarray:
    """One agent's action, checked against its space (clear errors, Box clipped)."""
    if isinstance(space, gymnasium.spaces.Discrete):
        arr = np.asarray(action)
        if arr.shape not in ((), (1,)) or not np.issubdtype(arr.dtype, np.integer):
            if arr.shape in ((), (1,)) and np.issubdtype(arr.dtype, np.floating) and \
                    np.isfinite(arr).all() and float(arr.reshape(-1)[0]).is_integer():
                f = float(arr.reshape(-1)[0])
                if not space.start <= f < space.start + space.n:  # before int64 wraps 1e39
                    raise ValueError(
                        f"agent {agent!r}: discrete action {f:g} outside [{space.start}, "
                        f"{space.start + space.n - 1}]")
                arr = arr.astype(np.int64)
            else:
                raise ValueError(
                    f"agent {agent!r}: discrete action must be an integer in "
                    f"[0, {space.n - 1}], got {action!r}"
                )
        a = int(arr.reshape(-1)[0])
        if not (space.start <= a < space.start + space.n):
            raise ValueError(
                f"agent {agent!r}: discrete action {a} outside [{space.start}, "
                f"{space.start + space.n - 1}]"
            )
        return np.int64(a)
    if isinstance(space, gymnasium.spaces.Box):
        if type(action) is np.ndarray and action.dtype.kind == "f" and \
                action.shape == space.shape:
            # fast path (the common case, a float array from a policy): same result
            arr = action.astype(np.float64)
            if not math.isfinite(arr.sum()) and not np.isfinite(arr).all():
                raise ValueError(f"agent {agent!r}: action has NaN or infinite values: {arr}")
            return np.minimum(np.maximum(arr, space.low), space.high)
        arr = np.asarray(action)
        if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
            raise ValueError(f"agent {agent!r}: action dtype {arr.dtype} is not numeric")
        if arr.dtype.kind == "c":
            raise ValueError(f"agent {agent!r}: action is complex ({arr.dtype}): {action!r}; "
                             "give real numbers")
        if arr.shape != space.shape:
            raise ValueError(
                f"agent {agent!r}: action shape {arr.shape} != expected {space.shape}"
            )
        arr = arr.astype(np.float64)
        if not np.isfinite(arr).all():
            raise ValueError(f"agent {agent!r}: action has NaN or infinite values: {arr}")
        return np.clip(arr, space.low, space.high)
    return action


def expected_times(state0: np.ndarray, dt: float) -> np.ndarray:
    """Each copy's ``time`` after an env step of ``dt`` from ``state0`` (rows of the
    full physics state, time first), NaN where MuJoCo will reset the copy at once:
    a non-finite or huge (``mjMAXVAL``, 1e10) start state, which its step resets
    before integrating, so that the time check alone would miss it when the reset
    state's time plus one step equals the expected one (one physics step per env
    step, from time 0)."""
    t = state0[:, 0] + dt
    bad = ~(np.abs(state0) < 1e10).all(axis=1)
    if bad.any():
        t = t.copy()
        t[bad] = np.nan
    return t
