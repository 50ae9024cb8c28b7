"""Gymnasium and PettingZoo environments of mjrescue.

Importing this package registers the Gymnasium ids and fills
:data:`PARALLEL_ENVS`, the PettingZoo modules the conformance suite iterates. The
registrations name their entry points as strings and the task modules are imported on
first use (``PARALLEL_ENVS[name]``, ``mjrescue.envs.formation_v0``, ``gym.make``), so
the import itself costs Gymnasium and PettingZoo only (``mjrescue list`` reads the
names without MuJoCo)::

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
from collections.abc import Iterator, Mapping

import gymnasium
import pettingzoo

import mjrescue  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

#: The PettingZoo modules of this package, in registration order.
_TASK_MODULES = ("formation_v0", "formation_v1", "evacuation_grid_v0", "evacuation_v0", "rescue_city_v0")


class _TaskModules(Mapping):
    """name -> the imported ``mjrescue.envs.<name>`` module, imported on first access
    (a dict of modules would import MuJoCo, SciPy and numba with this package)."""

    def __init__(self, names):
        self._names = tuple(names)

    def __getitem__(self, name: str):
        if name not in self._names:
            raise KeyError(name)
        return importlib.import_module(f"{__name__}.{name}")

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __repr__(self) -> str:
        return f"PARALLEL_ENVS({', '.join(self._names)})"


#: PettingZoo modules (name -> module with ``parallel_env(**config)``).
PARALLEL_ENVS: Mapping[str, object] = _TaskModules(_TASK_MODULES)


def __getattr__(name: str):
    """``mjrescue.envs.formation_v0`` and the other task modules, imported on first use
    (PEP 562)."""
    if name in _TASK_MODULES:
        return PARALLEL_ENVS[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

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
#: here: each module registers its own Gymnasium and PettingZoo ids on import).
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
