"""PettingZoo module: ``from mjrescue.envs import evacuation_grid_v0``, then
``evacuation_grid_v0.parallel_env(**config)``, ``evacuation_grid_v0.env(**config)`` (AEC) or ``raw_env``."""

from .aec import aec_constructors
from .evacuation.grid import EvacuationGridConfig, EvacuationGridParallelEnv, parallel_env

raw_env, env = aec_constructors(parallel_env)

__all__ = ["env", "raw_env", "EvacuationGridConfig", "EvacuationGridParallelEnv", "parallel_env"]
