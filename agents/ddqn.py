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
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples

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


def replay_batches(buffer, n: int, batch_size: int, env=None) -> list:
    """``n`` replay batches of ``batch_size``: what ``n`` calls of ``buffer.sample`` return,
    value for value, with the generator drawn in their order, in one gather.

    SB3's ``ReplayBuffer.sample`` (``stable_baselines3/common/buffers.py``) draws the
    rows (``np.random.randint(0, upper, batch_size)``, or ``randint(1, size)`` shifted
    by ``pos`` with ``optimize_memory_usage`` on a full buffer), then in
    ``_get_samples`` the env columns (``randint(0, n_envs, batch_size)``), then gathers
    and makes five tensors. Between the gradient steps of one ``train`` call nothing
    writes the buffer or draws from NumPy's generator, so the ``n`` draws are made
    here in that same order, the rows gathered once by ``_get_samples``' own code for
    all of them (elementwise, so every value is the one ``sample`` gives) and the
    tensors cut into ``n`` contiguous batches. Another buffer class than
    ``ReplayBuffer`` itself (n-step, dict, prioritized) is sampled by its own
    ``sample``, ``n`` times."""
    if type(buffer) is not ReplayBuffer or n <= 1:
        return [buffer.sample(batch_size, env=env) for _ in range(n)]
    rows, cols = [], []
    for _ in range(n):
        if buffer.optimize_memory_usage and buffer.full:
            r = (np.random.randint(1, buffer.buffer_size, size=batch_size) + buffer.pos) \
                % buffer.buffer_size
        elif buffer.optimize_memory_usage:
            r = np.random.randint(0, buffer.pos, size=batch_size)
        else:
            r = np.random.randint(0, buffer.buffer_size if buffer.full else buffer.pos,
                                  size=batch_size)
        rows.append(r)
        cols.append(np.random.randint(0, high=buffer.n_envs, size=(batch_size,)))
    bi, ei = np.concatenate(rows), np.concatenate(cols)
    if buffer.optimize_memory_usage:
        next_obs = buffer.observations[(bi + 1) % buffer.buffer_size, ei, :]
    else:
        next_obs = buffer.next_observations[bi, ei, :]
    data = (buffer._normalize_obs(buffer.observations[bi, ei, :], env),
            buffer.actions[bi, ei, :],
            buffer._normalize_obs(next_obs, env),
            (buffer.dones[bi, ei] * (1 - buffer.timeouts[bi, ei])).reshape(-1, 1),
            buffer._normalize_reward(buffer.rewards[bi, ei].reshape(-1, 1), env))
    tensors = [buffer.to_torch(a) for a in data]
    return [ReplayBufferSamples(*(t[g * batch_size:(g + 1) * batch_size] for t in tensors))
            for g in range(n)]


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
        # the batches of all the gradient steps in one gather (replay_batches: the same
        # values, drawn in the same order), and the parameter list made once: the same
        # tensors in the same order as self.policy.parameters() each step
        batches = replay_batches(self.replay_buffer, gradient_steps, batch_size,
                                 self._vec_normalize_env)
        params = list(self.policy.parameters())
        for replay_data in batches:
            target_q_values = double_q_target(self.q_net, self.q_net_target, replay_data,
                                              self.gamma)
            current_q_values = self.q_net(replay_data.observations)
            current_q_values = th.gather(current_q_values, dim=1,
                                         index=replay_data.actions.long())
            loss = F.smooth_l1_loss(current_q_values, target_q_values)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)) if losses else float("nan"))
