"""Formation control through circular obstacles (formation study, Table 3.1).

``FormationParallelEnv`` (PettingZoo: ``formation_v1.parallel_env``, and
``formation_v0.parallel_env`` for the observation without the goal distance) and
``mjrescue/Formation-v1`` / ``-v0`` (Gymnasium, one robot's view): :func:`make_version`.
See the class docstring.
"""

from __future__ import annotations

import gymnasium
import mujoco
import numpy as np

from mjrescue.envs.formation.behaviors import (BEHAVIORS, clip_norm, combine_forces,
                                               formation_offsets)
from mjrescue.models.builder import AgentSpec
from mjrescue.models.scene import AgentStart, Arena, CircleObstacle, Goal, Scene

from ..base import PhysicalParallelEnv
from ..rendering import Overlays
from .config import PHYSICS_STEP, FormationConfig
from .engines.kernels import fast_behavior_vectors
from .engines.single import CompiledStep
from .task import (B_F_CONTROL, B_KEEPS, BLOCK, DISCRETE_FORCES, OBS_LIMIT, REWARD, STEP_TERMS,
                   episode_layout, episode_metrics, observation_layout, step_info)

#: The env's versions (the manual's version history): version -> the config fields it
#: fixes. ``formation_v0`` / ``mjrescue/Formation-v0`` and ``formation_v1`` /
#: ``mjrescue/Formation-v1`` are :func:`make_version` of them.
VERSIONS: dict[int, dict[str, object]] = {
    0: {"observe_goal_distance": False},
    1: {"observe_goal_distance": True},
}


