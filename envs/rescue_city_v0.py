"""PettingZoo module: ``from mjrescue.envs import rescue_city_v0``, then
``rescue_city_v0.parallel_env(**config)``, ``rescue_city_v0.env(**config)`` (AEC) or ``raw_env``."""

from .aec import aec_constructors
from .rescue.env import RescueCityParallelEnv, parallel_env
from .rescue.sim import RescueConfig

raw_env, env = aec_constructors(parallel_env)

__all__ = ["env", "raw_env", "RescueConfig", "RescueCityParallelEnv", "parallel_env"]
