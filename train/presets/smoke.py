"""Small presets of the platform itself: fast smoke runs of the trainer, the
evaluator and the sweeps on the formation scene (not a study's experiment).
In 100-step episodes the robots do not reach the goal, so the (goal) rewards
stay zero: these runs check the machinery, not learning."""

from __future__ import annotations

from ..registry import Preset, register_preset

_PPO_SMALL = {"n_steps": 128, "batch_size": 96, "n_epochs": 2, "learning_rate": 3e-4,
              "policy_kwargs": {"net_arch": [32, 32]}}
_DQN_SMALL = {"buffer_size": 5_000, "learning_starts": 300, "train_freq": 4,
              "target_update_interval": 500, "exploration_fraction": 0.3,
              "policy_kwargs": {"net_arch": [32, 32]}}

register_preset(Preset(
    name="formation-smoke",
    description="platform smoke run: 3 robots, 100-step episodes, tiny PPO (seconds)",
    env_id="pz:formation_v0",
    env_kwargs={"n_agents": 3, "max_steps": 100},
    algo="ppo",
    algo_kwargs={"ppo": _PPO_SMALL, "a2c": {"n_steps": 16}},
    timesteps=3_000,
    n_copies=1,
    tags=("smoke",),
))

register_preset(Preset(
    name="formation-smoke-discrete",
    description="platform smoke run with the Discrete(5) actions, for DQN / DDQN",
    env_id="pz:formation_v0",
    env_kwargs={"n_agents": 3, "max_steps": 100, "discrete": True},
    algo="dqn",
    algo_kwargs={"dqn": _DQN_SMALL, "ddqn": _DQN_SMALL, "ppo": _PPO_SMALL},
    timesteps=3_000,
    n_copies=1,
    tags=("smoke",),
))

register_preset(Preset(
    name="formation-smoke-gym",
    description="platform smoke run through the Gymnasium id mjrescue/Formation-v0",
    env_id="mjrescue/Formation-v0",
    env_kwargs={"n_agents": 3, "max_steps": 100},
    algo="ppo",
    algo_kwargs={"ppo": _PPO_SMALL},
    timesteps=3_000,
    n_copies=2,
    tags=("smoke",),
))