def _segment_blocked(a: np.ndarray, b: np.ndarray, circles: np.ndarray, r: float) -> bool:
    """Whether the segment ``a``-``b`` passes through one of the circles (radius ``r``)."""
    d = b - a
    t = np.clip(((circles - a) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    near = a + t[:, None] * d
    return bool((np.linalg.norm(circles - near, axis=1) < r).any())


#: where each per-episode array lies in the env's flat ``_ep`` array
#: (:func:`mjrescue.envs.formation.task.episode_layout`)
_episode_layout = episode_layout


class _EpisodeView:
    """An attribute that is a view of part of the env's ``_ep`` array; setting it copies
    the values in (a new episode gets a new ``_ep``, so earlier views keep theirs)."""

    def __init__(self, name: str):
        self.name = name

    def _slot(self, env):
        return env._ep_layout[self.name]

    def __get__(self, env, owner=None):
        if env is None:
            return self
        a, b, shape = self._slot(env)
        return env._ep[a:b].reshape(shape)

    def __set__(self, env, value) -> None:
        a, b, shape = self._slot(env)
        env._ep[a:b] = np.asarray(value, dtype=np.float64).reshape(-1)


class FormationTask(PhysicalParallelEnv):
    """The formation task written once: the readable reference every engine
    (:mod:`mjrescue.envs.formation.engines`) stands in for. Scene and episodes
    (``_build_scene``, ``_reset_task``), sensing and the behaviour vectors
    (``_sense``, :mod:`.behaviors`), Algorithm 2 (``_controls``), observations
    (``_observe``), rewards and metrics (``_evaluate``, ``_episode_metrics``, the
    layouts of :mod:`.task`); :class:`FormationParallelEnv` is the env users make,
    this with the compiled step."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10, "name": "formation_v0"}
    config_cls = FormationConfig
    # one MuJoCo Euler step per iteration, as eq. 3.1 (docs/physics_split.md)
    timestep = PHYSICS_STEP
    frame_skip = 1
    integrator = "euler"
    kinematics_after_step = True
    max_placement_attempts = 20_000

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # the PettingZoo name of the version this config makes (VERSIONS)
        self.metadata = {**type(self).metadata, "name": f"formation_v{self.version}"}

    # the episode's arrays: views of ``self._ep`` (see _episode_layout)
    goal = _EpisodeView("goal")
    circles = _EpisodeView("circles")
    _prev_pos = _EpisodeView("prev_pos")
    travelled = _EpisodeView("travelled")
    """Distance each robot travelled this episode (m)."""
    touch_steps = _EpisodeView("touch_steps")
    """Steps each robot touched an obstacle or wall this episode."""
    fd_agent_sum = _EpisodeView("fd_agent_sum")
    """Sum over the episode's steps of each robot's slot distance (m)."""
    returns = _EpisodeView("returns")
    """Each robot's return so far."""

    @property
    def fd_sum(self) -> float:
        """Sum over the episode's steps of the robots' mean slot distance (m)."""
        return float(self._ep[-1])

    @fd_sum.setter
    def fd_sum(self, value: float) -> None:
        self._ep[-1] = value

    # ------------------------------------------------------------ structure
    def _agent_spec(self) -> AgentSpec:
        c = self.config
        return AgentSpec(mass=c.agent_mass, radius=c.agent_radius, damping=c.agent_damping,
                         gear=c.agent_gear)

    def _configure_model(self) -> None:
        """Contacts as eq. 3.1's ``F_collision`` (``contact_model='penalty'``).

        MPE's collision force is ``contact_stiffness`` times the overlap of two discs
        along their centre line, applied explicitly for one step. MuJoCo's soft
        contact with ``solref = (-S, 0)`` (direct stiffness, no damping) and a
        constant, small impedance (``solimp`` 0.001) accelerates the pair apart by
        ``S`` per metre of overlap, in the contact's coordinate: ``S = K / m`` for a
        robot against a fixed obstacle or wall, ``2 K / m`` between two robots of
        mass ``m`` (each feels ``K`` per metre). The Euler step, implicit in the
        joint damping, divides a step's impulse by ``1 + h c / m``; ``S`` is
        multiplied by it so that the collision impulse is eq. 3.1's undamped
        ``dt F / m``. Obstacles get priority 1, so their ``solref`` holds on
        robot-obstacle contacts (MuJoCo takes the higher priority geom's). Checked
        against eq. 3.1 by ``benchmarks/physics_split.py`` and the tests."""
        c = self.config
        if c.contact_model != "penalty":
            return
        m = self.model
        h = m.opt.timestep
        implicit = self.integrator != "rk4"
        S = c.contact_stiffness / c.agent_mass
        if implicit:
            S *= 1.0 + h * c.agent_damping / c.agent_mass
        d = 1e-3
        m.geom_solimp[:] = [d, d, 0.001, 0.5, 2.0]
        m.geom_solref[:] = [-S, 0.0]
        m.geom_priority[:] = 1
        for g in self.index.agent_geom:
            m.geom_solref[g] = [-2.0 * S, 0.0]
            m.geom_priority[g] = 0

    def _build_scene(self) -> Scene:
        c = self.config
        self.offsets = formation_offsets(c.formation, c.n_agents, c.formation_spacing)
        rng = np.random.default_rng(c.layout_seed)
        L = c.arena_size
        start, goal = np.array([0.15 * L, 0.15 * L]), np.array([0.85 * L, 0.85 * L])
        self._fixed_start, self._fixed_goal = start, goal
        circles = self._place_obstacles(rng, start, goal)
        self._fixed_circles = circles
        # compile-time poses only (reset places the robots exactly); rounded so that an
        # MJCF export (6 significant digits) reproduces them
        starts = np.round(self._start_slots(start, goal), 4)
        circles = np.round(circles, 4)
        self._fixed_circles = circles
        return Scene(
            name="formation",
            arena=Arena(L, L),
            circles=tuple(CircleObstacle(f"obstacle_{k}", x, y, c.obstacle_radius)
                          for k, (x, y) in enumerate(circles)),
            goals=(Goal("goal", goal[0], goal[1], c.goal_radius),),
            agents=tuple(AgentStart(f"agent_{i}", x, y) for i, (x, y) in enumerate(starts)),
        )

    def _start_slots(self, centre: np.ndarray, goal: np.ndarray) -> np.ndarray:
        d = goal - centre
        d = d / (np.linalg.norm(d) + 1e-12)
        R = np.array([[d[0], -d[1]], [d[1], d[0]]])
        return centre + (R @ self.offsets.T).T

    def _clear_of(self, p: np.ndarray, circles: list | np.ndarray, gap: float) -> bool:
        r = self.config.obstacle_radius
        return all(np.linalg.norm(p - q) >= r + gap for q in circles)

    def _place_obstacles(self, rng: np.random.Generator, start, goal) -> np.ndarray:
        c = self.config
        r, L = c.obstacle_radius, c.arena_size
        starts = self._start_slots(start, goal)
        keep_start = c.agent_radius + c.start_clearance
        keep_goal = c.goal_radius + c.goal_clearance
        out: list[np.ndarray] = []
        if c.block_direct_path and c.n_obstacles > 0:
            d = goal - start
            u = d / (np.linalg.norm(d) + 1e-12)
            perp = np.array([-u[1], u[0]])
            frac = rng.uniform(0.35, 0.65)
            off = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.3)
            out.append(start + frac * d + off * perp)
        attempts = 0
        lo, hi = r + c.wall_gap, L - r - c.wall_gap
        while len(out) < c.n_obstacles:
            attempts += 1
            if attempts > self.max_placement_attempts:
                raise ValueError(
                    f"obstacle_coverage={c.obstacle_coverage}: could place only {len(out)} of "
                    f"{c.n_obstacles} obstacles of radius {r} in {self.max_placement_attempts} "
                    "attempts; lower obstacle_coverage, obstacle_radius or obstacle_gap")
            p = rng.uniform(lo, hi, size=2)
            if np.linalg.norm(p - goal) < r + keep_goal:
                continue
            if np.min(np.linalg.norm(starts - p, axis=1)) < r + keep_start:
                continue
            if any(np.linalg.norm(p - q) < 2 * r + c.obstacle_gap for q in out):
                continue
            out.append(p)
        return np.array(out).reshape(-1, 2)

    def _draw_start_goal(self, rng: np.random.Generator, circles) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        L = c.arena_size
        m = c.formation_width / 2 + c.agent_radius + 0.5
        for _ in range(self.max_placement_attempts):
            start = rng.uniform(m, L - m, size=2)
            goal = rng.uniform(m, L - m, size=2)
            if np.linalg.norm(goal - start) < c.start_goal_distance * L:
                continue
            slots = self._start_slots(start, goal)
            if np.any(slots < c.agent_radius + 0.2) or np.any(slots > L - c.agent_radius - 0.2):
                continue
            if circles is not None and len(circles):
                if not all(self._clear_of(s, circles, c.agent_radius + c.start_clearance)
                           for s in slots):
                    continue
                if not self._clear_of(goal, circles, c.goal_radius + c.goal_clearance):
                    continue
                if c.block_direct_path and not _segment_blocked(start, goal, circles,
                                                                c.obstacle_radius):
                    continue
            return start, goal
        raise ValueError("could not draw a start and goal clear of the obstacles")

    @property
    def obs_layout(self):
        """Where each slot of a robot's observation lies: name -> ``slice``
        (:data:`~.task.OBSERVATION`, :func:`~.task.observation_layout`), e.g.
        ``obs[env.obs_layout["goal_distance"]]``."""
        return observation_layout(self.agent_spec.n_rays, self.config.observe_goal_distance)

    @property
    def version(self) -> int:
        """The env's version (:data:`VERSIONS`): 1 with the goal distance observed, else 0."""
        return next(v for v, fixed in VERSIONS.items()
                    if all(getattr(self.config, k) == x for k, x in fixed.items()))

    def _observation_space(self):
        n = self.obs_layout["robot_id"].stop
        return gymnasium.spaces.Box(-OBS_LIMIT, OBS_LIMIT, shape=(n,), dtype=np.float32)

    def _action_space(self):
        if self.config.discrete:
            return gymnasium.spaces.Discrete(5)
        return gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    # --------------------------------------------------------------- episode
    def _reset_task(self, options):
        c = self.config
        fs = self.__dict__.get("_fast_step")
        if fs is not None:  # the compiled calls take this episode's arrays
            fs.calls = None
            if fs.offsets_key != self.offsets.tobytes():  # new offsets: packed again
                fs.offsets = np.array(self.offsets, dtype=np.float64)
                fs.offsets_key = fs.offsets.tobytes()
                fs.sensor = None  # (bound again before the next compiled call)
        # a fixed world starts every episode alike: after the first, the same writes
        # with the numbers that one made (``_fixed_world``), none of them made again
        fixed = not c.random_obstacles and not c.random_start_goal and \
            type(self)._start_slots is FormationParallelEnv._start_slots
        kept = self.__dict__.get("_world_kept") if fixed else None
        if kept is not None and kept[0] == self._world_key():
            _, layout, ep, start, goal, circles, slots, dist = kept
            self._ep_layout = layout
            self._ep = ep.copy()
            self.start_centre = start.copy()
            if len(circles):
                self.data.mocap_pos[self.index.circle_mocap, :2] = circles
            self.model.site_pos[self._goal_site(), :2] = goal
            self.set_positions(slots)
            self.start_positions = slots.copy()
            self.straight_distance = dist
            self.f_control = np.zeros((self.n, 2))
            return
        rng = self.np_random
        if c.random_obstacles:
            if c.random_start_goal:
                start, goal = self._draw_start_goal(rng, None)
            else:
                start, goal = self._fixed_start, self._fixed_goal
            circles = self._place_obstacles(rng, start, goal)
        else:
            circles = self._fixed_circles
            if c.random_start_goal:
                start, goal = self._draw_start_goal(rng, circles)
            else:
                start, goal = self._fixed_start, self._fixed_goal
        # goal, obstacles and the running sums live in one fresh flat array per episode,
        # one argument for the compiled step (the attributes are views of it)
        self._ep_layout, size = _episode_layout(self.n, c.n_obstacles)
        self._ep = np.zeros(size)
        self.goal = np.asarray(goal, dtype=np.float64)
        self.start_centre = np.asarray(start, dtype=np.float64).copy()
        self.circles = np.asarray(circles, dtype=np.float64).reshape(-1, 2)
        if len(self.circles):
            self.data.mocap_pos[self.index.circle_mocap, :2] = self.circles
        self.model.site_pos[self._goal_site(), :2] = self.goal
        starts = self._start_slots(self.start_centre, self.goal)
        self.straight_distance = float(np.linalg.norm(self.goal - self.start_centre))
        self.set_positions(starts)
        self.start_positions = starts.copy()
        self._prev_pos = starts
        self.f_control = np.zeros((self.n, 2))
        if fixed:
            self._world_kept = self._fixed_world(starts)

    def _world_key(self) -> tuple:
        """What a fixed world's episode start is made of: its start, goal, obstacles and
        the formation offsets (as bytes)."""
        return (self._fixed_start.tobytes(), self._fixed_goal.tobytes(),
                np.asarray(self._fixed_circles).tobytes(), self.offsets.tobytes())

    def _fixed_world(self, starts: np.ndarray) -> tuple:
        """What a fixed world's reset made, for the next resets (``_reset_task``): the
        key it holds for (``_world_key``), the episode layout, the episode array as it
        starts (goal, obstacles, previous positions = the slots, zero sums), the
        start, the goal, the obstacles, the slots and the straight distance. The next
        resets make the same writes with them (``mocap_pos``, the goal site, the
        positions); the arrays are read-only and each episode copies what it keeps."""
        kept = (self._ep.copy(), self.start_centre.copy(), self.goal.copy(),
                self.circles.copy(), starts)
        for a in kept:
            a.flags.writeable = False
        return (self._world_key(), self._ep_layout, *kept, self.straight_distance)

    @property
    def behaviors(self) -> dict[str, np.ndarray]:
        """The behaviour vectors of the current state: ``move_to_goal``,
        ``maintain_formation``, ``avoid_obstacle``, ``avoid_neighbor`` (``(n, 2)``
        each), ``total`` (= F_bb), ``slots`` ``(n, 2)`` and ``keeps`` ``(n,)``."""
        b = self.__dict__.get("_behaviors")
        if b is None:  # after a compiled step: made from its arrays
            beh = self._beh
            b = self._behaviors = {name: beh[k] for k, name in enumerate(BLOCK[:B_F_CONTROL])}
            b["keeps"] = beh[B_KEEPS, :, 0] > 0.5
        return b

    @behaviors.setter
    def behaviors(self, value: dict) -> None:
        self._behaviors, self._beh = value, None

    @property
    def f_control(self) -> np.ndarray:
        """The control forces ``F_control`` of the last step, ``(n, 2)`` (Algorithm 2's
        output, before the motors' clip to [-1, 1])."""
        fc = self.__dict__.get("_f_control")
        if fc is None:  # after a compiled step: its block's row
            fc = self._f_control = self._beh[B_F_CONTROL]
        return fc

    @f_control.setter
    def f_control(self, value: np.ndarray) -> None:
        self._f_control = value

    @property
    def powers(self) -> np.ndarray:
        """Ray powers of the current state ``(n, n_rays, 2)`` (see :mod:`.sensing`)."""
        p = self.__dict__.get("_powers")
        if p is None:  # after a compiled step: a copy of the sensor's buffer
            p = self._powers = self.sensor._pow4[0].copy()
        return p

    @powers.setter
    def powers(self, value: np.ndarray) -> None:
        self._powers = value

    def _goal_site(self) -> int:
        kept = self.__dict__.get("_goal_site_id")  # (model, id): looked up once a model
        if kept is None or kept[0] is not self.model:
            kept = self._goal_site_id = (
                self.model, mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "goal"))
        return kept[1]

    def _sense(self) -> None:
        """The sensors' powers and the behaviour vectors of the current state (the
        behaviours through the compiled kernel where it covers the config: the numpy
        original's numbers, :func:`~.engines.kernels.fast_behavior_vectors`)."""
        super()._sense()
        c = self.config
        self.behaviors = fast_behavior_vectors(  # compiled (envs/formation/engines/kernels.py)
            self.positions(), self.goal, radius=c.agent_radius, circles=self.circles,
            circle_radius=c.obstacle_radius, arena=(c.arena_size, c.arena_size),
            offsets=self.offsets, params=c.bb, reference=c.reference,
            assignment=c.assignment, active=self.active,
        )

    def _controls(self, actions):
        c = self.config
        f_rl = np.zeros((self.n, 2))
        for a, act in actions.items():
            f_rl[self.agent_id[a]] = DISCRETE_FORCES[int(act)] if c.discrete else act
        if c.residual:
            u = combine_forces(self.behaviors["total"], f_rl)
        else:
            u = clip_norm(f_rl)
        u[~self.active] = 0.0
        self.f_control = u
        return u

    def _observe(self, i):
        lay = self.obs_layout
        shape = self._obs_spaces[self.possible_agents[i]].shape
        if shape != (lay["robot_id"].stop,):
            raise ValueError(f"{type(self).__name__}: an observation space of shape {shape} "
                             f"for the layout of {lay['robot_id'].stop} numbers "
                             "(task.OBSERVATION); override _observe with _observation_space")
        o = np.empty(shape, dtype=np.float32)
        for b in BEHAVIORS:
            o[lay[b]] = self.behaviors[b][i]
        o[lay["sensors"]] = self.powers[i].reshape(-1)
        if "goal_distance" in lay:
            o[lay["goal_distance"]] = self.goal_distances()[i] / self.config.arena_size
        o[lay["robot_id"]] = i / max(self.n - 1, 1)
        return np.clip(o, -OBS_LIMIT, OBS_LIMIT)

    def goal_distances(self) -> np.ndarray:
        """Each robot's distance from its centre to the goal, ``(n,)`` (m): the info's
        ``distance_to_goal`` and, divided by ``arena_size``, the observation's
        ``goal_distance``."""
        return np.linalg.norm(self.positions() - self.goal, axis=1)

    def touching_obstacle(self) -> np.ndarray:
        """Robots in contact with an obstacle or a wall (surface gap <= 1 mm)."""
        c = self.config
        pos = self.positions()
        tol = 1e-3
        touch = np.zeros(self.n, dtype=bool)
        if len(self.circles):
            d = np.linalg.norm(pos[:, None, :] - self.circles[None, :, :], axis=2)
            touch |= (d - c.obstacle_radius - c.agent_radius <= tol).any(axis=1)
        L = c.arena_size
        touch |= ((pos - c.agent_radius <= tol) | (pos + c.agent_radius >= L - tol)).any(axis=1)
        return touch & self.active

    def formation_displacement(self) -> np.ndarray:
        """Each robot's distance to its slot (m); 0 for robots that keep no formation."""
        b = self.behaviors
        d = np.linalg.norm(b["slots"] - self.positions(), axis=1)
        return np.where(b["keeps"], d, 0.0)

    def _evaluate(self):
        c = self.config
        pos = self.positions()
        act = self.active.copy()
        step_len = np.linalg.norm(pos - self._prev_pos, axis=1)
        self.travelled[act] += step_len[act]
        self._prev_pos = pos
        dist = self.goal_distances()
        touch = self.touching_obstacle()
        self.touch_steps += touch
        fd = self.formation_displacement()
        self.fd_agent_sum += fd
        self.fd_sum += float(fd[act].mean()) if act.any() else 0.0
        reached = (dist <= c.goal_radius) & act
        group = bool(reached.any())
        last = group or self.steps >= c.max_steps
        fd_now = float(fd[act].mean()) if act.any() else 0.0
        fd_total = {"final": fd_now, "mean": self.fd_sum / self.steps,
                    "sum": self.fd_sum}[c.fd_reduction]
        rewards, terms, infos = {}, {}, {}
        for a in self.agents:
            i = self.agent_id[a]
            # the study's reward terms (eq. 3.2-3.6), a row of task.STEP_TERMS
            t = {"reward_arg": c.k_arg if reached[i] else 0.0,
                 "reward_grg": c.k_grg if group else 0.0,
                 "reward_oc": -c.k_oc if touch[i] else 0.0,
                 "reward_fd": -c.k_fd * fd_total if last else 0.0,
                 "collision": float(touch[i]), "reached_goal": float(reached[i]),
                 "distance_to_goal": dist[i], "formation_displacement": fd[i]}
            t["reward"] = t["reward_arg"] + t["reward_grg"] + t["reward_oc"] + t["reward_fd"]
            row = [float(t[k]) for k in STEP_TERMS]
            self.returns[i] += row[REWARD]
            rewards[a] = row[REWARD]
            terms[a] = group
            info = step_info(row, self.behaviors["total"][i].copy(), self.f_control[i].copy())
            if last:
                info["episode_metrics"] = self._episode_metrics(i, group)
            infos[a] = info
        return rewards, terms, infos

    def _episode_metrics(self, i: int, success: bool) -> dict[str, float]:
        ep, lay = self._ep, self._ep_layout  # (the running sums' elements, read in place)
        return episode_metrics(success, self.steps, ep[lay["travelled"][0] + i],
                               self.straight_distance, ep[lay["touch_steps"][0] + i],
                               ep[lay["fd_agent_sum"][0] + i], ep[lay["returns"][0] + i])

    # ------------------------------------------------------------- rendering
    def _overlays(self):
        c = self.config
        ov = Overlays(width=0.02)
        z = 0.12
        act = np.flatnonzero(self.active)
        pos = self.positions()
        ring = np.linspace(0.0, 2 * np.pi, 33)
        rr = c.agent_radius + c.sensor_range
        for i in act:
            p = pos[i]
            pts = p + rr * np.stack([np.cos(ring), np.sin(ring)], axis=1)
            for q0, q1 in zip(pts[:-1], pts[1:]):
                ov.segment([*q0, z], [*q1, z], (0.6, 0.6, 0.6, 0.35))
            for k, d in enumerate(self.agent_spec.ray_directions()):
                dist = self.sensor.dist[i, k]
                hits = dist[dist >= 0]
                if len(hits):
                    ov.segment([*p, z], [*(p + hits.min() * d[:2]), z], (1.0, 0.3, 0.1, 0.7))
            if self.behaviors["keeps"][i]:
                ov.point([*self.behaviors["slots"][i], z], (0.2, 0.4, 1.0, 0.6), 0.05)
        for a, b in zip(act[:-1], act[1:]):
            ov.segment([*pos[a], z], [*pos[b], z], (0.2, 0.4, 1.0, 0.8))
        return ov

    def _legend_items(self) -> list:
        items = super()._legend_items()
        sc = self.scene
        if sc.goals:
            items.insert(1, ("goal", sc.goals[0].name, "disc"))
        if sc.circles:
            items.insert(2, ("obstacle", sc.circles[0].name, "disc"))
        return items + [("sensor range", (0.6, 0.6, 0.6), "ring"),
                        ("sensor: nearest hit", (1.0, 0.3, 0.1), "line"),
                        ("formation line", (0.2, 0.4, 1.0), "line")]


