"""PettingZoo module: ``from mjrescue.envs import formation_v0``, then
``formation_v0.parallel_env(**config)``, ``formation_v0.env(**config)`` (AEC) or ``raw_env``."""

from .aec import aec_constructors
from .formation.env import FormationConfig, FormationParallelEnv, parallel_env

raw_env, env = aec_constructors(parallel_env)

__all__ = ["env", "raw_env", "FormationConfig", "FormationParallelEnv", "parallel_env"]
