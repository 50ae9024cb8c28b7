"""A Gymnasium single-agent view of a PettingZoo parallel env.

One robot (``agent``, default the first) is controlled through ``step(action)``;
the others act by ``teammates``, a callable ``(env, observations) -> {agent:
action}``. The default sends every teammate the action ``teammate_action``
(e.g. zero: for residual-force tasks this leaves them to the built-in
controller). For parameter sharing with one learned policy, train through
:class:`mjrescue.envs.vec.ParallelVecEnv` instead.

The episode ends when the controlled robot terminates or is truncated; the env
itself ends it at the task's step limit (no ``TimeLimit`` wrapper) and refuses a
``step`` before ``reset`` or after the episode ended, and a ``render`` before
``reset``, with :class:`ResetNeeded` (Gymnasium's ``ResetNeeded``, also a
``RuntimeError``). So its ids are registered without Gymnasium's
``OrderEnforcing`` and ``PassiveEnvChecker`` wrappers (see
:mod:`mjrescue.envs`), which would add their calls to every step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np


class ResetNeeded(gymnasium.error.ResetNeeded, RuntimeError):
    """A ``step`` or ``render`` that needs a ``reset`` first: Gymnasium's
    ``ResetNeeded`` (what its ``OrderEnforcing`` wrapper raises) and a
    ``RuntimeError`` (what the parallel envs raise)."""


class SingleAgentEnv(gymnasium.Env):
    def __init__(self, parallel_env, agent: str | None = None,
                 teammates: Callable[[Any, dict], dict] | None = None):
        self.par = parallel_env
        self.agent = agent or parallel_env.possible_agents[0]
        if self.agent not in parallel_env.possible_agents:
            raise ValueError(
                f"agent {self.agent!r} not in possible_agents {parallel_env.possible_agents}"
            )
        self.teammates = teammates
        self.observation_space = parallel_env.observation_space(self.agent)
        self.action_space = parallel_env.action_space(self.agent)
        self.metadata = dict(parallel_env.metadata)
        self.render_mode = parallel_env.render_mode
        self._obs: dict = {}  # the last observations of every robot, for ``teammates``
        self._has_reset = False
        # the parallel env's own step of one robot, where it has one (the formation
        # env's ``_step_agent``): the same outputs without the teammates' dicts. Taken
        # only for the default zero-action teammates; it returns None where it does
        # not cover a call, and the dict path (``_dict_step``) runs.
        # A window (render_mode="human") is drawn by the parallel env's step.
        self._step_agent = getattr(parallel_env, "_step_agent", None) if teammates is None \
            and parallel_env.render_mode != "human" else None

    @property
    def _step_agent(self):
        return self.__dict__.get("_one_robot_step")

    @_step_agent.setter
    def _step_agent(self, fn) -> None:
        # the parallel env's one-robot step as this env's ``step``: where the parallel
        # env makes it a function of the action alone (``_agent_stepper``, falling back
        # to the dict path itself), it is bound as the instance's ``step``, one call
        # layer fewer on every step
        d = self.__dict__
        d["_one_robot_step"] = fn
        d.pop("step", None)
        maker = getattr(self.par, "_agent_stepper", None)
        if fn is not None and maker is not None and \
                getattr(fn, "__func__", None) is getattr(type(self.par), "_step_agent", None) \
                and getattr(fn, "__self__", None) is self.par:
            d["step"] = maker(self.agent, self._dict_step)

    def __getstate__(self) -> dict:
        # the bound step is a closure over this env's objects: a copy binds its own
        state = dict(self.__dict__)
        state.pop("step", None)
        return state

    def __setstate__(self, state: dict) -> None:
        fn = state.pop("_one_robot_step", None)
        self.__dict__.update(state)
        self._step_agent = fn

    @property
    def unwrapped_parallel(self):
        return self.par

    def _teammate_actions(self) -> dict:
        others = [a for a in self.par.agents if a != self.agent]
        if not others:
            return {}
        if self.teammates is not None:
            acts = self.teammates(self.par, self._obs)
            return {a: acts[a] for a in others}
        sp = self.par.action_space(others[0])
        zero = 0 if isinstance(sp, gymnasium.spaces.Discrete) else np.zeros(sp.shape, sp.dtype)
        return {a: zero for a in others}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._has_reset = True
        obs, infos = self.par.reset(seed=seed, options=options)
        self._obs = obs
        return obs[self.agent], infos[self.agent]

    def step(self, action):
        fn = self._step_agent
        if fn is not None:
            out = fn(self.agent, action)
            if out is not None:
                return out
        return self._dict_step(action)

    def _dict_step(self, action):
        """The step through the parallel env's dicts (teammates' actions included)."""
        if self.agent not in self.par.agents:  # (the fast step covers live episodes only)
            raise ResetNeeded(f"step() with no live episode of robot {self.agent!r} (before "
                              "reset(), or after the episode ended): call reset() first")
        acts = self._teammate_actions()
        acts[self.agent] = action
        obs, rew, term, trunc, infos = self.par.step(acts)
        self._obs = obs
        return (obs[self.agent], float(rew[self.agent]), bool(term[self.agent]),
                bool(trunc[self.agent]), infos[self.agent])

    def render(self):
        if not self._has_reset:
            raise ResetNeeded("render() before reset(): call reset() first")
        return self.par.render()

    def close(self):
        self.par.close()
