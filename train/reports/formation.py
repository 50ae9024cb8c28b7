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
import functools
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..registry import Preset, register_evaluator, register_preset, register_report
from ..runio import (atomic_write_text, machine_description, provenance, read_json, save_figure,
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
        import mjrescue.agents.formation.controllers  # noqa: F401  (registers "bb")

        self.name, self._act = name, None

    def reset(self, env) -> None:
        from mjrescue.agents.controllers import get_controller

        self._act = get_controller(self.name, env)

    def __call__(self, obs: dict) -> dict:
        return self._act(obs)


class _Model:
    """An SB3 model acting greedily for every active robot (parameter sharing)."""

    def __init__(self, model):
        import torch

        # one torch thread: a 64-unit MLP on 3 rows per step only loses to OpenMP's
        # barriers, badly so on a loaded machine
        torch.set_num_threads(1)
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


@register_evaluator("formation_v0", takes_names=True)
def evaluate_formation(env_kwargs: dict, policy, episodes: int = 50, seed: int = 0,
                       compare_fc: bool = True) -> dict:
    """The study's metrics for ``policy`` over ``episodes`` greedy episodes.

    ``policy``: a controller name (``"bb"`` is the FC baseline), a model path, an
    SB3 model, a policy object (``reset(env)``, ``__call__(obs)``) or a plain
    callable ``obs -> actions``. With ``compare_fc`` the FC baseline runs on the
    same env settings and seeds and ``mean_reward_change`` /
    ``iterations_to_goal_change`` (relative) are added.
    """
    from mjrescue.envs.formation.env import FormationParallelEnv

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
#: Learning-rate schedules for the ``lr_schedule`` entry of ``hp`` (PPO): ``linear``
#: anneals the learning rate from its value to 0 over the budget (SB3 calls the
#: schedule with the remaining progress, 1 -> 0). Not in the study.
LR_SCHEDULES = ("constant", "linear")


class LinearSchedule:
    """``lr0 * progress_remaining``: linear annealing to 0 (picklable for SB3's save)."""

    def __init__(self, lr0: float):
        self.lr0 = float(lr0)

    def __call__(self, progress_remaining: float) -> float:
        return self.lr0 * max(float(progress_remaining), 0.0)


def make_model(algo: str, venv, seed: int, hp: dict | None = None):
    """An SB3 learner with the study's hyper-parameters (``hp`` overrides; PPO also
    takes ``lr_schedule``, one of :data:`LR_SCHEDULES`).

    Sets torch to one thread: these 64-unit MLPs gain nothing from more, and on a
    shared machine extra threads only contend."""
    import torch
    from stable_baselines3 import DQN, PPO

    torch.set_num_threads(1)

    from mjrescue.agents.ddqn import DoubleDQN

    hp = dict(hp or {})
    schedule = hp.pop("lr_schedule", "constant")
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, "
                         f"got {schedule!r}")
    if algo == "ppo":
        kw = _ppo_kwargs()
        kw.update(hp)
        kw.setdefault("batch_size", max(kw["n_steps"] * venv.num_envs // 4, 8))
        cls = PPO
    elif algo in ("ddqn", "dqn-linear", "dqn"):
        if schedule != "constant":
            raise ValueError(f"lr_schedule {schedule!r} is only for ppo, not {algo!r}")
        kw = _dqn_kwargs(hidden=algo != "dqn-linear")
        cls = DQN if algo == "dqn" else DoubleDQN
    else:
        raise ValueError(f"unknown algo {algo!r}; valid: ppo, ddqn, dqn-linear, dqn")
    kw.update(hp)
    if schedule == "linear":
        kw["learning_rate"] = LinearSchedule(kw["learning_rate"])
    return cls("MlpPolicy", venv, seed=seed, verbose=0, device="cpu", **kw)


def _fixed_world(env_kwargs: dict) -> bool:
    return not env_kwargs.get("random_obstacles") and not env_kwargs.get("random_start_goal")


def train_formation(exp: int, algo: str, timesteps: int, seed: int, out: Path,
                    hp: dict | None = None, env_extra: dict | None = None,
                    resume_from: Path | None = None, checkpoint_every: int = 50_000,
                    eval_every: int = 0, eval_episodes: int | None = None,
                    eval_seed: int = 2000, keep_checkpoints: int = 0) -> dict:
    """Train one parameter-shared model on experiment ``exp``; writes ``model.zip``,
    ``train_log.csv`` (one row per training episode) and ``train.json``.

    ``resume_from``: a run folder of this function whose model trains on to a total
    of ``timesteps`` agent-steps (same learner and hyper-parameters; an off-policy
    learner starts with an empty replay buffer). ``checkpoint_every`` agent-steps the
    model is also saved to ``checkpoints/model_<steps>.zip`` (0: never), with
    ``checkpoints/latest.json`` naming the newest; ``keep_checkpoints`` > 0 keeps
    only that many on disk. A run folder that holds checkpoints but no
    ``train.json`` (the training was interrupted) continues from its newest
    checkpoint (PPO: weights, optimizer, step counter; the env starts a fresh
    episode, so the run is not bit-identical to an uninterrupted one).

    ``eval_every`` > 0: every that many agent-steps (and at the end) the model is
    evaluated greedily (``eval_episodes`` episodes from env seed ``eval_seed``;
    default 1 in a fixed world, where a greedy episode is deterministic, else 5)
    into ``evals.csv``; the model with the highest mean reward so far is saved
    as ``best_model.zip`` (ties keep the earlier) and named in ``train.json``
    under ``best``."""
    import torch

    from mjrescue.envs.formation.env import FormationParallelEnv
    from mjrescue.envs.vec import make_vec_env
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = env_kwargs_for(exp, algo, **(env_extra or {}))
    if eval_episodes is None:
        eval_episodes = 1 if _fixed_world(env_kwargs) else 5
    venv = make_vec_env(lambda: FormationParallelEnv(**env_kwargs), n_copies=1)
    venv.seed(seed)
    start_info = None
    ck_dir = out / "checkpoints"
    latest_path = ck_dir / "latest.json"
    rows: list[dict] = []
    evals: list[dict] = []
    log_path, evals_path = out / "train_log.csv", out / "evals.csv"
    wall_before, continued = 0.0, None
    if resume_from is None and latest_path.exists() and not (out / "train.json").exists():
        # an interrupted run of this folder: on from its newest checkpoint
        latest = json.loads(latest_path.read_text())
        model = load_model(algo, ck_dir / latest["model"], env=venv)
        model.set_random_seed(seed + int(model.num_timesteps))
        wall_before = float(latest["wall_s"])
        start_info = latest.get("start_info")
        resume_from = Path(latest["resumed_from"]) if latest.get("resumed_from") else None
        n = int(model.num_timesteps)
        rows = [r for r in _read_rows(log_path) if int(r["timesteps"]) <= n]
        evals = [r for r in _read_rows(evals_path) if int(r["timesteps"]) <= n]
        continued = n
        if algo != "ppo":
            model.learning_starts = model.num_timesteps + model.learning_starts
    elif resume_from is not None:
        resume_from = Path(resume_from)
        start_info = json.loads((resume_from / "train.json").read_text())
        model = load_model(algo, resume_from / "model.zip", env=venv)
        if algo != "ppo":
            model.learning_starts = model.num_timesteps + model.learning_starts
    else:
        model = make_model(algo, venv, seed, hp)
    t0 = time.time()
    best = max(evals, key=lambda r: r["mean_reward"]) if evals else None

    def wall_now() -> float:
        return wall_before + time.time() - t0

    def evaluate_now(m) -> None:
        nonlocal best
        n = int(m.num_timesteps)
        if evals and int(evals[-1]["timesteps"]) == n:
            return
        res = evaluate_formation(env_kwargs, m, eval_episodes, eval_seed, compare_fc=False)
        row = {"timesteps": n, "wall_s": round(wall_now(), 1),
               **{k: res[k] for k in ("success_rate", "iterations_to_goal", "mean_reward",
                                      "path_ratio", "obstacle_collision_frequency",
                                      "avg_formation_displacement")}}
        evals.append(row)
        if best is None or row["mean_reward"] > best["mean_reward"]:
            best = row
            save_model(m, out / "best_model.zip")
        _write_rows(evals_path, evals)

    class _Log(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                ep = info.get("episode")
                if ep is not None:
                    rows.append({"timesteps": int(self.num_timesteps),
                                 "wall_s": round(wall_now(), 2),
                                 **{k: ep[k] for k in ("r", "l", "success", "path_ratio",
                                                       "obstacle_collision_frequency",
                                                       "mean_reward") if k in ep}})
                    if len(rows) % 5 == 0:
                        _write_rows(log_path, rows)
            if eval_every and self.num_timesteps >= self._next_eval:
                self._next_eval += eval_every
                evaluate_now(self.model)
            return True

        def _on_rollout_start(self) -> None:
            # after the previous update: no collected experience is double-counted
            if checkpoint_every and self.num_timesteps >= self._next_ckpt:
                self._next_ckpt = (self.num_timesteps // checkpoint_every + 1) \
                    * checkpoint_every
                self._checkpoint()

        def _checkpoint(self) -> None:
            n = int(self.num_timesteps)
            ck_dir.mkdir(exist_ok=True)
            name = f"model_{n}.zip"
            save_model(self.model, ck_dir / name)
            _write_rows(log_path, rows)
            write_json(latest_path, {"model": name, "timesteps": n, "wall_s": wall_now(),
                                     "start_info": start_info,
                                     "resumed_from": str(resume_from) if resume_from
                                     else None})
            if keep_checkpoints:
                ck = sorted(ck_dir.glob("model_*.zip"), key=lambda p: int(p.stem.split("_")[1]))
                for p in ck[:-keep_checkpoints]:
                    p.unlink(missing_ok=True)

        _next_ckpt = (int(model.num_timesteps) // checkpoint_every + 1) * checkpoint_every \
            if checkpoint_every else 0
        _next_eval = (int(model.num_timesteps) // eval_every + 1) * eval_every \
            if eval_every else 0

    remaining = int(timesteps) - int(model.num_timesteps)
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=_Log(),
                    reset_num_timesteps=resume_from is None and continued is None)
    if eval_every:
        evaluate_now(model)
    wall = wall_now()
    if start_info is not None:
        wall += float(start_info["wall_time_s"])
    _write_rows(log_path, rows)
    save_model(model, out / "model.zip")
    info = {"experiment": exp, "algo": algo, "timesteps": int(model.num_timesteps),
            "seed": seed, "wall_time_s": round(wall, 1), "train_episodes": len(rows),
            "agent_steps_per_s": round(model.num_timesteps / max(wall, 1e-9), 1),
            "env_kwargs": env_kwargs, "hp_overrides": hp or {},
            "resumed_from": str(resume_from) if resume_from else None,
            "continued_from_checkpoint": continued,
            "machine": machine_description(), "load_avg": _load_avg()}
    if eval_every:
        info["eval"] = {"every": eval_every, "episodes": eval_episodes, "seed": eval_seed}
        info["best"] = {k: best[k] for k in ("timesteps", "mean_reward",
                                             "iterations_to_goal", "success_rate")}
    write_json(out / "train.json", info)
    venv.close()
    return info


def _load_avg() -> list[float] | None:
    import os

    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(f)]


def _num(v: str):
    if isinstance(v, str) and v.lstrip("-").isdigit():
        return int(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return v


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

    from mjrescue.envs.formation.env import FormationConfig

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
    from mjrescue.envs.formation.env import FormationParallelEnv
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

#: What the full report trains. Sized for a shared 2-core machine; the study's
#: budgets are not given. An entry: (experiment, algo, agent-steps, hyper-parameter
#: overrides or None[, seed offset]); the training seed is the report's ``--seed``
#: plus the offset (default 0).
FULL_PLAN: tuple[tuple, ...] = (
    (2, "ppo", 300_000, None),
    (2, "ppo", 600_000, None),
    (2, "ppo", 800_000, None),
    (2, "ppo", 1_200_000, {"lr_schedule": "linear"}, 0),
    (2, "ppo", 1_200_000, {"lr_schedule": "linear"}, 1),
    (2, "ppo", 1_200_000, {"lr_schedule": "linear"}, 2),
    # ablation, added after the annealed runs had finished: the study's constant lr
    # with the same budget and periodic evaluation (does not decide)
    (2, "ppo", 1_200_000, {"lr_schedule": "constant"}, 0),
    (7, "ddqn", 150_000, None),
    (7, "ddqn", 300_000, None),
)
QUICK_PLAN: tuple[tuple, ...] = (
    (2, "ppo", 1_536, {"lr_schedule": "linear", "n_steps": 256}, 0),
    (7, "ddqn", 1_200, None),
)
#: The PPO done-when rule, fixed (2026-12-13, 11:40 UTC) before any of its runs had a
#: result: the exp-2 PPO entries of the plan with this budget and these overrides
#: decide, each by its *final* model; met when every one reaches >= 95 % success and
#: the median of their iterations to goal is at most 75 % of FC's. Best-by-evaluation
#: models and the other runs are shown beside it and do not decide.
PPO_RULE = {"full": (1_200_000, {"lr_schedule": "linear"}),
            "quick": (1_536, {"lr_schedule": "linear", "n_steps": 256})}

#: Source files whose code defines a formation episode: their hash is part of every
#: evaluation-cache key, so a changed env (or controller) is evaluated afresh.
EPISODE_SOURCES = ("mjrescue.envs.formation.env", "mjrescue.envs.formation.kernels",
                   "mjrescue.envs.base", "mjrescue.envs.sensing", "mjrescue.models.scene",
                   "mjrescue.models.builder", "mjrescue.envs.formation.behaviors",
                   "mjrescue.agents.formation.controllers")


@functools.lru_cache(maxsize=1)
def episode_code_hash() -> str:
    """SHA-1 (12 hex digits) of the :data:`EPISODE_SOURCES` files."""
    import hashlib
    import importlib.util

    h = hashlib.sha1()
    for name in EPISODE_SOURCES:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.origin:
            continue
        h.update(name.encode())
        h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()[:12]


def _plan_entry(entry: tuple) -> tuple[int, str, int, dict | None, int]:
    if len(entry) not in (4, 5):
        raise ValueError(f"plan entry must be (exp, algo, steps, hp[, seed offset]), got "
                         f"{entry!r}")
    exp, algo, steps, hp = entry[:4]
    return int(exp), str(algo), int(steps), (dict(hp) if hp else None), \
        int(entry[4]) if len(entry) == 5 else 0


def _train_kwargs(hp: dict | None, quick: bool) -> dict:
    """How a plan entry trains when its model is missing (as its committed run did)."""
    if quick:
        return dict(checkpoint_every=768, eval_every=768, keep_checkpoints=2)
    if hp and "lr_schedule" in hp:
        return dict(checkpoint_every=100_000, eval_every=50_000, keep_checkpoints=2)
    return dict(checkpoint_every=50_000)


def _record_once(env_kwargs, policy, seed, png: Path, mp4: Path, title: str,
                 quick: bool = False) -> None:
    """Trajectory map and video of one episode, unless both exist (runs are tagged).
    ``quick``: a small, sparse video (every 250th step at 160x160: software
    rendering costs ~0.5 s a frame on the CPU)."""
    if Path(png).exists() and Path(mp4).exists():
        return
    kw = dict(env_kwargs)
    if quick:
        kw["render_size"] = (160, 160)
    record_episode(kw, policy, seed, png, mp4, title=title, frame_every=250 if quick else 2)


def _cached_eval(cache: dict, cache_path: Path, key: list, fn: Callable[[], dict]) -> dict:
    """``fn()`` unless ``key`` (with the episode code hash) is in the cache; the cache
    file is rewritten after every new evaluation, so an interrupted report keeps them.
    The keys used are listed in ``cache["__used__"]`` (not written) for pruning."""
    k = json.dumps([*key, episode_code_hash()], sort_keys=True)
    cache.setdefault("__used__", set()).add(k)
    if k not in cache:
        cache[k] = dict(fn())
        write_json(cache_path, {c: v for c, v in cache.items() if c != "__used__"},
                   exact=True)
    return dict(cache[k])


def _checkpoint_curve(exp: int, algo: str, mdir: Path, seed: int, episodes: int,
                      cache: dict | None = None, cache_path: Path | None = None) -> list:
    """A learning curve: the run's own periodic greedy evaluations (``evals.csv``)
    where it has them, else the greedy metrics of every saved checkpoint."""
    if (mdir / "evals.csv").exists():
        return [dict(r, timesteps=int(r["timesteps"]), source="evals.csv")
                for r in _read_rows(mdir / "evals.csv")]
    out = []
    ck = sorted((mdir / "checkpoints").glob("model_*.zip"),
                key=lambda p: int(p.stem.split("_")[1])) if (mdir / "checkpoints").exists() \
        else []
    for p in ck:
        def fn(p=p):
            return evaluate_formation(env_kwargs_for(exp, algo), load_model(algo, p),
                                      episodes, seed, compare_fc=False)
        res = (_cached_eval(cache, cache_path, [mdir.name, p.name, episodes, seed], fn)
               if cache is not None else fn())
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
    episode_code_hash.cache_clear()  # the sources as they are now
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
    cache = read_json(cache_path, exact=True) if cache_path.exists() else {}
    timings: dict[str, float] = {}
    entries = [_plan_entry(e) for e in plan]
    for exp in sorted(set(fc_exps) | {e[0] for e in entries}):
        t0 = time.time()
        kw = experiment_env_kwargs(exp)
        kw.pop("discrete", None)
        # FC in the fixed worlds of experiments 1-6 repeats one deterministic episode
        n = n_eps if (exp in (7, 8, 9) or quick) else min(n_eps, 5)
        res = _cached_eval(cache, cache_path, ["fc", exp, n, eval_seed, kw],
                           lambda: evaluate_formation(kw, "bb", n, eval_seed,
                                                      compare_fc=False))
        fc_res[exp] = res
        timings[f"eval_fc_exp{exp}_s"] = round(time.time() - t0, 1)
        rows.append({"experiment": exp, "algorithm": "fc", **res,
                     "timesteps": 0, "train_wall_s": 0.0})
        if exp in (2, 7, 8, 9):
            _record_once(kw, "bb", eval_seed, fig_dir / f"traj_exp{exp}_fc.png",
                         fig_dir / f"exp{exp}_fc.mp4", title=f"FC, experiment {exp}",
                         quick=quick)
    trains = []
    for exp, algo, steps, hp, offset in entries:
        tseed = seed + offset
        tag = run_tag(exp, algo, steps, tseed, hp)
        mdir = models_dir / tag
        t0 = time.time()
        if (mdir / "model.zip").exists() and (mdir / "train.json").exists():
            info = json.loads((mdir / "train.json").read_text())
        else:
            # a run folder left by an interrupted report continues from its checkpoint
            info = train_formation(exp, algo, steps, tseed, mdir, hp=hp,
                                   **_train_kwargs(hp, quick))
            timings[f"train_{tag}_s"] = round(time.time() - t0, 1)
        info["tag"] = tag
        info["checkpoints"] = _checkpoint_curve(exp, algo, mdir, eval_seed,
                                                1 if exp <= 7 or exp == 10 else 5,
                                                cache, cache_path)
        trains.append(info)
        kw = env_kwargs_for(exp, algo)
        # a greedy learner in a fixed world repeats one deterministic episode
        n = n_eps if (quick or not _fixed_world(kw)) else min(n_eps, 10)
        kinds = ["final"] + (["best"] if (mdir / "best_model.zip").exists() else [])
        for kind in kinds:
            t0 = time.time()
            path = mdir / ("model.zip" if kind == "final" else "best_model.zip")
            res = _cached_eval(cache, cache_path, [tag, kind, n, eval_seed],
                               lambda path=path: evaluate_formation(
                                   kw, load_model(algo, path), n, eval_seed,
                                   compare_fc=False))
            # FC is the zero residual: the same robots in the discrete and continuous env
            _add_change(res, fc_res[exp])
            timings[f"eval_{tag}_{kind}_s"] = round(time.time() - t0, 1)
            best_at = (info.get("best") or {}).get("timesteps") if kind == "best" else None
            rows.append({"experiment": exp, "algorithm": algo, **res, "run": tag, "hp": hp,
                         "model": kind, "selected_at": best_at, "budget": steps,
                         "timesteps": best_at if kind == "best" else info["timesteps"],
                         "train_seed": tseed, "train_wall_s": info["wall_time_s"]})
            name = tag if kind == "final" else f"{tag}-best"
            _record_once(kw, path, eval_seed, fig_dir / f"traj_{name}.png",
                         fig_dir / f"{name}.mp4", quick=quick,
                         title=f"{algo.upper()}, experiment {exp} ({kind} model, "
                               f"{rows[-1]['timesteps']} agent-steps"
                               f"{', ' + str(hp) if hp else ''}, seed {tseed})")
    # the cache keeps what this report used: stale keys (other code, runs) are dropped
    used = cache.pop("__used__", set())
    write_json(cache_path, {k: v for k, v in cache.items() if k in used}, exact=True)
    rule_steps, rule_hp = PPO_RULE["quick" if quick else "full"]
    for r in rows:
        r["rule"] = bool(r["algorithm"] == "ppo" and r["experiment"] == 2
                         and r.get("model") == "final" and r.get("budget") == rule_steps
                         and (r.get("hp") or {}) == rule_hp)
    _plot_curves([t for t in trains if t.get("algo") == "ppo" and t.get("experiment") == 2
                  and t.get("checkpoints")], fc_res.get(2), fig_dir / "ppo_exp2_curves.png")
    cols = ["experiment", "algorithm", *METRICS, "mean_reward_change",
            "iterations_to_goal_change", "episodes", "mean_episode_len", "timesteps",
            "train_wall_s", "run", "model", "train_seed", "rule"]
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
                if r.get("model") == "best":
                    metrics[f"{name}-best_{m}"] = float(v)
                    continue
                metrics[f"{name}_{m}"] = float(v)
                # the last final model of an (experiment, algo) also under a short name
                metrics[f"exp{r['experiment']}_{r['algorithm']}_{m}"] = float(v)
    metrics.update(_ppo_rule_summary(rows))
    return metrics


DIFFERENCES = [
    "- **World scale and speed.** The study (built on MPE) gives no units. Ours: a "
    "10 m arena, 0.5 m obstacles (14 = 11 % of the floor), robots of 0.1 m and 1 kg, "
    "beta = 0.75 per 0.1 s step (MPE's damping), sensor range 1 m. The force gear "
    "(1.3 N, terminal speed 0.45 m/s) and the fixed layout (`layout_seed=1`, the "
    "closest of seeds 0-15) were calibrated so that FC on the fixed world needs the "
    "study's ~549 steps with ~2 % obstacle contact.",
    "- **Behavior gains are ours** (`mjrescue.envs.formation.behaviors.BBParams`); the "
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
    "- **PPO learning rate.** The study's PPO keeps lr 5e-4 constant; our runs with "
    "`lr_schedule linear` anneal it linearly to 0 over the budget (SB3 schedule; the "
    "other hyper-parameters are the study's). With the study's entropy coefficient "
    "(0.1) the policy's standard deviation grows steadily (1.24 at 300k, 1.48 at 600k, "
    "1.65 at 800k agent-steps in the constant-lr run, on actions in [-1, 1]) and the "
    "greedy (mean) policy drifts between budgets (436, 411, 470 iterations). Annealing "
    "lets the final model settle instead of being a snapshot of the drift: the three "
    "annealed runs end at a standard deviation of 1.40-1.44, and their last four "
    "evaluations (the last ~150 000 agent-steps) span 333-335, 361-375 and 340-342 "
    "iterations. The constant-lr ablation with the same budget (seed 0) also ends "
    "below the target (346) but spans 330-360 over its last four evaluations with a "
    "standard deviation of 1.96: most of the gain over the 300k-800k runs is the "
    "larger budget, annealing makes the final model steadier. The constant-lr runs "
    "are kept as rows.",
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
    "- **The PPO rule and its timing.** The three annealed runs were started at 11:37 "
    "UTC (one process, seeds one after another); the rule (`PPO_RULE` in "
    "`mjrescue.train.reports.formation`: final models of all three seeds decide, every seed "
    ">= 95 % success, median iterations <= 75 % of FC's) was written about two minutes "
    "later, when seed 0 had reached ~200 000 agent-steps (greedy 454 iterations) and "
    "no run had finished, and committed with the code (f259469) before seeds 1 and 2 "
    "had results.",
    "- **Constant-lr ablation.** `exp2-ppo-s0-t1200000-lr_scheduleconstant` (the study's "
    "constant lr, seed 0, the same budget and periodic evaluation as the annealed runs) "
    "was added to the plan at 12:19 UTC, after the annealed runs had finished, to see "
    "whether annealing or the larger budget made the difference. It does not decide.",
    "- **Throughput.** The constant-lr runs logged 200-325 agent-steps/s while several "
    "trainings shared the two cores. Alone this config runs at ~1.6k agent-steps/s "
    "(cProfile of 12 288 agent-steps: 7.9 s in `learn`, of it env steps 3.6 s, policy "
    "forward 2.7 s, the two PPO epochs 0.6 s; torch at one thread); no waste in the "
    "training loop (checkpoints and evaluations cost about 1 %). `BatchedVecEnv` with one "
    "copy gives the same trajectories (bit-identical over 3000 random steps) but steps "
    "slower here (2.4k vs 4.1k env agent-steps/s), and more copies would change the "
    "study's one-env rollouts, so training keeps the single env. The annealed runs "
    "logged ~1.0k agent-steps/s with the team's other work beside them.",
    "- Runs marked 'continued from' resumed the saved model (PPO: weights and optimizer; "
    "DDQN: weights, with an empty replay buffer and exploration at its final 0.02), so "
    "their budget is the total of both legs and their wall time the sum.",
]


def _ppo_rule_summary(rows) -> dict[str, float]:
    """The PPO done-when figures of :data:`PPO_RULE` (empty when no row decides)."""
    rule = [r for r in rows if r.get("rule")]
    fc = next((r for r in rows if r["experiment"] == 2 and r["algorithm"] == "fc"), None)
    if not rule or fc is None:
        return {}
    its = np.array([r["iterations_to_goal"] if math.isfinite(r["iterations_to_goal"])
                    else np.inf for r in rule], dtype=float)
    med = float(np.median(its))
    fc_it = float(fc["iterations_to_goal"])
    cut = 1.0 - med / fc_it if math.isfinite(med) and fc_it > 0 else float("nan")
    min_succ = float(min(r["success_rate"] for r in rule))
    ok = min_succ >= 0.95 and math.isfinite(cut) and cut >= 0.25
    return {"exp2_ppo_rule_runs": float(len(rule)),
            "exp2_ppo_rule_median_iterations_to_goal": med if math.isfinite(med)
            else float("nan"),
            "exp2_ppo_rule_iterations_cut": cut, "exp2_ppo_rule_min_success_rate": min_succ,
            "exp2_ppo_rule_met": float(ok)}


def _done_when(rows, trains=()) -> list[str]:
    get = {(r["experiment"], r["algorithm"]): r for r in rows if r.get("model") != "best"}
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
    summ = _ppo_rule_summary(rows)
    fc2 = get.get((2, "fc"))
    if summ and fc2:
        rule = [r for r in rows if r.get("rule")]
        fc_it = fc2["iterations_to_goal"]
        per = ", ".join(f"seed {r['train_seed']}: {_fmt(r['iterations_to_goal'])} "
                        f"(cut {_fmt(-r.get('iterations_to_goal_change', float('nan')), True)}"
                        f", success {_fmt(r['success_rate'], True)}, OCF "
                        f"{_fmt(r['obstacle_collision_frequency'], True)})" for r in rule)
        ok = bool(summ["exp2_ppo_rule_met"])
        out.append(
            f"- PPO on experiment 2: median iterations to goal "
            f"{_fmt(summ['exp2_ppo_rule_median_iterations_to_goal'])} vs FC {_fmt(fc_it)} "
            f"(cut {_fmt(summ['exp2_ppo_rule_iterations_cut'], True)}, target >= 25 %), "
            f"lowest success {_fmt(summ['exp2_ppo_rule_min_success_rate'], True)} "
            f"(>= 95 %): **{'met' if ok else 'missed'}**. Final models of "
            f"{', '.join('`' + r['run'] + '`' for r in rule)}: {per}.")
        out.append(
            "  The rule, fixed when these runs had just started (see the notes): the "
            "final model (not a "
            "selected checkpoint) of each planned seed of the linearly annealed run, "
            "greedy on the report's episodes; met when every seed reaches >= 95 % "
            "success and the median of their iterations to goal is <= 75 % of FC's. "
            "The rows below do not decide.")
        best = [r for r in rows if r["experiment"] == 2 and r["algorithm"] == "ppo"
                and r.get("model") == "best"]
        if best:
            out.append(
                "  Best-by-evaluation models of the same runs (kept during training by "
                "greedy mean reward; in this deterministic fixed world the selection "
                "episode is the report's episode, so these are selected on the test "
                "episode and are optimistic): " + ", ".join(
                    f"`{r['run']}` at {r['selected_at']} agent-steps "
                    f"{_fmt(r['iterations_to_goal'])} iterations (success "
                    f"{_fmt(r['success_rate'], True)})" for r in best) + ".")
        others = [r for r in rows if r["experiment"] == 2 and r["algorithm"] == "ppo"
                  and not r.get("rule") and r.get("model") != "best"]
        if others:
            out.append("  Other PPO runs (final models): " + ", ".join(
                f"`{r['run']}` {_fmt(r['iterations_to_goal'])} iterations (cut "
                f"{_fmt(-r.get('iterations_to_goal_change', float('nan')), True)}, success "
                f"{_fmt(r['success_rate'], True)})" for r in others) + ".")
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


def _hp_label(hp: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(hp.items()))


def _plot_curves(trains: list[dict], fc: dict | None, path: Path) -> Path | None:
    """Iterations to goal and success of the PPO runs' learning curves, FC beside."""
    if not trains:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for t in trains:
        c = t["checkpoints"]
        x = [r["timesteps"] for r in c]
        axes[0].plot(x, [r["iterations_to_goal"] for r in c], marker=".", label=t["tag"])
        axes[1].plot(x, [r["success_rate"] for r in c], marker=".", label=t["tag"])
    if fc is not None and math.isfinite(fc["iterations_to_goal"]):
        axes[0].axhline(fc["iterations_to_goal"], color="k", lw=1, label="FC")
        axes[0].axhline(0.75 * fc["iterations_to_goal"], color="k", ls="--", lw=1,
                        label="75 % of FC")
    axes[0].set_ylabel("iterations to goal (greedy)")
    axes[1].set_ylabel("success (greedy)")
    for ax in axes:
        ax.set_xlabel("agent-steps")
    axes[0].legend(fontsize=6)
    fig.suptitle("PPO, experiment 2: greedy evaluations during training", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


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
        "argmax). Evaluations are cached in `eval_cache.json` under the hash of the "
        f"episode code (`{episode_code_hash()}`, env, sensing, scene and controller "
        "sources), so a changed env is evaluated afresh.",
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
        alg = r["algorithm"] + (" (best)" if r.get("model") == "best" else "")
        steps = f"{r['timesteps'] or '–'}{' ' + _hp_label(r['hp']) if r.get('hp') else ''}"
        if r.get("train_seed") not in (None, seed):
            steps += f" s{r['train_seed']}"
        lines.append(
            f"| {r['experiment']} | {alg} | {steps} | "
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
              "| training episodes | continued from | load average at the end |",
              "|---|---|---|---|---|---|---|---|---|"]
    for t in trains:
        load = t.get("load_avg")
        lines.append(f"| `{t.get('tag', '')}` | {t['timesteps']} | {t['seed']} | "
                     f"{t.get('hp_overrides') or '–'} | {t['wall_time_s']} | "
                     f"{t['agent_steps_per_s']} | {t['train_episodes']} | "
                     f"{Path(t['resumed_from']).name if t.get('resumed_from') else '–'} | "
                     f"{' / '.join(str(x) for x in load) if load else '–'} |")
    ev = next((t["eval"] for t in trains if t.get("eval")), None)
    if ev:
        lines += ["", f"Runs with an `evals.csv` were evaluated greedily every {ev['every']} "
                  f"agent-steps during training ({ev['episodes']} episode(s) from env seed "
                  f"{ev['seed']}; the model with the highest mean reward kept as "
                  "`best_model.zip`). Learning curves: ![](figures/ppo_exp2_curves.png)"]
    curves = [t for t in trains if t.get("checkpoints")]
    if curves:
        lines += ["", "Greedy evaluation of the saved checkpoints, or for runs with "
                  "`evals.csv` of their periodic evaluations (every 200 000 agent-steps and "
                  "the last four; the figure has them all):", "",
                  "| run | agent-steps | success | iterations | OCF | MR |",
                  "|---|---|---|---|---|---|"]
        for t in curves:
            cks = t["checkpoints"]
            if cks and cks[0].get("source") == "evals.csv":
                # the periodic evaluations: every 200 000 agent-steps and the last ones
                cks = [c for c in cks if c["timesteps"] % 200_000 < 50_000
                       or c is cks[-1] or c["timesteps"] >= cks[-1]["timesteps"] - 150_000]
            for c in cks:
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
            name = r["run"] + ("-best" if r.get("model") == "best" else "")
            lines.append(f"- experiment {e}, {a} (`{r['run']}`, {r.get('model', 'final')} "
                         f"model): ![](figures/traj_{name}.png) video `figures/{name}.mp4`")
    lines += ["", "## Where we differ from the study, and why", "", *DIFFERENCES, ""]
    lines += ["## Notes on the runs", "", *NOTES, ""]
    lines += ["", "Timings (s): " + ", ".join(f"{k} {v}" for k, v in timings.items()), ""]
    return "\n".join(lines) + "\n"
