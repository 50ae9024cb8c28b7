"""The formation task's named layouts: what every step path writes, by name.

The reference implementation (:class:`~mjrescue.envs.formation.env.FormationParallelEnv`'s
numpy hooks) and every engine (:mod:`mjrescue.envs.formation.engines`: the compiled
single step, the batched step, the Warp step) write a step's outputs in the layouts
below and hand them to :func:`step_info` and :func:`episode_metrics`, the one place
an info dict is made. A column is read by its name's constant (``TERM["reward_oc"]``
or the module constant ``REWARD_OC``), never by a bare number; numba and Warp read
the module constants as compile-time constants. A robot's observation is laid out by
:data:`OBSERVATION` (:func:`observation_layout`).

Reward terms and their gains are the study's eq. 3.2-3.6 (R_ARG, R_GRG, R_OC, R_FD;
see the env's docstring), the metrics its section 3.9.1 and eq. 3.7.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from types import MappingProxyType

import numpy as np

#: The study's five discrete residual forces (``discrete=True``, section 3.6.3):
#: do-nothing, left, up, right, down.
DISCRETE_FORCES = np.array([[0, 0], [-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.float64)
DISCRETE_FORCES.flags.writeable = False

#: One robot's row of a step's outputs (``(n, len(STEP_TERMS))`` per step, float64 in
#: the C engines, float32 on Warp): the four reward terms, ``collision`` and
#: ``reached_goal`` as 1.0 / 0.0, the goal distance (m), the slot distance (m), and
#: ``reward``, the terms' sum ``((arg + grg) + oc) + fd`` (0 for a robot that left).
STEP_TERMS = ("reward_arg", "reward_grg", "reward_oc", "reward_fd", "collision",
              "reached_goal", "distance_to_goal", "formation_displacement", "reward")
TERM = {name: k for k, name in enumerate(STEP_TERMS)}
(REWARD_ARG, REWARD_GRG, REWARD_OC, REWARD_FD, COLLISION, REACHED_GOAL, DISTANCE_TO_GOAL,
 FORMATION_DISPLACEMENT, REWARD) = range(len(STEP_TERMS))
#: the reward terms (their sum is ``reward``), in the order they are added
REWARD_TERMS = STEP_TERMS[:4]
#: the rows of STEP_TERMS that the info hands on as ``bool``
BOOL_TERMS = ("collision", "reached_goal")

#: A step's block ``(len(BLOCK), n, 2)`` float64 (the compiled single step; the
#: batched engines' ``beh`` holds the rows before ``keeps``): the four behaviour
#: vectors, their sum F_bb (``total``) and the slots (Balch & Arkin's schemas,
#: :mod:`.behaviors`), F_control (Algorithm 2's output), the info's own copies of
#: F_control and F_bb (a later step does not change a handed-out info), and the
#: formation flags (column 0: 1.0 where the robot keeps a slot).
BLOCK = ("move_to_goal", "maintain_formation", "avoid_obstacle", "avoid_neighbor", "total",
         "slots", "f_control", "info_f_control", "info_f_bb", "keeps")
(B_MOVE_TO_GOAL, B_MAINTAIN_FORMATION, B_AVOID_OBSTACLE, B_AVOID_NEIGHBOR, B_TOTAL, B_SLOTS,
 B_F_CONTROL, B_INFO_F_CONTROL, B_INFO_F_BB, B_KEEPS) = range(len(BLOCK))

#: One robot's observation (float32 ``(D,)``, each component clipped to
#: ``[-OBS_LIMIT, OBS_LIMIT]``), slot by slot in this order (:func:`observation_layout`
#: gives each slot's ``slice``; read a slot by its name, never by a bare index):
#:
#: - the four behaviour vectors (2 numbers each, the rows of :data:`BLOCK` before
#:   ``total``), world frame;
#: - ``sensors``: ``2 R`` numbers, sensor by sensor its (neighbour, obstacle) power;
#: - ``goal_distance`` (1 number, only with ``FormationConfig.observe_goal_distance``,
#:   the ``formation_v1`` observation): the distance from the robot's centre to the
#:   goal divided by ``arena_size``, in [0, sqrt(2)] inside the arena;
#: - ``robot_id`` (1 number, always the last): ``i / max(n - 1, 1)``.
#:
#: The engines write the sensors from :data:`O_SENSORS`, the goal distance right after
#: them and the id in the last slot.
OBSERVATION = ("move_to_goal", "maintain_formation", "avoid_obstacle", "avoid_neighbor",
               "sensors", "goal_distance", "robot_id")
#: the observation's bound: every component is clipped to ``[-OBS_LIMIT, OBS_LIMIT]``
OBS_LIMIT = 10.0
#: where the sensors begin: after the four behaviour vectors of 2
O_SENSORS = 2 * B_TOTAL
assert OBSERVATION[:B_TOTAL] == BLOCK[:B_TOTAL]


@functools.lru_cache(maxsize=64)
def observation_layout(n_rays: int, goal_distance: bool) -> Mapping[str, slice]:
    """Where each slot of :data:`OBSERVATION` lies in a robot's observation for
    ``n_rays`` sensors, with or without the goal distance (absent from the mapping
    without it): name -> ``slice``. Made once per argument pair, read-only."""
    sizes = {"sensors": 2 * n_rays, "goal_distance": 1 if goal_distance else 0, "robot_id": 1}
    out, at = {}, 0
    for name in OBSERVATION:
        size = sizes.get(name, 2)  # (a behaviour vector)
        if size:
            out[name] = slice(at, at + size)
            at += size
    return MappingProxyType(out)


def observation_size(n_rays: int, goal_distance: bool) -> int:
    """The length ``D`` of a robot's observation (:func:`observation_layout`)."""
    return observation_layout(n_rays, goal_distance)["robot_id"].stop


