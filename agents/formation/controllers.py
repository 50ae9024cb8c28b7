"""The formation study's scripted controller: the behaviour-based FC baseline.

The behaviours and Algorithm 2 are part of the env's dynamics
(:mod:`mjrescue.envs.formation.behaviors`); this module only chooses the action
that makes the env run FC alone, registered as controller ``"bb"``.
"""

from __future__ import annotations

import numpy as np

from mjrescue.envs.formation.behaviors import clip_norm
from mjrescue.envs.formation.env import DISCRETE_FORCES

from ..controllers import register_controller


@register_controller("bb")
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
