"""The physical evacuation scene (multi-agent evacuation study): ``mjrescue/Evacuation-v0``.

``EvacuationParallelEnv`` (PettingZoo; ``from mjrescue.envs import evacuation_v0``)
and its one-robot Gymnasium view ``mjrescue/Evacuation-v0``. The layouts are the
grid layer's (:mod:`mjrescue.models.evacuation.layouts`), compiled to MJCF by
:func:`mjrescue.models.builder.build_scene`: the same scene gives the grid and the
physics, cell for cell.

Scene
    Border walls ``wall_*``, interior walls and boxes (airports), threats as mocap
    bodies ``threat_k`` / ``obstacle_0`` with a translucent danger slab
    ``<threat>/danger`` (the study's one-cell ring), the exit site ``exit_0``,
    robots ``agent_i`` (point masses, radius ``agent_radius``, 1 kg). Moving threats
    move as in the grid layer, one cell every ``threat_step_s`` seconds (path
    threats along their square, random ones to a random free neighbouring cell,
    drawn from ``self.np_random``).

Dynamics
    ``m dv/dt = gear * u - c v`` with ``gear = c * max_speed``: a held unit command
    on an axis reaches ``max_speed`` m/s on that axis (time constant ``m / c``
    = 0.35 s). One env step is ``dt = 0.1`` s (10 physics steps of 0.01 s).

The env's manual (action, observation, reward, episode end, start, arguments) is
the docstring of :class:`EvacuationParallelEnv`, as Gymnasium's own envs carry
theirs (e.g. ``gymnasium.envs.classic_control.cartpole.CartPoleEnv``).

Version history: v0.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import gymnasium
import mujoco
import numpy as np

from mjrescue.models.evacuation.grid import distance_map
from mjrescue.models.builder import AgentSpec
from mjrescue.models.evacuation.layouts import LAYOUTS, get_layout
from mjrescue.models.evacuation.grid import DX, DY, rasterize, rect_fits
from mjrescue.models.scene import AgentStart, Scene

from ..base import PhysicalParallelEnv
from ..rendering import Overlays, seen_colour

DANGER_RULES = ("death", "penalty")
_START_OFFSETS = ((0.3, 0.3), (0.7, 0.7), (0.7, 0.3), (0.3, 0.7))
#: Slots of a cell for three robots or more: 4 per cell, 0.5 m apart.
_CROWD_OFFSETS = ((0.25, 0.25), (0.75, 0.75), (0.75, 0.25), (0.25, 0.75))
#: Most robots of one env.
MAX_AGENTS = 64


def crowd_start_cells(grid, n_cells: int) -> list[tuple[int, int]]:
    """``n_cells`` cells for a crowd's starts: the start cell, then the free cells
    nearest it in breadth-first order (8 moves, the grid's move rule), never a wall,
    a danger or an exit cell, and only cells with a safe path to an exit. Raises a
    ``ValueError`` when the layout has fewer such cells."""
    from collections import deque

    from mjrescue.models.evacuation.grid import try_move

    safe = distance_map(grid) >= 0
    sx, sy = (int(v) for v in grid.starts[0])
    seen, order, q = {(sx, sy)}, [], deque([(sx, sy)])
    while q and len(order) < n_cells:
        x, y = q.popleft()
        if safe[y, x] and not grid.exits[y, x] and not grid.danger[y, x]:
            order.append((x, y))
        for a in range(8):
            x2, y2 = try_move(grid.blocked, x, y, a)
            if (x2, y2) not in seen and not grid.danger[y2, x2]:
                seen.add((x2, y2))
                q.append((x2, y2))
    if len(order) < n_cells:
        raise ValueError(f"the layout has {len(order)} free safe cells near the start, "
                         f"{n_cells} needed")
    return order


@dataclass(frozen=True)
class EvacuationConfig:
    """Configuration of the physical evacuation task.

    Limits (a ``ValueError`` names the field beyond them): ``max_steps`` <= 100 000;
    ``render_size`` <= 4096 px a side; ``max_speed`` at most ``agent_radius / 2`` per
    physics step (0.01 s; 7.5 m/s for the default radius), so that no robot passes
    through a wall between two contact checks; the robots' start points in their
    cell at least ``2 * agent_radius`` apart (e.g. 4 robots of radius 0.2 do not
    fit; checked when the env is built, the cell size coming from the layout).
    """

    layout: str = "simple"
    """A layout of :data:`mjrescue.models.evacuation.layouts.LAYOUTS`."""
    layout_seed: int = 0
    """Seed of the threat placement (0 = the reports' layout)."""
    n_agents: int = 2
    """Robots, 1-64. One or two start in the start cell, 0.57 m apart (as before); three
    or more start 4 to a cell (0.5 m apart) in the start cell and the free safe cells
    nearest it (:func:`crowd_start_cells`), checked to fit: cells enough, and slots far
    enough apart that no two robots overlap whatever the jitter (0.5 m >= 2 radius + 2
    jitter)."""
    max_steps: int = 400
    """Env steps (0.1 s each) before truncation."""
    agent_radius: float = 0.15
    """Robot radius, m."""
    max_speed: float = 1.0
    """Terminal speed per axis under a unit command, m/s (the grid's one cell per second)."""
    sensor_range: float = 2.0
    """Range of the 8 rays and of the danger sensor beyond the robot's surface, m."""
    guidance: bool = True
    """True: the robots observe the BFS guidance vector and the geodesic distance to
    the exit, and are rewarded for progress along it (the route is given). False: they
    observe only what they sense (range rays, danger sensor, own velocity and
    position, the exit's bearing and straight-line distance) and are rewarded for
    straight-line progress; the route has to be learnt."""
    danger_rule: str = "death"
    """``death``: entering a danger area ends the robot's episode (study 1);
    ``penalty``: it costs ``k_danger`` per second inside and the robot goes on."""
    threat_step_s: float = 1.0
    """Seconds between the one-cell moves of moving threats."""
    start_jitter: float = 0.1
    """Uniform jitter of each start position, m (per axis)."""
    k_progress: float = 1.0
    """Reward per metre of decrease of the geodesic distance to the exit."""
    k_exit: float = 10.0
    """Reward on reaching the exit."""
    k_death: float = -10.0
    """Reward on a death (``danger_rule="death"``)."""
    k_danger: float = -5.0
    """Reward per second inside a danger area (``danger_rule="penalty"``)."""
    k_step: float = -0.01
    """Reward every step."""
    k_near: float = -0.05
    """Reward per step times ``clip(1 - d / near_band, 0, 1)``, ``d`` the distance of the
    robot's centre to the nearest danger area: a cost of skirting danger closer than the
    centres of the safe cells next to it (they lie 0.5 m from the danger edge)."""
    near_band: float = 0.5
    """Width of that band, m."""
    render_size: tuple[int, int] = (640, 480)
    """Width and height of rgb_array frames."""
    render_camera: str = "top"
    """Camera for render(): 'top' or 'agent_<i>/track'."""
    render_overlays: bool = True
    """Draw the guidance vectors and trails in rendered frames."""

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {sorted(LAYOUTS)}, got {self.layout!r}")
        if not isinstance(self.guidance, bool):
            raise ValueError(f"guidance must be true or false, got {self.guidance!r}")
        if self.danger_rule not in DANGER_RULES:
            raise ValueError(f"danger_rule must be one of {DANGER_RULES}, got {self.danger_rule!r}")
        if not isinstance(self.n_agents, int) or not 1 <= self.n_agents <= MAX_AGENTS:
            raise ValueError(f"n_agents must be an integer in [1, {MAX_AGENTS}], "
                             f"got {self.n_agents!r}")
        if not isinstance(self.max_steps, int) or self.max_steps < 2:
            raise ValueError(f"max_steps must be an integer >= 2, got {self.max_steps!r}")
        if not isinstance(self.layout_seed, int) or self.layout_seed < 0:
            raise ValueError(f"layout_seed must be an integer >= 0, got {self.layout_seed!r}")
        for key in ("agent_radius", "max_speed", "sensor_range", "threat_step_s"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be a finite number > 0, got {v!r}")
        if not 0 < self.agent_radius <= 0.2:
            raise ValueError(f"agent_radius must be in (0, 0.2] m, got {self.agent_radius!r}")
        if not 0 <= self.start_jitter <= 0.1:
            raise ValueError(f"start_jitter must be in [0, 0.1] m, got {self.start_jitter!r}")
        if self.max_steps > 100_000:
            raise ValueError(f"max_steps must be <= 100000, got {self.max_steps!r}")
        step = self.max_speed * PhysicalParallelEnv.timestep
        if step > 0.5 * self.agent_radius:
            raise ValueError(
                f"max_speed {self.max_speed} m/s moves a robot {step:.3g} m per physics step, "
                f"more than half its radius ({0.5 * self.agent_radius:.3g} m): it would pass "
                f"through walls; keep max_speed <= {0.5 * self.agent_radius / PhysicalParallelEnv.timestep:.3g}")
        rs = self.render_size
        if not (isinstance(rs, tuple) and len(rs) == 2 and
                all(isinstance(v, int) and 16 <= v <= 4096 for v in rs)):
            raise ValueError(f"render_size must be two integers in [16, 4096], got {rs!r}")
        if not (isinstance(self.near_band, (int, float)) and self.near_band > 0):
            raise ValueError(f"near_band must be a number > 0, got {self.near_band!r}")
        for key in ("k_progress", "k_exit", "k_death", "k_danger", "k_step", "k_near"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"{key} must be a finite number, got {v!r}")


class EvacuationParallelEnv(PhysicalParallelEnv):
    """Range-sensing point-mass robots evacuating a study layout (PettingZoo parallel API).

    ``from mjrescue.envs import evacuation_v0; evacuation_v0.parallel_env(layout="complex")``;
    ``gymnasium.make("mjrescue/Evacuation-v0")`` is its one-robot view. Robots
    ``agent_0 .. agent_{n-1}``; a robot leaves ``agents`` when it terminates. The scene
    and the dynamics (one env step = 0.1 s, 10 MuJoCo steps of 0.01 s) are the
    module's (:mod:`mjrescue.envs.evacuation.physical`).

    Action (per robot)
        ``Box(-1, 1, (2,))``: the command ``(u_x, u_y)``.

    Observation (per robot, float32)
        =====  ==============================================================
        0-1    ``guidance=True``: unit vector towards the next cell centre on the
               BFS shortest safe path from the robot's cell (the static layout's
               "exit sign"; zero on the exit). The guidance treats static danger
               cells as walls, so it never cuts a danger corner diagonally.
               ``guidance=False``: the exit's bearing, the unit vector from the
               robot to the exit's centre (zero on it)
        2      ``guidance=True``: geodesic distance to the exit (m, BFS over the
               grid) / (nx + ny); ``guidance=False``: straight-line distance to
               the exit's centre (m) / (nx + ny)
        3-4    velocity / max_speed
        5-6    offset to the nearest point of the nearest danger area /
               sensor_range, clipped to [-1, 1] (zero inside)
        7      danger power ``clip(1 - d / sensor_range, 0, 1)``
        8-23   8 rays x (neighbour power, obstacle power), ray k at k * 45 deg
        24-25  position / arena size
        =====  ==============================================================

    Reward (per robot, each term in ``info``)
        ``reward_progress`` = ``k_progress`` x decrease of the geodesic distance to
        the exit (m) with ``guidance=True``, of the straight-line distance to the
        exit's centre with ``guidance=False`` (no route known to the robot: the
        shaping only says "closer as the crow flies", and a threat in the line has
        to be learnt); ``reward_exit`` = ``k_exit`` on reaching the exit;
        ``reward_death`` = ``k_death`` on entering a danger area (``danger_rule =
        "death"``) or ``k_danger * dt`` per step inside one (``"penalty"``);
        ``reward_step`` = ``k_step`` every step; ``reward_near`` = ``k_near`` x
        ``clip(1 - d / near_band, 0, 1)`` with ``d`` the distance to the nearest danger
        area (a cost of cutting close to danger; zero on the safe cells' centres).

    Episode end
        A robot terminates when its centre enters the exit rectangle (evacuated) or,
        under ``danger_rule="death"``, a danger area (a death, as in study 1). All are
        truncated after ``max_steps`` steps. At each robot's last step
        ``info["episode_metrics"]`` holds its ``evacuated`` (0/1), ``died`` (0/1),
        ``egress_time_s`` (time of its exit; the episode time if it did not get out)
        and ``time_in_danger_s``; :meth:`EvacuationParallelEnv.episode_summary` gives
        the group's ``evacuated_fraction``, ``evacuation_time_s`` (last robot out;
        NaN unless all got out), ``deaths`` and ``time_in_danger_s``.

    Start
        The robots stand in the layout's start cell (lower left), spread over its
        quarter points, each jittered by up to ``start_jitter`` m (``self.np_random``).

    Info (per robot and step)
        the reward terms above, ``in_danger``, ``evacuated``, ``died`` (bools),
        ``geodesic_distance`` (m) and ``position`` ``(x, y)``; at its last step
        ``episode_metrics`` (above).

    Arguments
        ``config``: an :class:`EvacuationConfig`, or its fields as keyword arguments
        (``layout``, ``layout_seed``, ``n_agents``, ``max_steps``, ``agent_radius``,
        ``max_speed``, ``sensor_range``, ``guidance``, ``danger_rule``,
        ``threat_step_s``, ``start_jitter``, the reward weights ``k_*`` and
        ``near_band``, ``render_size``, ``render_camera``, ``render_overlays``; each
        documented there); ``render_mode``: ``None``, ``"rgb_array"`` (``render()``
        returns the frame) or ``"human"`` (a MuJoCo viewer window, drawn at every
        ``reset`` and ``step``; needs a display). Bad values
        raise one ``ValueError`` naming the field.

    Version history: v0.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10, "name": "evacuation_v0"}
    config_cls = EvacuationConfig

    # ------------------------------------------------------------ structure
    def _agent_spec(self) -> AgentSpec:
        c = self.config
        damping = 2.88
        return AgentSpec(radius=c.agent_radius, damping=damping, gear=damping * c.max_speed)

    def _build_scene(self) -> Scene:
        c = self.config
        layout = get_layout(c.layout, seed=c.layout_seed, n_agents=c.n_agents)
        self.grid = rasterize(layout)
        sx, sy = self.grid.starts[0]
        cell = self.grid.cell
        if c.n_agents <= 2:
            self._start_xy = np.array([[(sx + ox) * cell, (sy + oy) * cell]
                                       for ox, oy in _START_OFFSETS[: c.n_agents]])
        else:  # 4 slots a cell, the cells nearest the start
            cells = crowd_start_cells(self.grid, -(-c.n_agents // len(_CROWD_OFFSETS)))
            self._start_xy = np.array([[(x + ox) * cell, (y + oy) * cell] for x, y in cells
                                       for ox, oy in _CROWD_OFFSETS])[: c.n_agents]
        if c.n_agents > 1:
            d = np.sqrt(((self._start_xy[:, None] - self._start_xy[None]) ** 2).sum(-1))
            gap = float(d[~np.eye(c.n_agents, dtype=bool)].min())
            if gap <= 2 * c.agent_radius:
                raise ValueError(
                    f"n_agents={c.n_agents} robots of agent_radius {c.agent_radius} do not fit "
                    f"at the start (cells of {cell} m): their start points are {gap:.3g} m apart; "
                    "lower agent_radius or n_agents")
        scene = layout.replace(agents=tuple(
            AgentStart(f"agent_{i}", float(x), float(y))
            for i, (x, y) in enumerate(self._start_xy)))
        # The robots' guidance treats danger cells as walls (no diagonal past a danger
        # corner: a robot of finite size tracking that line would clip the corner).
        self._guide_grid = dataclasses.replace(self.grid, blocked=self.grid.blocked |
                                               self.grid.danger)
        self.dist = distance_map(self._guide_grid).astype(np.float64)
        self._next = self._next_cells()
        self._static_danger = np.array(
            [[t.x - t.half_x - t.danger_margin, t.y - t.half_y - t.danger_margin,
              t.x + t.half_x + t.danger_margin, t.y + t.half_y + t.danger_margin]
             for t in scene.threats if t.motion.kind == "static"], dtype=np.float64).reshape(-1, 4)
        self._exits = np.array([[e.x - e.half_x, e.y - e.half_y, e.x + e.half_x, e.y + e.half_y]
                                for e in scene.exits], dtype=np.float64).reshape(-1, 4)
        self._exit_centre = np.array(self.grid.centre(*self.grid.target), dtype=np.float64)
        # moving threats: their index among scene.threats (mocap order) and grid record
        self._moving_idx = [k for k, t in enumerate(scene.threats) if t.motion.kind != "static"]
        self._moving = list(self.grid.moving)
        return scene

    def _observation_space(self):
        n = 8 + 2 * self.agent_spec.n_rays + 2
        return gymnasium.spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)

    # --------------------------------------------------------------- geometry
    def _cell(self, p: np.ndarray) -> tuple[int, int]:
        return self.grid.cell_of(float(p[0]), float(p[1]))

    def _next_cells(self) -> np.ndarray:
        """``(ny, nx, 2)``: the next cell on a shortest safe path from each cell.

        Among the neighbours one move closer to the exit, the one whose centre is
        nearest (Euclidean) to the exit; from a cell without a safe path (danger,
        walls) the nearest neighbour that has one; ``-1`` where none.
        """
        g = self.grid
        ex, ey = g.centre(*g.target)
        out = np.full((g.ny, g.nx, 2), -1, dtype=np.int64)
        for y in range(g.ny):
            for x in range(g.nx):
                d = self.dist[y, x]
                best = None
                for k in range(8):
                    x2, y2 = x + int(DX[k]), y + int(DY[k])
                    if not (0 <= x2 < g.nx and 0 <= y2 < g.ny) or self.dist[y2, x2] < 0:
                        continue
                    b = self._guide_grid.blocked
                    if b[y2, x2] or (DX[k] and DY[k] and (b[y, x2] or b[y2, x])):
                        continue
                    if d >= 0 and self.dist[y2, x2] != d - 1:
                        continue
                    key = (self.dist[y2, x2] if d < 0 else 0,
                           math.hypot(x2 + 0.5 - ex, y2 + 0.5 - ey))
                    if best is None or key < best[0]:
                        best = (key, (x2, y2))
                if best is not None and d != 0:
                    out[y, x] = best[1]
        return out

    def geodesic(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """Geodesic distance to the exit (m) and the next waypoint (a cell centre).

        From the robot's cell ``c`` with BFS distance ``d`` and next cell ``n``:
        ``(d - 1) * cell + |p - centre(n)|`` (``|p - centre(c)|`` on the exit).
        """
        g = self.grid
        cx, cy = self._cell(p)
        d = self.dist[cy, cx]
        nx_, ny_ = self._next[cy, cx]
        if d == 0 or nx_ < 0:
            centre = np.array(g.centre(cx, cy))
            base = 0.0 if d == 0 else float(g.nx + g.ny)
            return base + float(np.linalg.norm(p - centre)), centre
        centre = np.array(g.centre(int(nx_), int(ny_)))
        dn = self.dist[ny_, nx_]
        return float(dn * g.cell + np.linalg.norm(p - centre)), centre

    def progress_distance(self, p: np.ndarray) -> float:
        """The distance whose decrease ``reward_progress`` pays: geodesic with
        ``guidance``, else straight-line to the exit's centre (m)."""
        if self.config.guidance:
            return self.geodesic(p)[0]
        return float(np.linalg.norm(p - self._exit_centre))

    def _danger_rects(self) -> np.ndarray:
        cell = self.grid.cell
        rows = [self._static_danger]
        for m, (x, y) in zip(self._moving, self.mv_pos):
            rows.append(np.array([[(x - m.margin) * cell, (y - m.margin) * cell,
                                   (x + m.w + m.margin) * cell, (y + m.h + m.margin) * cell]]))
        return np.concatenate(rows).reshape(-1, 4)

    @staticmethod
    def _inside(p: np.ndarray, rects: np.ndarray) -> np.ndarray:
        """``(n, R)``: point i strictly inside rectangle r."""
        if len(rects) == 0:
            return np.zeros((len(p), 0), dtype=bool)
        x, y = p[:, 0:1], p[:, 1:2]
        return (x > rects[None, :, 0]) & (x < rects[None, :, 2]) & \
               (y > rects[None, :, 1]) & (y < rects[None, :, 3])

    @staticmethod
    def _nearest(p: np.ndarray, rects: np.ndarray) -> np.ndarray:
        """``(n, 2)`` offset from each point to the nearest point of the nearest rectangle."""
        if len(rects) == 0:
            return np.full((len(p), 2), np.inf)
        q = np.stack([np.clip(p[:, None, 0], rects[None, :, 0], rects[None, :, 2]),
                      np.clip(p[:, None, 1], rects[None, :, 1], rects[None, :, 3])], axis=-1)
        off = q - p[:, None, :]
        k = np.argmin(np.linalg.norm(off, axis=-1), axis=1)
        return off[np.arange(len(p)), k]

    def _place_threats(self) -> None:
        cell = self.grid.cell
        for k, m, (x, y) in zip(self._moving_idx, self._moving, self.mv_pos):
            mid = self.index.threat_mocap[k]
            self.data.mocap_pos[mid, :2] = ((x + m.w / 2) * cell, (y + m.h / 2) * cell)

    # --------------------------------------------------------------- episode
    def invariants(self) -> list[str]:
        """Every start cell has a path to an exit through the walls (danger aside);
        empty when all is well."""
        from mjrescue.models.evacuation.grid import UNREACHABLE, distance_map

        dist = distance_map(self.grid, avoid_danger=False)
        return [f"start cell ({x}, {y}) has no path to an exit" for x, y in self.grid.starts
                if dist[y, x] == UNREACHABLE]

    def _reset_task(self, options):
        c = self.config
        rng = self.np_random
        jitter = rng.uniform(-c.start_jitter, c.start_jitter, size=self._start_xy.shape)
        if c.n_agents > 1:  # a draw that would make two robots overlap: less jitter
            for scale in (1.0, 0.5, 0.25, 0.0):
                p = self._start_xy + scale * jitter
                d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
                if d[~np.eye(c.n_agents, dtype=bool)].min() > 2 * c.agent_radius:
                    break
            jitter = scale * jitter
        self.set_positions(self._start_xy + jitter)
        self.mv_pos = np.zeros((len(self._moving), 2), dtype=np.int64)
        self.mv_phase = np.zeros(len(self._moving), dtype=np.int64)
        for j, m in enumerate(self._moving):
            if m.kind == "path":
                self.mv_pos[j] = m.path[0]
            else:
                self.mv_pos[j] = self._random_threat_start(m, rng)
        self._place_threats()
        self._threat_clock = 0
        self._threat_every = max(1, int(round(c.threat_step_s / self.dt)))
        pos = self.positions()
        self._geo_prev = np.array([self.progress_distance(p) for p in pos])
        self.died = np.zeros(self.n, dtype=bool)
        self.evacuated = np.zeros(self.n, dtype=bool)
        self.egress_time = np.full(self.n, np.nan)
        self.danger_time = np.zeros(self.n)
        self.returns = np.zeros(self.n)
        self._update_danger()

    def _random_threat_start(self, m, rng) -> np.ndarray:
        g = self.grid
        keep = [tuple(s) for s in g.starts] + [tuple(e) for e in np.argwhere(g.exits)[:, ::-1]]
        cands = [(x, y) for y in range(g.ny) for x in range(g.nx)
                 if rect_fits(g.blocked, x, y, m.w, m.h)
                 and not any(x - m.margin - 1 <= kx <= x + m.w + m.margin
                             and y - m.margin - 1 <= ky <= y + m.h + m.margin
                             for kx, ky in keep)]
        return np.array(cands[int(rng.integers(len(cands)))], dtype=np.int64)

    def _before_physics(self) -> None:
        if not self._moving:
            return
        self._threat_clock += 1
        if self._threat_clock % self._threat_every:
            return
        for j, m in enumerate(self._moving):
            if m.kind == "path":
                self.mv_phase[j] = (self.mv_phase[j] + 1) % len(m.path)
                self.mv_pos[j] = m.path[self.mv_phase[j]]
            else:
                d = int(self.np_random.integers(8))
                x, y = self.mv_pos[j, 0] + DX[d], self.mv_pos[j, 1] + DY[d]
                if rect_fits(self.grid.blocked, x, y, m.w, m.h):
                    self.mv_pos[j] = (x, y)
        self._place_threats()

    def _update_danger(self) -> None:
        pos = self.positions()
        rects = self._danger_rects()
        self.in_danger = self._inside(pos, rects).any(axis=1) & self.active
        self.danger_offset = self._nearest(pos, rects)

    def _sense(self) -> None:
        super()._sense()
        if hasattr(self, "mv_pos"):
            self._update_danger()

    def _observe(self, i):
        c = self.config
        g = self.grid
        p = self.positions()[i]
        o = np.zeros(self._obs_spaces[self.possible_agents[i]].shape, dtype=np.float32)
        if c.guidance:
            geo, target = self.geodesic(p)
        else:  # what a robot can sense of the exit: its bearing and distance
            target = self._exit_centre
            geo = float(np.linalg.norm(target - p))
        d = target - p
        nd = float(np.linalg.norm(d))
        if nd > 1e-9:
            o[0:2] = d / nd
        o[2] = geo / (g.nx + g.ny)
        o[3:5] = self.data.qvel[self.index.agent_qvel[i]] / c.max_speed
        off = self.danger_offset[i]
        dist = float(np.linalg.norm(off)) if np.all(np.isfinite(off)) else math.inf
        if math.isfinite(dist):
            o[5:7] = off / c.sensor_range
            o[7] = max(0.0, 1.0 - dist / c.sensor_range)
        o[8:8 + 2 * self.agent_spec.n_rays] = self.powers[i].reshape(-1)
        o[-2:] = p / np.array([self.scene.arena.width, self.scene.arena.height])
        return np.clip(o, -1.0, 1.0)

    def _evaluate(self):
        c = self.config
        pos = self.positions()
        t = self.steps * self.dt
        exited = self._inside(pos, self._exits).any(axis=1) & self.active
        danger = self.in_danger.copy()
        rewards, terms, infos = {}, {}, {}
        last_step = self.steps >= c.max_steps
        for a in self.agents:
            i = self.agent_id[a]
            geo, _ = self.geodesic(pos[i])
            prog = geo if c.guidance else self.progress_distance(pos[i])
            r_prog = c.k_progress * (self._geo_prev[i] - prog) if not danger[i] else 0.0
            self._geo_prev[i] = prog
            r_exit = c.k_exit if exited[i] else 0.0
            r_death = 0.0
            died = False
            if danger[i]:
                self.danger_time[i] += self.dt
                if c.danger_rule == "death":
                    r_death, died = c.k_death, True
                else:
                    r_death = c.k_danger * self.dt
            if exited[i] and not died:
                self.evacuated[i] = True
                self.egress_time[i] = t
            self.died[i] |= died
            off = self.danger_offset[i]
            d_near = float(np.linalg.norm(off)) if np.all(np.isfinite(off)) else math.inf
            r_near = c.k_near * max(0.0, 1.0 - d_near / c.near_band) if not danger[i] else 0.0
            r = float(r_prog + r_exit + r_death + c.k_step + r_near)
            self.returns[i] += r
            rewards[a] = r
            term = bool(died or (exited[i] and not died))
            terms[a] = term
            info = {"reward_progress": float(r_prog), "reward_exit": float(r_exit),
                    "reward_death": float(r_death), "reward_step": float(c.k_step),
                    "reward_near": float(r_near),
                    "in_danger": bool(danger[i]), "evacuated": bool(self.evacuated[i]),
                    "died": bool(died), "geodesic_distance": float(geo),
                    "position": pos[i].copy()}
            if term or last_step:
                info["episode_metrics"] = {
                    "evacuated": float(self.evacuated[i]), "died": float(self.died[i]),
                    "egress_time_s": float(self.egress_time[i]) if self.evacuated[i] else t,
                    "time_in_danger_s": float(self.danger_time[i]),
                }
            infos[a] = info
        return rewards, terms, infos

    def episode_summary(self) -> dict[str, float]:
        """The group's metrics so far (call at the episode end)."""
        all_out = bool(self.evacuated.all())
        return {
            "evacuated_fraction": float(self.evacuated.mean()),
            "evacuation_time_s": float(np.nanmax(self.egress_time)) if all_out else math.nan,
            "deaths": float(self.died.sum()),
            "time_in_danger_s": float(self.danger_time.sum()),
            "episode_time_s": float(self.steps * self.dt),
        }

    # ------------------------------------------------------------- rendering
    def _overlays(self):
        ov = Overlays(width=0.03)
        z = 0.15
        pos = self.positions()
        for i in np.flatnonzero(self.active):
            _, target = self.geodesic(pos[i])
            ov.segment([*pos[i], z], [*target, z], (0.1, 0.8, 0.2, 0.8))
        return ov

    def _legend_items(self) -> list:
        items = super()._legend_items()
        sc = self.scene
        if sc.exits:
            items.insert(1, ("exit", sc.exits[0].name, "square"))
        if sc.threats:
            th = sc.threats[0]
            items.insert(2, ("threat", f"{th.name}/geom", "square"))
            if th.danger_margin > 0:
                # the danger ring is seen between the threat's edge and the ring's
                k = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, th.name)
                at = self.data.xpos[k] + np.array([th.half_x + th.danger_margin / 2, 0, 0])
                frame = getattr(self, "_last_frame", None)
                colour = seen_colour(frame, self._renderer, at) if (
                    frame is not None and self._renderer is not None) else (1.0, 0.6, 0.2)
                items.insert(3, ("danger zone (a death)", colour, "square"))
        if self.config.guidance:
            items.append(("route to exit (guidance)", (0.1, 0.8, 0.2), "line"))
        return items


def parallel_env(**kwargs) -> EvacuationParallelEnv:
    """PettingZoo entry point: ``evacuation_v0.parallel_env(**config)``."""
    return EvacuationParallelEnv(**kwargs)


def make_single(render_mode=None, agent=None, teammates=None, **kwargs):
    """``mjrescue/Evacuation-v0``: one robot's view; the others act by ``teammates``
    (default: the zero command, i.e. they stand still)."""
    from ..single import SingleAgentEnv

    return SingleAgentEnv(EvacuationParallelEnv(render_mode=render_mode, **kwargs),
                          agent=agent, teammates=teammates)
