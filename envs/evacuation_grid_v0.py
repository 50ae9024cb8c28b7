"""PettingZoo module: ``from mjrescue.envs import evacuation_grid_v0; evacuation_grid_v0.parallel_env()``."""

from .evacuation.grid import EvacuationGridConfig, EvacuationGridParallelEnv, parallel_env

__all__ = ["EvacuationGridConfig", "EvacuationGridParallelEnv", "parallel_env"]
