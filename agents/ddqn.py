"""Double DQN (van Hasselt et al., 2016) as a Stable-Baselines3 ``DQN`` subclass.

SB3's ``DQN`` bootstraps from ``max_a Q_target(s', a)``. Double DQN selects the
next action with the online network and evaluates it with the target network:

    y = r + (1 - done) * discount * Q_target(s', argmax_a Q_online(s', a))

``discount`` is ``replay_data.discounts`` when the buffer provides it (SB3's
n-step replay: ``gamma ** n`` per sample, shorter on early termination), else
``gamma``. Exploration draws one epsilon coin per observation row, as Baselines'
``deepq`` acts ("an action to be performed for every element of the batch",
``baselines/deepq/build_graph.py:build_act``: ``chose_random = random_uniform(
[batch_size]) < eps``); SB3's ``DQN.predict`` draws one coin for the whole batch, so
with parameter sharing every robot of every copy would explore at once. Everything
else (Huber loss, gradient clipping, target updates, exploration schedule) is SB3's.

The study's DDQN (OpenAI Baselines ``deepq`` defaults): one hidden layer of 64
tanh units, lr 5e-4, gamma 0.99, replay 50 000, batch 32; :data:`STUDY_KWARGS`.
Experiments 10-11 drop the hidden layer (``net_arch=[]``: a linear Q-function).
"""

from __future__ import annotations

import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3 import DQN

#: The study's hyper-parameters (section 3.6.1) plus Baselines' deepq defaults.
STUDY_KWARGS = dict(
    learning_rate=5e-4,
    gamma=0.99,
    buffer_size=50_000,
    batch_size=32,
    learning_starts=1000,
    train_freq=1,
    target_update_interval=500,
    exploration_fraction=0.1,
    exploration_final_eps=0.02,
    policy_kwargs=dict(net_arch=[64], activation_fn=th.nn.Tanh),
)


def double_q_target(q_net, q_net_target, replay_data, gamma: float) -> th.Tensor:
    """The Double-DQN TD target ``(batch, 1)`` for a replay batch."""
    discounts = replay_data.discounts if getattr(replay_data, "discounts", None) is not None \
        else gamma
    with th.no_grad():
        next_online = q_net(replay_data.next_observations)
        next_actions = next_online.argmax(dim=1, keepdim=True)
        next_target = q_net_target(replay_data.next_observations)
        next_q = th.gather(next_target, dim=1, index=next_actions)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_q


class DoubleDQN(DQN):
    """SB3 ``DQN`` with the Double-DQN target and per-row exploration (see the module
    docstring)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        if deterministic or not self.policy.is_vectorized_observation(observation):
            return super().predict(observation, state, episode_start, deterministic)
        action, state = self.policy.predict(observation, state, episode_start, True)
        n = len(action)
        coin = np.random.rand(n) < self.exploration_rate
        if coin.any():
            action = np.array(action, copy=True)
            action[coin] = [self.action_space.sample() for _ in range(int(coin.sum()))]
        return action, state

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            target_q_values = double_q_target(self.q_net, self.q_net_target, replay_data,
                                              self.gamma)
            current_q_values = self.q_net(replay_data.observations)
            current_q_values = th.gather(current_q_values, dim=1,
                                         index=replay_data.actions.long())
            loss = F.smooth_l1_loss(current_q_values, target_q_values)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)) if losses else float("nan"))
