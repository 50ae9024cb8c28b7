"""One MLP trunk under the policy and the value head, as Baselines' PPO2 builds them.

The formation study's PPO ran with OpenAI Baselines, whose PPO2 ``mlp`` network with
``value_network='shared'`` (its default) feeds the policy's and the value's output
layers from the same hidden layers; the study: policy and value network "only had
different output layers" (section 3.6.2). SB3's ``net_arch`` gives separate policy and
value MLPs, so the shared hidden layers go into a features extractor that both heads
use (``share_features_extractor=True``, ``net_arch=[]``: the heads are one linear layer
each). A hand-written extractor because SB3 has none that stacks hidden layers: its
``FlattenExtractor`` only flattens.

Usage: ``PPO("MlpPolicy", env, policy_kwargs=shared_trunk_kwargs([64, 64]))``.
"""

from __future__ import annotations

import gymnasium
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor


class SharedTrunk(BaseFeaturesExtractor):
    """``obs -> Linear -> act -> ... -> Linear -> act`` (``hidden`` units per layer)."""

    def __init__(self, observation_space: gymnasium.spaces.Box, hidden=(64, 64),
                 activation_fn: type[th.nn.Module] = th.nn.Tanh):
        hidden = [int(h) for h in hidden]
        if not hidden or min(hidden) < 1:
            raise ValueError(f"SharedTrunk needs at least one hidden layer of >= 1 units, "
                             f"got {hidden!r}")
        super().__init__(observation_space, features_dim=hidden[-1])
        layers: list[th.nn.Module] = [th.nn.Flatten()]
        width = int(gymnasium.spaces.flatdim(observation_space))
        for h in hidden:
            layers += [th.nn.Linear(width, h), activation_fn()]
            width = h
        self.net = th.nn.Sequential(*layers)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.net(observations)


def shared_trunk_kwargs(hidden=(64, 64), activation_fn: type[th.nn.Module] = th.nn.Tanh
                        ) -> dict:
    """``policy_kwargs`` for an SB3 actor-critic with one shared trunk (module doc)."""
    return dict(features_extractor_class=SharedTrunk,
                features_extractor_kwargs=dict(hidden=tuple(int(h) for h in hidden),
                                               activation_fn=activation_fn),
                share_features_extractor=True, net_arch=[])
