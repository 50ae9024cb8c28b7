"""The parameter-sharing VecEnv adapter: terminal observations, time limits,
agents that leave early, and episode statistics counted once per episode."""

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from stable_baselines3 import PPO

from mjrescue.envs import formation_v0
from mjrescue.envs.vec import ParallelVecEnv, make_vec_env


class Scripted(ParallelEnv):
    """Agent a terminates after 2 steps, b is truncated after 4; reward 1 per step."""

    metadata = {"name": "scripted", "render_modes": []}

    def __init__(self):
        self.possible_agents = ["a", "b"]
        self._o = gymnasium.spaces.Box(-100, 100, (1,), np.float32)
        self._a = gymnasium.spaces.Box(-1, 1, (1,), np.float32)

    def observation_space(self, agent):
        return self._o

    def action_space(self, agent):
        return self._a

    def reset(self, seed=None, options=None):
        self.t = 0
        self.agents = list(self.possible_agents)
        return {a: np.array([0.0], np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        obs = {a: np.array([self.t + (10 if a == "b" else 0)], np.float32) for a in self.agents}
        rew = {a: 1.0 for a in self.agents}
        term = {a: (a == "a" and self.t == 2) for a in self.agents}
        trunc = {a: (a == "b" and self.t == 4) for a in self.agents}
        infos = {a: {"episode_metrics": {"success": float(a == "a")}} if term[a] or trunc[a]
                 else {} for a in self.agents}
        self.agents = [a for a in self.agents if not (term[a] or trunc[a])]
        return obs, rew, term, trunc, infos


def test_vec_terminal_obs_truncation_and_early_exit():
    venv = ParallelVecEnv([Scripted, Scripted])
    assert venv.num_envs == 4
    venv.reset()
    act = np.zeros((4, 1), np.float32)
    episodes = 0
    # step 1
    obs, rew, done, info = venv.step(act)
    assert not done.any() and np.all(rew == 1)
    # step 2: a terminates (no bootstrap), b continues
    obs, rew, done, info = venv.step(act)
    assert done.tolist() == [True, False, True, False]
    assert info[0]["terminal_observation"][0] == 2 and info[0]["TimeLimit.truncated"] is False
    assert obs[0, 0] == 0  # idle slot
    # step 3: a is idle
    obs, rew, done, info = venv.step(act)
    assert rew[0] == 0 and info[0]["active"] is False and not done[0]
    # step 4: b truncated (bootstrap); copy resets; idle a closes with done
    obs, rew, done, info = venv.step(act)
    assert done.tolist() == [True, True, True, True]
    assert info[1]["TimeLimit.truncated"] is True and info[1]["terminal_observation"][0] == 14
    assert info[0]["TimeLimit.truncated"] is False
    for i in range(4):
        episodes += "episode" in info[i]
    assert episodes == 2  # one per copy, not per agent
    ep = info[0]["episode"]
    assert ep["l"] == 4 and ep["r"] == (2 + 4) / 2 and ep["success"] == 0.5
    assert np.all(obs == 0)  # fresh episodes


def test_vec_formation_time_limit_sets_truncated():
    venv = make_vec_env(lambda: formation_v0.parallel_env(max_steps=5), n_copies=2)
    venv.seed(0)
    venv.reset()
    for _ in range(5):
        obs, rew, done, info = venv.step(np.zeros((venv.num_envs, 2), np.float32))
    assert done.all()
    assert all(i["TimeLimit.truncated"] for i in info)
    assert all("terminal_observation" in i for i in info)
    assert sum("episode" in i for i in info) == 2


def test_vec_seeding_reproducible():
    def first_obs():
        v = make_vec_env(lambda: formation_v0.parallel_env(random_start_goal=True), n_copies=2)
        v.seed(4)
        return v.reset()

    np.testing.assert_array_equal(first_obs(), first_obs())


def test_ppo_trains_through_adapter():
    venv = make_vec_env(lambda: formation_v0.parallel_env(max_steps=20), n_copies=2)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=48, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=200)
    assert model.num_timesteps >= 200
    assert len(model.ep_info_buffer) > 0
