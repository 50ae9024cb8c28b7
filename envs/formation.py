"""Formation control through circular obstacles (seed 002) -- the physical scene.

``FormationParallelEnv`` (PettingZoo) / ``mjrescue/Formation-v0`` (Gymnasium, one
agent's view).

Scene
    A square arena ``arena_size`` m wide with border walls, circular obstacles
    (mocap cylinders, named ``obstacle_k``) covering ``obstacle_coverage`` of the
    floor, a goal site ``goal`` and ``n_agents`` point-mass robots ``agent_i``
    (see :class:`mjrescue.models.builder.AgentSpec` for the dynamics:
    ``m dv/dt = gear * u - damping * v``; per env step of ``dt = 0.1`` s this is
    the study's ``v <- beta v + F/m`` with ``beta = 0.75``).

Action (per agent)
    ``Box(-1, 1, (2,))``: the force command ``(u_x, u_y)`` (N per unit gear).
    Values outside [-1, 1] are clipped. ``discrete=True`` gives ``Discrete(5)``:
    0 none, 1 left (-x), 2 up (+y), 3 right (+x), 4 down (-y).

Observation (per agent, float32)
    ====  ===========================================================
    0-1   goal position relative to the robot, divided by arena_size
    2-3   robot velocity divided by the terminal speed
    4-19  8 rays x (neighbour power, obstacle power), ray k at k*45 deg
    20    agent id / max(n_agents - 1, 1)
    ====  ===========================================================

Reward (per agent, terms also in ``info``)
    ``reward_progress``: decrease of the distance to the goal (m) x 10;
    ``reward_goal``: +10 when the robot reaches the goal (its centre within
    ``goal_radius``), after which it leaves the episode;
    ``reward_collision``: -1 per step touching an obstacle or wall.

Episode end
    an agent terminates on reaching the goal; all are truncated after
    ``max_steps`` env steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium
import mujoco
import numpy as np

from mjrescue.models.builder import AgentSpec
from mjrescue.models.scene import AgentStart, Arena, CircleObstacle, Goal, Scene

from .base import PhysicalParallelEnv
from .rendering import Overlays

DISCRETE_FORCES = np.array([[0, 0], [-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.float64)


@dataclass(frozen=True)
class FormationConfig:
    """Configuration of the formation task."""

    n_agents: int = 3
    """Robots in the formation (2-16)."""
    arena_size: float = 4.0
    """Side of the square arena, m."""
    obstacle_coverage: float = 0.11
    """Share of the floor covered by circular obstacles (the study: 11 %)."""
    obstacle_radius: float = 0.2
    """Radius of each obstacle, m."""
    random_obstacles: bool = False
    """Draw new obstacle positions every episode (else fixed by ``layout_seed``)."""
    random_start_goal: bool = False
    """Draw the start centre and goal every episode (else lower-left to upper-right)."""
    layout_seed: int = 0
    """Seed of the fixed obstacle layout."""
    agent_radius: float = 0.05
    """Robot radius, m."""
    agent_spacing: float = 0.3
    """Distance between neighbouring robots at the start, m."""
    sensor_range: float = 1.0
    """Range of the 8 rays beyond the robot's surface, m."""
    goal_radius: float = 0.15
    """A robot whose centre is this close to the goal has reached it, m."""
    max_steps: int = 500
    """Env steps before truncation (dt = 0.1 s each)."""
    discrete: bool = False
    """Use the study's Discrete(5) actions instead of Box(-1, 1, (2,))."""
    render_size: tuple[int, int] = (640, 480)
    """Width and height of rgb_array frames."""
    render_camera: str = "top"
    """Camera for render(): 'top' or 'agent_<i>/track'."""
    render_overlays: bool = True
    """Draw sensor rays and goal links in rendered frames."""

    def __post_init__(self) -> None:
        if not isinstance(self.n_agents, int) or not 2 <= self.n_agents <= 16:
            raise ValueError(f"n_agents must be an integer in [2, 16], got {self.n_agents!r}")
        for key in ("arena_size", "obstacle_radius", "agent_radius", "agent_spacing",
                    "sensor_range", "goal_radius"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be a finite number > 0, got {v!r}")
        if not (0.0 <= self.obstacle_coverage < 0.5):
            raise ValueError(
                f"obstacle_coverage must be in [0, 0.5), got {self.obstacle_coverage!r}"
            )
        if not isinstance(self.max_steps, int) or self.max_steps < 2:
            raise ValueError(f"max_steps must be an integer >= 2, got {self.max_steps!r}")
        if self.agent_spacing * (self.n_agents - 1) > 0.6 * self.arena_size:
            raise ValueError("agent_spacing * (n_agents - 1) does not fit in the arena")

    @property
    def n_obstacles(self) -> int:
        return int(round(self.obstacle_coverage * self.arena_size**2
                         / (math.pi * self.obstacle_radius**2)))


class FormationParallelEnv(PhysicalParallelEnv):
    """Point-mass robots crossing a field of circular obstacles to a goal.

    See the module docstring for the action, observation and reward tables.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "name": "formation_v0"}
    config_cls = FormationConfig
    max_placement_attempts = 10_000

    def _agent_spec(self) -> AgentSpec:
        return AgentSpec(radius=self.config.agent_radius)

    def _build_scene(self) -> Scene:
        c = self.config
        rng = np.random.default_rng(c.layout_seed)
        start, goal = self._default_start_goal()
        self._fixed_start, self._fixed_goal = start, goal
        circles = self._place_obstacles(rng, start, goal)
        self._fixed_circles = circles
        starts = self._line_starts(start, goal)
        return Scene(
            name="formation",
            arena=Arena(c.arena_size, c.arena_size),
            circles=tuple(CircleObstacle(f"obstacle_{k}", x, y, c.obstacle_radius)
                          for k, (x, y) in enumerate(circles)),
            goals=(Goal("goal", goal[0], goal[1], c.goal_radius),),
            agents=tuple(AgentStart(f"agent_{i}", x, y) for i, (x, y) in enumerate(starts)),
        )

    def _default_start_goal(self):
        L = self.config.arena_size
        return np.array([0.15 * L, 0.15 * L]), np.array([0.85 * L, 0.85 * L])

    def _line_starts(self, centre: np.ndarray, goal: np.ndarray) -> np.ndarray:
        d = goal - centre
        d = d / (np.linalg.norm(d) + 1e-12)
        perp = np.array([-d[1], d[0]])
        offs = (np.arange(self.config.n_agents) - (self.config.n_agents - 1) / 2)
        return centre + offs[:, None] * self.config.agent_spacing * perp

    def _place_obstacles(self, rng: np.random.Generator, start, goal) -> np.ndarray:
        c = self.config
        r = c.obstacle_radius
        clear_start = c.agent_spacing * (c.n_agents - 1) / 2 + c.agent_radius + r + 0.1
        clear_goal = c.goal_radius + r + 0.1
        out: list[np.ndarray] = []
        attempts = 0
        while len(out) < c.n_obstacles:
            attempts += 1
            if attempts > self.max_placement_attempts:
                raise ValueError(
                    f"obstacle_coverage={c.obstacle_coverage}: could place only {len(out)} of "
                    f"{c.n_obstacles} obstacles of radius {r} in {self.max_placement_attempts} "
                    "attempts; lower obstacle_coverage or obstacle_radius"
                )
            p = rng.uniform(r, c.arena_size - r, size=2)
            if np.linalg.norm(p - start) < clear_start or np.linalg.norm(p - goal) < clear_goal:
                continue
            if any(np.linalg.norm(p - q) < 2 * r + 0.02 for q in out):
                continue
            out.append(p)
        return np.array(out).reshape(-1, 2)

    def _observation_space(self):
        n = 4 + 2 * self.agent_spec.n_rays + 1
        return gymnasium.spaces.Box(-10.0, 10.0, shape=(n,), dtype=np.float32)

    def _action_space(self):
        if self.config.discrete:
            return gymnasium.spaces.Discrete(5)
        return gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    # ---------------------------------------------------------------- episode
    def _reset_task(self, options):
        c = self.config
        rng = self.np_random
        if c.random_start_goal:
            L = c.arena_size
            start = rng.uniform(0.1 * L, 0.3 * L, size=2)
            goal = rng.uniform(0.7 * L, 0.9 * L, size=2)
        else:
            start, goal = self._fixed_start, self._fixed_goal
        if c.random_obstacles or c.random_start_goal:
            circles = self._place_obstacles(rng, start, goal)
        else:
            circles = self._fixed_circles
        self.goal = np.asarray(goal, dtype=np.float64)
        self.start_centre = np.asarray(start, dtype=np.float64)
        self.circles = circles
        if len(circles):
            self.data.mocap_pos[self.index.circle_mocap, :2] = circles
        gsite = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "goal")
        self.model.site_pos[gsite, :2] = self.goal
        self.set_positions(self._line_starts(self.start_centre, self.goal))
        self._dist = np.linalg.norm(self.positions() - self.goal, axis=1)

    def _controls(self, actions):
        u = np.zeros((self.n, 2))
        for a, act in actions.items():
            u[self.agent_id[a]] = DISCRETE_FORCES[int(act)] if self.config.discrete else act
        return u

    def _observe(self, i):
        pos = self.data.qpos[self.index.agent_qpos[i]]
        vel = self.data.qvel[self.index.agent_qvel[i]]
        o = np.empty(self.observation_space(self.possible_agents[i]).shape, dtype=np.float32)
        o[0:2] = (self.goal - pos) / self.config.arena_size
        o[2:4] = vel / self.agent_spec.terminal_speed
        o[4:-1] = self.powers[i].reshape(-1)
        o[-1] = i / max(self.n - 1, 1)
        return np.clip(o, -10.0, 10.0)

    def _touching_obstacle(self) -> np.ndarray:
        touching = np.zeros(self.n, dtype=bool)
        agent_of_geom = {int(g): i for i, g in enumerate(self.index.agent_geom)}
        obst = set(int(g) for g in self.index.obstacle_geoms)
        for k in range(self.data.ncon):
            con = self.data.contact[k]
            g1, g2 = int(con.geom1), int(con.geom2)
            if con.dist > 0:
                continue
            for a, b in ((g1, g2), (g2, g1)):
                if a in agent_of_geom and b in obst:
                    touching[agent_of_geom[a]] = True
        return touching

    def _evaluate(self):
        pos = self.positions()
        dist = np.linalg.norm(pos - self.goal, axis=1)
        touch = self._touching_obstacle()
        rewards, terms, infos = {}, {}, {}
        for a in self.agents:
            i = self.agent_id[a]
            progress = 10.0 * float(self._dist[i] - dist[i])
            reached = bool(dist[i] <= self.config.goal_radius)
            r_goal = 10.0 if reached else 0.0
            r_col = -1.0 if touch[i] else 0.0
            rewards[a] = progress + r_goal + r_col
            terms[a] = reached
            infos[a] = {
                "reward_progress": progress,
                "reward_goal": r_goal,
                "reward_collision": r_col,
                "distance_to_goal": float(dist[i]),
                "collision": bool(touch[i]),
                "reached_goal": reached,
            }
        self._dist = dist
        return rewards, terms, infos

    def _overlays(self):
        ov = Overlays(width=0.008)
        z = 0.1
        for i in np.flatnonzero(self.active):
            p = np.array([*self.data.qpos[self.index.agent_qpos[i]], z])
            for k, d in enumerate(self.agent_spec.ray_directions()):
                dist = self.sensor.dist[i, k]
                hits = dist[dist >= 0]
                reach = hits.min() if len(hits) else self.sensor.cutoff
                rgba = (1.0, 0.3, 0.1, 0.7) if len(hits) else (1.0, 0.9, 0.2, 0.35)
                ov.segment(p, p + reach * d, rgba)
        act = np.flatnonzero(self.active)
        for a, b in zip(act[:-1], act[1:]):
            pa = np.array([*self.data.qpos[self.index.agent_qpos[a]], z])
            pb = np.array([*self.data.qpos[self.index.agent_qpos[b]], z])
            ov.segment(pa, pb, (0.2, 0.4, 1.0, 0.8))
        return ov


def parallel_env(**kwargs) -> FormationParallelEnv:
    """PettingZoo entry point: ``formation_v0.parallel_env(**config)``."""
    return FormationParallelEnv(**kwargs)
