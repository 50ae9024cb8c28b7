"""Formation control through circular obstacles (formation study, Table 3.1).

``FormationParallelEnv`` (PettingZoo, ``formation_v0.parallel_env``) and
``mjrescue/Formation-v0`` (Gymnasium, one robot's view). See the class docstring.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import gymnasium
import mujoco
import numpy as np

from mjrescue.envs.formation.behaviors import (
    ASSIGNMENTS,
    BEHAVIORS,
    FORMATIONS,
    REFERENCES,
    BBParams,
    clip_norm,
    combine_forces,
    formation_offsets,
)
from mjrescue.models.builder import AgentSpec
from mjrescue.models.scene import AgentStart, Arena, CircleObstacle, Goal, Scene

from ..base import _BAD_WARNING_IDS, PhysicalParallelEnv, world_bounds
from ..calls import compiled_entry
from .kernels import (TAB_ACTIVE, TAB_EP, TAB_WARNING_COUNTS, TABLE_NAMES, _params,
                      array_table, controls_kernel, covers, fast_behavior_vectors,
                      pack_static, reset_post_kernel, step_controls_action_kernel,
                      step_controls_kernel, step_post_agent_kernel, step_post_kernel,
                      update_array_table)
from ..rendering import Overlays
from ..sensing import RaySensor
from .task import (B_F_CONTROL, B_INFO_F_BB, B_INFO_F_CONTROL, B_KEEPS, B_TOTAL, BLOCK,
                   FD_MODES, REWARD, STEP_TERMS, episode_layout, episode_metrics, step_info,
                   task_floats)

#: The study's five discrete residual forces: do-nothing, left, up, right, down.
DISCRETE_FORCES = np.array([[0, 0], [-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.float64)

OBS_LIMIT = 10.0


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
    ``tests/test_formation_faults.py``; the study's speed, 0.045 m a step, and the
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


class FormationParallelEnv(PhysicalParallelEnv):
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

    **Observation** (per robot, float32, the study's section 3.6.4; vectors in the
    world frame, components clipped to ±10):

    =====  ===========================================================
    0-1    move-to-goal vector (``goal_gain`` towards the goal)
    2-3    maintain-formation-position vector
    4-5    avoid-obstacle vector (circles and walls)
    6-7    avoid-neighbor-collision vector
    8-23   8 sensors at ``k * 45`` deg (sensor 0 along +x), each (neighbour
           power, obstacle power): ``power = clip(1 - gap / sensor_range, 0, 1)``,
           0 when nothing is within ``sensor_range`` of the robot's surface
    24     robot id / (n_agents - 1)
    =====  ===========================================================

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

    Version history: v0.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "name": "formation_v0"}
    config_cls = FormationConfig
    # one MuJoCo Euler step per iteration, as eq. 3.1 (docs/physics_split.md)
    timestep = PHYSICS_STEP
    frame_skip = 1
    integrator = "euler"
    kinematics_after_step = True
    max_placement_attempts = 20_000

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

    def _observation_space(self):
        n = 2 * len(BEHAVIORS) + 2 * self.agent_spec.n_rays + 1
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
        fs = self.__dict__.get("_fast_step") or self._fast()
        s = self.sensor
        if fs.post and type(s) is RaySensor and s.backend == "numba":
            # the sensing, behaviours and observations in one compiled call on the
            # step's table (reset_post_kernel): the same numbers as below and as
            # _observe; the observations wait for _observe_all
            if fs.sensor is not s:
                fs.bind(self)
            calls = fs.calls or fs.resolve(self)
            blk = np.zeros(fs.blk_shape)
            obs = np.empty(fs.obs_shape, np.float32)
            calls.reset(calls.tab, blk, obs)
            self._beh, self._behaviors, self._powers = blk, None, None
            self._sensed_obs = (blk, obs)
            return
        super()._sense()
        c = self.config
        self.behaviors = fast_behavior_vectors(  # compiled (envs/formation/kernels.py)
            self.positions(), self.goal, radius=c.agent_radius, circles=self.circles,
            circle_radius=c.obstacle_radius, arena=(c.arena_size, c.arena_size),
            offsets=self.offsets, params=c.bb, reference=c.reference,
            assignment=c.assignment, active=self.active,
        )

    # ------------------------------------------------ the compiled step
    # ``step`` runs the task code as two numba calls (envs/formation/kernels.py)
    # around one ``mj_step`` call where they cover the case: the study's
    # unit-center reference with fixed slots, the compiled ray sensor, no subclass
    # hooks. ``_apply_actions`` and ``_finish_step`` (the base's two halves of a
    # step, which the batched VecEnv calls around its own physics, and the base's
    # ``step`` for subclasses) use the same kernels where they can. Malformed
    # actions go through the base's validation (its errors); after a physics fault,
    # and for the other references, the numpy hooks below run. All give the same
    # numbers (tests/test_formation_speed.py).
    def _fast(self) -> _FastStep:
        fs = self.__dict__.get("_fast_step")
        if fs is None:
            fs = self._fast_step = _FastStep(self)
        return fs

    def step(self, actions):
        fs = self.__dict__.get("_fast_step") or self._fast()
        s = self.sensor
        if not fs.fused or type(s) is not RaySensor or s.backend != "numba" or \
                not self.agents:  # (no live episode: the base's errors)
            return super().step(actions)  # the base's: _apply_actions, physics, _finish_step
        if fs.sensor is not s:
            fs.bind(self)
        # this step's arrays, one allocation (see _FastStep.blk_shape)
        blk = np.empty(fs.blk_shape)
        # Algorithm 2's inputs: the fast path for well-formed actions (_fill_actions);
        # anything else (and a non-finite action) goes through _set_controls and the
        # base's validation, which raises its error
        prev = self._beh
        if prev is None:
            prev = self._reset_block(fs)
        calls = fs.calls or fs.resolve(self)
        if self.agents and self._fill_actions(actions, fs) and \
                calls.controls(0.0, 0.0, -1, prev, blk, calls.tab) < 0:
            self._f_control = None  # blk[B_F_CONTROL] once the step is done (the property)
        else:
            self._set_controls(actions, fs, self._views())  # validates (base's errors), clips
            blk[B_F_CONTROL] = self.f_control
        out = self._physics_and_task(fs, blk)
        if out is None:  # physics fault: the base's containment
            self._f_control = blk[B_F_CONTROL]
            return super()._finish_step(self._physics_error_text(self._fault))
        return self._step_outputs(fs, blk, fs.rows, *out)

    def _step_agent(self, agent: str, action):
        """``step`` with ``agent`` acting ``action`` and every other robot the zero
        action, returning ``agent``'s outputs alone as the Gymnasium view hands them
        on: ``(observation, reward, terminated, truncated, info)``, the values
        ``step`` gives for ``agent`` (float reward, bool flags). The fused step
        without the other robots' dicts. Returns ``None``, having changed nothing,
        where the fused step does not cover the call (subclass hooks, another sensor,
        a robot that left, an action that is not a float array of the box's shape or
        an int in ``[0, 5)``, a non-finite action): the caller then takes ``step``,
        with its validation and errors. :meth:`_agent_stepper` gives the same step as
        a function of the action alone."""
        return self._agent_stepper(agent, _none)(action)

    def _agent_stepper(self, agent: str, fallback):
        """``agent``'s one-robot step (:meth:`_step_agent`) as a function of the action
        alone, which calls ``fallback(action)`` instead where ``_step_agent`` would
        return ``None``. :class:`~mjrescue.envs.single.SingleAgentEnv` takes it as its
        ``step`` when the teammates keep their default zero action: one call from the
        learner to the compiled step, with what stays for the env looked up once."""
        fs = self._fast()
        env = self
        i = self.agent_id[agent]
        n = self.n
        blk_shape, obs_len = fs.blk_shape, fs.obs_shape[1]
        discrete, pairs, shape = fs.discrete, fs.discrete_pairs, fs.shape
        f32, f64 = fs.float_dtypes
        float_dtypes = fs.float_dtypes
        max_steps = fs.max_steps
        row = fs.rows[i]  # (agent's row of the per-step outputs: a view, read by tolist)
        fused = fs.fused
        k_fc, k_fbb = (B_INFO_F_CONTROL, i), (B_INFO_F_BB, i)
        empty, float32, ndarray, int64 = np.empty, np.dtype(np.float32), np.ndarray, np.int64
        mj_step, mj_kinematics = mujoco.mj_step, mujoco.mj_kinematics
        base_finish = super()._finish_step

        def step(action):
            s = env.sensor
            if fs.sensor is not s:  # (bound only to a compiled RaySensor)
                if not fused or type(s) is not RaySensor or s.backend != "numba":
                    return fallback(action)
                fs.bind(env)
            if not fused or len(env.agents) != n:
                return fallback(action)
            calls = fs.calls or fs.resolve(env)
            tab = calls.tab
            blk = empty(blk_shape)
            prev = env._beh
            if prev is None:
                prev = env._reset_block(fs)
            if discrete:
                if (type(action) is not int and type(action) is not int64) or \
                        not 0 <= action < 5:
                    return fallback(action)
                ax, ay = pairs[action]
                code = calls.controls(ax, ay, i, prev, blk, tab)
            elif type(action) is ndarray and action.ndim == 1:
                # the array itself to the kernel, which reads its two numbers (and says
                # -2 for another length): the entry for its dtype, else Python floats
                dt = action.dtype
                if dt is f32:
                    code = calls.controls_f32(action, i, prev, blk, tab)
                elif dt is f64:
                    code = calls.controls_f64(action, i, prev, blk, tab)
                elif dt in float_dtypes and action.shape == shape:
                    ax, ay = action.tolist()  # (Python floats: float32 widened exactly)
                    code = calls.controls(ax, ay, i, prev, blk, tab)
                else:
                    return fallback(action)
            else:
                return fallback(action)
            if code != -1:
                return fallback(action)  # (non-finite, or not two numbers: nothing changed)
            post = calls.post_agent
            env._f_control = None  # blk[B_F_CONTROL] once the step is done (the property)
            # _physics_and_task, inline
            mj_step(env.model, env.data, env.frame_skip)  # nstep, positional: faster
            if env.kinematics_after_step:  # sense the new state (see the class doc)
                mj_kinematics(env.model, env.data)
            steps = env.steps = env.steps + 1
            render = env.render_mode
            if render:
                env.trail.append(np.where(env.active[:, None], env.positions(), np.nan))
            obs = empty(obs_len, float32)  # (agent's alone)
            group, last, code = post(tab, steps, True, blk, obs, i)
            if code != 0:  # physics fault: the base's containment
                env._fault = code
                env.steps = steps - 1
                if render:
                    env.trail.pop()
                env._f_control = blk[B_F_CONTROL]
                o, r, te, tr, inf = base_finish(env._physics_error_text(code))
                return o[agent], float(r[agent]), bool(te[agent]), bool(tr[agent]), inf[agent]
            # powers and the behaviours dict are made when read (properties)
            env._beh = blk
            env._behaviors = env._powers = None
            trunc = steps >= max_steps and not group
            t = row.tolist()
            reward = t[REWARD]
            info = step_info(t, blk[k_fbb], blk[k_fc])
            if last:
                info["episode_metrics"] = env._episode_metrics(i, group)
            if group or trunc:
                env._remove_all()
            return obs, reward, group, trunc, info

        return step

    def _reset_block(self, fs: _FastStep) -> np.ndarray:
        """A step block holding the F_bb of the state ``reset`` left (``blk[B_TOTAL]``), read
        by the first step's Algorithm 2."""
        prev = np.zeros(fs.blk_shape)
        prev[B_TOTAL] = self.behaviors["total"]
        return prev

    def _physics_and_task(self, fs: _FastStep, blk: np.ndarray):
        """The fused step after the controls: the physics, then the compiled task step
        (sensing, behaviours, rewards, running sums, observations into ``blk``,
        ``fs.rows`` and a new observation array). Returns ``(obs, group, last)``,
        or ``None`` on a physics fault (its code in ``self._fault``, the step count
        and trail as before the step)."""
        mujoco.mj_step(self.model, self.data, self.frame_skip)  # nstep, positional: faster
        if self.kinematics_after_step:  # sense the new state (see the class doc)
            mujoco.mj_kinematics(self.model, self.data)
        self.steps += 1
        if self.render_mode:
            self.trail.append(np.where(self.active[:, None], self.positions(), np.nan))
        obs = np.empty(fs.obs_shape, np.float32)
        calls = fs.calls or fs.resolve(self)
        group, last, code = calls.post(calls.tab, self.steps, True, blk, obs)
        if code != 0:
            self._fault = code
            self.steps -= 1
            if self.render_mode:
                self.trail.pop()
            return None
        # powers and the behaviours dict are made when read (properties)
        self._beh, self._behaviors, self._powers = blk, None, None
        return obs, group, last

    def _apply_actions(self, actions):
        fs = self._fast()
        if not fs.controls:
            return super()._apply_actions(actions)
        u = self._set_controls(actions, fs, self._views())
        self._before_physics()
        return u

    def _fill_actions(self, actions, fs: _FastStep) -> bool:
        """Copy well-formed actions into ``fs.f_rl`` (discrete: the study's forces).

        True when every active agent has one: an int in range (discrete) or a float
        array of the action shape (continuous; finiteness is checked and the box
        clipped by the compiled kernel). False for anything else, which then
        goes through the base's validation and its errors.
        """
        agents = self.agents
        if type(actions) is not dict or len(actions) != len(agents):
            return False
        f, rows = fs.f_rl, self.agent_id
        get = actions.get
        if fs.discrete:
            forces = fs.discrete_rows
            for a in agents:
                x = get(a)
                tx = type(x)
                if (tx is int or tx is np.int64) and 0 <= x < 5:
                    f[rows[a]] = forces[x]
                else:
                    return False
            return True
        shape = fs.shape
        for a in agents:
            x = get(a)
            if type(x) is np.ndarray and x.shape == shape and x.dtype.kind == "f":
                f[rows[a]] = x
            else:
                return False
        return True

    def _set_controls(self, actions, fs: _FastStep, v: tuple) -> np.ndarray:
        """Validate the actions, run Algorithm 2, write ``data.ctrl`` (compiled)."""
        agents = self.agents
        if not agents:
            raise RuntimeError("step() called with no active agents; call reset() first")
        f, aid = fs.f_rl, self.agent_id
        ok = self._fill_actions(actions, fs)
        check = ok and not fs.discrete
        if not ok:  # the base's validation: its errors, its clipping
            for a, act in self.validate_actions(actions).items():
                f[aid[a]] = DISCRETE_FORCES[int(act)] if fs.discrete else act
        u = np.empty((self.n, 2))
        f_control = np.empty((self.n, 2))
        beh = self._beh
        total = beh[B_TOTAL] if beh is not None else self.behaviors["total"]
        bad = controls_kernel(f, check, fs.lo, fs.hi, total, self.active, fs.residual, v[4],
                              fs.agent_ctrl, f_control, u)
        if bad >= 0:
            self.validate_actions(actions)  # raises the base's error for the bad action
            raise ValueError(f"agent {self.possible_agents[bad]!r}: action has NaN or "
                             "infinite values")
        self.f_control = f_control
        return u

    def _finish_step(self, error):
        fs = self._fast()
        s = self.sensor
        if error is not None or not fs.post or type(s) is not RaySensor or \
                s.backend != "numba":
            return super()._finish_step(error)
        if fs.sensor is not s:
            fs.bind(self)
        self.steps += 1
        if self.render_mode:
            self.trail.append(np.where(self.active[:, None], self.positions(), np.nan))
        blk = np.empty(fs.blk_shape)  # as in step()
        blk[B_F_CONTROL] = self.f_control
        obs = np.empty(fs.obs_shape, np.float32)
        calls = fs.calls or fs.resolve(self)
        group, last, _ = calls.post(calls.tab, self.steps, False, blk, obs)
        self._beh, self._behaviors, self._powers = blk, None, None
        return self._step_outputs(fs, blk, fs.rows, obs, group, last)

    def _step_outputs(self, fs, blk, rows, obs, group, last):
        """The step's dicts from the compiled step's arrays; ends the episode."""
        trunc = self.steps >= fs.max_steps and not group
        rows = rows.tolist()
        aid = self.agent_id
        agents = self.agents
        obs_d, rewards, infos = {}, {}, {}
        for a in agents:
            i = aid[a]
            t = rows[i]
            obs_d[a] = obs[i]
            rewards[a] = t[REWARD]
            info = step_info(t, blk[B_INFO_F_BB, i], blk[B_INFO_F_CONTROL, i])
            if last:
                info["episode_metrics"] = self._episode_metrics(i, group)
            infos[a] = info
        terms = dict.fromkeys(agents, group)
        truncs = dict.fromkeys(agents, trunc)
        if group or trunc:
            self._remove_all()
        return obs_d, rewards, terms, truncs, infos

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
        o = np.empty(self._obs_spaces[self.possible_agents[i]].shape, dtype=np.float32)
        for k, b in enumerate(BEHAVIORS):
            o[2 * k:2 * k + 2] = self.behaviors[b][i]
        nb = 2 * len(BEHAVIORS)
        o[nb:-1] = self.powers[i].reshape(-1)
        o[-1] = i / max(self.n - 1, 1)
        return np.clip(o, -OBS_LIMIT, OBS_LIMIT)

    def _observe_all(self) -> dict[str, np.ndarray]:
        """The observations the compiled ``_sense`` of this reset made (the numbers of
        ``_observe``, as rows of one array), by agent; else ``_observe``'s."""
        sensed = self.__dict__.get("_sensed_obs")
        if sensed is None or sensed[0] is not self._beh or \
                type(self)._observe is not FormationParallelEnv._observe:
            return super()._observe_all()
        self._sensed_obs = None
        o, rows = sensed[1], self.agent_id
        return {a: o[rows[a]] for a in self.agents}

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
        dist = np.linalg.norm(pos - self.goal, axis=1)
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