#: The task's constants the engines read (:func:`task_floats`): the lengths (m), the
#: reward gains of :class:`~.env.FormationConfig` and the world's bounds
#: (:func:`mjrescue.envs.base.world_bounds`).
TASK_FLOATS = ("agent_radius", "obstacle_radius", "arena_size", "goal_radius",
               "k_arg", "k_grg", "k_oc", "k_fd", "x_lo", "y_lo", "x_hi", "y_hi")
(F_AGENT_RADIUS, F_OBSTACLE_RADIUS, F_ARENA_SIZE, F_GOAL_RADIUS, F_K_ARG, F_K_GRG, F_K_OC,
 F_K_FD, F_X_LO, F_Y_LO, F_X_HI, F_Y_HI) = range(len(TASK_FLOATS))
F_BOUNDS = F_X_LO  # the four bounds from here

#: R_FD's readings (``FormationConfig.fd_reduction``) as the engines' codes
FD_MODES = {"final": 0, "mean": 1, "sum": 2}
FD_FINAL, FD_MEAN, FD_SUM = 0, 1, 2

#: ``info["episode_metrics"]`` at a robot's last step (section 3.9.1, eq. 3.7), in the
#: order of the Warp engine's metrics rows; ``iterations_to_goal`` is added on success.
METRICS = ("success", "path_ratio", "obstacle_collision_frequency",
           "avg_formation_displacement", "episode_length", "mean_reward")
(M_SUCCESS, M_PATH_RATIO, M_OBSTACLE_COLLISION_FREQUENCY, M_AVG_FORMATION_DISPLACEMENT,
 M_EPISODE_LENGTH, M_MEAN_REWARD) = range(len(METRICS))

#: The episode's arrays, one flat float64 array (``env._ep``, a row of the batched
#: engines' ``ep``): name and shape (``n`` robots, ``m`` obstacles), in order; the
#: last element is ``fd_sum`` (see :func:`episode_layout`).
EPISODE_ARRAYS = (("goal", ("2",)), ("circles", ("m", "2")), ("prev_pos", ("n", "2")),
                  ("travelled", ("n",)), ("touch_steps", ("n",)), ("fd_agent_sum", ("n",)),
                  ("returns", ("n",)))


def task_floats(config, bounds) -> list[float]:
    """The values of :data:`TASK_FLOATS` for a config and the world's ``bounds``."""
    own = {"x_lo": bounds[0], "y_lo": bounds[1], "x_hi": bounds[2], "y_hi": bounds[3]}
    return [float(own[k]) if k in own else float(getattr(config, k)) for k in TASK_FLOATS]


@functools.lru_cache(maxsize=64)
def episode_layout(n: int, m: int) -> tuple[dict[str, tuple[int, int, tuple]], int]:
    """Where each of :data:`EPISODE_ARRAYS` lies in the flat episode array, for ``n``
    robots and ``m`` obstacles: ``(name -> (start, stop, shape), size)``, ``fd_sum``
    the last element. Made once per ``(n, m)`` and shared: read it, never change it."""
    dims = {"n": n, "m": m, "2": 2}
    out, at = {}, 0
    for name, shape in EPISODE_ARRAYS:
        shape = tuple(dims[d] for d in shape)
        size = math.prod(shape)
        out[name] = (at, at + size, shape)
        at += size
    out["fd_sum"] = (at, at + 1, ())
    return out, at + 1


def step_info(row, f_bb, f_control) -> dict:
    """One robot's step info from its row of :data:`STEP_TERMS` (Python floats) and
    its ``f_bb`` and ``f_control`` (arrays the info keeps): every path's."""
    info = dict(zip(STEP_TERMS, row))
    del info["reward"]
    for k in BOOL_TERMS:
        info[k] = info[k] > 0.5
    info["f_bb"] = f_bb
    info["f_control"] = f_control
    return info


def episode_metrics(success: bool, steps: int, travelled: float, straight: float,
                    touch_steps: float, fd_agent_sum: float, ret: float) -> dict[str, float]:
    """``info["episode_metrics"]`` of one robot (the env's docstring says what each
    is): from its running sums over an episode of ``steps`` steps."""
    T = max(steps, 1)
    m = dict(zip(METRICS, (float(success), float(travelled / max(straight, 1e-9)),
                           float(touch_steps / T), float(fd_agent_sum / T), float(steps),
                           float(ret / T))))
    if success:
        m["iterations_to_goal"] = float(steps)
    return m


def metrics_from_row(row, success: bool) -> dict[str, float]:
    """``info["episode_metrics"]`` from an engine's row of :data:`METRICS` (Warp)."""
    m = dict(zip(METRICS, row))
    if success:
        m["iterations_to_goal"] = m["episode_length"]
    return m
