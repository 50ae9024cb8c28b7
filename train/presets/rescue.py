"""The rescue city's presets (fire-brigade study, BonabRescue 2010): SB3 PPO and DQN
over the brigades' behaviours, parameter-shared over the 5 brigades of
``rescue_city_v0`` on the study's map; the same settings train the rescue reports'
own SB3 learners (:data:`SB3_SETTINGS`)."""

from __future__ import annotations

from ..registry import Preset, register_preset

#: PPO behaviour selection (the preset and the report's own training).
RESCUE_PPO = {"n_steps": 120, "batch_size": 300, "gamma": 0.99, "learning_rate": 3e-4,
              "ent_coef": 0.01, "n_epochs": 5}

register_preset(Preset(
    name="rescue-ppo",
    description="rescue city (fire-brigade study): PPO behaviour selection, parameter-shared "
                "over the 5 brigades (rescue_city_v0), the study's map",
    env_id="pz:rescue_city_v0",
    algo="ppo",
    algo_kwargs={"ppo": dict(RESCUE_PPO)},
    timesteps=50_000,
    n_copies=1,
    tags=("rescue", "fire-brigades"),
))
#: DQN behaviour selection (the preset and the report's own training).
RESCUE_DQN = {"learning_rate": 5e-4, "buffer_size": 50_000, "learning_starts": 1000,
              "batch_size": 64, "gamma": 0.99, "train_freq": 4,
              "target_update_interval": 1000, "exploration_fraction": 0.3}
#: The report's SB3 learners: algorithm -> settings.
SB3_SETTINGS = {"ppo": RESCUE_PPO, "dqn": RESCUE_DQN}

register_preset(Preset(
    name="rescue-dqn",
    description="rescue city (fire-brigade study): DQN behaviour selection, parameter-shared "
                "over the 5 brigades (rescue_city_v0), the study's map",
    env_id="pz:rescue_city_v0",
    algo="dqn",
    algo_kwargs={"dqn": dict(RESCUE_DQN)},
    timesteps=50_000,
    n_copies=1,
    tags=("rescue", "fire-brigades"),
))

