"""Engines of the formation task: compiled, batched and Warp steps over the reference.

The task is written once, readable, in :mod:`mjrescue.envs.formation.env` (the numpy
hooks: Algorithm 2 in ``_controls``, sensing and behaviours in ``_sense``, rewards and
metrics in ``_evaluate``), :mod:`~mjrescue.envs.formation.behaviors` and
:mod:`~mjrescue.envs.formation.task` (the named layouts every path writes). The
engines here compute the same numbers faster:

``kernels``       numba kernels of one env's step (Algorithm 2, sensing, behaviours,
                  rewards, running sums, observations), shared by the two below
``single``        the compiled single step (:class:`~.single.CompiledStep`, a base of
                  the env): two compiled calls around one ``mj_step``
``batch``         the compiled step of many copies (``BatchedVecEnv``'s C backend)
``warp_kernels``  the same step as Warp kernels (float32, on a Warp device)
``warp_batch``    the Warp copies' device state (``BatchedVecEnv(backend="warp")``)

:func:`choose` is the one place that decides which engine covers an env: the
hooks a subclass overrides, the config and the sensor. Every engine keeps the
fault contract of :mod:`mjrescue.envs.base` (``FAULT_*``), and
``tests/formation/test_formation_engines.py`` replays the same recorded cases, faults included,
on every engine (the one place a new engine registers).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium
import mujoco
import numpy as np

from ..task import observation_size

#: hooks the compiled controls stand in for (Algorithm 2 and the action checks)
CONTROL_HOOKS = ("_controls", "_before_physics", "validate_actions")
#: hooks the compiled task step after the physics stands in for
POST_HOOKS = ("_sense", "_evaluate", "_observe", "_episode_metrics", "_remove", "_max_steps",
              "_finish_step", "_step_outputs")
#: hooks the fused single step (controls, physics and task in one ``step``) stands in for
STEP_HOOKS = ("step", "_apply_actions", "_set_controls", "_physics_error", "_views")
#: class attributes a subclass may set and still take the batched engines
PHYSICS_ATTRS = {"timestep", "frame_skip", "integrator"}


@dataclass(frozen=True)
class Choice:
    """Which engines cover an env (:func:`choose`); where one does not, the reference
    (the numpy hooks) runs that part of the step."""

    controls: bool
    """the compiled Algorithm 2 (``_apply_actions``, the fused step)"""
    post: bool
    """the compiled task step after the physics (``_finish_step``, a reset's sensing)"""
    fused: bool
    """the whole single step compiled around one ``mj_step`` (``step``, the one-robot
    step of the Gymnasium view)"""
    batch: bool
    """the batched engines: C (``BatchedVecEnv``) and Warp"""


def covers(reference: str, assignment: str) -> bool:
    """Whether the compiled behaviours cover the formation reference and slot
    assignment (the study's unit-center reference with fixed slots)."""
    return reference == "unit-center" and assignment == "fixed"


def _own(cls: type, base: type, hooks) -> bool:
    return all(getattr(cls, h) is getattr(base, h) for h in hooks)


def choose(env, reference: type) -> Choice:
    """The engines that cover ``env``, an instance of ``reference``
    (:class:`~mjrescue.envs.formation.env.FormationParallelEnv`) or of a subclass:

    - controls: no hook of :data:`CONTROL_HOOKS` overridden, the standard action space
      (``Box(-1, 1, (2,))`` or ``Discrete(5)`` from 0);
    - post: the compiled behaviours cover the config (:func:`covers`), the
      observation is the reference's (:func:`~..task.observation_size` floats for the
      sensors and the config's ``observe_goal_distance``), no hook of
      :data:`POST_HOOKS` overridden and the sensor is the compiled ray sensor
      (:class:`~mjrescue.envs.sensing.RaySensor` with ``backend="numba"``);
    - fused: controls, post and no hook of :data:`STEP_HOOKS` overridden;
    - batch: controls and post (the sensor: one whose backend is numba, as the
      batched env's wrappers of it), a subclass that sets nothing but
      :data:`PHYSICS_ATTRS`, and robots whose poses the batch computes with MuJoCo's
      arithmetic (:func:`planar_robots`).

    Called when an env's compiled step is first made and again when its sensor is
    another object (the single step), and by the batched env's constructors."""
    from ...sensing import RaySensor

    cls, c = type(env), env.config
    space = env._act_spaces[env.possible_agents[0]]
    if c.discrete:
        space_ok = isinstance(space, gymnasium.spaces.Discrete) and space.n == 5 and \
            space.start == 0
    else:
        space_ok = isinstance(space, gymnasium.spaces.Box) and space.shape == (2,)
    controls = _own(cls, reference, CONTROL_HOOKS) and space_ok
    obs_shape = env._obs_spaces[env.possible_agents[0]].shape
    size = observation_size(env.agent_spec.n_rays, c.observe_goal_distance)
    task = (covers(c.reference, c.assignment) and _own(cls, reference, POST_HOOKS)
            and obs_shape == (size,))
    s = env.sensor
    post = task and type(s) is RaySensor and s.backend == "numba"
    fused = controls and post and _own(cls, reference, STEP_HOOKS)
    physics_only = True
    for k in cls.__mro__:  # subclasses may change the physics split, nothing else
        if k is reference:
            break
        if {a for a in vars(k) if not a.startswith("__")} - PHYSICS_ATTRS:
            physics_only = False
    batch = (controls and task and physics_only and getattr(s, "backend", None) == "numba"
             and planar_robots(env))
    return Choice(controls=controls, post=post, fused=fused, batch=batch)


def planar_robots(env) -> bool:
    """Whether the robots are what the batched engines compute the poses of with
    MuJoCo's arithmetic: bodies on the world body at identity orientation, moved by
    one slide joint along x and one along y, the sphere geom at identity orientation."""
    m, idx = env.model, env.index
    slide = int(mujoco.mjtJoint.mjJNT_SLIDE)
    for i, b in enumerate(idx.agent_body):
        if m.body_parentid[b] != 0 or not np.array_equal(m.body_quat[b], [1, 0, 0, 0]):
            return False
        if m.body_jntnum[b] != 2 or not np.array_equal(m.geom_quat[idx.agent_geom[i]],
                                                       [1, 0, 0, 0]):
            return False
        j0 = m.body_jntadr[b]
        for j, axis in ((j0, [1, 0, 0]), (j0 + 1, [0, 1, 0])):
            if m.jnt_type[j] != slide or not np.array_equal(m.jnt_axis[j], axis):
                return False
            if m.jnt_qposadr[j] != idx.agent_qpos[i][j - j0]:
                return False
    return True
