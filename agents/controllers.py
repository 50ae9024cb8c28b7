"""Scripted controllers as data: baselines for ``mjrescue evaluate --controller NAME``.

A controller factory takes a PettingZoo parallel env and returns a policy
``act(obs: dict[agent, obs]) -> dict[agent, action]`` for the env's active
agents. Tasks register theirs with the tasks they drive (e.g. ``bb``, the
behavior-based formation controller, for ``formation_v0``); ``random`` and ``zero``
work for every env. :func:`get_controller` refuses a controller on a task it does not
drive, naming those that do.

Episode metrics convention: an env reports a task's per-agent episode metrics
in ``info["episode_metrics"]`` (a flat dict of numbers) at that agent's last
step; evaluators and :class:`mjrescue.envs.vec.ParallelVecEnv` average them.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np

Policy = Callable[[dict], dict]
ControllerFactory = Callable[[Any], Policy]

CONTROLLERS: dict[str, ControllerFactory] = {}
#: name -> the PettingZoo task modules (``formation_v0``, ...) the controller drives;
#: None: every task.
CONTROLLER_TASKS: dict[str, tuple[str, ...] | None] = {}

#: The task modules that register controllers (imported by :func:`load_all`).
CONTROLLER_MODULES: tuple[str, ...] = ("mjrescue.agents.formation.controllers",
                                       "mjrescue.agents.evacuation.controllers",
                                       "mjrescue.agents.rescue.controllers")


def register_controller(name: str, tasks: tuple[str, ...] | None = None):
    """Decorator: ``@register_controller("bb", tasks=("formation_v0",))`` on a factory;
    ``tasks`` are the task modules it drives (None: every task). Write both as literals:
    ``mjrescue list`` reads them off the source without importing the module."""

    def deco(factory: ControllerFactory) -> ControllerFactory:
        if name in CONTROLLERS:
            raise ValueError(f"controller {name!r} registered twice")
        CONTROLLERS[name] = factory
        CONTROLLER_TASKS[name] = None if tasks is None else tuple(tasks)
        return factory

    return deco


def load_all() -> dict[str, ControllerFactory]:
    """Import every module of :data:`CONTROLLER_MODULES`; returns :data:`CONTROLLERS`."""
    for mod in CONTROLLER_MODULES:
        importlib.import_module(mod)
    return CONTROLLERS


def controllers_for(task: str) -> list[str]:
    """The registered controllers that drive ``task`` (a task module name), sorted."""
    load_all()
    return sorted(n for n, ts in CONTROLLER_TASKS.items() if ts is None or task in ts)


def misfit(name: str, task: str) -> str | None:
    """Why controller ``name`` cannot drive ``task`` (None when it can): the tasks it
    drives and the controllers that fit ``task``."""
    load_all()
    tasks = CONTROLLER_TASKS.get(name)
    if tasks is None or task in tasks:
        return None
    return (f"controller {name!r} drives {', '.join(tasks)}, not {task}; controllers for "
            f"{task}: {', '.join(controllers_for(task))}")


def get_controller(name: str, env) -> Policy:
    if name not in CONTROLLERS:
        load_all()
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid: {', '.join(sorted(CONTROLLERS))}")
    task = getattr(env, "metadata", {}).get("name")
    why = misfit(name, task) if isinstance(task, str) else None
    if why is not None:
        raise ValueError(why)
    return CONTROLLERS[name](env)


@register_controller("random")
def random_controller(env) -> Policy:
    """Uniform random actions from each agent's action space, seeded by the env."""
    rng = np.random.default_rng(int(env.np_random.integers(2**31)) if hasattr(env, "np_random")
                                else 0)

    def act(obs: dict) -> dict:
        out = {}
        for a in env.agents:
            sp = env.action_space(a)
            if isinstance(sp, gymnasium.spaces.Discrete):
                out[a] = int(rng.integers(sp.start, sp.start + sp.n))
            else:
                out[a] = rng.uniform(sp.low, sp.high).astype(sp.dtype)
        return out

    return act


@register_controller("zero")
def zero_controller(env) -> Policy:
    """The zero action (no residual force; the no-op move for discrete spaces)."""

    def act(obs: dict) -> dict:
        out = {}
        for a in env.agents:
            sp = env.action_space(a)
            out[a] = 0 if isinstance(sp, gymnasium.spaces.Discrete) else np.zeros(sp.shape,
                                                                                sp.dtype)
        return out

    return act
