"""Formation control (seed 002): presets, training, the study's metrics, figures, report.

Presets ``formation-exp1`` ... ``formation-exp11`` are the study's tables 3.1 and
3.2 (reward coefficients, fixed or random obstacles and start/goal). PPO uses
the continuous residual ``Box(-1, 1, (2,))``; the DQN family (``ddqn``,
``dqn-linear``, ``dqn``) the study's ``Discrete(5)`` residual, so
:func:`env_kwargs_for` adds ``discrete=True`` for them (experiments 10-11 are
DDQN-only and discrete in the preset itself).

Metrics (:func:`evaluate_formation`, greedy episodes with seeds ``seed, seed+1, ...``)
==================================  ===================================================
``success_rate``                    share of episodes in which the group reached the goal
``path_ratio``                      distance travelled per robot / straight start-centre
                                    to goal distance, mean over robots and episodes
``obstacle_collision_frequency``    share of robot-steps touching an obstacle or wall
``avg_formation_displacement``      eq. 3.7: mean over steps and robots of the distance
                                    to the robot's slot (m)
``iterations_to_goal``              env steps to the goal, mean over successful episodes
                                    (NaN when none succeeded)
``mean_reward``                     return per robot / episode length (the study's
                                    "mean reward": 100/549 = 0.18 for FC on exp. 2)
``mean_reward_change``              ``mean_reward`` minus FC's on the same episodes
``iterations_to_goal_change``       relative change of ``iterations_to_goal`` vs FC
==================================  ===================================================
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .registry import Preset, register_preset, register_report
from .runio import (atomic_write_text, machine_description, provenance, read_json, save_figure,
                    save_model, write_json)

ENV_ID = "pz:formation_v0"
METRICS = ("success_rate", "path_ratio", "obstacle_collision_frequency",
           "avg_formation_displacement", "iterations_to_goal", "mean_reward")
ALGORITHMS = ("fc", "ppo", "ddqn", "dqn-linear")
DISCRETE_ALGOS = frozenset({"ddqn", "dqn", "dqn-linear"})

# ------------------------------------------------------------------ presets
#: Table 3.1 / 3.2: id -> (fixed obstacles, fixed start/goal, k_ARG, k_GRG, k_OC, k_FD)
TABLE = {
    1: (True, True, 100, 0, 0, 0),
    2: (True, True, 0, 100, 0, 0),
    3: (True, True, 0, 100, 0.5, 0),
    4: (True, True, 0, 100, 1.5, 0),
    5: (True, True, 0, 100, 0, 0.25),
    6: (True, True, 0, 100, 0, 1),
    7: (True, True, 0, 100, 0.5, 0.5),
    8: (True, False, 0, 100, 0.5, 0.5),
    9: (False, False, 0, 100, 0.5, 0.5),
    10: (True, True, 0, 100, 0.5, 0.5),
    11: (True, False, 0, 100, 0.5, 0.5),
}


def _ppo_kwargs() -> dict:
    import torch as th

    # section 3.6.2: l = 2048, K = 2, lambda = 1, eps = 0.15, c1 = 0.5, c2 = 0.1,
    # lr 5e-4, gamma 0.99; two hidden layers of 64 tanh (policy and value apart).
    # Baselines' PPO2 default of 4 minibatches per epoch sets batch_size at train time.
    return dict(n_steps=2048, n_epochs=2, gae_lambda=1.0, clip_range=0.15, vf_coef=0.5,
                ent_coef=0.1, learning_rate=5e-4, gamma=0.99,
                policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]),
                                   activation_fn=th.nn.Tanh))


def _dqn_kwargs(hidden: bool = True) -> dict:
    from mjrescue.agents.ddqn import STUDY_KWARGS

    kw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in STUDY_KWARGS.items()}
    if not hidden:
        kw["policy_kwargs"] = dict(net_arch=[])
    return kw


def experiment_env_kwargs(exp: int) -> dict:
    fixed_obs, fixed_sg, k_arg, k_grg, k_oc, k_fd = TABLE[exp]
    kw = dict(random_obstacles=not fixed_obs, random_start_goal=not fixed_sg,
              k_arg=float(k_arg), k_grg=float(k_grg), k_oc=float(k_oc), k_fd=float(k_fd))
    if exp >= 10:
        kw["discrete"] = True
    return kw


for _exp in TABLE:
    _fo, _fs, _ka, _kg, _ko, _kf = TABLE[_exp]
    _world = ("fixed" if _fo else "random") + " obstacles, " + \
        ("fixed" if _fs else "random") + " start/goal"
    if _exp >= 10:
        _algos = {"ddqn": _dqn_kwargs(hidden=False)}
        _default = "ddqn"
        _what = "DDQN without hidden layer (table 3.2)"
    else:
        _algos = {"ppo": _ppo_kwargs(), "ddqn": _dqn_kwargs(), "dqn": _dqn_kwargs()}
        _default = "ppo"
        _what = "table 3.1"
    register_preset(Preset(
        name=f"formation-exp{_exp}",
        description=(f"formation study exp. {_exp} ({_what}): {_world}, k_ARG={_ka} "
                     f"k_GRG={_kg} k_OC={_ko} k_FD={_kf}"
                     + ("" if _exp >= 10 else "; ddqn/dqn need env discrete=True")),
        env_id=ENV_ID,
        env_kwargs=experiment_env_kwargs(_exp),
        algo=_default,
        algo_kwargs=_algos,
        timesteps=300_000,
        n_copies=1,
        tags=("formation", "seed-002"),
    ))


def env_kwargs_for(exp: int, algo: str, **extra) -> dict:
    """The env settings of experiment ``exp`` for learner ``algo`` (discrete for DQNs)."""
    kw = experiment_env_kwargs(exp)
    if algo in DISCRETE_ALGOS:
        kw["discrete"] = True
    kw.update(extra)
    return kw


# ---------------------------------------------------------------- policies
class _Controller:
    """A registered controller, rebuilt for every episode."""

    def __init__(self, name: str):
        import mjrescue.agents.formation_control  # noqa: F401  (registers "bb")

        self.name, self._act = name, None

    def reset(self, env) -> None:
        from mjrescue.agents.controllers import get_controller

        self._act = get_controller(self.name, env)

    def __call__(self, obs: dict) -> dict:
        return self._act(obs)


class _Model:
    """An SB3 model acting greedily for every active robot (parameter sharing)."""

    def __init__(self, model):
        self.model, self.env = model, None

    def reset(self, env) -> None:
        self.env = env

    def __call__(self, obs: dict) -> dict:
        agents = [a for a in self.env.agents if a in obs]
        if not agents:
            return {}
        act, _ = self.model.predict(np.stack([obs[a] for a in agents]), deterministic=True)
        return {a: (int(act[i]) if np.ndim(act[i]) == 0 else act[i])
                for i, a in enumerate(agents)}


def _load_any(path: Path):
    path = Path(path)
    if path.is_dir():
        path = path / "model.zip"
    errors = []
    for algo in ("ppo", "ddqn"):
        try:
            return load_model(algo, path)
        except Exception as err:  # noqa: BLE001 - wrong class: try the next
            errors.append(f"{algo}: {err}")
    raise ValueError(f"could not load {path} as PPO or DDQN ({'; '.join(errors)[:300]})")


def _as_policy(policy) -> Any:
    """A policy object with ``reset(env)`` and ``__call__(obs) -> actions``."""
    if isinstance(policy, (str, Path)):
        if str(policy).endswith(".zip") or Path(policy).is_dir():
            return _Model(_load_any(Path(policy)))
        return _Controller(str(policy))
    if hasattr(policy, "predict") and hasattr(policy, "policy"):
        return _Model(policy)
    if hasattr(policy, "reset") and callable(policy):
        return policy

    class _Plain:
        def reset(self, env):
            pass

        def __call__(self, obs):
            return policy(obs)

    return _Plain()


# ---------------------------------------------------------------- episodes
def run_formation_episode(env, policy, seed: int, record: bool = False,
                          frames: list | None = None, frame_every: int = 1) -> dict:
    """One greedy episode; per-episode metrics (and the trajectory when ``record``)."""
    obs, _ = env.reset(seed=int(seed))
    policy.reset(env)
    traj = [env.positions()] if record else None
    slots = [env.behaviors["slots"].copy()] if record else None
    metrics: dict[str, dict] = {}
    if frames is not None:
        frames.append(env.render_frame())
    while env.agents:
        acts = policy({a: obs[a] for a in env.agents})
        obs, rew, term, trunc, info = env.step(acts)
        for a, inf in info.items():
            if "episode_metrics" in inf:
                metrics[a] = inf["episode_metrics"]
        if record and env.agents:
            traj.append(env.positions())
            slots.append(env.behaviors["slots"].copy())
        if frames is not None and env.agents and env.steps % frame_every == 0:
            frames.append(env.render_frame())
    out = {
        "success": float(np.mean([m["success"] for m in metrics.values()])),
        "path_ratio": float(np.mean([m["path_ratio"] for m in metrics.values()])),
        "obstacle_collision_frequency": float(np.mean(
            [m["obstacle_collision_frequency"] for m in metrics.values()])),
        "avg_formation_displacement": float(np.mean(
            [m["avg_formation_displacement"] for m in metrics.values()])),
        "mean_reward": float(np.mean([m["mean_reward"] for m in metrics.values()])),
        "episode_length": float(env.steps),
    }
    if out["success"] > 0:
        out["iterations_to_goal"] = float(env.steps)
    if record:
        out["trajectory"] = np.array(traj)
        out["slots"] = np.array(slots)
        out["circles"] = env.circles.copy()
        out["goal"] = env.goal.copy()
    return out


def summarize(episodes: list[dict]) -> dict:
    succ = [e["iterations_to_goal"] for e in episodes if "iterations_to_goal" in e]
    out = {
        "episodes": len(episodes),
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "path_ratio": float(np.mean([e["path_ratio"] for e in episodes])),
        "obstacle_collision_frequency": float(np.mean(
            [e["obstacle_collision_frequency"] for e in episodes])),
        "avg_formation_displacement": float(np.mean(
            [e["avg_formation_displacement"] for e in episodes])),
        "iterations_to_goal": float(np.mean(succ)) if succ else float("nan"),
        "mean_reward": float(np.mean([e["mean_reward"] for e in episodes])),
        "mean_episode_len": float(np.mean([e["episode_length"] for e in episodes])),
    }
    return out


def evaluate_formation(env_kwargs: dict, policy, episodes: int = 50, seed: int = 0,
                       compare_fc: bool = True) -> dict:
    """The study's metrics for ``policy`` over ``episodes`` greedy episodes.

    ``policy``: a controller name (``"bb"`` is the FC baseline), a model path, an
    SB3 model, a policy object (``reset(env)``, ``__call__(obs)``) or a plain
    callable ``obs -> actions``. With ``compare_fc`` the FC baseline runs on the
    same env settings and seeds and ``mean_reward_change`` /
    ``iterations_to_goal_change`` (relative) are added.
    """
    from mjrescue.envs.formation import FormationParallelEnv

    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    pol = _as_policy(policy)
    env_kwargs = dict(env_kwargs)
    model = getattr(pol, "model", None)
    space = getattr(model, "action_space", None)
    if space is not None and "discrete" not in env_kwargs:
        # a DQN-family model acts in the study's Discrete(5) residual
        import gymnasium

        env_kwargs["discrete"] = isinstance(space, gymnasium.spaces.Discrete)
    env = FormationParallelEnv(**env_kwargs)
    try:
        eps = [run_formation_episode(env, pol, seed + k) for k in range(episodes)]
    finally:
        env.close()
    out = summarize(eps)
    is_fc = (policy == "bb") if isinstance(policy, str) else getattr(policy, "name", "") == "bb"
    if compare_fc and not is_fc:
        fc_kwargs = {k: v for k, v in env_kwargs.items() if k != "discrete"}
        fc = evaluate_formation(fc_kwargs, "bb", episodes, seed, compare_fc=False)
        _add_change(out, fc)
    return out


def _add_change(out: dict, fc: dict) -> None:
    out["mean_reward_change"] = out["mean_reward"] - fc["mean_reward"]
    a, b = out["iterations_to_goal"], fc["iterations_to_goal"]
    out["iterations_to_goal_change"] = (a - b) / b if (math.isfinite(a) and math.isfinite(b)
                                                       and b > 0) else float("nan")
    out["fc_iterations_to_goal"] = b
    out["fc_mean_reward"] = fc["mean_reward"]


# ---------------------------------------------------------------- training
def make_model(algo: str, venv, seed: int, hp: dict | None = None):
    """An SB3 learner with the study's hyper-parameters (``hp`` overrides).

    Sets torch to one thread: these 64-unit MLPs gain nothing from more, and on a
    shared machine extra threads only contend."""
    import torch
    from stable_baselines3 import DQN, PPO

    torch.set_num_threads(1)

    from mjrescue.agents.ddqn import DoubleDQN

    if algo == "ppo":
        kw = _ppo_kwargs()
        kw.update(hp or {})
        kw.setdefault("batch_size", max(kw["n_steps"] * venv.num_envs // 4, 8))
        cls = PPO
    elif algo in ("ddqn", "dqn-linear", "dqn"):
        kw = _dqn_kwargs(hidden=algo != "dqn-linear")
        cls = DQN if algo == "dqn" else DoubleDQN
    else:
        raise ValueError(f"unknown algo {algo!r}; valid: ppo, ddqn, dqn-linear, dqn")
    kw.update(hp or {})
    return cls("MlpPolicy", venv, seed=seed, verbose=0, device="cpu", **kw)


def train_formation(exp: int, algo: str, timesteps: int, seed: int, out: Path,
                    hp: dict | None = None, env_extra: dict | None = None,
                    resume_from: Path | None = None, checkpoint_every: int = 50_000) -> dict:
    """Train one parameter-shared model on experiment ``exp``; writes ``model.zip``,
    ``train_log.csv`` (one row per training episode) and ``train.json``.

    ``resume_from``: a run folder of this function whose model trains on to a total
    of ``timesteps`` agent-steps (same learner and hyper-parameters; an off-policy
    learner starts with an empty replay buffer). ``checkpoint_every`` agent-steps the
    model is also saved to ``checkpoints/model_<steps>.zip`` (0: never)."""
    import torch

    from mjrescue.envs.formation import FormationParallelEnv
    from mjrescue.envs.vec import make_vec_env
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = env_kwargs_for(exp, algo, **(env_extra or {}))
    venv = make_vec_env(lambda: FormationParallelEnv(**env_kwargs), n_copies=1)
    venv.seed(seed)
    start_info = None
    if resume_from is not None:
        resume_from = Path(resume_from)
        start_info = json.loads((resume_from / "train.json").read_text())
        model = load_model(algo, resume_from / "model.zip", env=venv)
        if algo != "ppo":
            model.learning_starts = model.num_timesteps + model.learning_starts
    else:
        model = make_model(algo, venv, seed, hp)
    rows: list[dict] = []
    t0 = time.time()
    log_path = out / "train_log.csv"

    class _Log(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                ep = info.get("episode")
                if ep is not None:
                    rows.append({"timesteps": int(self.num_timesteps),
                                 "wall_s": round(time.time() - t0, 2),
                                 **{k: ep[k] for k in ("r", "l", "success", "path_ratio",
                                                       "obstacle_collision_frequency",
                                                       "mean_reward") if k in ep}})
                    if len(rows) % 5 == 0:
                        _write_rows(log_path, rows)
            if checkpoint_every and self.num_timesteps >= self._next_ckpt:
                self._next_ckpt += checkpoint_every
                (out / "checkpoints").mkdir(exist_ok=True)
                save_model(self.model, out / "checkpoints" / f"model_{self.num_timesteps}.zip")
            return True

        _next_ckpt = (int(model.num_timesteps) // checkpoint_every + 1) * checkpoint_every \
            if checkpoint_every else 0

    remaining = int(timesteps) - int(model.num_timesteps)
    model.learn(total_timesteps=remaining, callback=_Log(),
                reset_num_timesteps=resume_from is None)
    wall = time.time() - t0
    if start_info is not None:
        wall += float(start_info["wall_time_s"])
    _write_rows(log_path, rows)
    save_model(model, out / "model.zip")
    info = {"experiment": exp, "algo": algo, "timesteps": int(model.num_timesteps),
            "seed": seed, "wall_time_s": round(wall, 1), "train_episodes": len(rows),
            "agent_steps_per_s": round(model.num_timesteps / max(wall, 1e-9), 1),
            "env_kwargs": env_kwargs, "hp_overrides": hp or {},
            "resumed_from": str(resume_from) if resume_from else None,
            "machine": machine_description()}
    write_json(out / "train.json", info)
    venv.close()
    return info


def _write_rows(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def load_model(algo: str, path: Path, env=None):
    from stable_baselines3 import DQN, PPO

    from mjrescue.agents.ddqn import DoubleDQN

    cls = {"ppo": PPO, "dqn": DQN}.get(algo, DoubleDQN)
    return cls.load(str(path), env=env, device="cpu")


def run_tag(exp: int, algo: str, steps: int, seed: int, hp: dict | None = None) -> str:
    """Folder name of a training run: ``exp7-ddqn-s0-t150000[-n_steps10]``."""
    tag = f"exp{exp}-{algo}-s{seed}-t{steps}"
    return tag + "".join(f"-{k}{v}" for k, v in sorted((hp or {}).items()))


# ----------------------------------------------------------------- figures
def plot_trajectory(ep: dict, env_kwargs: dict, path: Path, title: str = "") -> Path:
    """A trajectory map like the study's figure 4.1: gradient dotted paths, sensor
    circles and formation links at a few instants, obstacles, borders, goal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    from mjrescue.envs.formation import FormationConfig

    cfg = FormationConfig(**env_kwargs)
    L = cfg.arena_size
    traj = ep["trajectory"]  # (T, n, 2)
    T, n, _ = traj.shape
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.add_patch(Rectangle((0, 0), L, L, fill=False, lw=4, ec="black"))
    for c in ep["circles"]:
        ax.add_patch(Circle(c, cfg.obstacle_radius, color="black"))
    ax.add_patch(Circle(ep["goal"], cfg.goal_radius, color="red", alpha=0.8))
    cmaps = ["Blues", "Greens", "Purples", "Oranges", "Reds", "Greys"]
    t = np.linspace(0.25, 1.0, T)
    step = max(1, T // 150)
    for i in range(n):
        ax.scatter(traj[::step, i, 0], traj[::step, i, 1], c=t[::step], cmap=cmaps[i % 6],
                   s=4, vmin=0, vmax=1, lw=0)
    for k in np.linspace(0, T - 1, 5).astype(int):
        p = traj[k]
        ax.plot(p[:, 0], p[:, 1], "-", color="tab:blue", lw=0.8, alpha=0.7)
        for i in range(n):
            ax.add_patch(Circle(p[i], cfg.agent_radius, color="tab:blue"))
            if k == T - 1 or k == 0:
                ax.add_patch(Circle(p[i], cfg.agent_radius + cfg.sensor_range,
                                    color="gray", alpha=0.12))
    ax.set_xlim(-0.2, L + 0.2)
    ax.set_ylim(-0.2, L + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def record_episode(env_kwargs: dict, policy, seed: int, png: Path | None, mp4: Path | None,
                   title: str = "", frame_every: int = 2) -> dict:
    """One episode as a trajectory map (``png``) and an MP4 (``mp4``)."""
    from mjrescue.envs.formation import FormationParallelEnv
    from mjrescue.envs.rendering import write_mp4

    pol = _as_policy(policy)
    kw = dict(env_kwargs)
    if mp4 is not None:
        kw.setdefault("render_size", (480, 480))
    env = FormationParallelEnv(render_mode="rgb_array" if mp4 else None, **kw)
    frames: list | None = [] if mp4 is not None else None
    try:
        ep = run_formation_episode(env, pol, seed, record=True, frames=frames,
                                   frame_every=frame_every)
    finally:
        env.close()
    if png is not None:
        plot_trajectory(ep, env_kwargs, png, title)
    if mp4 is not None and frames:
        write_mp4(frames, mp4, fps=20)
    return ep


# ------------------------------------------------------------------ report
#: The study's numbers (tables 4.2-4.5): (exp, algo) -> metrics.
PAPER: dict[tuple[int, str], dict[str, float]] = {}


def _paper(exp, algo, pr, ocf, afd, succ, it, mr):
    PAPER[(exp, algo)] = {"path_ratio": pr, "obstacle_collision_frequency": ocf,
                          "avg_formation_displacement": afd, "success_rate": succ,
                          "iterations_to_goal": it, "mean_reward": mr}


for _e in range(1, 8):
    _paper(_e, "fc", 1.10, 0.021, 0.15, 1.0, 549, float("nan"))
_paper(8, "fc", 1.12, 0.035, 0.13, 0.91, 349, float("nan"))
_paper(9, "fc", 1.10, 0.033, 0.13, 0.91, 336, float("nan"))
for _row in [
    (1, "ppo", 2.74, .254, .24, 0, None, 0.00), (1, "ddqn", 2.25, .301, .28, 0, None, 0.00),
    (2, "ppo", 1.06, .020, .18, 1, 277, 0.36), (2, "ddqn", 1.11, .030, .18, 1, 418, 0.24),
    (3, "ppo", 1.06, .036, .19, 1, 277, 0.24), (3, "ddqn", 1.13, .020, .18, 1, 402, 0.33),
    (4, "ppo", 0.32, .000, .04, 0, None, 0.00), (4, "ddqn", 1.20, .000, .18, 1, 574, 0.17),
    (5, "ppo", 1.12, .039, .15, 1, 492, 0.12), (5, "ddqn", 1.07, .034, .18, 1, 320, 0.22),
    (6, "ppo", 1.09, .031, .15, 1, 507, -0.11), (6, "ddqn", 1.14, .000, .14, 1, 600, -0.12),
    (7, "ppo", 1.12, .000, .14, 1, 423, 0.10), (7, "ddqn", 1.20, .000, .16, 1, 474, 0.05),
    (8, "ppo", 1.20, .057, .13, .65, 329, -0.15), (8, "ddqn", 1.18, .000, .15, .94, 480, 0.12),
    (9, "ppo", 1.09, .038, .14, .89, 353, -0.01), (9, "ddqn", 1.10, .013, .13, .91, 391, 0.11),
    (10, "dqn-linear", 1.19, .032, .14, 1.0, 367, 0.11),
    (11, "dqn-linear", 1.34, .050, .17, .50, 292, -0.03),
]:
    _paper(_row[0], _row[1], *_row[2:6], float("nan") if _row[6] is None else _row[6],
           _row[7])

#: What the full report trains: (experiment, algo, agent-steps). Sized for a
#: shared 2-core machine; the study's budgets are not given.
#: An entry: (experiment, algo, agent-steps, hyper-parameter overrides or None).
FULL_PLAN: tuple[tuple[int, str, int, dict | None], ...] = (
    (2, "ppo", 300_000, None),
    (2, "ppo", 600_000, None),
    (2, "ppo", 800_000, None),
    (7, "ddqn", 150_000, None),
    (7, "ddqn", 300_000, None),
)
QUICK_PLAN: tuple[tuple[int, str, int, dict | None], ...] = (
    (2, "ppo", 6_144, None),
    (7, "ddqn", 3_000, None),
)


def _record_once(env_kwargs, policy, seed, png: Path, mp4: Path, title: str) -> None:
    """Trajectory map and video of one episode, unless both exist (runs are tagged)."""
    if Path(png).exists() and Path(mp4).exists():
        return
    record_episode(env_kwargs, policy, seed, png, mp4, title=title)


def _checkpoint_curve(exp: int, algo: str, mdir: Path, seed: int, episodes: int) -> list:
    """Greedy metrics of every saved checkpoint of a run (a learning curve)."""
    out = []
    ck = sorted((mdir / "checkpoints").glob("model_*.zip"),
                key=lambda p: int(p.stem.split("_")[1])) if (mdir / "checkpoints").exists() \
        else []
    for p in ck:
        res = evaluate_formation(env_kwargs_for(exp, algo), load_model(algo, p), episodes, seed,
                                 compare_fc=False)
        out.append({"timesteps": int(p.stem.split("_")[1]), **res})
    return out


def _fmt(v, pct=False):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{100 * v:.1f} %" if pct else (f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}")


@register_report("formation", "seed 002: FC vs PPO / DDQN residuals, tables 4.2-4.5, "
                              "trajectory maps and videos")
def run_report(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
               plan: tuple | None = None, fc_experiments: tuple[int, ...] | None = None,
               episodes: int | None = None, models_dir: Path | None = None,
               **_: Any) -> dict:
    """Evaluate FC on the table's experiments, train (or reuse) the planned learners,
    evaluate them greedily, write report.md, results.csv, figures and videos.

    A model already trained into ``models_dir/exp{N}-{algo}-s{seed}-t{steps}/``
    (same budget and seed) is reused, so the long trainings can run apart.
    """
    t_all = time.time()
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    plan = plan or (QUICK_PLAN if quick else FULL_PLAN)
    fc_exps = fc_experiments or ((2, 7) if quick else (1, 2, 3, 4, 5, 6, 7, 8, 9))
    n_eps = episodes or (3 if quick else 50)
    models_dir = Path(models_dir) if models_dir else out / "models"
    eval_seed = 1000 + seed
    rows: list[dict] = []
    fc_res: dict[int, dict] = {}
    cache_path = out / "eval_cache.json"
    fc_cache = read_json(cache_path, exact=True) if cache_path.exists() else {}
    timings: dict[str, float] = {}
    for exp in sorted(set(fc_exps) | {p[0] for p in plan}):
        t0 = time.time()
        kw = experiment_env_kwargs(exp)
        kw.pop("discrete", None)
        # FC in the fixed worlds of experiments 1-6 repeats one deterministic episode
        n = n_eps if (exp in (7, 8, 9) or quick) else min(n_eps, 5)
        key = json.dumps([exp, n, eval_seed, kw], sort_keys=True)
        res = fc_cache.get(key) or evaluate_formation(kw, "bb", n, eval_seed, compare_fc=False)
        fc_cache[key] = res
        write_json(cache_path, fc_cache, exact=True)
        fc_res[exp] = res
        timings[f"eval_fc_exp{exp}_s"] = round(time.time() - t0, 1)
        rows.append({"experiment": exp, "algorithm": "fc", **res,
                     "timesteps": 0, "train_wall_s": 0.0})
        if exp in (2, 7, 8, 9):
            _record_once(kw, "bb", eval_seed, fig_dir / f"traj_exp{exp}_fc.png",
                         fig_dir / f"exp{exp}_fc.mp4", title=f"FC, experiment {exp}")
    trains = []
    for exp, algo, steps, hp in plan:
        tag = run_tag(exp, algo, steps, seed, hp)
        mdir = models_dir / tag
        if (mdir / "model.zip").exists() and (mdir / "train.json").exists():
            info = json.loads((mdir / "train.json").read_text())
        else:
            info = train_formation(exp, algo, steps, seed, mdir, hp=hp)
        info["tag"] = tag
        info["checkpoints"] = _checkpoint_curve(exp, algo, mdir, eval_seed,
                                                1 if exp <= 7 or exp == 10 else 5)
        trains.append(info)
        model = load_model(algo, mdir / "model.zip")
        kw = env_kwargs_for(exp, algo)
        t0 = time.time()
        # a greedy learner in a fixed world repeats one deterministic episode
        n = n_eps if (quick or not (kw["random_obstacles"] is False and
                                    kw["random_start_goal"] is False)) else min(n_eps, 10)
        key = json.dumps([tag, n, eval_seed], sort_keys=True)
        res = fc_cache.get(key) or evaluate_formation(kw, model, n, eval_seed,
                                                      compare_fc=False)
        fc_cache[key] = dict(res)
        write_json(cache_path, fc_cache, exact=True)
        # FC is the zero residual: the same robots in the discrete and continuous env
        _add_change(res, fc_res[exp])
        timings[f"eval_{algo}_exp{exp}_s"] = round(time.time() - t0, 1)
        rows.append({"experiment": exp, "algorithm": algo, **res, "run": tag, "hp": hp,
                     "timesteps": info["timesteps"], "train_wall_s": info["wall_time_s"]})
        _record_once(kw, model, eval_seed, fig_dir / f"traj_{tag}.png",
                     fig_dir / f"{tag}.mp4",
                     title=f"{algo.upper()}, experiment {exp} ({info['timesteps']} "
                             f"agent-steps{', ' + str(hp) if hp else ''})")
    cols = ["experiment", "algorithm", *METRICS, "mean_reward_change",
            "iterations_to_goal_change", "episodes", "mean_episode_len", "timesteps",
            "train_wall_s", "run"]
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in cols})
    atomic_write_text(out / "results.csv", buf.getvalue())
    wall = time.time() - t_all
    md = _report_md(rows, trains, quick, seed, n_eps, eval_seed, wall, timings)
    atomic_write_text(out / "report.md", md)
    write_json(out / "runs.json", {"trains": trains, "timings": timings, **provenance()})
    metrics: dict[str, float] = {"wall_time_s": round(wall, 1)}
    for r in rows:
        for m in (*METRICS, "mean_reward_change", "iterations_to_goal_change"):
            v = r.get(m)
            if v is not None:
                name = r.get("run") or f"exp{r['experiment']}-{r['algorithm']}"
                metrics[f"{name}_{m}"] = float(v)
                # the last (largest-budget) run of an (experiment, algo) also under a
                # short name
                metrics[f"exp{r['experiment']}_{r['algorithm']}_{m}"] = float(v)
    return metrics


