"""Gymnasium and PettingZoo environments of mjrescue.

Importing this package registers the Gymnasium ids and fills
:data:`PARALLEL_ENVS`, the PettingZoo modules the conformance suite iterates::

    import gymnasium as gym
    import mjrescue.envs
    env = gym.make("mjrescue/Formation-v1", n_agents=3)

    from mjrescue.envs import formation_v1
    par = formation_v1.parallel_env(n_agents=3)      # or formation_v1.env(): AEC

    import pettingzoo                                 # PettingZoo's own registry too
    aec = pettingzoo.make("aec", "mjrescue/formation-v1", n_agents=3)

The formation task has two versions (its manual's version history): v1 observes the
robot's distance to the goal, v0 (still registered, unchanged) does not.
"""

from __future__ import annotations

import importlib

import gymnasium
import pettingzoo

import mjrescue  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

from . import evacuation_grid_v0, evacuation_v0, formation_v0, formation_v1, rescue_city_v0

#: PettingZoo modules (name -> module with ``parallel_env(**config)``).
PARALLEL_ENVS: dict[str, object] = {
    "formation_v0": formation_v0,
    "formation_v1": formation_v1,
    "evacuation_grid_v0": evacuation_grid_v0,
    "evacuation_v0": evacuation_v0,
    "rescue_city_v0": rescue_city_v0,
}

#: Gymnasium ids registered by mjrescue (id -> entry point).
GYM_IDS: dict[str, str] = {
    "mjrescue/Formation-v0": "mjrescue.envs.registration:make_formation",
    "mjrescue/Formation-v1": "mjrescue.envs.registration:make_formation_v1",
    "mjrescue/EvacuationGrid-v0": "mjrescue.envs.evacuation.grid:EvacuationGridEnv",
    "mjrescue/Evacuation-v0": "mjrescue.envs.evacuation.physical:make_single",
    "mjrescue/RescueCity-v0": "mjrescue.envs.rescue.env:RescueCityEnv",
}

#: PettingZoo registry ids (``pettingzoo.make("aec" | "parallel", id)``) -> module name.
PETTINGZOO_IDS: dict[str, str] = {
    "mjrescue/formation-v0": "formation_v0",
    "mjrescue/formation-v1": "formation_v1",
    "mjrescue/evacuation-grid-v0": "evacuation_grid_v0",
    "mjrescue/evacuation-v0": "evacuation_v0",
    "mjrescue/rescue-city-v0": "rescue_city_v0",
}

#: Ids whose env is a :class:`~mjrescue.envs.single.SingleAgentEnv`: it refuses a step
#: or render before reset itself (Gymnasium's ``ResetNeeded``) and ends its episodes at
#: the step limit, and ``tests/platform/test_conformance.py`` runs Gymnasium's ``check_env`` on
#: what ``gym.make`` returns. They are registered without the ``OrderEnforcing`` and
#: ``PassiveEnvChecker`` wrappers, whose calls cost every step about a microsecond (a
#: twentieth of the formation step); ``gym.make(id, disable_env_checker=False)`` still
#: adds the checker.
SELF_CHECKED_IDS: frozenset[str] = frozenset({"mjrescue/Formation-v0", "mjrescue/Formation-v1",
                                              "mjrescue/Evacuation-v0"})

#: Optional modules that register more envs when they exist (other tasks land
#: here: each module appends to PARALLEL_ENVS / GYM_IDS on import).
_OPTIONAL: list[str] = []

for _mod in _OPTIONAL:
    importlib.import_module(_mod)

for _id, _entry in GYM_IDS.items():
    if _id not in gymnasium.registry:
        _own = _id in SELF_CHECKED_IDS
        gymnasium.register(id=_id, entry_point=_entry, order_enforce=not _own,
                           disable_env_checker=_own)

for _id, _mod in PETTINGZOO_IDS.items():
    for _kind, _fn in (("aec", "env"), ("parallel", "parallel_env")):
        if _id not in getattr(pettingzoo, f"{_kind}_registry"):
            pettingzoo.register(_kind, _id, entry_point=f"mjrescue.envs.{_mod}:{_fn}")

__all__ = ["PARALLEL_ENVS", "GYM_IDS", "PETTINGZOO_IDS", "SELF_CHECKED_IDS", "evacuation_grid_v0",
           "evacuation_v0", "formation_v0", "formation_v1", "rescue_city_v0"]
