"""The rescue city's scripted controller: every fire brigade on one fixed behaviour.

``nearest`` sends each brigade to the nearest burning building (the seed study's best
fixed behaviour, and the baseline its learners are held to); the env's action is the
behaviour's index in :data:`mjrescue.envs.rescue.behaviors.BEHAVIORS`.
"""

from __future__ import annotations

from mjrescue.envs.rescue.behaviors import BEHAVIORS

from ..controllers import register_controller


@register_controller("nearest", tasks=("rescue_city_v0",))
def nearest_controller(env):
    """Every brigade picks the behaviour ``nearest`` at each decision."""
    b = BEHAVIORS.index("nearest")

    def act(obs: dict) -> dict:
        return {a: b for a in env.agents}

    return act