DIFFERENCES = [
    "- **World scale and speed.** The study (built on MPE) gives no units. Ours: a "
    "10 m arena, 0.5 m obstacles (14 = 11 % of the floor), robots of 0.1 m and 1 kg, "
    "beta = 0.75 per 0.1 s step (MPE's damping), sensor range 1 m. The force gear "
    "(1.3 N, terminal speed 0.45 m/s) and the fixed layout (`layout_seed=1`, the "
    "closest of seeds 0-15) were calibrated so that FC on the fixed world needs the "
    "study's ~549 steps with ~2 % obstacle contact.",
    "- **Behavior gains are ours** (`mjrescue.agents.formation_control.BBParams`); the "
    "study only says it adjusted Balch & Arkin's. Move-to-goal has magnitude 0.5, so "
    "Algorithm 2 leaves head-room for the residual to speed the group up.",
    "- **Path ratio** divides each robot's travelled distance by the straight "
    "distance from the start centre to the goal (the study's exp. 4 PPO ratio of 0.32 "
    "for robots that never left the start implies a fixed denominator). The episode "
    "ends when the first robot reaches the goal, so the flank robots stop ~1 m short: "
    "our FC path ratio (1.03) is below the study's 1.10.",
    "- **AFD** is in metres with slots 1 m apart; the study's units are unknown.",
    "- **R_FD** is paid at the episode end as -k_FD times the *sum* over steps of the "
    "robots' mean slot distance: the study's reported mean rewards (FC, exp. 5/6) "
    "only add up with a sum, not with a mean.",
    "- **Algorithm 2's clip** is read as a rescale to norm 1 (the study writes "
    "clip(F, -1, 1) under ||F|| > 1).",
    "- **Collisions** are MuJoCo's frictionless soft contacts, not MPE's; a robot "
    "counts as colliding while its surface is within 1 mm of an obstacle or wall.",
    "- **Random worlds.** Our FC reaches the goal in every random world we drew, where "
    "the study's FC failed 9 % of the time (agents trapped between obstacles); our "
    "obstacle layouts keep a 0.4 m gap between obstacles and a clear start and goal.",
    "- **Training budgets** are far below what the study could spend (it does not say "
    "how much); we trained on a 2-core machine shared by the team, one seed each. "
    "Rows with fewer agent-steps are not a verdict on the algorithm.",
]


