"""Formation control: presets, the study's metrics, training runs, figures, report.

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

from .. import trainer
from ..factory import ControllerPolicy, SB3Policy, load_policy
from ..registry import Preset, register_evaluator, register_preset
from ..runio import provenance, read_json, save_figure, write_json
from .toolkit import ReportRun, study_report, write_csv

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


#: Env copies of a formation preset's training VecEnv: ``BatchedVecEnv`` steps them
#: in one MuJoCo rollout call per step (``vec="batched"``), 3 robots each, so a
#: VecEnv step collects ``3 * TRAIN_COPIES`` agent-steps.
TRAIN_COPIES = 8
#: PPO's rollout per copy. The study's PPO collects l = 2048 steps of the 3-robot
#: env per update (6144 agent-samples with parameter sharing); 8 copies x 256 steps
#: are the same 2048 env steps, n_steps * n_envs = 256 * 24 = 6144 samples, and
#: ``n_minibatches=4`` keeps the minibatch at 1536. (A rollout now spans 256 steps of
#: an episode instead of 2048, so GAE bootstraps from the value more often.)
PPO_N_STEPS = 2048 // TRAIN_COPIES
#: The DQN family: the study takes one gradient step per step of its one env (3
#: transitions with parameter sharing, ``train_freq=1``); with ``TRAIN_COPIES``
#: copies a VecEnv step collects ``TRAIN_COPIES`` times as many transitions, so
#: ``gradient_steps_per_copy=1`` (gradient_steps = n_copies at train time) keeps one
#: gradient step per 3 transitions, whatever ``--n-copies`` says.
DQN_BATCH_KWARGS = {"gradient_steps_per_copy": 1}

for _exp in TABLE:
    _fo, _fs, _ka, _kg, _ko, _kf = TABLE[_exp]
    _world = ("fixed" if _fo else "random") + " obstacles, " + \
        ("fixed" if _fs else "random") + " start/goal"
    if _exp >= 10:
        _algos = {"ddqn": {**_dqn_kwargs(hidden=False), **DQN_BATCH_KWARGS}}
        _default = "ddqn"
        _what = "DDQN without hidden layer (table 3.2)"
    else:
        _algos = {"ppo": {**_ppo_kwargs(), "n_steps": PPO_N_STEPS, "n_minibatches": 4},
                  "ddqn": {**_dqn_kwargs(), **DQN_BATCH_KWARGS},
                  "dqn": {**_dqn_kwargs(), **DQN_BATCH_KWARGS}}
        _default = "ppo"
        _what = "table 3.1"
    register_preset(Preset(
        name=f"formation-exp{_exp}",
        description=(f"formation study exp. {_exp} ({_what}): {_world}, k_ARG={_ka} "
                     f"k_GRG={_kg} k_OC={_ko} k_FD={_kf}"),
        env_id=ENV_ID,
        env_kwargs=experiment_env_kwargs(_exp),
        algo=_default,
        algo_kwargs=_algos,
        algo_env_kwargs={a: {"discrete": True} for a in _algos if a in DISCRETE_ALGOS},
        timesteps=300_000,
        n_copies=TRAIN_COPIES,
        vec="batched",
        tags=("formation", "formation-study"),
    ))


def env_kwargs_for(exp: int, algo: str, **extra) -> dict:
    """The env settings of experiment ``exp`` for learner ``algo`` (discrete for DQNs)."""
    kw = experiment_env_kwargs(exp)
    if algo in DISCRETE_ALGOS:
        kw["discrete"] = True
    kw.update(extra)
    return kw


# ---------------------------------------------------------------- policies
def _as_policy(policy) -> Any:
    """A policy object (``reset(env)``, ``__call__(obs)``) from a controller name, a
    model path or run folder, an SB3 model, a policy object or a plain callable."""
    if isinstance(policy, (str, Path)):
        if str(policy).endswith(".zip") or Path(policy).is_dir():
            return load_policy(policy)
        return ControllerPolicy(str(policy))
    if hasattr(policy, "predict") and hasattr(policy, "policy"):
        return SB3Policy(policy)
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
    last_pos = env.positions()
    power, noop, n_acts = 0.0, 0, 0
    while env.agents:
        acts = policy({a: obs[a] for a in env.agents})
        for act in acts.values():
            power, noop = _action_use(act, power, noop)
        n_acts += len(acts)
        last_pos = env.positions()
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
        "action_power": power / max(n_acts, 1),
        "do_nothing_share": noop / max(n_acts, 1),
    }
    if out["success"] > 0:
        out["iterations_to_goal"] = float(env.steps)
    else:
        out["failure"] = failure_kind(last_pos, env.circles, env.config)
    if record:
        out["trajectory"] = np.array(traj)
        out["slots"] = np.array(slots)
        out["circles"] = env.circles.copy()
        out["goal"] = env.goal.copy()
    return out


def _action_use(act, power: float, noop: int) -> tuple[float, int]:
    """Add one residual action to the running action-power sum and do-nothing count.

    The study's section 4.2.3 reads exp. 9's learners as "stepping back": PPO "only
    used about 10 % of its action power" and DDQN "chose to do nothing about 80 % of
    the time". Power is the residual's norm after Algorithm 2's first clip (F_rl to
    norm 1), so 1 is full power; a discrete action is its force's norm (0 for
    do-nothing, 1 otherwise) and counts as do-nothing when it is action 0."""
    a = np.asarray(act)
    if a.ndim == 0 or a.size == 1:  # Discrete(5): 0 is the study's do-nothing
        k = int(a.reshape(-1)[0])
        return power + (0.0 if k == 0 else 1.0), noop + (k == 0)
    n = float(np.linalg.norm(a.astype(np.float64)))
    return power + min(n, 1.0), noop + (n == 0.0)


#: failure classes of :func:`failure_kind`; the first two are the study's kinds
FAILURE_KINDS = ("between_obstacles", "at_wall", "at_one_obstacle", "open_space")


def failure_kind(pos: np.ndarray, circles: np.ndarray, config) -> str:
    """Where a failed episode's formation got stuck, from the robots' last positions.

    A robot is *at* an obstacle or wall when the gap from its surface is within the
    avoid-obstacle sphere of influence (``bb.obstacle_sphere``), where that behaviour
    pushes it back. ``between_obstacles``: some robot is at two or more obstacles
    (the study's Figure 4.4a, "an agent gets trapped between two obstacles and
    cannot move to its formation position or towards the goal"); ``at_wall``: some
    robot is at a border wall (a formation stuck at a wall); ``at_one_obstacle``:
    some robot is at one obstacle; ``open_space``: none is at anything.
    """
    c = config
    S = c.bb.obstacle_sphere
    L = c.arena_size
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 2)
    circ = np.asarray(circles, dtype=np.float64).reshape(-1, 2)
    if len(circ):
        gap = np.linalg.norm(pos[:, None] - circ[None], axis=2) - c.obstacle_radius - \
            c.agent_radius
        n_at = (gap <= S).sum(axis=1)
    else:
        n_at = np.zeros(len(pos), dtype=int)
    wall = np.minimum(pos, L - pos).min(axis=1) - c.agent_radius <= S
    if (n_at >= 2).any():
        return "between_obstacles"
    if wall.any():
        return "at_wall"
    if (n_at >= 1).any():
        return "at_one_obstacle"
    return "open_space"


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
        "action_power": float(np.mean([e.get("action_power", 0.0) for e in episodes])),
        "do_nothing_share": float(np.mean([e.get("do_nothing_share", 0.0)
                                           for e in episodes])),
    }
    fails = [e.get("failure") for e in episodes if e["success"] <= 0]
    for k in FAILURE_KINDS:
        out[f"failures_{k}"] = float(sum(f == k for f in fails))
    return out


#: FC's results per (settings, episodes, seed, episode code): the baseline of every
#: evaluation during training is computed once per process.
_FC_MEMO: dict[str, dict] = {}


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
        key = json.dumps([fc_kwargs, episodes, seed, episode_code_hash()], sort_keys=True,
                         default=str)
        if key not in _FC_MEMO:  # FC's episodes are a function of the settings and seeds
            _FC_MEMO[key] = evaluate_formation(fc_kwargs, "bb", episodes, seed,
                                               compare_fc=False)
        _add_change(out, _FC_MEMO[key])
    return out


def _add_change(out: dict, fc: dict) -> None:
    out["mean_reward_change"] = out["mean_reward"] - fc["mean_reward"]
    a, b = out["iterations_to_goal"], fc["iterations_to_goal"]
    out["iterations_to_goal_change"] = (a - b) / b if (math.isfinite(a) and math.isfinite(b)
                                                       and b > 0) else float("nan")
    out["fc_iterations_to_goal"] = b
    out["fc_mean_reward"] = fc["mean_reward"]


# ---------------------------------------------------------------- training
def _fixed_world(env_kwargs: dict) -> bool:
    return not env_kwargs.get("random_obstacles") and not env_kwargs.get("random_start_goal")


def _finished(run_dir: Path, steps: int) -> bool:
    m = run_dir / "metrics.json"
    return (run_dir / "model.zip").exists() and m.exists() and \
        int(read_json(m).get("timesteps", 0)) >= steps


def train_run(exp: int, algo: str, steps: int, seed: int, run_dir: Path,
              hp: dict | None = None, **train_kwargs) -> dict:
    """Train one parameter-shared learner on experiment ``exp`` through the project
    trainer (:mod:`mjrescue.train.trainer`) into ``run_dir``: a finished run is reused,
    an interrupted one resumes from its newest checkpoint, else a fresh run starts.
    ``train_kwargs`` go to :func:`~mjrescue.train.trainer.resolve_config`.

    Returns the run's summary: metrics.json with the config's budget, seed, schedule."""
    run_dir = Path(run_dir)
    if not _finished(run_dir, steps):
        if (run_dir / "config.json").exists():
            trainer.resume(run_dir, progress=False)
        else:
            cfg = trainer.resolve_config(f"formation-exp{exp}", run_dir, algo=algo,
                                         timesteps=steps, seed=seed, progress=False,
                                         hp_overrides=hp, **train_kwargs)
            trainer.train(cfg)
    m = read_json(run_dir / "metrics.json")
    tc = read_json(run_dir / "config.json")["train"]
    return {"experiment": exp, "algo": algo, "timesteps": int(m["timesteps"]), "seed": seed,
            "wall_time_s": m["wall_time_s"], "agent_steps_per_s": m["fps"],
            "train_episodes": m.get("train_episodes"), "hp_overrides": hp or {},
            "eval_every": tc.get("eval_every"), "eval_episodes": tc.get("eval_episodes"),
            "best": ({"timesteps": m["best_timesteps"], "mean_reward": m["best_mean_reward"]}
                     if "best_timesteps" in m else None),
            "continued_from": tc.get("continued_from")}


def train_trial(params: dict, seed: int) -> dict:
    """One plan entry as a trial of :func:`mjrescue.train.sweep.run_trials` (a worker
    process of the local pool, or a Ray task): :func:`train_run` into
    ``params["run_dir"]``; ``seed`` is the run's training seed."""
    exp, algo, steps = int(params["exp"]), str(params["algo"]), int(params["steps"])
    info = train_run(exp, algo, steps, int(seed), Path(params["run_dir"]),
                     hp=params.get("hp") or None,
                     **_train_kwargs(exp, bool(params.get("quick"))))
    return {"timesteps": info["timesteps"], "wall_time_s": info["wall_time_s"]}


def _train_missing(run: ReportRun, entries, models_dir: Path, seed: int,
                   quick: bool) -> dict[str, float]:
    """Train the plan's unfinished runs side by side on the report's backend (a
    process per core, or Ray), before the report evaluates them one by one; each
    run folder is its own cache (a finished run is skipped, a cut one resumes).
    Returns the wall time of each run trained here."""
    from ..sweep import Trial, run_trials

    trials = []
    for exp, algo, steps, hp, offset in entries:
        tag = run_tag(exp, algo, steps, seed + offset, hp)
        if not _finished(models_dir / tag, steps):
            trials.append(Trial(tag, {"exp": exp, "algo": algo, "steps": steps, "hp": hp,
                                      "run_dir": str(models_dir / tag), "quick": quick},
                                seed + offset))
    if not trials:
        return {}
    rows = run_trials(train_trial, trials, backend=run.backend, address=run.address,
                      workers=0 if quick else None, desc="training runs")
    return {f"train_{r['key']}_s": round(float(r["wall_time_s"]), 1) for r in rows}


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
    from mjrescue.envs.rendering import VIDEO_FPS, VIDEO_SIZE, write_mp4

    pol = _as_policy(policy)
    kw = dict(env_kwargs)
    if mp4 is not None:
        kw.setdefault("render_size", VIDEO_SIZE)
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
        write_mp4(frames, mp4, fps=VIDEO_FPS)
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

#: The grid's budgets in agent-steps (robot-steps; 3 per env iteration). The study
#: gives none (section 3.6 names the hyper-parameters, not the length of training),
#: so they were fixed before any run of this grid from short measured runs (PPO
#: ~6.9k, DDQN ~1.1k agent-steps/s through ``mjrescue train`` with the presets' 8
#: batched copies, start-up included) to fit the 63-run grid in about two hours of
#: two cores: PPO 600 000 agent-steps (200 000 iterations, ~98 updates of 2048
#: iterations), DDQN 150 000 (50 000 iterations and gradient steps: the replay
#: buffer of 50 000 filled three times). The grid's runs then trained at ~15-16k
#: (PPO) and ~1.8k (DDQN) agent-steps/s (runs.json).
GRID_BUDGET = {"ppo": 600_000, "ddqn": 150_000}
#: Training seeds of every grid row (offsets to the report's ``--seed``).
GRID_SEEDS = (0, 1, 2)


def _grid_plan() -> tuple[tuple, ...]:
    """Tables 4.2-4.5: exps 1-9 with PPO and DDQN, 10-11 DDQN without a hidden
    layer, each with :data:`GRID_SEEDS`; then the PPO success rule's runs
    (:data:`PPO_RULE`). Seed by seed, so a cut grid has whole seeds first."""
    plan: list[tuple] = []
    for off in GRID_SEEDS:
        for exp in range(1, 12):
            for algo in (("ppo", "ddqn") if exp <= 9 else ("ddqn",)):
                plan.append((exp, algo, GRID_BUDGET[algo], None, off))
    steps, hp = PPO_RULE["full"]
    plan += [(2, "ppo", steps, dict(hp), off) for off in GRID_SEEDS]
    plan += [(exp, "ddqn", BUDGET_CHECK_DDQN, None, 0) for exp in BUDGET_CHECK_EXPS]
    return tuple(plan)


#: A check added after the grid's results (so not part of any rule): the grid's DDQN
#: falls back during training in most cells; seed 0 of exps 2 (fixed world) and 8
#: (random start/goal) trained 4x longer asks whether more training changes that.
BUDGET_CHECK_DDQN = 600_000
BUDGET_CHECK_EXPS = (2, 8)


QUICK_PLAN: tuple[tuple, ...] = (
    (2, "ppo", 1_536, {"lr_schedule": "linear", "n_steps": 256}, 0),
    (7, "ddqn", 1_200, None),
)
#: The PPO success rule, fixed (2026-12-13, 11:40 UTC) before any of its runs had a
#: result: the exp-2 PPO entries of the plan with this budget and these overrides
#: decide, each by its *final* model; met when every one reaches >= 95 % success and
#: the median of their iterations to goal is at most 75 % of FC's. Best-by-evaluation
#: models and the other runs are shown beside it and do not decide.
PPO_RULE = {"full": (1_200_000, {"lr_schedule": "linear"}),
            "quick": (1_536, {"lr_schedule": "linear", "n_steps": 256})}

#: What the full report trains: an entry is (experiment, algo, agent-steps,
#: hyper-parameter overrides or None[, seed offset]); the training seed is the
#: report's ``--seed`` plus the offset (default 0).
FULL_PLAN: tuple[tuple, ...] = _grid_plan()

#: Source files whose code defines a formation episode: their hash is part of every
#: evaluation-cache key, so a changed env (or controller) is evaluated afresh.
EPISODE_SOURCES = ("mjrescue.envs.formation.env", "mjrescue.envs.formation.config",
                   "mjrescue.envs.formation.task", "mjrescue.envs.formation.engines",
                   "mjrescue.envs.formation.engines.kernels",
                   "mjrescue.envs.formation.engines.single",
                   "mjrescue.envs.formation.engines.single_kernels",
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


def _train_kwargs(exp: int, quick: bool) -> dict:
    """How a plan entry trains when its run is missing: greedy evaluations during
    training (one episode in a fixed world, where a greedy episode is deterministic,
    else 5), the best model by mean reward kept, the newest two checkpoints kept."""
    episodes = 1 if _fixed_world(experiment_env_kwargs(exp)) else 5
    every = 768 if quick else 50_000
    # quick runs keep one copy: their small budgets (n_steps=256 for 1 536 steps) then
    # still hold two PPO updates
    return dict(n_copies=1 if quick else None,
                checkpoint_every=every if quick else 100_000, eval_every=every,
                eval_episodes=episodes, keep_checkpoints=2, best_metric="mean_reward")


def _record_once(env_kwargs, policy, seed, png: Path, mp4: Path | None, title: str,
                 quick: bool = False) -> None:
    """Trajectory map and (``mp4`` not None) video of one episode, unless they exist
    (runs are tagged). ``quick``: a small, sparse video (every 250th step at 160x160:
    software rendering costs ~0.5 s a frame on the CPU)."""
    if Path(png).exists() and (mp4 is None or Path(mp4).exists()):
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


def _curve(run_dir: Path) -> list[dict]:
    """A learning curve: the run's greedy evaluations during training (metrics.csv)."""
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: (float(v) if v not in ("", None) else float("nan")) for k, v in r.items()}
                for r in csv.DictReader(f)]


