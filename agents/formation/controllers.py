"""The formation study's scripted controllers: the behaviour-based FC baseline and
scripted residuals (reference rows for what the residual task allows).

The behaviours and Algorithm 2 are part of the env's dynamics
(:mod:`mjrescue.envs.formation.behaviors`); this module only chooses the action
that makes the env run FC alone (controller ``"bb"``) or adds a scripted residual.
"""

from __future__ import annotations

import numpy as np

from mjrescue.envs.formation.behaviors import clip_norm
from mjrescue.envs.formation.env import DISCRETE_FORCES

from ..controllers import register_controller


@register_controller("bb", tasks=("formation_v0", "formation_v1"))
def bb_controller(env):
    """The behavior-based formation controller alone (the study's FC baseline).

    In the residual formation env (``residual=True``, the default) the env already
    applies ``F_bb``, so the controller sends a zero residual (``0`` = do-nothing in
    the discrete action set); with ``residual=False`` it sends ``F_bb`` itself (for
    discrete actions, the move closest to it).
    """
    def act(obs: dict) -> dict:
        cfg = env.config
        out = {}
        for a in env.agents:
            i = env.agent_id[a]
            if cfg.residual:
                out[a] = 0 if cfg.discrete else np.zeros(2, np.float32)
                continue
            f = clip_norm(env.behaviors["total"][i])
            if cfg.discrete:
                out[a] = int(np.argmax(DISCRETE_FORCES @ f)) if np.linalg.norm(f) > 0.5 else 0
            else:
                out[a] = f.astype(np.float32)
        return out

    return act


# ------------------------------------------------------------ scripted residuals
# Reference rows for what the residual task allows: each sends a residual force F_rl
# on top of the env's own F_bb (Algorithm 2 combines and clips them), computed from the
# env's state, not learned. They bound from below what a learner of the same residual
# can reach.

def _residual_env(env, name: str):
    if not env.config.residual:
        raise ValueError(f"controller {name!r} sends a residual force: it needs the residual "
                         "env (residual=True, the default)")


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else np.zeros_like(v)


@register_controller("goal-quarter", tasks=("formation_v0", "formation_v1"))
def goal_quarter_controller(env):
    """F_rl = 0.25 x the unit vector from the robot to the goal (continuous actions)."""
    _residual_env(env, "goal-quarter")

    def act(obs: dict) -> dict:
        pos = env.positions()
        return {a: (0.25 * _unit(env.goal - pos[env.agent_id[a]])).astype(np.float32)
                for a in env.agents}

    return act


def _bb_direction(env, i: int) -> np.ndarray:
    return _unit(np.asarray(env.behaviors["total"][i], float))


@register_controller("bb-full", tasks=("formation_v0", "formation_v1"))
def bb_full_controller(env):
    """F_rl = unit(F_bb): FC's own direction at full force (continuous actions); for
    discrete actions, the move that pushes most along F_bb (do-nothing when F_bb is
    zero)."""
    _residual_env(env, "bb-full")

    def act(obs: dict) -> dict:
        out = {}
        for a in env.agents:
            d = _bb_direction(env, env.agent_id[a])
            if env.config.discrete:
                out[a] = int(np.argmax(DISCRETE_FORCES @ d)) if d.any() else 0
            else:
                out[a] = d.astype(np.float32)
        return out

    return act


@register_controller("bb-full-cautious", tasks=("formation_v0", "formation_v1"))
def bb_full_cautious_controller(env):
    """As ``bb-full``, but no residual (do-nothing) while the robot's avoid-obstacle
    behaviour is active (an obstacle within its sphere of influence)."""
    _residual_env(env, "bb-full-cautious")
    full = bb_full_controller(env)

    def act(obs: dict) -> dict:
        out = full(obs)
        near = np.linalg.norm(np.asarray(env.behaviors["avoid_obstacle"]), axis=1) > 0
        for a in out:
            if near[env.agent_id[a]]:
                out[a] = 0 if env.config.discrete else np.zeros(2, np.float32)
        return out

    return act