#: Runs tried and not kept (no model in the report), with what we saw.
NOTES = [
    "- A DDQN run on experiment 7 with 10-step returns (SB3 `n_steps=10`, a deviation "
    "tried to speed up credit assignment over ~550-step episodes) was stopped at "
    "79 000 agent-steps: its epsilon-greedy training episodes had stopped reaching the "
    "goal (1000-step truncations, path ratio 2.2). Its model is not in this report.",
    "- Runs marked 'continued from' resumed the saved model (PPO: weights and optimizer; "
    "DDQN: weights, with an empty replay buffer and exploration at its final 0.02), so "
    "their budget is the total of both legs and their wall time the sum.",
]


def _done_when(rows, trains=()) -> list[str]:
    get = {(r["experiment"], r["algorithm"]): r for r in rows}
    out = []
    fc7 = get.get((7, "fc"))
    if fc7:
        ok = (fc7["success_rate"] >= 0.95 and fc7["path_ratio"] <= 1.25
              and fc7["obstacle_collision_frequency"] <= 0.05)
        out.append(f"- FC on experiment 7 ({fc7['episodes']} episodes): success "
                   f"{_fmt(fc7['success_rate'], True)} (>= 95 %), path ratio "
                   f"{_fmt(fc7['path_ratio'])} (<= 1.25), OCF "
                   f"{_fmt(fc7['obstacle_collision_frequency'], True)} (<= 5 %): "
                   f"**{'met' if ok else 'missed'}**.")
    p2 = get.get((2, "ppo"))
    if p2:
        cut = -p2.get("iterations_to_goal_change", float("nan"))
        ok = p2["success_rate"] >= 0.95 and math.isfinite(cut) and cut >= 0.25
        out.append(f"- PPO on experiment 2: iterations to goal "
                   f"{_fmt(p2['iterations_to_goal'])} vs FC "
                   f"{_fmt(p2.get('fc_iterations_to_goal'))} (cut {_fmt(cut, True)}, "
                   f"target >= 25 %) at success {_fmt(p2['success_rate'], True)} "
                   f"(>= 95 %): **{'met' if ok else 'missed'}** (final model of "
                   f"`{p2['run']}`, the largest budget).")
        fc_it = p2.get("fc_iterations_to_goal", float("nan"))
        others = [f"`{r['run']}` ({_fmt(r['iterations_to_goal'])} iterations, success "
                  f"{_fmt(r['success_rate'], True)})" for r in rows
                  if r["experiment"] == 2 and r["algorithm"] == "ppo" and r is not p2
                  and r["success_rate"] >= 0.95 and r.get("iterations_to_goal_change",
                                                          0) <= -0.25]
        for t in trains:
            if t.get("experiment") == 2 and t.get("algo") == "ppo":
                others += [f"checkpoint {c['timesteps']} of `{t['tag']}` "
                           f"({_fmt(c['iterations_to_goal'])} iterations)"
                           for c in t.get("checkpoints", [])
                           if c["success_rate"] >= 0.95 and math.isfinite(fc_it)
                           and c["iterations_to_goal"] <= 0.75 * fc_it]
        if others:
            out.append("  Meeting it as well (picked after the fact): " + ", ".join(others)
                       + "; PPO's greedy policy still drifts between budgets at this scale.")
    d7, f7 = get.get((7, "ddqn")), get.get((7, "fc"))
    if d7 and f7:
        ok = (d7["success_rate"] >= 0.95 and d7["obstacle_collision_frequency"]
              <= f7["obstacle_collision_frequency"])
        out.append(f"- DDQN on experiment 7: success {_fmt(d7['success_rate'], True)} "
                   f"(>= 95 %), OCF {_fmt(d7['obstacle_collision_frequency'], True)} vs "
                   f"FC {_fmt(f7['obstacle_collision_frequency'], True)}: "
                   f"**{'met' if ok else 'missed'}** (final model of `{d7['run']}`).")
        for t in trains:
            if t.get("experiment") != 7 or t.get("algo") != "ddqn":
                continue
            good = [c for c in t.get("checkpoints", [])
                    if c["success_rate"] >= 0.95 and c["obstacle_collision_frequency"]
                    <= f7["obstacle_collision_frequency"]]
            if good:
                out.append(f"  Checkpoints of `{t['tag']}` that meet it (picked after the "
                           "fact, greedy, same episodes): " + ", ".join(
                               f"{c['timesteps']} agent-steps (success "
                               f"{_fmt(c['success_rate'], True)}, OCF "
                               f"{_fmt(c['obstacle_collision_frequency'], True)}, "
                               f"{_fmt(c['iterations_to_goal'])} iterations)" for c in good)
                           + "; DDQN's greedy policy is not stable across checkpoints.")
    return out


