"""PettingZoo module: ``from mjrescue.envs import evacuation_v0``, then
``evacuation_v0.parallel_env(**config)``, ``evacuation_v0.env(**config)`` (AEC) or ``raw_env``."""

from .aec import aec_constructors
from .evacuation.physical import EvacuationConfig, EvacuationParallelEnv, parallel_env

raw_env, env = aec_constructors(parallel_env)

__all__ = ["env", "raw_env", "EvacuationConfig", "EvacuationParallelEnv", "parallel_env"]
