"""The physical tasks as dm_control suite environments (``dm_env.Environment``).

As ``dm_control.suite`` does, :func:`load` takes a domain and a task name and returns
an environment with ``physics`` (a :class:`dm_control.mujoco.Physics` with named
access, over the very ``MjModel``/``MjData`` the task steps), ``reset()`` /
``step(action)`` returning ``dm_env.TimeStep`` s, and specs::

    from mjrescue.envs import dm_suite
    env = dm_suite.load("formation_v1", "random_obstacles", n_agents=3)
    ts = env.reset()
    ts = env.step(np.zeros(env.action_spec().shape))
    env.physics.named.data.qpos["agent_0/slide_x"]

    from dm_control import viewer                # on a desktop
    viewer.launch(lambda: dm_suite.load("evacuation", "complex"))

=============  ===================================================================
domains        ``formation`` (:mod:`mjrescue.envs.formation.env`, its v0:
               ``formation_v0``), ``formation_v1`` (the same tasks with the robot's
               distance to the goal in the observation: ``formation_v1``),
               ``evacuation`` (:mod:`mjrescue.envs.evacuation.physical`);
               :data:`ALL_TASKS` lists every ``(domain, task)``; the first task of a
               domain is its default
observation   a dict: ``observations`` ``(n_agents, obs_dim)`` float32, every robot's
               PettingZoo observation (zeros once a robot has left), and ``active``
               ``(n_agents,)`` float (1 while the robot is in the episode)
action        ``(n_agents, 2)`` in [-1, 1] (a robot that left ignores its row); with
               the formation's ``discrete=True``: ``(n_agents,)`` integers
reward        ``(n_agents,)``: each robot's reward of the step (0 once it has left)
discount      1.0, and 0.0 on the last step when every robot terminated (a truncated
               episode ends with discount 1.0, as dm_env's ``truncation``)
=============  ===================================================================

A task is a config of its PettingZoo env; ``**config`` overrides its fields. ``seed``
seeds the first episode (later ones continue the env's generator). Element names
are the scene builder's: the robot model is attached once per robot under the
prefix ``agent_i/`` (``agent_0/slide_x``, ``agent_0/motor_x``, ``agent_0/range_3``),
which is the scoping dm_control's own ``mjcf`` attachment uses, so named access reads
the same names a dm_control user composing the scene would get.

Hand-written rather than ``dm_control.rl.control.Environment``: that class steps a
``Task`` over ``Physics`` itself, while here the task's own step (Algorithm 2,
sensing, rewards, episode ends) runs in the PettingZoo env and MuJoCo's data is
shared with ``physics``; this adapter only maps the step to ``dm_env`` types.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import dm_env
import numpy as np
from dm_control.mujoco import Physics
from dm_control.mujoco.wrapper import MjData
from dm_env import specs
from gymnasium import spaces
from mjrescue.models.evacuation.layouts import LAYOUTS

from .base import validate_action
from .evacuation.physical import EvacuationParallelEnv
from .formation.env import make_version

#: the formation tasks: name -> config fields
_FORMATION = {"fixed": {}, "random_start_goal": {"random_start_goal": True},
              "random_obstacles": {"random_obstacles": True, "random_start_goal": True}}

#: domain -> task -> (env constructor, config fields). The first task is the default.
_TASKS: dict[str, dict[str, tuple[Callable, dict[str, Any]]]] = {
    "formation": {t: (functools.partial(make_version, 0), kw) for t, kw in _FORMATION.items()},
    "formation_v1": {t: (functools.partial(make_version, 1), kw)
                     for t, kw in _FORMATION.items()},
    "evacuation": {name: (EvacuationParallelEnv, {"layout": name}) for name in LAYOUTS},
}

#: Every ``(domain, task)`` :func:`load` accepts.
ALL_TASKS: tuple[tuple[str, str], ...] = tuple((d, t) for d, ts in _TASKS.items() for t in ts)


def load(domain: str = "formation", task: str | None = None, *, seed: int | None = None,
         **config) -> "TaskEnvironment":
    """The ``dm_env`` environment of ``domain``'s ``task`` (its default when None)."""
    if not isinstance(domain, str):
        raise TypeError(f"domain must be a domain name (a string), got {domain!r} "
                        f"({type(domain).__name__}); valid domains: {', '.join(_TASKS)}")
    if domain not in _TASKS:
        raise ValueError(f"unknown domain {domain!r}; valid domains: {', '.join(_TASKS)}")
    tasks = _TASKS[domain]
    task = next(iter(tasks)) if task is None else task
    if not isinstance(task, str):
        raise TypeError(f"task must be a task name of domain {domain!r} (a string), got "
                        f"{task!r} ({type(task).__name__}); valid tasks: {', '.join(tasks)}")
    if task not in tasks:
        raise ValueError(f"unknown task {task!r} of domain {domain!r}; valid tasks: "
                         f"{', '.join(tasks)}")
    make, kwargs = tasks[task]
    return TaskEnvironment(make(**{**kwargs, **config}), seed=seed)


