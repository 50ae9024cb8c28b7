"""PettingZoo module: ``from mjrescue.envs import formation_v1``, then
``formation_v1.parallel_env(**config)``, ``formation_v1.env(**config)`` (AEC) or ``raw_env``:
the formation task with the robot's distance to the goal in its observation (the
manual's version history)."""

from .aec import aec_constructors
from .formation.env import FormationConfig, FormationParallelEnv
from .formation.env import parallel_env_v1 as parallel_env

raw_env, env = aec_constructors(parallel_env)

__all__ = ["env", "raw_env", "FormationConfig", "FormationParallelEnv", "parallel_env"]