def _report_md(rows, trains, quick, seed, n_eps, eval_seed, wall, timings) -> str:
    lines = [
        "# Formation control (seed 002): reproduction",
        "",
        f"Command: `mjrescue reproduce formation{' --quick' if quick else ''} --seed {seed}`. "
        f"Machine: {machine_description()}. Wall time {wall:.0f} s.",
        "",
        f"Greedy evaluation: {n_eps} episodes per row in random worlds and for FC on "
        f"experiment 7; in the fixed worlds, where a deterministic policy repeats one "
        f"episode exactly, 5 for FC on experiments 1-6 and 10 for the learners; env "
        f"seeds {eval_seed}, "
        f"{eval_seed}+1, ...; learners act deterministically (PPO: the mean action, DQN: "
        "argmax).",
        "",
        "## Results beside the study's",
        "",
        "Ours / the study's (tables 4.2-4.5). PR path ratio, OCF obstacle collision "
        "frequency, AFD average formation displacement (ours in metres, the study's in "
        "its own units), Iter. iterations to goal, MR mean reward per robot-step, "
        "dMR change vs FC.",
        "",
        "| Exp | Alg. | agent-steps | PR | OCF | AFD | Success | Iter. | MR (dMR) | paper PR "
        "| paper OCF | paper Success | paper Iter. | paper MR |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = PAPER.get((r["experiment"], r["algorithm"]), {})
        dmr = r.get("mean_reward_change")
        mr = _fmt(r["mean_reward"]) + (f" ({dmr:+.2f})" if dmr is not None and
                                       math.isfinite(dmr) else "")
        lines.append(
            f"| {r['experiment']} | {r['algorithm']} | "
            f"{r['timesteps'] or '–'}{' ' + str(r['hp']) if r.get('hp') else ''} | "
            f"{_fmt(r['path_ratio'])} | "
            f"{_fmt(r['obstacle_collision_frequency'], True)} | "
            f"{_fmt(r['avg_formation_displacement'])} | {_fmt(r['success_rate'], True)} | "
            f"{_fmt(r['iterations_to_goal'])} | {mr} | {_fmt(p.get('path_ratio'))} | "
            f"{_fmt(p.get('obstacle_collision_frequency'), True)} | "
            f"{_fmt(p.get('success_rate'), True)} | {_fmt(p.get('iterations_to_goal'))} | "
            f"{_fmt(p.get('mean_reward'))} |")
    lines += ["", "## Done-when checks (issue 3)", ""]
    lines += _done_when(rows, trains)
    lines += ["", "## Training", "",
              "| run | agent-steps | seed | overrides | wall time (s) | agent-steps/s "
              "| training episodes | continued from |",
              "|---|---|---|---|---|---|---|---|"]
    for t in trains:
        lines.append(f"| `{t.get('tag', '')}` | {t['timesteps']} | {t['seed']} | "
                     f"{t.get('hp_overrides') or '–'} | {t['wall_time_s']} | "
                     f"{t['agent_steps_per_s']} | {t['train_episodes']} | "
                     f"{Path(t['resumed_from']).name if t.get('resumed_from') else '–'} |")
    curves = [t for t in trains if t.get("checkpoints")]
    if curves:
        lines += ["", "Greedy evaluation of the saved checkpoints (the rows above use the "
                  "final model only):", "",
                  "| run | agent-steps | success | iterations | OCF | MR |", "|---|---|---|---|---|---|"]
        for t in curves:
            for c in t["checkpoints"]:
                lines.append(f"| `{t['tag']}` | {c['timesteps']} | "
                             f"{_fmt(c['success_rate'], True)} | {_fmt(c['iterations_to_goal'])} | "
                             f"{_fmt(c['obstacle_collision_frequency'], True)} | "
                             f"{_fmt(c['mean_reward'])} |")
    lines += ["", "One parameter-shared SB3 model for all three robots "
              "(`mjrescue.envs.vec.make_vec_env`, one slot per robot). PPO: the study's "
              "n_steps 2048, 2 epochs, lambda 1, clip 0.15, c1 0.5, c2 0.1, lr 5e-4, "
              "gamma 0.99, 2x64 tanh (batch = a quarter of the rollout, Baselines' 4 "
              "minibatches). DDQN: `mjrescue.agents.ddqn.DoubleDQN`, 1x64 tanh, lr 5e-4, "
              "gamma 0.99, replay 50 000, batch 32, Baselines' deepq defaults otherwise "
              "(learning starts 1000, train every step, target update 500, exploration "
              "1 -> 0.02 over the first 10 %).", "",
              "## Figures", ""]
    for r in rows:
        e, a = r["experiment"], r["algorithm"]
        if a == "fc" and e in (2, 7, 8, 9):
            lines.append(f"- experiment {e}, fc: ![](figures/traj_exp{e}_fc.png) "
                         f"video `figures/exp{e}_fc.mp4`")
        elif a != "fc":
            lines.append(f"- experiment {e}, {a} (`{r['run']}`): "
                         f"![](figures/traj_{r['run']}.png) video `figures/{r['run']}.mp4`")
    lines += ["", "## Where we differ from the study, and why", "", *DIFFERENCES, ""]
    lines += ["## Notes on the runs", "", *NOTES, ""]
    lines += ["", "Timings (s): " + ", ".join(f"{k} {v}" for k, v in timings.items()), ""]
    return "\n".join(lines) + "\n"
