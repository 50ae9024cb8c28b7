"""PettingZoo module: ``from mjrescue.envs import rescue_city_v0; rescue_city_v0.parallel_env()``."""

from .rescue.env import RescueCityParallelEnv, parallel_env
from .rescue.sim import RescueConfig

__all__ = ["RescueConfig", "RescueCityParallelEnv", "parallel_env"]
