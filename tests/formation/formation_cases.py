"""The formation task's recorded cases, shared by the engine tests.

``tests/data/formation_trajectories.npz`` was recorded from the formation env's
numpy implementation (:class:`NumpyEnv`: subclass hooks make every step run the
base's step and the numpy ``_sense``, ``_evaluate``, ``_observe``, with the sensors
read through MuJoCo's ``mj_geomDistance`` and ``mj_multiRay``): observations, rewards,
every reward term and info value, terminations, truncations, episode metrics and
the render trail over 200 steps (several episodes) of continuous and discrete
actions, fixed and random worlds, the residual and the direct action, sector and
thin-ray sensors, the three R_FD readings, the kernel's case (unit-center, fixed
slots) and one it hands to numpy (leader reference).
``tests/formation/test_formation_engines.py`` replays them on every engine, as the
fixture's v0 and as v1 (:func:`rollout`'s ``version``: the same trajectories with the
goal distance in the observation).

Re-record (only when a behaviour change is intended):
``python tests/formation/test_formation_speed.py --record``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjrescue.envs.formation.env import VERSIONS, FormationParallelEnv, make_version
from mjrescue.envs.sensing import RaySensor

FIXTURE = Path(__file__).parents[1] / "data" / "formation_trajectories.npz"
STEPS = 200

#: name -> (config, action style)
CASES = {
    "fixed_continuous": (dict(k_arg=5.0, k_oc=1.0, k_fd=0.1, max_steps=70,
                              render_mode="rgb_array"), "box"),
    "thin_rays_fd_sum": (dict(sensor_model="ray", fd_reduction="sum", k_oc=1.0, k_fd=0.1,
                              max_steps=50), "box"),
    "fixed_small_goal": (dict(arena_size=4.0, formation_spacing=0.5, goal_radius=1.5,
                              k_arg=5.0, k_oc=0.5, k_fd=0.2, fd_reduction="mean",
                              max_steps=150), "box_small"),
    "random_discrete": (dict(discrete=True, random_obstacles=True, random_start_goal=True,
                             k_oc=1.0, k_fd=0.05, max_steps=60), "discrete"),
    "random_direct": (dict(residual=False, random_obstacles=True, k_oc=2.0, max_steps=80,
                           n_agents=4, formation="wedge"), "box_mixed"),
    "leader_reference": (dict(reference="leader", k_oc=1.0, k_fd=0.1, max_steps=90),
                         "box"),
}

INFO_FLOATS = ("reward_arg", "reward_grg", "reward_oc", "reward_fd", "collision",
               "reached_goal", "distance_to_goal", "formation_displacement")
METRICS = ("success", "path_ratio", "obstacle_collision_frequency",
           "avg_formation_displacement", "episode_length", "mean_reward",
           "iterations_to_goal")


def action(style: str, rng: np.random.Generator, t: int, i: int):
    if style == "discrete":
        a = int(rng.integers(0, 5))
        return [a, np.int64(a), np.array(a), np.array([a])][(t + i) % 4]
    scale = 0.3 if style == "box_small" else 1.5  # beyond the box: exercises the clip
    a = rng.uniform(-scale, scale, 2)
    if style == "box_mixed":
        return [a.astype(np.float32), a, a.tolist(), a.astype(np.float32)][(t + i) % 4]
    return a.astype(np.float32)


class HookedEnv(FormationParallelEnv):
    """A subclass with its own ``_before_physics``: the base's step and validation run,
    with the compiled ``_finish_step`` (not the fused step)."""

    def _before_physics(self):
        super()._before_physics()


class NumpyEnv(FormationParallelEnv):
    """A subclass with its own hooks everywhere: the numpy implementation throughout,
    sensing through MuJoCo's own calls (``mj_geomDistance``, ``mj_multiRay``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        s = self.sensor
        self.sensor = RaySensor(self.model, s.agent_body, s.directions, s.radius,
                                s.sensor_range, backend="mujoco", mode=s.mode,
                                agent_geom=s.agent_geom)

    def _before_physics(self):
        super()._before_physics()

    def _evaluate(self):
        return super()._evaluate()


def case_config(name: str, version: int = 0) -> dict:
    """Case ``name``'s config for the env's ``version`` (the fields it fixes set)."""
    return {**CASES[name][0], **VERSIONS[version]}


def rollout(name: str, cls=None, version: int = 0) -> dict[str, np.ndarray]:
    """Obs, rewards and infos of ``STEPS`` steps of case ``name`` (resets included) on
    the env of ``version`` (``cls=None``: ``formation_v{version}.parallel_env``)."""
    style = CASES[name][1]
    cfg = case_config(name, version)
    env = make_version(version, **cfg) if cls is None else cls(**cfg)
    rng = np.random.default_rng(7)
    obs, _ = env.reset(seed=11)
    n = env.n
    rec = {k: [] for k in ("obs", "reward", "term", "trunc", "info", "f_bb", "f_control",
                           "metrics", "reset_obs")}
    rec["reset_obs"].append(np.stack([obs[a] for a in env.possible_agents]))
    trail = None
    for t in range(STEPS):
        if not env.agents:
            if env.render_mode:
                trail = np.asarray(env.trail)
            obs, _ = env.reset()
            rec["reset_obs"].append(np.stack([obs[a] for a in env.possible_agents]))
        acts = {a: action(style, rng, t, env.agent_id[a]) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        ag = env.possible_agents
        rec["obs"].append(np.stack([obs[a] for a in ag]))
        rec["reward"].append([rew[a] for a in ag])
        rec["term"].append([term[a] for a in ag])
        rec["trunc"].append([trunc[a] for a in ag])
        rec["info"].append([[float(info[a][k]) for k in INFO_FLOATS] for a in ag])
        rec["f_bb"].append(np.stack([info[a]["f_bb"] for a in ag]))
        rec["f_control"].append(np.stack([info[a]["f_control"] for a in ag]))
        rec["metrics"].append([[info[a].get("episode_metrics", {}).get(k, np.nan)
                                for k in METRICS] for a in ag])
        assert all(isinstance(rew[a], float) for a in ag)
        assert all(type(info[a]["collision"]) is bool for a in ag)
    out = {k: np.asarray(v, dtype=np.float64) for k, v in rec.items()}
    out["trail"] = np.zeros((0, n, 2)) if trail is None else trail
    return out


def record() -> None:
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for name in CASES:
        for k, v in rollout(name, NumpyEnv).items():
            arrays[f"{name}/{k}"] = v
    np.savez_compressed(FIXTURE, **arrays)
    print(f"wrote {FIXTURE}")