def _none(action):
    return None


class _Calls(NamedTuple):
    """The compiled single step's entries and the episode's array table
    (:meth:`_FastStep.resolve`)."""

    controls: object  # step_controls_kernel
    post: object  # step_post_kernel
    tab: np.ndarray  # the episode's array table (kernels.array_table)
    arrays: tuple  # the arrays it holds, in kernels.TABLE's order
    post_agent: object  # step_post_agent_kernel
    reset: object  # reset_post_kernel
    controls_f32: object  # step_controls_action_kernel for float32 actions
    controls_f64: object  # and for float64 ones


class _FastStep:
    """What the compiled step needs of one env, gathered once (no views of ``data``:
    a deep copy of the env would turn them into detached arrays)."""

    def __init__(self, env: FormationParallelEnv):
        c = env.config
        cls = type(env)
        base = FormationParallelEnv
        space = env._act_spaces[env.possible_agents[0]]
        self.discrete = bool(c.discrete)
        self.residual = bool(c.residual)
        box_ok = isinstance(space, gymnasium.spaces.Box) and space.shape == (2,)
        disc_ok = isinstance(space, gymnasium.spaces.Discrete) and space.n == 5 and \
            space.start == 0
        self.controls = (cls._controls is base._controls
                         and cls._before_physics is PhysicalParallelEnv._before_physics
                         and cls.validate_actions is PhysicalParallelEnv.validate_actions
                         and (disc_ok if self.discrete else box_ok))
        self.shape = (2,)
        self.float_dtypes = (np.dtype(np.float32), np.dtype(np.float64))
        self.discrete_rows = [DISCRETE_FORCES[k].copy() for k in range(len(DISCRETE_FORCES))]
        self.discrete_pairs = [tuple(r.tolist()) for r in self.discrete_rows]
        if box_ok:
            self.lo = np.ascontiguousarray(space.low, dtype=np.float64)
            self.hi = np.ascontiguousarray(space.high, dtype=np.float64)
        else:
            self.lo, self.hi = -np.ones(2), np.ones(2)
        # step_controls_kernel's packed arguments: the box and the residual forces
        # f_rl (a view), the check and residual flags and the control indices
        self.cf = np.concatenate([self.lo, self.hi, np.zeros(2 * env.n)])
        self.f_rl = self.cf[4:].reshape(env.n, 2)
        self.agent_ctrl = np.ascontiguousarray(env.index.agent_ctrl, dtype=np.int64)
        self.ci = np.concatenate([[int(not self.discrete), int(self.residual)],
                                  self.agent_ctrl.ravel()]).astype(np.int64)
        # a step's block: the rows of task.BLOCK
        self.blk_shape = (len(BLOCK), env.n, 2)
        self.obs_shape = (env.n, *env._obs_spaces[env.possible_agents[0]].shape)
        # per-step outputs, a row of task.STEP_TERMS a robot, read at once (copied)
        self.rows = np.zeros((env.n, len(STEP_TERMS)))
        self.agent_qpos = np.ascontiguousarray(env.index.agent_qpos, dtype=np.int64)
        # (the kernels write 8 + 2 R + 1 floats a robot: an observation space of another
        # size is another _observe's)
        self.post = (covers(c.reference, c.assignment)
                     and self.obs_shape[1:] == (2 * len(BEHAVIORS)
                                                + 2 * env.agent_spec.n_rays + 1,)
                     and all(getattr(cls, h) is getattr(base, h)
                             for h in ("_sense", "_evaluate", "_observe", "_episode_metrics",
                                       "_remove", "_max_steps", "_finish_step",
                                       "_step_outputs")))
        # the whole step in two compiled calls around one mj_step call
        self.fused = (self.controls and self.post
                      and all(getattr(cls, h) is getattr(base, h)
                              for h in ("step", "_apply_actions", "_set_controls",
                                        "_physics_error", "_views")))
        self.offsets = np.array(env.offsets, dtype=np.float64)  # (own copy: see _reset_task)
        self.offsets_key = self.offsets.tobytes()
        self.prm = _params(c.bb)
        self.fprm = np.array(task_floats(c, world_bounds(env.scene.arena)), dtype=np.float64)
        self.fd_mode = FD_MODES[c.fd_reduction]
        self.max_steps = int(c.max_steps)
        self.n_obstacles = int(c.n_obstacles)
        self.pnt = np.zeros((1, env.n, 3))
        self.scratch = np.zeros(6 * env.n)  # step_post_kernel's (see its doc)
        self.sensor = None
        self.static = ()
        self.calls: tuple | None = None  # resolve()'s, for the episode
        self.entries: tuple | None = None  # the kernels' compiled entries (resolve)
        self.last: tuple | None = None  # the views, table and arrays resolve() last made

    def __getstate__(self) -> dict:
        # the compiled entries do not pickle, and a copy's arrays are others: the copy
        # resolves its calls again
        return {**self.__dict__, "calls": None, "entries": None, "last": None}

    def __setstate__(self, state: dict) -> None:
        # a copy (deep copy, pickle) copies cf and f_rl apart: f_rl is a view of cf again
        self.__dict__.update(state)
        self.f_rl = self.cf[4:].reshape(-1, 2)
        self.calls = self.entries = self.last = None
        # numpy's own dtype objects again (a copied dtype is equal, not identical: the
        # one-robot step picks its action entry by identity)
        self.float_dtypes = (np.dtype(np.float32), np.dtype(np.float64))

    def resolve(self, env: FormationParallelEnv) -> tuple:
        """A :class:`_Calls` (``controls``, ``post``, ``tab``, ``arrays``, ``post_agent``,
        ``reset``, ``controls_f32``, ``controls_f64``): the compiled entries of :func:`step_controls_kernel`, :func:`step_post_kernel`,
        :func:`step_post_agent_kernel`, :func:`reset_post_kernel` and
        :func:`step_controls_action_kernel` for 1-d float32 and float64 actions of any
        strides (``entries``) and the
        episode's :func:`~.kernels.array_table` ``tab`` of ``arrays``, the arrays the
        kernels use that stay for the episode (the views of ``data``, the episode's
        ``_ep`` and warning counts, this object's packed arrays and the sensor's
        buffers, the env's ``active``: made once, changed in place), held here as long
        as ``tab``. The step adds its own: the action's two floats, the robot (an
        int), the previous and the new block and the new observation array, all of the types the entries were
        resolved for (float64 ``blk_shape``, float32 ``obs_shape``, or one robot's
        row of it for ``post_agent``, C order), and the
        step count (an int). Made again for each episode (``_reset_task``), after
        ``bind`` and in a copy, so every array it holds is the env's now. Where only
        the episode's arrays are new (the same views of ``data``, the same ``active``
        and sensor: a reset), the last table is rewritten at their two positions
        alone (:func:`~.kernels.update_array_table`)."""
        v = env._views()
        last = self.last
        entries = self.entries
        if entries is not None and last is not None and last[0] is v and \
                last[2][TAB_ACTIVE] is env.active:
            arrays = list(last[2])
            arrays[TAB_EP], arrays[TAB_WARNING_COUNTS] = env._ep, env._warn_counts
            arrays = tuple(arrays)
            tab = last[1]
            update_array_table(tab, arrays, (TAB_EP, TAB_WARNING_COUNTS))
            self.last = (v, tab, arrays)
            self.calls = _Calls(tab=tab, arrays=arrays, **entries)
            return self.calls
        named = {"qpos": v[2], "qvel": v[3], "xpos": v[5], "geom_xpos": v[6],
                 "geom_xmat": v[7], "warnings": v[1], "ep": env._ep,
                 "warning_counts": env._warn_counts, "ints": self.ints, "floats": self.floats,
                 "dist4": self.dist4, "gid4": self.gid4, "pow4": self.pow4, "rows": self.rows,
                 "cf": self.cf, "ci": self.ci, "ctrl": v[4], "scratch": self.scratch,
                 "active": env.active}
        arrays = tuple(named[k] for k in TABLE_NAMES)
        tab = array_table(arrays)
        self.last = (v, tab, arrays)
        if entries is None:  # the types of the arguments: fixed, resolved once (see bind)
            blk = np.zeros(self.blk_shape)
            obs = np.zeros(self.obs_shape, np.float32)
            # an action of any strides (layout A): the entries read the strides
            f32, f64 = (compiled_entry(step_controls_action_kernel,
                                       (np.zeros(4, dt)[::2], 0, blk, blk, tab))
                        for dt in (np.float32, np.float64))
            entries = self.entries = dict(
                controls=compiled_entry(step_controls_kernel, (0.0, 0.0, 0, blk, blk, tab)),
                post=compiled_entry(step_post_kernel, (tab, 0, True, blk, obs)),
                post_agent=compiled_entry(step_post_agent_kernel,
                                          (tab, 0, True, blk, obs[0].copy(), 0)),
                reset=compiled_entry(reset_post_kernel, (tab, blk, obs)),
                controls_f32=f32, controls_f64=f64)
        self.calls = _Calls(tab=tab, arrays=arrays, **entries)
        return self.calls

    def bind(self, env: FormationParallelEnv) -> None:
        """The per-env arguments of ``post_physics_kernel`` (the sensor's arrays)."""
        s = self.sensor = env.sensor
        ints, floats = pack_static(self.agent_qpos, s.agent_body, s.directions, s.geoms,
                                   s.chan, s.gtype, s.gsize, s.gbody, s.grbound, s.cutoff,
                                   s.radius, s.sensor_range, self.offsets, self.fprm,
                                   self.max_steps, self.fd_mode, self.n_obstacles, s.sector,
                                   s.boundaries)
        self.static = (ints, floats, self.prm, s._dist4, s._gid4, s._pow4, self.pnt)
        # step_post_kernel's: the warning ids after the ints, the gains after the floats
        wids = np.asarray(_BAD_WARNING_IDS, dtype=np.int32)
        self.ints = np.concatenate([ints, wids, [len(wids)]]).astype(np.int32)
        self.floats = np.concatenate([floats, self.prm])
        self.dist4, self.gid4, self.pow4 = s._dist4, s._gid4, s._pow4
        self.calls = self.entries = self.last = None  # resolved again for the new arrays


def parallel_env(**kwargs) -> FormationParallelEnv:
    """PettingZoo entry point: ``formation_v0.parallel_env(**config)``."""
    return FormationParallelEnv(**kwargs)
