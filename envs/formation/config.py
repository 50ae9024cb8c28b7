"""The formation task's configuration (the study's Table 3.1 and its calibration).

:class:`FormationConfig` holds every constant of a formation env, checked on
construction (one ``ValueError`` line naming the field); :data:`PHYSICS_STEP` is the
env's physics step that the tunnelling guard reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .behaviors import ASSIGNMENTS, FORMATIONS, REFERENCES, BBParams, formation_offsets

#: The env's physics step (s): one MuJoCo Euler step per iteration, eq. 3.1
#: (``FormationParallelEnv.timestep``; docs/physics_split.md). The tunnelling guard
#: of :class:`FormationConfig` reads it.
PHYSICS_STEP = 0.1

#: Upper limits that keep one env's memory and time sane (FormationConfig checks them).
FORMATION_LIMITS = {"arena_size": 50.0, "max_steps": 100_000, "n_obstacles": 500,
                    "render_side": 4096}


@dataclass(frozen=True)
class FormationConfig:
    """Configuration of the formation task (metres, seconds, newtons).

    Limits (a ``ValueError`` names the field beyond them): ``arena_size`` <= 50 m and
    at most 500 obstacles (a larger MuJoCo scene exhausts its stack), ``max_steps`` <=
    100 000, ``render_size`` <= 4096 px a side; the formation's slots at least
    ``2 * agent_radius`` apart (robots start on them); the terminal speed
    ``agent_gear / agent_damping`` at most ``agent_radius`` per physics step
    (:data:`PHYSICS_STEP`, the env's ``timestep`` of 0.1 s), so that no robot passes
    through a wall or an obstacle between two contact checks: a robot that covers
    at most its radius a step has its centre outside the surface it meets at the
    first contact, whose penalty spring then pushes it back (driven at full control
    into a wall at that speed, its centre stops at the wall's surface,
    ``tests/formation/test_formation_faults.py``; the study's speed, 0.045 m a step, and the
    report's 1.2 x ``agent_gear`` sensitivity, 0.054 m, lie below it).
    """

    n_agents: int = 3
    """Robots in the formation (2-16; the study: 3)."""
    arena_size: float = 10.0
    """Side of the square arena, m (border walls outside it)."""
    obstacle_coverage: float = 0.11
    """Share of the floor covered by circular obstacles (the study: 11 %)."""
    obstacle_radius: float = 0.5
    """Radius of each obstacle, m."""
    obstacle_gap: float = 0.1
    """Least free gap between two obstacles, m (world rule 3, see
    :class:`FormationParallelEnv`; half a robot's diameter, so that a robot can be
    trapped between two obstacles)."""
    wall_gap: float = 0.1
    """Least free gap between an obstacle and a border wall, m (rule 3: the borders
    are obstacles too)."""
    start_clearance: float = 0.0
    """Least gap between a robot's surface at its start slot and an obstacle, m
    (rule 4: only no overlap)."""
    goal_clearance: float = 0.0
    """Least gap between the goal disc (``goal_radius``) and an obstacle, m (rule 4)."""
    start_goal_distance: float = 0.4
    """Least distance from the start centre to the goal, as a share of
    ``arena_size`` (random start/goal, rule 5)."""
    random_obstacles: bool = False
    """Draw new obstacle positions every episode (else the layout of ``layout_seed``)."""
    random_start_goal: bool = False
    """Draw the start centre and the goal every episode (else the fixed diagonal)."""
    layout_seed: int = 30
    """Seed of the fixed obstacle layout (experiments 1-8, 10, 11). Picked among seeds
    0-31 by a rule fixed before the search: FC reaches the goal in the fixed world,
    FC's success on 100 random start/goal episodes (seeds 10000-10099) lies in
    [0.85, 0.95] (the study's 91 %, Table 4.3), and of those the layout where FC's
    iterations to goal come closest to the study's 549 (Table 4.2): seeds 25 (497
    iterations, 92 %) and 30 (553, 86 %) qualified (``docs/formation_worlds.md``)."""
    block_direct_path: bool = True
    """Block the straight start-goal segment (rule 2): an obstacle near its middle
    in generated layouts, and random start/goal draws on a fixed layout are kept
    only when the segment crosses an obstacle."""
    agent_radius: float = 0.1
    """Robot radius, m."""
    agent_mass: float = 1.0
    """Robot mass, kg."""
    agent_damping: float = 10.0 / 3.0
    """Viscous damping ``c``, N s/m. MuJoCo's Euler step is implicit in it, so one
    0.1 s step gives eq. 3.1's ``v <- beta v + ...`` with
    ``beta = 1 / (1 + c dt / m) = 0.75`` (MPE's velocity damping 0.25, on which the
    study was built)."""
    agent_gear: float = 1.3 * (10.0 / 3.0) / 2.88
    """Force of a unit control, N: terminal speed ``gear / damping`` = 0.451 m/s
    (calibrated so that FC needs the study's ~549 iterations on the fixed world)."""
    contact_model: str = "penalty"
    """``penalty``: eq. 3.1's ``F_collision`` as MPE computes it, a spring of
    ``contact_stiffness`` N/m on the overlap of two discs (MuJoCo soft contacts set
    to that stiffness and no damping of their own, see ``_configure_model``);
    ``mujoco``: MuJoCo's default (much stiffer) soft contacts."""
    contact_stiffness: float = 100.0
    """N per metre of overlap (MPE's ``contact_force``)."""
    formation: str = "line"
    """Formation: line (the study's), column, wedge or diamond."""
    formation_spacing: float = 1.0
    """Distance between neighbouring slots, m."""
    reference: str = "unit-center"
    """Formation reference: unit-center (the study's), leader or neighbor."""
    assignment: str = "fixed"
    """Slot assignment: fixed by robot id (the study's) or hungarian (per step)."""
    bb: BBParams = field(default_factory=BBParams)
    """Gains and zones of the behavior-based controller."""
    residual: bool = True
    """The action is the RL residual ``F_rl`` added to ``F_bb`` by Algorithm 2; if
    False the action is the whole control force (no behavior-based part)."""
    discrete: bool = False
    """Use the study's Discrete(5) actions instead of Box(-1, 1, (2,))."""
    sensor_range: float = 1.0
    """Range of the 8 sensors beyond the robot's surface, m (the study: "the sensor
    range d = 1", section 3.6.4)."""
    sensor_model: str = "sector"
    """``sector``: each of the 8 sensors reads the nearest neighbour / obstacle within
    its 45 degree sector (the study's Figure 3.5, one neighbour lighting adjacent
    sensors); ``ray``: a thin ray along the sensor's direction."""
    observe_goal_distance: bool = False
    """Add the robot's distance to the goal to its observation (the ``goal_distance``
    slot, just before the robot id: :data:`~.task.OBSERVATION`), as the distance from
    its centre to the goal divided by ``arena_size`` (m / m; in [0, sqrt(2)] inside the
    arena, far inside the observation's bound of 10). The study, section 3.2: "Every
    agent was aware of the relative distance to the goal, but not the obstacles
    potentially blocking the direct path"; its state list (section 3.6.4) names only
    the behaviour vectors and the sensors, and the move-to-goal vector has the constant
    norm ``goal_gain``, so it carries the goal's bearing and not its distance. Read
    here as the scalar distance (the bearing being in the move-to-goal vector);
    divided by the arena's side so that it is of the order of the other components
    in any arena. ``formation_v1`` sets it (``formation_v0``: False, the observation
    without it)."""
    goal_radius: float = 0.3
    """A robot whose centre is this close to the goal has reached it, m."""
    max_steps: int = 1000
    """Env steps (0.1 s each) before truncation."""
    k_arg: float = 0.0
    """Reward for the robot that reaches the goal (R_ARG)."""
    k_grg: float = 100.0
    """Reward for every robot when any robot reaches the goal (R_GRG)."""
    k_oc: float = 0.0
    """Penalty per step touching an obstacle or wall (R_OC = -k_oc)."""
    k_fd: float = 0.0
    """Weight of the formation-displacement penalty R_FD, paid at the episode end."""
    fd_reduction: str = "final"
    """What R_FD, paid on the episode's last iteration, weighs: ``final`` (eq. 3.5,
    ``R_FD = -k_FD / N * sum_i |x_i,t,desired - x_i,t|``: the robots' mean distance
    to their slots at that iteration; the equation has no sum over time),
    ``mean`` (that mean averaged over the episode's iterations, the text's "negative
    average sum of all agent's formation displacement over an episode") or ``sum``
    (summed over the iterations: the reading the study's mean rewards fit best,
    e.g. FC on experiment 6, -0.12 per step). Distances in m."""
    render_size: tuple[int, int] = (640, 480)
    """Width and height of rgb_array frames."""
    render_camera: str = "top"
    """Camera for render(): 'top' or 'agent_<i>/track'."""
    render_overlays: bool = True
    """Draw sensor circles, rays, formation links and slots in rendered frames."""

    def __post_init__(self) -> None:
        if not isinstance(self.n_agents, int) or not 2 <= self.n_agents <= 16:
            raise ValueError(f"n_agents must be an integer in [2, 16], got {self.n_agents!r}")
        for key in ("arena_size", "obstacle_radius", "agent_radius", "agent_mass",
                    "agent_damping", "agent_gear", "formation_spacing", "sensor_range",
                    "goal_radius", "contact_stiffness"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be a finite number > 0, got {v!r}")
        for key in ("k_arg", "k_grg", "k_oc", "k_fd", "obstacle_gap", "wall_gap", "start_clearance",
                    "goal_clearance", "start_goal_distance"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{key} must be a finite number >= 0, got {v!r}")
        if not (0.0 <= self.obstacle_coverage < 0.4):
            raise ValueError(
                f"obstacle_coverage must be in [0, 0.4), got {self.obstacle_coverage!r}")
        if not isinstance(self.max_steps, int) or self.max_steps < 2:
            raise ValueError(f"max_steps must be an integer >= 2, got {self.max_steps!r}")
        if self.formation not in FORMATIONS:
            raise ValueError(f"formation={self.formation!r}; valid: {', '.join(FORMATIONS)}")
        if self.reference not in REFERENCES:
            raise ValueError(f"reference={self.reference!r}; valid: {', '.join(REFERENCES)}")
        if self.assignment not in ASSIGNMENTS:
            raise ValueError(f"assignment={self.assignment!r}; valid: {', '.join(ASSIGNMENTS)}")
        if self.assignment == "hungarian" and self.reference != "unit-center":
            raise ValueError("assignment='hungarian' needs reference='unit-center'")
        if self.sensor_model not in ("sector", "ray"):
            raise ValueError(f"sensor_model={self.sensor_model!r}; valid: sector, ray")
        if self.contact_model not in ("penalty", "mujoco"):
            raise ValueError(f"contact_model={self.contact_model!r}; valid: penalty, mujoco")
        if self.fd_reduction not in ("final", "mean", "sum"):
            raise ValueError(f"fd_reduction={self.fd_reduction!r}; valid: final, mean, sum")
        if not isinstance(self.observe_goal_distance, bool):  # noqa: TRY004 (one ValueError)
            raise ValueError(f"observe_goal_distance must be True or False, got "
                             f"{self.observe_goal_distance!r}")
        if not isinstance(self.bb, BBParams):
            raise ValueError(f"bb must be a BBParams, got {type(self.bb).__name__}")
        if self.formation_width > 0.5 * self.arena_size:
            raise ValueError("formation_spacing * (n_agents - 1) does not fit in the arena")
        self._check_limits()

    def _check_limits(self) -> None:
        lim = FORMATION_LIMITS
        if self.arena_size > lim["arena_size"]:
            raise ValueError(f"arena_size must be <= {lim['arena_size']} m, got "
                             f"{self.arena_size!r}")
        if self.max_steps > lim["max_steps"]:
            raise ValueError(f"max_steps must be <= {lim['max_steps']}, got {self.max_steps!r}")
        if self.n_obstacles > lim["n_obstacles"]:
            raise ValueError(f"obstacle_coverage {self.obstacle_coverage} of a "
                             f"{self.arena_size} m arena with obstacle_radius "
                             f"{self.obstacle_radius} makes {self.n_obstacles} obstacles; at "
                             f"most {lim['n_obstacles']}")
        rs = self.render_size
        if not (isinstance(rs, tuple) and len(rs) == 2 and
                all(isinstance(v, int) and 16 <= v <= lim["render_side"] for v in rs)):
            raise ValueError(f"render_size must be two integers in [16, {lim['render_side']}], "
                             f"got {rs!r}")
        off = formation_offsets(self.formation, self.n_agents, self.formation_spacing)
        gap = np.sqrt(((off[:, None] - off[None]) ** 2).sum(-1))
        gap = float(gap[~np.eye(len(off), dtype=bool)].min())
        if gap < 2 * self.agent_radius:
            raise ValueError(
                f"formation {self.formation!r} of {self.n_agents} robots at formation_spacing "
                f"{self.formation_spacing} puts slots {gap:.3g} m apart, less than two "
                f"agent_radius ({2 * self.agent_radius:.3g} m): the robots cannot start on "
                "them; raise formation_spacing or lower agent_radius")
        step = self.agent_gear / self.agent_damping * PHYSICS_STEP
        if step > self.agent_radius:
            raise ValueError(
                f"agent_gear / agent_damping = {self.agent_gear / self.agent_damping:.3g} m/s "
                f"moves a robot {step:.3g} m per physics step ({PHYSICS_STEP} s), more than "
                f"its radius ({self.agent_radius:.3g} m): it would pass through walls; lower "
                "agent_gear or raise agent_damping")

    @property
    def n_obstacles(self) -> int:
        """Number of circles that covers ``obstacle_coverage`` of the floor."""
        return int(round(self.obstacle_coverage * self.arena_size**2
                         / (math.pi * self.obstacle_radius**2)))

    @property
    def formation_width(self) -> float:
        off = formation_offsets(self.formation, self.n_agents, self.formation_spacing)
        return float(np.ptp(off, axis=0).max())
