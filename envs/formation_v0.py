"""PettingZoo module: ``from mjrescue.envs import formation_v0; formation_v0.parallel_env()``."""

from .formation.env import FormationConfig, FormationParallelEnv, parallel_env

__all__ = ["FormationConfig", "FormationParallelEnv", "parallel_env"]
