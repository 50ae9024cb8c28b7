"""PettingZoo's AEC form of every parallel env.

Each ``<task>_v0`` module offers PettingZoo's three constructors, as PettingZoo's own
environments do: ``parallel_env(**config)``; ``raw_env(**config)``, the AEC env made
by PettingZoo's own conversion (``parallel_to_aec_wrapper``: agents act one after
another and the parallel step runs once the last live agent has acted); and
``env(**config)``, ``raw_env`` inside PettingZoo's ``OrderEnforcingWrapper`` (which
refuses ``step`` before ``reset`` and other calls out of order).

The conversion is PettingZoo's, with checks at each agent's turn
(:class:`CheckedParallelToAEC`): an action is checked against the acting agent's
space before it is stored, so a bad one (NaN, out of range, ``None`` for a live
agent) raises a ``ValueError`` naming that agent and leaves the env as it was (the
next valid ``step`` goes on); an action for a terminated or truncated agent, a call
after the episode ended and a call before ``reset()`` each say so and what to do.
"""

from __future__ import annotations

from collections.abc import Callable

from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from .base import validate_action


class CheckedParallelToAEC(parallel_to_aec_wrapper):
    """PettingZoo's ``parallel_to_aec_wrapper`` that checks each call (module docstring)."""

    def _check_started(self, call: str) -> None:
        if not hasattr(self, "_agent_selector"):
            raise RuntimeError(f"{call} before reset(): call reset() first")
        if not self.agents or self.agent_selection not in self.terminations:
            raise RuntimeError(f"{call}: the episode is over (every agent is done and was "
                               "stepped with None); call reset() to start a new one")

    def step(self, action) -> None:
        self._check_started("step()")
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            if action is not None:
                why = "terminated" if self.terminations[agent] else "truncated"
                raise ValueError(f"agent {agent!r} is {why}: its only valid action is None "
                                 f"(step(None) retires it), got {action!r}")
        elif action is None:
            raise ValueError(f"agent {agent!r} is live: None is only for a terminated or "
                             f"truncated agent; give an action of {self.action_space(agent)} "
                             "(nothing was stepped)")
        else:
            try:
                validate_action(self.action_space(agent), action, agent)
            except ValueError as err:
                raise ValueError(f"{err}; nothing was stepped: call step() again with a "
                                 f"valid action for {agent!r}") from None
        super().step(action)

    def last(self, observe: bool = True):
        self._check_started("last()")
        return super().last(observe)

    def observe(self, agent):
        if not hasattr(self, "_observations"):
            raise RuntimeError("observe() before reset(): call reset() first")
        return super().observe(agent)


class CheckedOrderEnforcing(OrderEnforcingWrapper):
    """PettingZoo's ``OrderEnforcingWrapper`` whose ``last()`` is the checked env's own
    (the wrapper's reads the env's dicts itself: a ``KeyError`` after the episode)."""

    def last(self, observe: bool = True):
        if not self._has_reset:
            return super().last(observe)  # PettingZoo's "before reset" error
        return self.env.last(observe)


def aec_constructors(parallel_env: Callable) -> tuple[Callable, Callable]:
    """``(raw_env, env)`` for a module whose ``parallel_env(**config)`` is given."""

    def raw_env(render_mode: str | None = None, **kwargs):
        """The AEC env: PettingZoo's conversion of ``parallel_env(**kwargs)``, checked
        (:class:`CheckedParallelToAEC`)."""
        return CheckedParallelToAEC(parallel_env(render_mode=render_mode, **kwargs))

    def env(render_mode: str | None = None, **kwargs):
        """``raw_env(**kwargs)`` in PettingZoo's ``OrderEnforcingWrapper``
        (:class:`CheckedOrderEnforcing`)."""
        return CheckedOrderEnforcing(raw_env(render_mode=render_mode, **kwargs))

    return raw_env, env
