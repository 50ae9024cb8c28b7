"""Presets and the task evaluator of the multi-agent evacuation study's physical layer
(``evacuation_v0``: the study's layouts compiled to MuJoCo, point-mass robots).

``evacuation-ppo`` (guided: the robots observe and follow the BFS route) and
``evacuation-ppo-unguided`` (sensors and the exit's bearing only) train PPO with
parameter sharing in the physical simple room; :func:`evaluate_evacuation` is the
task's evaluator (the group metrics of
:meth:`~mjrescue.envs.evacuation.physical.EvacuationParallelEnv.episode_summary`).
The report ``evacuation-physical`` (:mod:`mjrescue.train.reports.evacuation_physical`)
trains and evaluates them.
"""

from __future__ import annotations

import numpy as np

from ..registry import Preset, register_evaluator, register_preset


def _evac_ppo_kwargs() -> dict:
    # SB3's defaults (lr 3e-4, 10 epochs, clip 0.2) learnt to evacuate by 30k agent-steps
    # and then oscillated between evacuating and dying (evaluations 1.0, 0.1, 0.0, 0.9 of
    # robots out at 30k-120k). Smaller, fewer updates and a death penalty of -20 still
    # ended at 0.5 at 150k (1.0 at 30k-120k): the policy learnt to cut past danger
    # corners; the env's near-danger cost (k_near) removes that incentive.
    # log_std_init -1 (exploration std 0.37 instead of SB3's 1.0): with std 1.0 the
    # Gaussian's mean drifts beyond the [-1, 1] command bounds (|mean| 1.9-2.5 along a
    # whole episode of the 150k model, whose std had stayed at 0.98), where the env clips
    # it. The sampled commands the policy is trained on, clip(mean + noise), then average
    # far inside the bounds while the greedy command clip(mean) sits on them: that model
    # evacuated 100 % of robots acting stochastically and 10 % greedily (10 episodes,
    # simple room). With std 0.37 the two agree (100 % greedy, 95 % sampled).
    return dict(n_steps=256, batch_size=512, n_epochs=4, learning_rate=1e-4, gamma=0.99,
                gae_lambda=0.95, clip_range=0.1, ent_coef=0.0,
                policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]),
                                   log_std_init=-1.0))


#: PPO with parameter sharing (one policy, one VecEnv slot per robot) in the physical
#: simple room; 4 env copies x 2 robots = 8 slots, 2048 agent-steps per rollout;
#: death penalty -20 (the env default is -10).
EVAC_PPO_TIMESTEPS = 150_000
register_preset(Preset(
    name="evacuation-ppo",
    description="multi-agent evacuation, physical simple room: PPO, parameter sharing, 2 robots, "
                "guided (observe and follow the BFS route)",
    env_id="pz:evacuation_v0",
    env_kwargs={"layout": "simple", "k_death": -20.0},
    algo="ppo",
    algo_kwargs={"ppo": _evac_ppo_kwargs()},
    timesteps=EVAC_PPO_TIMESTEPS,
    n_copies=4,
    tags=("evacuation", "multi-agent-evacuation"),
))
register_preset(Preset(
    name="evacuation-ppo-unguided",
    description="multi-agent evacuation, physical simple room: PPO, parameter sharing, 2 robots, "
                "unguided (sensors and the exit's bearing only, straight-line progress)",
    env_id="pz:evacuation_v0",
    env_kwargs={"layout": "simple", "k_death": -20.0, "guidance": False},
    algo="ppo",
    algo_kwargs={"ppo": _evac_ppo_kwargs()},
    timesteps=EVAC_PPO_TIMESTEPS,
    n_copies=4,
    tags=("evacuation", "multi-agent-evacuation"),
))


@register_evaluator("evacuation_v0")
def evaluate_evacuation(env_kwargs: dict, policy, episodes: int, seed: int) -> dict:
    """Episodes of ``policy`` (``reset(env)`` + ``__call__(obs)``) in ``evacuation_v0``,
    seeds ``seed``, ``seed + 1``, ..., run by :func:`mjrescue.train.evaluation.run_episodes`
    (side by side for a trained model, the same results as one after the other).

    Returns the means over episodes of the group metrics of
    :meth:`~mjrescue.envs.evacuation.physical.EvacuationParallelEnv.episode_summary` and of
    ``mean_return`` (the group's return over its robots), plus ``all_evacuated_share``
    (episodes in which every robot got out) and ``evacuation_time_s`` averaged over those
    episodes.
    """
    from mjrescue.envs.evacuation.physical import EvacuationParallelEnv

    from ..evaluation import batches_rows, env_copies, run_episodes

    env = EvacuationParallelEnv(**env_kwargs)
    envs = env_copies(env, min(episodes, 128)) if batches_rows(policy) else [env]

    def row(e, _ep, _watch, rewards):
        ret = sum(float(sum(rew.values())) for rew in rewards)
        return {**e.episode_summary(), "mean_return": ret / e.n}

    try:
        rows = run_episodes(envs, policy, range(int(seed), int(seed) + episodes), finish=row,
                            rewards=True)
    finally:
        for e in envs:
            e.close()
    out = {}
    for key in rows[0]:
        vals = np.array([r[key] for r in rows], dtype=float)
        out[key] = float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")
    out["all_evacuated_share"] = float(np.mean([r["evacuated_fraction"] == 1.0 for r in rows]))
    out["episodes"] = episodes
    return out
