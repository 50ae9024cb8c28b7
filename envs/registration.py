"""Gymnasium entry points (single-agent views of the parallel envs)."""

from __future__ import annotations

from .formation.env import FormationParallelEnv
from .single import SingleAgentEnv


def make_formation(render_mode=None, agent=None, teammates=None, **kwargs):
    """``mjrescue/Formation-v0``: one formation robot's view; the others act by
    ``teammates`` (default: zero residual action)."""
    return SingleAgentEnv(FormationParallelEnv(render_mode=render_mode, **kwargs),
                          agent=agent, teammates=teammates)
