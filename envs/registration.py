"""Gymnasium entry points (single-agent views of the parallel envs)."""

from __future__ import annotations

from .formation.env import make_version
from .single import SingleAgentEnv


def make_formation(render_mode=None, agent=None, teammates=None, **kwargs):
    """``mjrescue/Formation-v0``: one formation robot's view; the others act by
    ``teammates`` (default: zero residual action). No goal distance in the observation."""
    return SingleAgentEnv(make_version(0, render_mode=render_mode, **kwargs),
                          agent=agent, teammates=teammates)


def make_formation_v1(render_mode=None, agent=None, teammates=None, **kwargs):
    """``mjrescue/Formation-v1``: ``mjrescue/Formation-v0`` with the robot's distance to
    the goal in its observation (the formation manual's version history)."""
    return SingleAgentEnv(make_version(1, render_mode=render_mode, **kwargs),
                          agent=agent, teammates=teammates)