def _ppo_rule_summary(rows) -> dict[str, float]:
    """The PPO rule's figures of :data:`PPO_RULE` (empty when no row decides)."""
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


def _fmt(v, pct=False):
    """A number for the report's tables: 3 significant digits, or a percentage."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{100 * v:.1f} %" if pct else (f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}")


@study_report("formation", "formation control: FC vs PPO / DDQN residuals, tables 4.2-4.5, "
                           "trajectory maps and videos")
def run_report(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
               plan: tuple | None = None, fc_experiments: tuple[int, ...] | None = None,
               episodes: int | None = None, models_dir: Path | None = None,
               run: ReportRun | None = None, **_: Any) -> dict:
    """Evaluate FC on the table's experiments, train (or reuse) the planned learners
    through the project trainer, evaluate them greedily, write report.md,
    results.csv, figures and videos.

    A run already trained into ``models_dir/exp{N}-{algo}-s{seed}-t{steps}/`` (same
    budget and seed) is reused, and an interrupted one resumes from its checkpoint,
    so the long trainings can run apart (``mjrescue train formation-expN`` into that
    folder trains the same run).
    """
    episode_code_hash.cache_clear()  # the sources as they are now
    out = run.out
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    plan = plan or (QUICK_PLAN if quick else FULL_PLAN)
    fc_exps = fc_experiments or ((2, 7) if quick else tuple(TABLE))
    n_eps = episodes or (3 if quick else RANDOM_WORLD_LEARNER_EPISODES)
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
        n = n_eps if (exp == 7 or quick) else min(n_eps, FIXED_WORLD_FC_EPISODES)
        if exp in (8, 9, 11) and not quick:
            n = max(n_eps, RANDOM_WORLD_FC_EPISODES)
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
    timings.update(_train_missing(run, entries, models_dir, seed, quick))
    trains = []
    for exp, algo, steps, hp, offset in entries:
        tseed = seed + offset
        tag = run_tag(exp, algo, steps, tseed, hp)
        mdir = models_dir / tag
        info = train_run(exp, algo, steps, tseed, mdir, hp=hp, **_train_kwargs(exp, quick))
        info["tag"] = tag
        info["curve"] = _curve(mdir)
        info["policy_std"] = _policy_std(mdir, algo)
        trains.append(info)
        kw = experiment_env_kwargs(exp)
        if algo in DISCRETE_ALGOS:
            kw["discrete"] = True
        # a greedy learner in a fixed world repeats one deterministic episode
        n = n_eps if (quick or not _fixed_world(kw)) else min(n_eps,
                                                                FIXED_WORLD_LEARNER_EPISODES)
        # the final model decides (the study reports "the final result ... using a
        # greedy policy", section 4.2.1); best_model.zip of a run is kept, not reported
        t0 = time.time()
        res = _cached_eval(cache, cache_path, [tag, "final", n, eval_seed],
                           lambda: evaluate_formation(kw, load_policy(mdir, algo), n,
                                                      eval_seed, compare_fc=False))
        # FC is the zero residual: the same robots in the discrete and continuous env
        _add_change(res, fc_res[exp])
        timings[f"eval_{tag}_s"] = round(time.time() - t0, 1)
        rows.append({"experiment": exp, "algorithm": algo, **res, "run": tag, "hp": hp,
                     "model": "final", "budget": steps, "timesteps": info["timesteps"],
                     "train_seed": tseed, "train_wall_s": info["wall_time_s"]})
        if offset == 0:
            video = exp in VIDEO_EXPERIMENTS and not hp
            _record_once(kw, mdir / "model.zip", eval_seed, fig_dir / f"traj_{tag}.png",
                         fig_dir / f"{tag}.mp4" if (video or quick) else None, quick=quick,
                         title=f"{_alg_label(exp, algo).upper()}, experiment {exp} "
                               f"({info['timesteps']} agent-steps"
                               f"{', ' + _hp_label(hp) if hp else ''}, seed {tseed})")
    t0 = time.time()
    calib = _sensitivity(cache, cache_path, quick, eval_seed)
    timings["sensitivity_s"] = round(time.time() - t0, 1)
    t0 = time.time()
    readings = _fd_readings(cache, cache_path)
    timings["fd_readings_s"] = round(time.time() - t0, 1)
    _plot_failures(fc_res, fig_dir / "fc_failures.png")
    # the cache keeps what this report used: stale keys (other code, runs) are dropped
    used = cache.pop("__used__", set())
    write_json(cache_path, {k: v for k, v in cache.items() if k in used}, exact=True)
    rule_steps, rule_hp = PPO_RULE["quick" if quick else "full"]
    for r in rows:
        r["rule"] = bool(r["algorithm"] == "ppo" and r["experiment"] == 2
                         and r.get("model") == "final" and r.get("budget") == rule_steps
                         and (r.get("hp") or {}) == rule_hp)
    _plot_curves([t for t in trains if t.get("algo") == "ppo" and t.get("experiment") == 2
                  and t.get("curve")], fc_res.get(2), fig_dir / "ppo_exp2_curves.png")
    cols = ["experiment", "algorithm", *METRICS, "mean_reward_change",
            "iterations_to_goal_change", "episodes", "mean_episode_len",
            *[f"failures_{k}" for k in FAILURE_KINDS], "action_power", "do_nothing_share",
            "budget", "timesteps", "train_wall_s", "run", "model", "train_seed", "rule"]
    write_csv(out / "results.csv", [{k: r.get(k, "") for k in cols} for r in rows], cols)
    summary = summarize_seeds(rows)
    write_csv(out / "summary.csv", summary, list(summary[0]) if summary else [])
    write_csv(out / "sensitivity.csv", calib, list(calib[0]) if calib else [])
    md = _report_md(run, rows, trains, n_eps, eval_seed, timings, calib, readings,
                    summary=summary, fig_dir=fig_dir)
    run.write_report([md])
    write_json(out / "runs.json", {"trains": trains, "timings": timings, **provenance()})
    metrics: dict[str, float] = {"wall_time_s": round(run.wall(), 1)}
    for r in rows:
        for m in (*METRICS, "mean_reward_change", "iterations_to_goal_change"):
            v = r.get(m)
            if v is not None:
                name = r.get("run") or f"exp{r['experiment']}-{r['algorithm']}"
                metrics[f"{name}_{m}"] = float(v)
    # the seed means under a short name (exp7_ddqn_success_rate): the grid's budget
    # where the report has it, else the one budget there is (the quick report)
    grid = {(r["experiment"], r["algorithm"]) for r in summary if not r["overrides"]
            and r["budget"] == GRID_BUDGET.get(r["algorithm"].split(" ")[0])}
    for r in summary:
        if r["overrides"] or (r["algorithm"] != "fc" and r["budget"] != GRID_BUDGET.get(
                r["algorithm"].split(" ")[0]) and (r["experiment"], r["algorithm"]) in grid):
            continue
        for m in SUMMARY_METRICS:
            metrics[f"exp{r['experiment']}_{r['algorithm'].split(' ')[0]}_{m}"] = \
                float(r[f"{m}_mean"])
    for fid, (_, ok) in _finding_results(rows, summary).items():
        if ok is not None:
            metrics[f"finding_{fid}_holds"] = float(ok)
    metrics.update(_ppo_rule_summary(rows))
    for r in calib:
        for m in ("success_rate", "path_ratio", "obstacle_collision_frequency",
                  "avg_formation_displacement", "iterations_to_goal"):
            metrics[f"sensitivity_{r['world']}_{r['constant']}_{r['factor']}_{m}"] = \
                float(r[m])
    return metrics


#: Greedy episodes of FC in the fixed worlds of experiments 1-6, and of a learner in a
#: fixed world: there every seed gives the same deterministic episode.
FIXED_WORLD_FC_EPISODES = 5
FIXED_WORLD_LEARNER_EPISODES = 10
#: Greedy episodes of every learner row in a random world (held out: no world rule
#: or learner choice was made on env seeds 1000+).
RANDOM_WORLD_LEARNER_EPISODES = 100
#: Experiments whose seed-0 learner runs also get a video (every run gets a
#: trajectory map): the study's figures 4.2-4.6 show these.
VIDEO_EXPERIMENTS = (2, 4, 7, 8, 9, 11)
#: FC's episodes on experiments 8, 9 and 11 in the full report (held out: the world rules
#: were chosen on seeds 10000-10199 and checked on 20000-20199, docs/formation_worlds.md)
RANDOM_WORLD_FC_EPISODES = 200


def calibrated_constants() -> list[tuple[str, float, str]]:
    """Every constant chosen to match the study's FC figures: (name, value, what)."""
    from mjrescue.envs.formation.env import FormationConfig

    c = FormationConfig()
    b = c.bb
    return [
        ("agent_gear", c.agent_gear,
         f"N per unit control: terminal speed {c.agent_gear / c.agent_damping:.3f} m/s, so "
         "that FC needs about the study's 549 iterations in the fixed world (Table 4.2)"),
        ("layout_seed", c.layout_seed,
         "the fixed layout: FC reaches the goal, succeeds on 85-95 % of random start/goal "
         "episodes (Table 4.3: 91 %) and comes closest to 549 iterations, among seeds 0-31 "
         "(docs/formation_worlds.md)"),
        ("obstacle_gap", c.obstacle_gap,
         "m between obstacles: FC's success in random worlds about the study's 91 % "
         "(Tables 4.3-4.4; the rules tried are in docs/formation_worlds.md)"),
        ("wall_gap", c.wall_gap, "m between obstacles and the borders: as obstacle_gap"),
        ("bb.goal_gain", b.goal_gain,
         "move-to-goal magnitude: head-room under Algorithm 2's unit norm, FC's pace"),
        ("bb.formation_gain", b.formation_gain,
         "maintain-formation magnitude: with the obstacle gains, FC's fixed-world "
         "obstacle contact of about the study's 2.1 % (Table 4.2)"),
        ("bb.obstacle_gain", b.obstacle_gain, "avoid-obstacle magnitude: as formation_gain"),
        ("bb.obstacle_sphere", b.obstacle_sphere,
         "m, avoid-obstacle sphere of influence: as formation_gain"),
        ("bb.neighbor_gain", b.neighbor_gain, "avoid-neighbour magnitude: as formation_gain"),
        ("bb.neighbor_sphere", b.neighbor_sphere,
         "m, avoid-neighbour sphere of influence: as formation_gain"),
    ]


