"""Train PPO with Stable-Baselines3 on the formation task, then evaluate it against the
behaviour-based controller (FC) on the same episodes.

Parameter sharing: :func:`mjrescue.envs.vec.make_vec_env` turns the PettingZoo env
into one SB3 VecEnv slot per robot, so one policy drives every robot. The action is the
residual force added to FC's (the formation study's Algorithm 2), so a policy that
outputs zero is FC itself.

    python examples/train_evaluate_sb3.py          # 30,000 agent-steps, about 20 s on 2 cores
    python examples/train_evaluate_sb3.py --fast   # 3,000 agent-steps (what make test runs)

``mjrescue train formation-exp2`` does the same with the study's settings, checkpoints,
evaluations and TensorBoard logs.
"""

import argparse

import numpy as np
import torch
from stable_baselines3 import PPO

from mjrescue.agents.controllers import get_controller
from mjrescue.envs import formation_v0
from mjrescue.envs.vec import make_vec_env

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--fast", action="store_true", help="a tiny budget, seconds")
args = parser.parse_args()
timesteps = 3_000 if args.fast else 30_000
episodes = 2 if args.fast else 5
config = dict(n_agents=3)  # the default scene: fixed obstacles, start and goal

torch.set_num_threads(1)  # small MLPs train faster on one thread when cores are few
venv = make_vec_env(lambda: formation_v0.parallel_env(**config), n_copies=2)  # 6 slots
model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, seed=0, verbose=0)
model.learn(timesteps)
venv.close()


def greedy(obs: dict) -> dict:
    """The trained policy, deterministic, for every robot still in the episode."""
    names = list(obs)
    actions, _ = model.predict(np.stack([obs[a] for a in names]), deterministic=True)
    return dict(zip(names, actions))


def evaluate(make_act, seeds) -> dict:
    """Mean of each robot's ``info["episode_metrics"]`` (given at its last step)."""
    env = formation_v0.parallel_env(**config)
    rows = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        act = make_act(env)
        while env.agents:
            obs, rewards, terms, truncs, infos = env.step(act(obs))
            rows += [i["episode_metrics"] for i in infos.values() if "episode_metrics" in i]
    env.close()
    return {k: float(np.mean([r.get(k, np.nan) for r in rows])) for k in rows[0]}


seeds = range(10_000, 10_000 + episodes)  # the same episodes for both
ppo = evaluate(lambda env: greedy, seeds)
fc = evaluate(lambda env: get_controller("bb", env), seeds)
print(f"after {timesteps:,} agent-steps, {episodes} greedy episodes each:")
print(f"  {'metric':30s} {'PPO residual':>12s} {'FC (bb)':>10s}")
for key in ("success", "path_ratio", "obstacle_collision_frequency", "episode_length"):
    print(f"  {key:30s} {ppo[key]:12.3f} {fc[key]:10.3f}")
