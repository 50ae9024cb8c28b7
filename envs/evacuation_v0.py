"""PettingZoo module: ``from mjrescue.envs import evacuation_v0; evacuation_v0.parallel_env()``."""

from .evacuation.physical import EvacuationConfig, EvacuationParallelEnv, parallel_env

__all__ = ["EvacuationConfig", "EvacuationParallelEnv", "parallel_env"]