#: constants that are taken from the study or from MPE, not chosen to match FC
SOURCED_CONSTANTS = (
    ("beta", "0.75 per iteration (agent_damping 10/3 N s/m with one 0.1 s Euler step)",
     "MPE's velocity damping, the study's world being built on MPE (section 3.1)"),
    ("contact_stiffness", "100 N/m", "MPE's contact force"),
    ("obstacle_coverage", "11 %", "section 3.2"),
    ("sensor_range", "1 m", "section 3.6.4, d = 1"),
    ("n_agents, formation", "3, line", "sections 3.4 and 4"),
)


def _variant(name: str, factor: float) -> dict:
    """Env settings with constant ``name`` scaled by ``factor``."""
    import dataclasses

    from mjrescue.envs.formation.env import FormationConfig

    c = FormationConfig()
    if name.startswith("bb."):
        key = name[3:]
        return {"bb": dataclasses.replace(c.bb, **{key: getattr(c.bb, key) * factor})}
    return {name: getattr(c, name) * factor}


def _sensitivity(cache: dict, cache_path: Path, quick: bool, eval_seed: int) -> list[dict]:
    """FC's metrics with each continuous calibrated constant at 80 % and 120 %, and at
    its value: in the fixed world (one deterministic episode) and in random worlds
    (experiment 9; 100 episodes, quick 10)."""
    n9 = 10 if quick else 100
    out = []
    names = [n for n, _, _ in calibrated_constants() if n != "layout_seed"]
    worlds = {"fixed": ({}, 1), "random": ({"random_start_goal": True,
                                            "random_obstacles": True}, n9)}
    for world, (wkw, n) in worlds.items():
        for name in ["(as calibrated)", *names]:
            for f in ((1.0,) if name.startswith("(") else (0.8, 1.2)):
                def fn(name=name, f=f, wkw=wkw, n=n):
                    kw = dict(wkw, **({} if name.startswith("(") else _variant(name, f)))
                    return evaluate_formation(kw, "bb", n, eval_seed, compare_fc=False)
                r = _cached_eval(cache, cache_path, ["sensitivity", world, name, f, n,
                                                     eval_seed], fn)
                out.append({"world": world, "constant": name, "factor": f,
                            "episodes": n, **{k: r[k] for k in (
                                "success_rate", "path_ratio", "obstacle_collision_frequency",
                                "avg_formation_displacement", "iterations_to_goal")}})
    return out


