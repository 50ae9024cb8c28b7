"""PettingZoo's AEC form of every parallel env.

Each ``<task>_v0`` module offers PettingZoo's three constructors, as PettingZoo's own
environments do: ``parallel_env(**config)``; ``raw_env(**config)``, the AEC env made
by PettingZoo's own conversion (``parallel_to_aec_wrapper``: agents act one after
another and the parallel step runs once the last live agent has acted); and
``env(**config)``, ``raw_env`` inside PettingZoo's ``OrderEnforcingWrapper`` (which
refuses ``step`` before ``reset`` and other calls out of order).
"""

from __future__ import annotations

from collections.abc import Callable

from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper


def aec_constructors(parallel_env: Callable) -> tuple[Callable, Callable]:
    """``(raw_env, env)`` for a module whose ``parallel_env(**config)`` is given."""

    def raw_env(render_mode: str | None = None, **kwargs):
        """The AEC env: PettingZoo's conversion of ``parallel_env(**kwargs)``."""
        return parallel_to_aec_wrapper(parallel_env(render_mode=render_mode, **kwargs))

    def env(render_mode: str | None = None, **kwargs):
        """``raw_env(**kwargs)`` in PettingZoo's ``OrderEnforcingWrapper``."""
        return OrderEnforcingWrapper(raw_env(render_mode=render_mode, **kwargs))

    return raw_env, env