class FormationParallelEnv(CompiledStep, FormationTask):
    """Point-mass robots crossing a field of circular obstacles to a goal in formation.

    The formation study's world (its sections 3.2-3.6) in MuJoCo, SI units.

    **Scene.** A square arena ``arena_size`` m wide (default 10 m) closed by border
    walls ``wall_*``; ``n_obstacles`` circular obstacles ``obstacle_k`` (radius
    ``obstacle_radius``, together ``obstacle_coverage`` = 11 % of the floor), one of
    them near the middle of the straight start-goal segment; the goal site ``goal``;
    robots ``agent_i`` (spheres of radius ``agent_radius``, mass ``agent_mass``).
    Obstacles are mocap bodies, so per-episode layouts never recompile the model.

    **Dynamics** (section 3.2, eq. 3.1: ``v_i(t + delta) = beta v_i(t) +
    (F_i,control + F_i,collision) / m_i``, one update per iteration). One env step
    (iteration, 0.1 s) is one MuJoCo step of ``timestep = 0.1`` s with the Euler
    integrator (``frame_skip = 1``), which is implicit in the joint damping
    ``c = agent_damping``: ``v <- (v + dt (gear F_control + F_collision) / m) /
    (1 + c dt / m)``, i.e. eq. 3.1 with ``beta = 1 / (1 + c dt / m) = 0.75`` (MPE's,
    the study's world being "built on top of the work by Mordatch et al.", section
    3.1), then ``x <- x + dt v`` as MPE moves its particles. A held ``|F_control| =
    1`` gives the terminal speed ``gear / c``. ``F_collision`` is MPE's "elastic"
    penalty spring on the overlap of two discs (``contact_model='penalty'``,
    :meth:`_configure_model`), frictionless, with walls, obstacles and other
    robots. ``benchmarks/physics_split.py`` chose this split among 40 candidates
    (timestep, frame skip, integrator, contact model) as the cheapest within 2 cm
    of eq. 3.1 (docs/physics_split.md). Sensing reads the new state (MuJoCo's
    kinematics run after the step).

    **Action** (per robot). ``F_control = combine_forces(F_bb, F_rl)``, the study's
    Algorithm 2 (clip ``F_bb`` and ``F_rl`` to norm 1, add, clip the sum to norm 1),
    where ``F_bb`` is the behavior-based force of
    :mod:`mjrescue.envs.formation.behaviors` and ``F_rl`` the action:

    ==================  ===============================================
    default             ``Box(-1, 1, (2,))``: ``F_rl = (f_x, f_y)``
    ``discrete=True``   ``Discrete(5)``: 0 none, 1 left (-x), 2 up (+y),
                        3 right (+x), 4 down (-y), unit forces
    ``residual=False``  ``F_control = clip_norm(F_rl)`` (no ``F_bb``)
    ==================  ===============================================

    The zero action therefore is the study's FC baseline (controller ``bb``).

    **Observation** (per robot, float32, the study's sections 3.2 and 3.6.4; vectors
    in the world frame, components clipped to ±10; 26 numbers in v1, 25 in v0). Each
    slot has a name (:data:`mjrescue.envs.formation.task.OBSERVATION`); read it as
    ``obs[env.obs_layout[name]]``:

    =====  ==================  ============================================
    v1     name                value
    =====  ==================  ============================================
    0-1    move_to_goal        move-to-goal vector (``goal_gain`` towards the
                               goal: its norm is constant, its direction the
                               goal's bearing)
    2-3    maintain_formation  maintain-formation-position vector
    4-5    avoid_obstacle      avoid-obstacle vector (circles and walls)
    6-7    avoid_neighbor      avoid-neighbor-collision vector
    8-23   sensors             8 sensors at ``k * 45`` deg (sensor 0 along +x),
                               each (neighbour power, obstacle power): ``power
                               = clip(1 - gap / sensor_range, 0, 1)``, 0 when
                               nothing is within ``sensor_range`` of the
                               robot's surface
    24     goal_distance       distance from the robot's centre to the goal /
                               ``arena_size`` (in [0, 1.42] inside the arena;
                               ``observe_goal_distance``, v1 only: section
                               3.2, "Every agent was aware of the relative
                               distance to the goal")
    25     robot_id            robot id / (n_agents - 1) (24 in v0)
    =====  ==================  ============================================

    Sensors (section 3.6.4: "8 uniformly distributed sensors, amounting to a
    sense of 360 degree vision. Each degree block in the array contained two
    values"; Figure 3.5 shows one neighbour lighting four adjacent sensors,
    0.6 0.7 0.7 0.6, and an obstacle three): with ``sensor_model='sector'`` sensor
    ``k`` covers the 45 degree block centred on ``k * 45`` deg and reads the nearest
    point of any neighbour (or obstacle, wall) inside it. This is exact geometry,
    not sampled rays: for a convex shape the nearest point inside a sector is the
    shape's nearest point when that lies in the sector, else the first hit of one
    of the sector's two boundary rays (:class:`mjrescue.envs.sensing.RaySensor`),
    computed in closed form for MuJoCo's sphere, cylinder and box geoms by a
    compiled kernel (MuJoCo's ``mj_geomDistance`` and ``mj_multiRay`` give the same
    numbers through its ``backend='mujoco'``, about ten times slower from Python,
    and are the tests' reference). ``sensor_model='ray'`` keeps thin rays along
    the sensor directions. The power's linear fall to 0 at the range is Figure
    3.4's relationship as read here (the figure is not in the text).

    **Reward** (per robot, eq. 3.2-3.6; each term in ``info``):
    ``reward_arg`` = ``k_arg`` to the robot that reaches the goal;
    ``reward_grg`` = ``k_grg`` to every robot when any robot reaches the goal;
    ``reward_oc`` = ``-k_oc`` on each step the robot touches an obstacle or wall;
    ``reward_fd`` = ``-k_fd * FD`` on the last step, ``FD`` the robots' mean
    distance to their slots (m) at that step, eq. 3.5 (``fd_reduction='final'``;
    ``'mean'`` and ``'sum'`` over the episode's steps are the other readings, see
    :class:`FormationConfig`).

    **Start.** The robots stand in their slots around the start centre, the
    formation facing the goal. Fixed world: start centre ``(0.15, 0.15) * L``,
    goal ``(0.85, 0.85) * L``, obstacles of ``layout_seed``; ``random_start_goal``
    draws start and goal per episode, ``random_obstacles`` a new layout per
    episode, all from ``self.np_random``.

    **World rules** (every layout, fixed or random, and every random start/goal;
    the study states only the first two, the others are the minimum that keeps a
    world valid, plus the gap of rule 3, chosen as ``docs/formation_worlds.md``
    shows so that FC fails in random worlds about as often as the study's, 9 %,
    Tables 4.3-4.4):

    1. "A total of 11% of the environment's space was covered in circular
       obstacles" (section 3.2): ``n_obstacles`` discs of ``obstacle_radius``,
       uniform over the arena, not overlapping.
    2. "a goal which had its direct path blocked by obstacles" (abstract): a
       generated layout puts one obstacle across the straight start-goal segment
       (35-65 % along it, 0.1-0.3 m aside); a random start/goal on a fixed layout
       is redrawn until the segment crosses an obstacle.
    3. Obstacles keep ``obstacle_gap`` (0.1 m) from each other and ``wall_gap``
       (0.1 m) from the borders, which the study counts as obstacles ("black
       circles and boarders are obstacles", Figure 3.1). Half a robot's diameter:
       a robot can be "trapped between two obstacles" (Figure 4.4a).
    4. No robot starts inside an obstacle and the goal disc is free
       (``start_clearance = goal_clearance = 0``).
    5. Random start and goal: the start centre and goal uniform at least
       ``formation_width / 2 + agent_radius + 0.5`` m from the borders, every start
       slot 0.2 m clear of them, at least ``start_goal_distance * L`` apart.

    **Episode end.** When any robot's centre comes within ``goal_radius`` of the
    goal, every robot terminates (the group reached the goal, as in the study);
    otherwise all are truncated after ``max_steps`` steps. At its last step each
    robot's ``info["episode_metrics"]`` holds ``success``, ``path_ratio``
    (distance travelled / straight start-centre-to-goal distance: section 3.9.1's
    "Euclidean distance between the start and end position", the end position
    being the goal as in Table 3.1's "fixed start/end pos."; the study's PR of
    0.32 for a group that froze near its start, Table 4.2 exp. 4, rules out the
    robot's own start-to-final-position distance, which can never give PR < 1;
    the episode ends when the first robot is ``goal_radius`` from the goal, so a
    straight run gives PR slightly under 1),
    ``obstacle_collision_frequency`` (share of its steps touching an obstacle or
    wall), ``avg_formation_displacement`` (eq. 3.7, m; the only length the study
    fixes is its sensor range d = 1, which is 1 m here, so metres are the study's
    unit under that scaling), ``episode_length``,
    ``mean_reward`` (its return / episode length) and, on success,
    ``iterations_to_goal``.

    **Info** each step: the reward terms, ``collision``, ``reached_goal``,
    ``distance_to_goal``, ``formation_displacement`` (m), ``f_bb`` and
    ``f_control``.

    **Rendering** (``render_mode``): ``"rgb_array"``, ``render()`` returns the frame
    (``render_size``, camera ``render_camera``, overlays unless ``render_overlays`` is
    False); ``"human"``, a MuJoCo viewer window drawn at every ``reset`` and ``step``
    (:class:`~mjrescue.envs.rendering.HumanViewer`; needs a display).

    **Engines.** :class:`FormationTask` is the readable reference; the compiled single
    step, the batched C step and the Warp step (:mod:`mjrescue.envs.formation.engines`,
    chosen by :func:`~mjrescue.envs.formation.engines.choose`) compute its numbers,
    held to it by ``tests/formation/test_formation_engines.py``. How to add a reward term (the
    config field, the reference, each engine's kernel): ``docs/formation-engines.md``.

    **Version history.**

    - v1 (``formation_v1``, ``mjrescue/Formation-v1``): the robot's distance to the
      goal in the observation (slot 24, ``goal_distance``; the id moves to slot 25):
      ``observe_goal_distance=True``. Dynamics, rewards and episodes are v0's; with
      that slot left out, the observations are v0's to the bit.
    - v0 (``formation_v0``, ``mjrescue/Formation-v0``): the first version, still
      registered and unchanged by v1. Its physics, sensors, world rules and limits
      changed under this one name before v1 existed (the sector sensors in place of
      thin rays, eq. 3.5's R_FD reading by default, the world rules and fixed layout
      30, the Euler physics split, the size and speed limits, the left-the-world
      fault and the tunnelling guard on the env's 0.1 s step; CHANGELOG.md): runs
      recorded with an older v0 need not replay on today's v0.
    """


def make_version(version: int, **kwargs) -> FormationParallelEnv:
    """The env of version ``version`` (:data:`VERSIONS`): ``FormationParallelEnv(**kwargs)``
    with the fields that version fixes set. A keyword argument that sets one of them
    to another value is refused, with the version that has it."""
    fixed = VERSIONS[version]
    for k, want in fixed.items():
        if k in kwargs and kwargs[k] != want:
            other = [v for v, f in VERSIONS.items() if f.get(k) == kwargs[k]]
            hint = f"; use formation_v{other[0]}" if other else ""
            raise ValueError(f"formation_v{version} fixes {k}={want!r}, got "
                             f"{k}={kwargs[k]!r}{hint}")
    return FormationParallelEnv(**{**kwargs, **fixed})


def parallel_env(**kwargs) -> FormationParallelEnv:
    """PettingZoo entry point: ``formation_v0.parallel_env(**config)`` (no goal distance
    in the observation)."""
    return make_version(0, **kwargs)


def parallel_env_v1(**kwargs) -> FormationParallelEnv:
    """PettingZoo entry point: ``formation_v1.parallel_env(**config)`` (the goal distance
    in the observation)."""
    return make_version(1, **kwargs)