def _fd_readings(cache: dict, cache_path: Path) -> list[dict]:
    """FC's mean reward on experiments 5-7 under each reading of R_FD (fixed world, one
    deterministic episode) beside the study's FC value implied by Table 4.2 (a
    learner's mean reward minus its change against FC)."""
    out = []
    for exp in (5, 6, 7):
        kw = experiment_env_kwargs(exp)
        implied = {5: 0.12 - 0.01, 6: -0.11 - 0.01, 7: 0.10 - 0.09}[exp]
        row = {"experiment": exp, "study_fc_mean_reward": implied}
        for red in ("final", "mean", "sum"):
            r = _cached_eval(cache, cache_path, ["fd_reading", exp, red],
                             lambda red=red: evaluate_formation(dict(kw, fd_reduction=red),
                                                                "bb", 1, 0, compare_fc=False))
            row[red] = r["mean_reward"]
        out.append(row)
    return out


def _plot_failures(fc_res: dict, path: Path) -> Path | None:
    """FC's failed episodes on experiments 8 and 9 by where the formation got stuck."""
    exps = [e for e in (8, 9) if e in fc_res]
    if not exps:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3))
    w = 0.8 / len(exps)
    for j, e in enumerate(exps):
        r = fc_res[e]
        vals = [r.get(f"failures_{k}", 0.0) for k in FAILURE_KINDS]
        ax.bar(np.arange(len(FAILURE_KINDS)) + j * w, vals, w,
               label=f"exp {e} ({r['episodes']} episodes, success "
                     f"{100 * r['success_rate']:.1f} %)")
    ax.set_xticks(np.arange(len(FAILURE_KINDS)) + w * (len(exps) - 1) / 2)
    ax.set_xticklabels([k.replace("_", " ") for k in FAILURE_KINDS], fontsize=8)
    ax.set_ylabel("failed episodes")
    ax.legend(fontsize=7)
    ax.set_title("FC's failures in random worlds, by where the formation got stuck",
                 fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def _policy_std(run_dir: Path, algo: str) -> float | None:
    """The final PPO policy's action standard deviation (mean over the action's axes)."""
    if algo != "ppo" or not (Path(run_dir) / "model.zip").exists():
        return None
    model = load_policy(run_dir, algo).model
    log_std = getattr(model.policy, "log_std", None)
    return None if log_std is None else float(log_std.detach().exp().mean())


def _differences() -> list[str]:
    """Where the env differs from the study; every figure from the code's own settings."""
    from mjrescue.envs.formation.env import FormationConfig, FormationParallelEnv

    c = FormationConfig()
    terminal = c.agent_gear / c.agent_damping
    E = FormationParallelEnv
    return [
        f"- **World scale and speed.** The study (built on MPE) gives no units. Ours: a "
        f"{c.arena_size:g} m arena, obstacles of radius {c.obstacle_radius:g} m covering "
        f"{100 * c.obstacle_coverage:.0f} % of the floor, robots of radius "
        f"{c.agent_radius:g} m and {c.agent_mass:g} kg, terminal speed {terminal:.3f} m/s, "
        f"sensor range {c.sensor_range:g} m. The constants chosen to match FC's figures "
        "are listed under Calibration.",
        f"- **Physics.** One MuJoCo {E.integrator} step of {E.timestep:g} s per iteration "
        f"(frame skip {E.frame_skip}): eq. 3.1 with beta = 0.75, and MPE's penalty "
        f"contact ({c.contact_stiffness:g} N/m) as F_collision (`contact_model="
        f"{c.contact_model!r}`). `benchmarks/physics_split.py` measured 40 candidate "
        "splits against eq. 3.1 and chose this one as the cheapest within 2 cm "
        "(docs/physics_split.md). A robot counts as colliding while its surface is "
        "within 1 mm of an obstacle or wall (MPE's spring lets it sink in a few cm).",
        f"- **Sensors** (`sensor_model={c.sensor_model!r}`): each of the 8 sensors reads "
        "the nearest neighbour / obstacle within its 45 degree sector (section 3.6.4, "
        "Figure 3.5), exact geometry; power falls linearly from 1 at contact to 0 at the "
        "range (our reading of Figure 3.4, which the text does not give).",
        "- **Behavior gains are ours** (`mjrescue.envs.formation.behaviors.BBParams`); the "
        f"study only says it adjusted Balch & Arkin's. Move-to-goal has magnitude "
        f"{c.bb.goal_gain:g}, so Algorithm 2 leaves head-room for the residual to speed the "
        "group up.",
        "- **Path ratio** divides each robot's travelled distance by the straight "
        "distance from the start centre to the goal: section 3.9.1's \"start and end "
        "position\", the end being the goal as in Table 3.1's \"fixed start/end pos.\"; "
        "the study's PR of 0.32 for a PPO group that froze near its start (exp. 4) rules "
        "out a robot's own start-to-final distance, which cannot give PR < 1. The episode "
        "ends when the first robot reaches the goal, so the flank robots stop short of "
        "it and a straight run gives slightly under 1.",
        f"- **AFD** (eq. 3.7) is in metres with slots {c.formation_spacing:g} m apart. The "
        "only length the study fixes is its sensor range d = 1; ours is 1 m, so metres "
        "are the study's unit under that scaling.",
        f"- **R_FD** (`fd_reduction={c.fd_reduction!r}`): eq. 3.5 as written, paid on the "
        "last iteration as -k_FD times the robots' mean slot distance at that iteration "
        "(the equation has no sum over time). The other readings are options; the table "
        "under Calibration shows FC's mean reward under each beside the study's.",
        "- **Algorithm 2's clip** is read as a rescale to norm 1 (the study writes "
        "clip(F, -1, 1) under ||F|| > 1).",
        f"- **Random worlds** follow the rules in `FormationParallelEnv`'s docstring: "
        f"11 % discs, the direct path blocked, {c.obstacle_gap:g} m least gaps between "
        f"obstacles and {c.wall_gap:g} m to the borders (so a robot can be trapped), no "
        "clearance at the start or goal beyond no overlap.",
    ]


def _budget_check_md(rows: list[dict]) -> list[str]:
    """The DDQN budget check beside the same seed's grid run."""
    pairs = []
    for exp in BUDGET_CHECK_EXPS:
        long = [r for r in rows if r["experiment"] == exp and r["algorithm"] == "ddqn"
                and r.get("budget") == BUDGET_CHECK_DDQN and not r.get("hp")]
        short = [r for r in _grid_rows(rows, exp, "ddqn") if r["train_seed"] ==
                 (long[0]["train_seed"] if long else None)]
        if long and short:
            pairs.append((exp, short[0], long[0]))
    if not pairs:
        return []
    lines = ["### DDQN with 4x the budget", "",
             f"Added after the grid's results, so it decides nothing: seed 0 of DDQN on "
             f"exps. {', '.join(map(str, BUDGET_CHECK_EXPS))} trained for "
             f"{BUDGET_CHECK_DDQN} agent-steps (exploration decays over the same 10 % "
             "share of the budget) beside the grid's run of the same seed.", "",
             "| Exp | agent-steps | success | OCF | Iter. | dMR | do-nothing |",
             "|---|---|---|---|---|---|---|"]
    for exp, a, b in pairs:
        for r in (a, b):
            lines.append(f"| {exp} | {r['budget']} | {_fmt(r['success_rate'], True)} | "
                         f"{_fmt(r['obstacle_collision_frequency'], True)} | "
                         f"{_fmt(r['iterations_to_goal'])} | "
                         f"{r['mean_reward_change']:+.3f} | "
                         f"{_fmt(r['do_nothing_share'], True)} |")
    return lines + [""]


def _notes() -> list[str]:
    steps, hp = PPO_RULE["full"]
    return [
        "- **Learners.** Every cell of tables 4.2-4.5 is trained with "
        f"{len(GRID_SEEDS)} seeds at the grid's budgets (PPO {GRID_BUDGET['ppo']}, DDQN "
        f"{GRID_BUDGET['ddqn']} agent-steps), fixed before the grid ran; runs of earlier "
        "versions of this report (another physics split, thin-ray sensors, R_FD summed "
        "over the episode, easier random worlds) are not shown.",
        "- **What was tried beyond the grid**: exp. 2 PPO for "
        f"{steps} agent-steps with {_hp_label(hp)} (the PPO rule's runs, 3 seeds) and "
        f"DDQN for {BUDGET_CHECK_DDQN} agent-steps on exps. "
        f"{', '.join(map(str, BUDGET_CHECK_EXPS))} (one seed). Not tried: other DQN "
        "hyper-parameters (target-update period, learning rate, exploration), which "
        "the study takes from Baselines' defaults (section 3.6.1), and choosing a checkpoint by evaluation: the "
        "study reports the final greedy model, and in a fixed world the evaluation "
        "episode is the test episode.",
        "- **The PPO rule** (`PPO_RULE`, fixed before any of its runs had a result): the "
        f"final models of the planned exp-2 PPO seeds with {steps} agent-steps and "
        f"{_hp_label(hp)} decide; met when every seed reaches >= 95 % success and the "
        "median of their iterations to goal is at most 75 % of FC's.",
    ]


def _calibration_md(calib: list[dict], readings: list[dict]) -> list[str]:
    lines = ["## Calibration", "",
             "Every constant chosen to match the study's FC figures (the rest of the "
             "env's constants are taken from the study or MPE, listed after):", "",
             "| constant | value | chosen for |", "|---|---|---|"]
    for name, v, what in calibrated_constants():
        lines.append(f"| `{name}` | {v:.4g} | {what} |")
    lines += ["", "Taken, not chosen: " + "; ".join(f"`{n}` {v} ({w})"
                                                   for n, v, w in SOURCED_CONSTANTS) + ".",
              ""]
    if calib:
        lines += ["Sensitivity: FC with each continuous constant at 80 % and 120 % of its "
                  "value (`layout_seed` is a choice among layouts, shown in "
                  "docs/formation_worlds.md). Fixed world: one deterministic episode; "
                  f"random: experiment 9, {calib[-1]['episodes']} episodes "
                  "(`sensitivity.csv`).", "",
                  "| world | constant | x | success | PR | OCF | AFD | Iter. |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in calib:
            lines.append(f"| {r['world']} | `{r['constant']}` | {r['factor']:g} | "
                         f"{_fmt(r['success_rate'], True)} | {_fmt(r['path_ratio'])} | "
                         f"{_fmt(r['obstacle_collision_frequency'], True)} | "
                         f"{_fmt(r['avg_formation_displacement'])} | "
                         f"{_fmt(r['iterations_to_goal'])} |")
    if readings:
        lines += ["", "R_FD's readings: FC's mean reward per robot-step in the fixed world "
                  "under each `fd_reduction`, beside the study's FC value that Table 4.2 "
                  "implies (PPO's mean reward minus its change against FC):", "",
                  "| exp | final (eq. 3.5, default) | mean | sum | study's FC |",
                  "|---|---|---|---|---|"]
        for r in readings:
            lines.append(f"| {r['experiment']} | {r['final']:.3f} | {r['mean']:.3f} | "
                         f"{r['sum']:.3f} | {r['study_fc_mean_reward']:.2f} |")
    return lines + [""]


def _checks(rows) -> list[str]:
    """The checks fixed before the runs: FC on exp. 7, the PPO rule, DDQN on exp. 7."""
    get = {(r["experiment"], r["algorithm"]): r for r in rows if r["algorithm"] == "fc"}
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
        per = ", ".join(f"seed {r['train_seed']}: {_fmt(r['iterations_to_goal'])} "
                        f"(cut {_fmt(-r.get('iterations_to_goal_change', float('nan')), True)}"
                        f", success {_fmt(r['success_rate'], True)}, OCF "
                        f"{_fmt(r['obstacle_collision_frequency'], True)})" for r in rule)
        ok = bool(summ["exp2_ppo_rule_met"])
        out.append(
            f"- PPO on experiment 2: median iterations to goal "
            f"{_fmt(summ['exp2_ppo_rule_median_iterations_to_goal'])} vs FC "
            f"{_fmt(fc2['iterations_to_goal'])} "
            f"(cut {_fmt(summ['exp2_ppo_rule_iterations_cut'], True)}, target >= 25 %), "
            f"lowest success {_fmt(summ['exp2_ppo_rule_min_success_rate'], True)} "
            f"(>= 95 %): **{'met' if ok else 'missed'}**. Final models of "
            f"{', '.join('`' + r['run'] + '`' for r in rule)}: {per}. The rows below do "
            "not decide.")
        others = [r for r in rows if r["experiment"] == 2 and r["algorithm"] == "ppo"
                  and not r.get("rule")]
        if others:
            out.append("  Other PPO runs (final models): " + ", ".join(
                f"`{r['run']}` {_fmt(r['iterations_to_goal'])} iterations (cut "
                f"{_fmt(-r.get('iterations_to_goal_change', float('nan')), True)}, success "
                f"{_fmt(r['success_rate'], True)})" for r in others) + ".")
    f7 = get.get((7, "fc"))
    for d7 in (_grid_rows(rows, 7, "ddqn") if f7 else []):
        ok = (d7["success_rate"] >= 0.95 and d7["obstacle_collision_frequency"]
              <= f7["obstacle_collision_frequency"])
        out.append(f"- DDQN on experiment 7, seed {d7['train_seed']}: success "
                   f"{_fmt(d7['success_rate'], True)} (>= 95 %), OCF "
                   f"{_fmt(d7['obstacle_collision_frequency'], True)} vs "
                   f"FC {_fmt(f7['obstacle_collision_frequency'], True)}: "
                   f"**{'met' if ok else 'missed'}** (final model of `{d7['run']}`).")
    return out



# ------------------------------------------------------------ seeds and findings
def _alg_label(exp: int, algo: str) -> str:
    """How a learner is named in the tables: experiments 10-11 train DDQN without a
    hidden layer (the study's Table 4.5 "Double QN")."""
    return f"{algo} (no hidden layer)" if exp >= 10 and algo == "ddqn" else algo


def _paper_row(exp: int, algo: str) -> dict:
    return PAPER.get((exp, "dqn-linear" if exp >= 10 and algo == "ddqn" else algo), {})


#: Columns of ``summary.csv`` that are averaged over training seeds.
SUMMARY_METRICS = (*METRICS, "mean_reward_change", "iterations_to_goal_change",
                   "action_power", "do_nothing_share")


def _group_key(r: dict) -> tuple:
    return (r["experiment"], r["algorithm"], r.get("budget") or 0,
            _hp_label(r.get("hp") or {}))


def summarize_seeds(rows: list[dict]) -> list[dict]:
    """One row per experiment x algorithm x budget x overrides: the number of
    training seeds, mean and SD (ddof 1) over seeds of every metric, and the
    study's value beside it. ``iterations_to_goal`` averages the seeds that reached
    the goal at all (``seeds_reaching_goal`` says how many)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(_group_key(r), []).append(r)
    out = []
    for (exp, algo, budget, hp), rs in groups.items():
        rec: dict[str, Any] = {"experiment": exp, "algorithm": _alg_label(exp, algo),
                               "budget": budget, "overrides": hp, "seeds": len(rs),
                               "seeds_reaching_goal": sum(
                                   math.isfinite(r.get("iterations_to_goal", float("nan")))
                                   for r in rs)}
        for m in SUMMARY_METRICS:
            v = np.array([float(r.get(m, float("nan"))) for r in rs], dtype=float)
            v = v[np.isfinite(v)]
            rec[f"{m}_mean"] = float(v.mean()) if v.size else float("nan")
            rec[f"{m}_sd"] = float(v.std(ddof=1)) if v.size > 1 else float("nan")
        p = _paper_row(exp, algo)
        for m in METRICS:
            rec[f"paper_{m}"] = p.get(m, float("nan"))
        out.append(rec)
    return out


def iqm_ci(scores: np.ndarray, reps: int = 2000, seed: int = 0,
           alpha: float = 0.05) -> tuple[float, float, float]:
    """Interquartile mean over a (seeds x tasks) score matrix with a stratified
    bootstrap CI (Agarwal et al. 2021, "Deep RL at the edge of the statistical
    precipice"; the ``rliable`` package's ``aggregate_iqm`` with
    ``StratifiedBootstrap``: seeds are resampled with replacement within each task).
    Written out here (a dozen lines) rather than adding rliable, whose pinned
    ``arch`` dependency does not install beside this project's numpy."""
    from scipy import stats

    x = np.asarray(scores, dtype=float)

    def iqm(a):
        return float(stats.trim_mean(a.reshape(-1), 0.25))

    rng = np.random.default_rng(seed)
    n = x.shape[0]
    cols = np.arange(x.shape[1])[None, :]
    # each task (column) resamples its own seeds (rows)
    boots = [iqm(x[rng.integers(0, n, size=x.shape), cols]) for _ in range(reps)]
    lo, hi = np.quantile(boots, [alpha / 2, 1 - alpha / 2])
    return iqm(x), float(lo), float(hi)


def _mean(summary: list[dict], exp: int, algo: str, m: str, budget: int | None = None,
          hp: str = "") -> float:
    for r in summary:
        if (r["experiment"] == exp and r["algorithm"] == _alg_label(exp, algo)
                and r["overrides"] == hp and (budget is None or r["budget"] == budget)):
            return r[f"{m}_mean"]
    return float("nan")


def _grid_rows(rows, exp, algo):
    return [r for r in rows if r["experiment"] == exp and r["algorithm"] == algo
            and not r.get("hp") and r.get("budget") == GRID_BUDGET.get(algo)]


#: The study's findings, each with the rule that decides it on our grid rows (the
#: final models of the GRID_BUDGET runs, all seeds), fixed before the grid had a
#: result. "0 % OCF" is the study's printing (one decimal): below 0.05 %.
FINDINGS: tuple[tuple[str, str, str], ...] = (
    ("exp1", "exp. 1 (R_ARG only): both learners fail to reach the goal (0 %)",
     "every seed of PPO and DDQN has success 0"),
    ("exp2", "exp. 2 (R_GRG only): PPO about halves the iterations to goal (277 vs "
     "FC 549) while keeping success",
     "the PPO rule (PPO_RULE) is met; the grid's PPO runs shown beside"),
    ("exp4_ppo", "exp. 4 (high collision penalty): PPO freezes at the start "
     "(PR 0.32, 0 % success)",
     "at least 2 of 3 PPO seeds fail and PPO's mean PR < 0.5"),
    ("exp4_ddqn", "exp. 4: DDQN succeeds with 0 % OCF",
     "every DDQN seed succeeds and DDQN's mean OCF < 0.05 %"),
    ("exp67_ddqn", "exps. 6-7: DDQN never collides (0 % OCF) and succeeds",
     "in both experiments every DDQN seed succeeds and the mean OCF < 0.05 %"),
    ("exp8_ddqn", "exp. 8 (random start/goal): DDQN fixes FC's deadlocks: success "
     "94 % vs FC 91 %, 0 % OCF",
     "DDQN's mean success > FC's on the same episodes, fewer between-obstacle "
     "failures than FC (mean over seeds), and mean OCF < 0.05 %"),
    ("exp8_ppo", "exp. 8: PPO drops to 65 % success (FC 91 %)",
     "PPO's mean success at least 10 points below FC's"),
    ("exp9_ppo", "exp. 9 (random world): PPO steps back, using about 10 % of its "
     "action power", "PPO's mean action power <= 20 % of the maximum"),
    ("exp9_ddqn", "exp. 9: DDQN steps back, choosing do-nothing about 80 % of the "
     "time", "DDQN's mean do-nothing share >= 60 %"),
    ("exp9_both", "exp. 9: both learners about keep FC's success (PPO 89 %, DDQN 91 %, "
     "FC 91 %)", "both learners' mean success within 5 points of FC's"),
    ("exp10_11", "exps. 10-11: DDQN without a hidden layer succeeds only in the basic "
     "case (100 % in the fixed world, 50 % with random start/goal)",
     "exp. 10 mean success >= 90 % and exp. 11 mean success <= 75 %"),
    ("fixed_vs_random", "abstract: the greatest improvements came in fixed worlds "
     "(reward more than doubled); in random worlds the learners barely improve on FC",
     "some learner in exps. 2-7 has mean MR >= 2x FC's, and no learner in exps. 8-9 "
     "improves mean MR on FC by more than 0.02"),
)


def _finding_results(rows: list[dict], summary: list[dict]) -> dict[str, tuple]:
    """finding id -> (ours as text, holds: True / False / None when rows are missing)."""
    out: dict[str, tuple] = {}
    fc = {r["experiment"]: r for r in rows if r["algorithm"] == "fc"}

    def g(exp, algo):
        return _grid_rows(rows, exp, algo)

    def pct(v):
        return _fmt(v, True)

    a, b = g(1, "ppo"), g(1, "ddqn")
    if a and b:
        sa, sb = [r["success_rate"] for r in a], [r["success_rate"] for r in b]
        out["exp1"] = (f"success PPO {', '.join(pct(x) for x in sa)}; DDQN "
                       f"{', '.join(pct(x) for x in sb)}",
                       all(x == 0 for x in sa + sb))
    summ = _ppo_rule_summary(rows)
    if summ and 2 in fc:
        grid = g(2, "ppo")
        txt = (f"rule runs: median {_fmt(summ['exp2_ppo_rule_median_iterations_to_goal'])} "
               f"iterations vs FC {_fmt(fc[2]['iterations_to_goal'])} (cut "
               f"{pct(summ['exp2_ppo_rule_iterations_cut'])}), lowest success "
               f"{pct(summ['exp2_ppo_rule_min_success_rate'])}")
        if grid:
            txt += "; grid runs: " + ", ".join(
                f"{_fmt(r['iterations_to_goal'])} ({pct(r['success_rate'])})" for r in grid)
        out["exp2"] = (txt, bool(summ["exp2_ppo_rule_met"]))
    a = g(4, "ppo")
    if a:
        fails = sum(r["success_rate"] == 0 for r in a)
        pr = float(np.mean([r["path_ratio"] for r in a]))
        out["exp4_ppo"] = (f"{fails} of {len(a)} seeds fail; mean PR {_fmt(pr)}",
                           fails >= 2 and pr < 0.5)
    b = g(4, "ddqn")
    if b:
        ocf = float(np.mean([r["obstacle_collision_frequency"] for r in b]))
        ok = all(r["success_rate"] >= 1 for r in b)
        out["exp4_ddqn"] = (f"success {', '.join(pct(r['success_rate']) for r in b)}; "
                            f"mean OCF {pct(ocf)}", ok and ocf < 0.0005)
    b6, b7 = g(6, "ddqn"), g(7, "ddqn")
    if b6 and b7:
        parts, ok = [], True
        for e, rs in ((6, b6), (7, b7)):
            ocf = float(np.mean([r["obstacle_collision_frequency"] for r in rs]))
            succ = all(r["success_rate"] >= 1 for r in rs)
            ok = ok and succ and ocf < 0.0005
            parts.append(f"exp. {e}: mean OCF {pct(ocf)}, "
                         f"{sum(r['success_rate'] >= 1 for r in rs)}/{len(rs)} seeds succeed")
        out["exp67_ddqn"] = ("; ".join(parts), ok)
    b = g(8, "ddqn")
    if b and 8 in fc:
        succ = float(np.mean([r["success_rate"] for r in b]))
        between = float(np.mean([r.get("failures_between_obstacles", 0) for r in b]))
        fc_between = fc[8].get("failures_between_obstacles", 0) * b[0]["episodes"] / \
            max(fc[8]["episodes"], 1)
        ocf = float(np.mean([r["obstacle_collision_frequency"] for r in b]))
        out["exp8_ddqn"] = (f"success {pct(succ)} vs FC {pct(fc[8]['success_rate'])}; "
                            f"between-obstacle failures {between:.1f} vs FC "
                            f"{fc_between:.1f} per {b[0]['episodes']} episodes; OCF "
                            f"{pct(ocf)}",
                            succ > fc[8]["success_rate"] and between < fc_between
                            and ocf < 0.0005)
    a = g(8, "ppo")
    if a and 8 in fc:
        succ = float(np.mean([r["success_rate"] for r in a]))
        out["exp8_ppo"] = (f"success {pct(succ)} vs FC {pct(fc[8]['success_rate'])}",
                           succ <= fc[8]["success_rate"] - 0.10)
    a = g(9, "ppo")
    if a:
        pw = float(np.mean([r["action_power"] for r in a]))
        out["exp9_ppo"] = (f"action power {pct(pw)} (seeds "
                           f"{', '.join(pct(r['action_power']) for r in a)})", pw <= 0.20)
    b = g(9, "ddqn")
    if b:
        dn = float(np.mean([r["do_nothing_share"] for r in b]))
        out["exp9_ddqn"] = (f"do-nothing {pct(dn)} (seeds "
                            f"{', '.join(pct(r['do_nothing_share']) for r in b)})",
                            dn >= 0.60)
    a, b = g(9, "ppo"), g(9, "ddqn")
    if a and b and 9 in fc:
        sa = float(np.mean([r["success_rate"] for r in a]))
        sb = float(np.mean([r["success_rate"] for r in b]))
        f9 = fc[9]["success_rate"]
        out["exp9_both"] = (f"PPO {pct(sa)}, DDQN {pct(sb)}, FC {pct(f9)}",
                            abs(sa - f9) <= 0.05 and abs(sb - f9) <= 0.05)
    b10, b11 = g(10, "ddqn"), g(11, "ddqn")
    if b10 and b11:
        s10 = float(np.mean([r["success_rate"] for r in b10]))
        s11 = float(np.mean([r["success_rate"] for r in b11]))
        out["exp10_11"] = (f"exp. 10 {pct(s10)}, exp. 11 {pct(s11)} (FC "
                           f"{pct(fc[11]['success_rate']) if 11 in fc else '–'})",
                           s10 >= 0.90 and s11 <= 0.75)
    fixed = [(e, al, float(np.mean([r["mean_reward"] for r in g(e, al)])))
             for e in range(2, 8) for al in ("ppo", "ddqn") if g(e, al) and e in fc]
    rand = [(e, al, float(np.mean([r["mean_reward_change"] for r in g(e, al)])))
            for e in (8, 9) for al in ("ppo", "ddqn") if g(e, al)]
    if fixed and rand:
        ratio = [(e, al, mr / fc[e]["mean_reward"]) for e, al, mr in fixed
                 if fc[e]["mean_reward"] > 0]
        best = max(ratio, key=lambda t: t[2]) if ratio else None
        top = max(rand, key=lambda t: t[2])
        out["fixed_vs_random"] = (
            (f"best fixed-world MR ratio {best[2]:.2f}x FC ({best[1].upper()} exp. "
             f"{best[0]})" if best else "no positive FC reward") +
            f"; largest random-world dMR {top[2]:+.3f} ({top[1].upper()} exp. {top[0]})",
            bool(best and best[2] >= 2.0) and top[2] <= 0.02)
    return out


def _findings_md(rows: list[dict], summary: list[dict]) -> list[str]:
    res = _finding_results(rows, summary)
    lines = ["## The study's findings, tested", "",
             "Each finding with the rule that decides it on our runs (all training seeds "
             "of the grid, final models), fixed in `FINDINGS` before the grid had a "
             "result.", "",
             "| finding | the study | rule | ours | reproduced? |", "|---|---|---|---|---|"]
    for fid, text, rule in FINDINGS:
        ours, ok = res.get(fid, ("not run", None))
        verdict = "–" if ok is None else ("**yes**" if ok else "**no**")
        thesis, _, claim = text.partition(": ")
        lines.append(f"| {thesis} | {claim} | {rule} | {ours} | {verdict} |")
    held = [v[1] for v in res.values() if v[1] is not None]
    lines += ["", f"{sum(held)} of {len(held)} findings tested hold on our runs."]
    return lines + [""]


def _summary_md(summary: list[dict]) -> list[str]:
    lines = ["## Results beside the study's", "",
             "Mean ± SD over training seeds (n in the table; FC is one deterministic "
             "controller). The study's value after the slash (tables 4.2-4.5; it reports "
             "one run per cell). PR path ratio, OCF obstacle collision frequency, AFD "
             "average formation displacement (m), Iter. iterations to goal (mean over "
             "the seeds that reached the goal; k/n of them), MR mean reward per "
             "robot-step and dMR its change vs FC on the same episodes.", "",
             "| Exp | Alg. | agent-steps | n | PR | OCF | AFD | Success | Iter. | MR | dMR |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]

    def ms(r, m, pct=False):
        mean, sd = r[f"{m}_mean"], r[f"{m}_sd"]
        txt = _fmt(mean, pct)
        if math.isfinite(sd):
            txt += " ± " + _fmt(sd, pct)
        p = r.get(f"paper_{m}")
        if p is not None and math.isfinite(p):
            txt += " / " + _fmt(p, pct)
        return txt

    for r in sorted(summary, key=lambda r: (r["experiment"], r["algorithm"] != "fc",
                                            r["algorithm"], r["budget"], r["overrides"])):
        steps = f"{r['budget'] or '–'}" + (f" {r['overrides']}" if r["overrides"] else "")
        it = ms(r, "iterations_to_goal")
        if r["algorithm"] != "fc":
            it += f" ({r['seeds_reaching_goal']}/{r['seeds']})"
        lines.append(
            f"| {r['experiment']} | {r['algorithm']} | {steps} | {r['seeds']} | "
            f"{ms(r, 'path_ratio')} | {ms(r, 'obstacle_collision_frequency', True)} | "
            f"{ms(r, 'avg_formation_displacement')} | {ms(r, 'success_rate', True)} | "
            f"{it} | {ms(r, 'mean_reward')} | {_fmt(r['mean_reward_change_mean'])} |")
    return lines + [""]


def _action_md(summary: list[dict]) -> list[str]:
    rows = [r for r in summary if r["algorithm"] != "fc" and not r["overrides"]]
    if not rows:
        return []
    lines = ["How much the learners act (greedy, mean over robot-steps and seeds): PPO's "
             "action power (norm of F_rl after Algorithm 2's first clip; 1 = full) and "
             "the DQNs' share of do-nothing. The study measured both on exp. 9 (PPO "
             "about 10 %, DDQN about 80 %).", "",
             "| Exp | " + " | ".join(f"{e}" for e in sorted({r['experiment'] for r in rows}))
             + " |", "|---|" + "---|" * len({r['experiment'] for r in rows})]
    exps = sorted({r["experiment"] for r in rows})
    for label, algo, m in (("PPO action power", "ppo", "action_power"),
                           ("DDQN do-nothing", "ddqn", "do_nothing_share"),
                           ("DDQN action power", "ddqn", "action_power")):
        cells = []
        for e in exps:
            v = [r[f"{m}_mean"] for r in rows if r["experiment"] == e
                 and r["algorithm"] == _alg_label(e, algo) and
                 r["budget"] == GRID_BUDGET.get(algo)]
            cells.append(_fmt(v[0], True) if v else "–")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines + [""]


def _aggregate_md(rows: list[dict], path: Path) -> list[str]:
    """IQM of dMR over seeds x experiments with stratified bootstrap CIs, per learner,
    in the fixed (1-7) and random (8-9) worlds; and a figure of every seed's dMR and
    success per experiment (distributions, not only means)."""
    lines = []
    recs = []
    for world, exps in (("fixed (exps. 1-7)", range(1, 8)), ("random (exps. 8-9)", (8, 9))):
        for algo in ("ppo", "ddqn"):
            cols = [[r["mean_reward_change"] for r in _grid_rows(rows, e, algo)]
                    for e in exps]
            cols = [c for c in cols if c]
            n = min((len(c) for c in cols), default=0)
            if not cols or n < 2:
                continue
            mat = np.array([c[:n] for c in cols], dtype=float).T
            m, lo, hi = iqm_ci(mat)
            recs.append((world, algo, mat.shape, m, lo, hi))
    if recs:
        lines += ["Aggregate over experiments (Agarwal et al. 2021): interquartile mean of "
                  "dMR (mean reward change vs FC) over seeds x experiments, 95 % "
                  "stratified bootstrap CI (2000 resamples).", "",
                  "| world | learner | seeds x experiments | IQM dMR | 95 % CI |",
                  "|---|---|---|---|---|"]
        for world, algo, shape, m, lo, hi in recs:
            lines.append(f"| {world} | {algo} | {shape[0]} x {shape[1]} | {m:+.3f} | "
                         f"[{lo:+.3f}, {hi:+.3f}] |")
        lines.append("")
    if _plot_seeds(rows, path):
        lines += [f"![](figures/{path.name})", ""]
    return lines


def _plot_seeds(rows: list[dict], path: Path) -> Path | None:
    grid = [r for r in rows if r["algorithm"] != "fc" and not r.get("hp")
            and r.get("budget") == GRID_BUDGET.get(r["algorithm"])]
    if not grid:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    exps = sorted({r["experiment"] for r in grid})
    for k, (algo, color) in enumerate((("ppo", "tab:blue"), ("ddqn", "tab:orange"))):
        for j, e in enumerate(exps):
            rs = [r for r in grid if r["experiment"] == e and r["algorithm"] == algo]
            x = j + (k - 0.5) * 0.3 + np.linspace(-0.05, 0.05, len(rs))
            axes[0].scatter(x, [r["mean_reward_change"] for r in rs], s=14, color=color,
                            label=algo if j == 0 else None)
            axes[1].scatter(x, [r["success_rate"] for r in rs], s=14, color=color)
    for ax, yl in zip(axes, ("dMR vs FC (per seed)", "success (per seed)")):
        ax.set_xticks(range(len(exps)), [str(e) for e in exps])
        ax.set_xlabel("experiment")
        ax.set_ylabel(yl)
    axes[0].axhline(0, color="k", lw=0.8)
    axes[0].legend(fontsize=7)
    fig.suptitle("Every training seed's final greedy model (exps. 10-11: DDQN without "
                 "hidden layer)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path



def _plot_grid_curves(trains: list[dict], path: Path) -> Path | None:
    """Greedy success and dMR during training (the trainer's evaluations, mean over
    the grid's seeds) for every experiment and learner."""
    grid = [t for t in trains if not t.get("hp_overrides") and t.get("curve")
            and t.get("tag", "").endswith(f"-t{GRID_BUDGET.get(t['algo'])}")]
    if not grid:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exps = sorted({t["experiment"] for t in grid})
    fig, axes = plt.subplots(2, len(exps), figsize=(2.0 * len(exps), 4.6), squeeze=False)
    for j, e in enumerate(exps):
        for algo, color in (("ppo", "tab:blue"), ("ddqn", "tab:orange")):
            runs = [t for t in grid if t["experiment"] == e and t["algo"] == algo]
            if not runs:
                continue
            n = min(len(t["curve"]) for t in runs)
            x = np.array([r["timesteps"] for r in runs[0]["curve"][:n]]) / 1000
            for i, m in enumerate(("success_rate", "mean_reward_change")):
                y = np.array([[r.get(m, float("nan")) for r in t["curve"][:n]]
                              for t in runs], dtype=float)
                axes[i, j].plot(x, np.nanmean(y, axis=0), color=color, marker=".",
                                label=algo)
                for row in y:
                    axes[i, j].plot(x, row, color=color, alpha=0.25, lw=0.8)
        axes[0, j].set_title(f"exp. {e}", fontsize=8)
        axes[1, j].axhline(0, color="k", lw=0.6)
        axes[1, j].set_xlabel("k agent-steps", fontsize=7)
        for ax in axes[:, j]:
            ax.tick_params(labelsize=6)
    axes[0, 0].set_ylabel("greedy success", fontsize=7)
    axes[1, 0].set_ylabel("dMR vs FC", fontsize=7)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle("Greedy evaluations during training (thin: each seed; thick: mean)",
                 fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def _curve_md(trains: list[dict], fig_dir: Path) -> list[str]:
    """Where each learner stood during training: the mean over seeds of the greedy
    success at each evaluation, and its peak beside the final one."""
    grid = [t for t in trains if not t.get("hp_overrides") and t.get("curve")
            and t.get("tag", "").endswith(f"-t{GRID_BUDGET.get(t['algo'])}")]
    if not grid:
        return []
    lines = ["### During training", "",
             "The trainer's greedy evaluations during training (every 50 000 agent-steps; "
             "one episode in a fixed world, 5 in a random one, on the trainer's own "
             "evaluation seeds, not the report's): mean success over seeds at each "
             "evaluation, and the mean dMR at the peak and at the end. A learner that "
             "peaks and then falls back has learned something it did not keep.", "",
             "| Exp | learner | mean greedy success at each evaluation | peak dMR (at k "
             "agent-steps) | final dMR |", "|---|---|---|---|---|"]
    for e in sorted({t["experiment"] for t in grid}):
        for algo in ("ppo", "ddqn"):
            runs = [t for t in grid if t["experiment"] == e and t["algo"] == algo]
            if not runs:
                continue
            n = min(len(t["curve"]) for t in runs)
            x = [int(r["timesteps"]) for r in runs[0]["curve"][:n]]
            succ = np.nanmean([[r["success_rate"] for r in t["curve"][:n]] for t in runs],
                              axis=0)
            dmr = np.nanmean([[r.get("mean_reward_change", float("nan"))
                               for r in t["curve"][:n]] for t in runs], axis=0)
            k = int(np.nanargmax(dmr)) if np.isfinite(dmr).any() else -1
            lines.append(f"| {e} | {_alg_label(e, algo)} | "
                         + ", ".join(f"{_fmt(v, True)}" for v in succ) + " | "
                         + (f"{dmr[k]:+.3f} ({x[k] // 1000})" if k >= 0 else "–")
                         + f" | {dmr[-1]:+.3f} |")
    if _plot_grid_curves(trains, fig_dir / "training_curves.png"):
        lines += ["", "![](figures/training_curves.png)"]
    return lines + [""]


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
        c = t["curve"]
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


def _ppo_table(trains: list[dict]) -> list[str]:
    """Per PPO run: the final action std and the spread of its last evaluations."""
    ppo = [t for t in trains if t["algo"] == "ppo" and t.get("curve")]
    if not ppo:
        return []
    lines = ["", "PPO runs: the final policy's action standard deviation (actions in "
             "[-1, 1]) and the greedy iterations to goal of the last four evaluations "
             "during training:", "",
             "| run | action std | last four evaluations: iterations to goal |",
             "|---|---|---|"]
    for t in ppo:
        last = [c["iterations_to_goal"] for c in t["curve"][-4:]]
        lines.append(f"| `{t['tag']}` | {_fmt(t.get('policy_std'))} | "
                     f"{', '.join(_fmt(v) for v in last)} |")
    return lines


def _report_md(run: ReportRun, rows, trains, n_eps, eval_seed, timings, calib=(),
               readings=(), summary=None, fig_dir: Path | None = None) -> str:
    summary = summary if summary is not None else summarize_seeds(rows)
    learners = sorted({(t["algo"], t["timesteps"]) for t in trains})
    budget = ", ".join(f"{a.upper()} {n}" for a, n in learners) or "FC only"
    fc_random = next((r["episodes"] for r in rows if r["algorithm"] == "fc"
                      and r["experiment"] in (8, 9)), n_eps)
    seeds = sorted({t["seed"] for t in trains})
    lines = [
        run.header("Formation control: reproduction",
                   budget=f"agent-steps per learner run: {budget} (the study gives no "
                          "training length; `GRID_BUDGET`); "
                          f"{len(trains)} runs, "
                          f"{sum(float(t['wall_time_s']) for t in trains) / 60:.0f} min "
                          "of training wall time in all (two at a time; the wall time "
                          "below is the report's own, reusing the trained runs)",
                   seeds=f"training seeds {', '.join(map(str, seeds)) or '–'} (every "
                         f"cell); evaluation env seeds {eval_seed}, {eval_seed}+1, ..."),
        f"Greedy evaluation of each run's final model: {fc_random} episodes for FC on "
        f"experiments 8, 9 and 11 (env seeds no world rule was chosen on), {n_eps} per "
        "learner run in the random worlds; in the fixed worlds, where a deterministic "
        f"policy repeats one episode exactly, each training seed is one episode "
        f"(evaluated {FIXED_WORLD_LEARNER_EPISODES} times; FC "
        f"{FIXED_WORLD_FC_EPISODES}), so the spread there is over seeds only. Learners "
        "act deterministically (PPO: the mean action, DQN: argmax). Evaluations are "
        "cached in `eval_cache.json` under the hash of the episode code "
        f"(`{episode_code_hash()}`, env, sensing, scene and controller sources), so a "
        "changed env is evaluated afresh. `results.csv`: one row per experiment x "
        "algorithm x training seed; `summary.csv`: mean and SD over seeds beside the "
        "study's value.",
        "",
        *_summary_md(summary),
        *_findings_md(rows, summary),
        *_action_md(summary),
        *_aggregate_md(rows, (fig_dir or run.out / "figures") / "seeds.png"),
        *_curve_md(trains, fig_dir or run.out / "figures"),
        *_budget_check_md(rows),
    ]
    fails = [r for r in rows if r["algorithm"] == "fc" and r["experiment"] in (8, 9)]
    if fails:
        lines += ["", "FC's failures in the random worlds, by where the formation got stuck "
                  "(`failure_kind`: a robot within the avoid-obstacle sphere of two "
                  "obstacles, of a wall, of one obstacle, or of nothing):", "",
                  "| exp | episodes | success | " + " | ".join(
                      k.replace("_", " ") for k in FAILURE_KINDS) + " |",
                  "|---|---|---|" + "---|" * len(FAILURE_KINDS)]
        for r in fails:
            lines.append(f"| {r['experiment']} | {r['episodes']} | "
                         f"{_fmt(r['success_rate'], True)} | " + " | ".join(
                             f"{r.get('failures_' + k, 0):.0f}" for k in FAILURE_KINDS) + " |")
        lines += ["", "![](figures/fc_failures.png)"]
    lines += ["", *_calibration_md(list(calib), list(readings))]
    lines += ["## Checks fixed before the runs", ""]
    lines += _checks(rows)
    lines += ["", "## Training", "",
              "Every learner trains through the project trainer (`mjrescue train "
              "formation-expN`, run folders under `models/`: config.json, metrics.json, "
              "metrics.csv with the greedy evaluations during training, model.zip, "
              "best_model.zip, checkpoints).", "",
              "| run | agent-steps | seed | overrides | wall time (s) | agent-steps/s "
              "| training episodes | continued from |",
              "|---|---|---|---|---|---|---|---|"]
    for t in trains:
        lines.append(f"| `{t.get('tag', '')}` | {t['timesteps']} | {t['seed']} | "
                     f"{t.get('hp_overrides') or '–'} | {t['wall_time_s']} | "
                     f"{t['agent_steps_per_s']} | {t['train_episodes']} | "
                     f"{t.get('continued_from') or '–'} |")
    ev = [t for t in trains if t.get("curve")]
    if ev:
        lines += ["", "Runs with evaluations during training were evaluated greedily every "
                  + ", ".join(sorted({f"{t['eval_every']}" for t in ev}))
                  + " agent-steps (the model with the highest mean reward kept as "
                  "`best_model.zip`). Learning curves: ![](figures/ppo_exp2_curves.png)"]
    lines += _ppo_table(trains)
    lines += ["", "One parameter-shared SB3 model for all three robots (one VecEnv slot "
              f"per robot; the presets train {TRAIN_COPIES} copies in "
              "`mjrescue.envs.batched.BatchedVecEnv`, PPO with n_steps "
              f"{PPO_N_STEPS} per copy = 2048 env steps per update, DQNs with one "
              "gradient step per copy and VecEnv step; the quick report one copy). PPO: "
              + _hp_label({k: v for k, v in _ppo_kwargs().items() if k != "policy_kwargs"})
              + ", 2x64 tanh (batch = a quarter of the rollout, Baselines' 4 minibatches). "
              "DDQN: `mjrescue.agents.ddqn.DoubleDQN`, 1x64 tanh, "
              + _hp_label({k: v for k, v in _dqn_kwargs().items() if k != "policy_kwargs"})
              + " (Baselines' deepq defaults otherwise).", "",
              "## Figures", ""]
    for r in rows:
        e, a = r["experiment"], r["algorithm"]
        if a == "fc" and e in (2, 7, 8, 9):
            lines.append(f"- experiment {e}, fc: ![](figures/traj_exp{e}_fc.png) "
                         f"video `figures/exp{e}_fc.mp4`")
        elif a != "fc" and fig_dir is not None and (fig_dir / f"traj_{r['run']}.png").exists():
            name = r["run"]
            video = (f" video `figures/{name}.mp4`" if (fig_dir / f"{name}.mp4").exists()
                     else "")
            lines.append(f"- experiment {e}, {_alg_label(e, a)} (`{name}`, final model): "
                         f"![](figures/traj_{name}.png){video}")
    lines += ["", "## Every run", "",
              "| Exp | Alg. | run | PR | OCF | AFD | Success | Iter. | MR (dMR) | action "
              "power | do-nothing |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["algorithm"] == "fc":
            continue
        dmr = r.get("mean_reward_change")
        lines.append(
            f"| {r['experiment']} | {_alg_label(r['experiment'], r['algorithm'])} | "
            f"`{r['run']}` | {_fmt(r['path_ratio'])} | "
            f"{_fmt(r['obstacle_collision_frequency'], True)} | "
            f"{_fmt(r['avg_formation_displacement'])} | {_fmt(r['success_rate'], True)} | "
            f"{_fmt(r['iterations_to_goal'])} | {_fmt(r['mean_reward'])} "
            f"({dmr:+.3f}) | {_fmt(r.get('action_power'), True)} | "
            f"{_fmt(r.get('do_nothing_share'), True)} |")
    lines += ["", "## Where we differ from the study, and why", "", *_differences(), ""]
    lines += ["## Notes on the runs", "", *_notes(), ""]
    lines += ["", "Timings (s): " + ", ".join(f"{k} {v}" for k, v in timings.items()), ""]
    return "\n".join(lines) + "\n"