class TaskEnvironment(dm_env.Environment):
    """A physical PettingZoo env as one ``dm_env.Environment`` (see the module docstring)."""

    def __init__(self, parallel_env, seed: int | None = None):
        self.par = parallel_env
        self._seed = seed
        self._reset_next = True
        self._physics: Physics | None = None
        self.agents = list(parallel_env.possible_agents)
        obs_space = parallel_env.observation_space(self.agents[0])
        act_space = parallel_env.action_space(self.agents[0])
        n = len(self.agents)
        self._obs_spec = {
            "observations": specs.BoundedArray(
                (n, *obs_space.shape), np.float32, np.broadcast_to(obs_space.low, (n, *obs_space.shape)),
                np.broadcast_to(obs_space.high, (n, *obs_space.shape)), name="observations"),
            "active": specs.BoundedArray((n,), np.float64, 0.0, 1.0, name="active"),
        }
        if isinstance(act_space, spaces.Discrete):
            self._act_spec = specs.BoundedArray((n,), np.int64, 0, act_space.n - 1,
                                                name="action")
        else:
            self._act_spec = specs.BoundedArray((n, *act_space.shape), np.float64,
                                                act_space.low.min(), act_space.high.max(),
                                                name="action")

    # ---------------------------------------------------------------- physics
    @property
    def physics(self) -> Physics:
        """dm_control's ``Physics`` over the task's own MuJoCo data (named access)."""
        if self._physics is None or self._physics.data.ptr is not self.par.data:
            self._physics = Physics(MjData(self.par.data))
        return self._physics

    # ------------------------------------------------------------------- API
    def reset(self) -> dm_env.TimeStep:
        obs, _ = self.par.reset(seed=self._seed)
        self._seed = None
        self._reset_next = False
        return dm_env.restart(self._observation(obs))

    def step(self, action) -> dm_env.TimeStep:
        if self._reset_next:
            return self.reset()
        action = np.asarray(action)
        if action.shape != self._act_spec.shape:
            raise ValueError(f"action of shape {action.shape}; this task wants "
                             f"{self._act_spec.shape} (one row per robot)")
        # each live robot's row, typed and range-checked as the Gymnasium and PettingZoo
        # envs check it (validate_action): a discrete action an integer in range, a
        # continuous one finite and clipped to the bounds in float64, before float32
        discrete = self._act_spec.dtype == np.int64
        acts = {}
        for i, a in enumerate(self.agents):
            if a not in self.par.agents:
                continue
            try:
                v = validate_action(self.par.action_space(a), action[i], a)
            except ValueError as err:
                raise ValueError(f"action row {i}: {err} (action_spec: {self._act_spec.dtype} "
                                 f"in [{self._act_spec.minimum.min()}, "
                                 f"{self._act_spec.maximum.max()}])") from None
            acts[a] = int(v) if discrete else v.astype(np.float32)
        obs, rew, term, trunc, _ = self.par.step(acts)
        reward = np.array([float(rew.get(a, 0.0)) for a in self.agents])
        o = self._observation(obs)
        if self.par.agents:
            return dm_env.transition(reward, o)
        self._reset_next = True
        if any(trunc.values()):
            return dm_env.truncation(reward, o)
        return dm_env.termination(reward, o)

    def _observation(self, obs: dict) -> dict[str, np.ndarray]:
        spec = self._obs_spec["observations"]
        out = np.zeros(spec.shape, np.float32)
        active = np.zeros(len(self.agents))
        for i, a in enumerate(self.agents):
            if a in obs and a in self.par.agents:
                out[i] = obs[a]
                active[i] = 1.0
        return {"observations": out, "active": active}

    def observation_spec(self):
        return self._obs_spec

    def action_spec(self):
        return self._act_spec

    def reward_spec(self):
        return specs.Array((len(self.agents),), np.float64, name="reward")

    def discount_spec(self):
        return specs.BoundedArray((), np.float64, 0.0, 1.0, name="discount")

    def close(self) -> None:
        if self._physics is not None:
            self._physics.free()
            self._physics = None
        self.par.close()
