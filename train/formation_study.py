"""The formation study's tables and its own evaluation: what its presets, its task
evaluator and its report share.

Presets ``formation-exp1`` ... ``formation-exp11`` (:mod:`mjrescue.train.presets.
formation`) are the study's tables 3.1 and 3.2 (reward coefficients, fixed or random
obstacles and start/goal; :data:`TABLE`) on ``formation_v1`` (:data:`ENV_ID`: the
robots observe their distance to the goal, the study's section 3.2; runs trained on
``formation_v0`` keep its observation, :func:`fitting_env_kwargs`). PPO uses the continuous residual
``Box(-1, 1, (2,))``; the DQN family (``ddqn``, ``dqn-linear``, ``dqn``) the study's
``Discrete(5)`` residual, so :func:`env_kwargs_for` adds ``discrete=True`` for them
(experiments 10-11 are DDQN-only and discrete in the preset itself).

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

import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

# (the evaluation layer is imported where it is used: the presets import this module,
# and listing them must not import SB3 and torch)

#: The study's env version (the formation manual's version history): v1 observes the
#: goal distance ("Every agent was aware of the relative distance to the goal", the
#: study's section 3.2).
VERSION = 1
ENV_ID = f"pz:formation_v{VERSION}"
METRICS = ("success_rate", "path_ratio", "obstacle_collision_frequency",
           "avg_formation_displacement", "iterations_to_goal", "mean_reward")
ALGORITHMS = ("fc", "ppo", "ddqn", "dqn-linear")
DISCRETE_ALGOS = frozenset({"ddqn", "dqn", "dqn-linear"})

# ------------------------------------------------------------------ tables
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


def ppo_kwargs() -> dict:
    import torch as th

    # section 3.6.2: l = 2048, K = 2, lambda = 1, eps = 0.15, c1 = 0.5, c2 = 0.1,
    # lr 5e-4, gamma 0.99; two hidden layers of 64 tanh (one trunk under PPO_PROTOCOL).
    # Baselines' PPO2 default of 4 minibatches per epoch sets batch_size at train time.
    return dict(n_steps=2048, n_epochs=2, gae_lambda=1.0, clip_range=0.15, vf_coef=0.5,
                ent_coef=0.1, learning_rate=5e-4, gamma=0.99,
                policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]),
                                   activation_fn=th.nn.Tanh))


#: Robots of the study's env: one parameter-shared learner collects this many
#: transitions per step of its one env.
ROBOTS = 3


#: PPO as the study states it (section 3.6.2) and as Baselines' PPO2 runs it, over
#: :func:`ppo_kwargs`: one env (``PPO_COPIES``) whose ``l = 2048`` steps make one update,
#: so ``lambda = 1`` returns run over whole 2048-step segments; 4 minibatches per epoch
#: (PPO2's ``nminibatches=4``); policy and value on one trunk ("only had different
#: output layers"); the value clipped with the policy's ``cliprange`` (PPO2's
#: ``vpredclipped``). The return scale, which the study leaves open, is the pick of the
#: ``formation-ppo-protocol`` report (its grid: c2 in {0.1, 0} x raw or scaled returns,
#: picked on selection seeds): rewards scaled by the running std of the discounted
#: return, with the study's c2 = 0.1 (docs/results/formation-ppo-protocol).
PPO_PROTOCOL = dict(n_steps=2048, n_minibatches=4, shared_trunk=True, clip_range_vf=0.15,
                    vec_normalize="reward")
PPO_COPIES = 1


def dqn_kwargs(hidden: bool = True) -> dict:
    """The study's DDQN (section 3.6.1: "the default hyperparameters" of Baselines'
    ``deepq.learn``) in SB3's units. Baselines counts ``t`` in steps of its one env and
    takes one gradient step per step (``train_freq=1``); with the study's three robots
    sharing one model, a step stores three transitions, and SB3 counts agent-steps
    (transitions), with one gradient step per copy-step (:data:`DQN_BATCH_KWARGS`). So
    ``target_network_update_freq=500`` steps (500 gradient steps) is
    ``target_update_interval = 500 * ROBOTS`` agent-steps and ``learning_starts=1000``
    steps is ``1000 * ROBOTS`` agent-steps; ``exploration_fraction=0.1`` is a share of
    the run in either unit (``baselines/deepq/deepq.py``: ``LinearSchedule(
    schedule_timesteps=int(exploration_fraction * total_timesteps), ...)``)."""
    from mjrescue.agents.ddqn import STUDY_KWARGS

    kw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in STUDY_KWARGS.items()}
    kw["target_update_interval"] = 500 * ROBOTS
    kw["learning_starts"] = 1000 * ROBOTS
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
#: PPO's rollout per copy in the geometry of the formation report's committed grid
#: (8 copies x 256 steps = the study's 2048 env steps per update, 6144 samples; a
#: rollout spans 256 steps of an episode instead of 2048, so GAE bootstraps from the
#: value more often). The presets now collect whole 2048-step segments from one env
#: (:data:`PPO_PROTOCOL`).
PPO_N_STEPS = 2048 // TRAIN_COPIES
#: The DQN family: the study takes one gradient step per step of its one env (3
#: transitions with parameter sharing, ``train_freq=1``); with ``TRAIN_COPIES``
#: copies a VecEnv step collects ``TRAIN_COPIES`` times as many transitions, so
#: ``gradient_steps_per_copy=1`` (gradient_steps = n_copies at train time) keeps one
#: gradient step per 3 transitions, whatever ``--n-copies`` says.
DQN_BATCH_KWARGS = {"gradient_steps_per_copy": 1}


def env_kwargs_for(exp: int, algo: str, **extra) -> dict:
    """The env settings of experiment ``exp`` for learner ``algo`` (discrete for DQNs)."""
    kw = experiment_env_kwargs(exp)
    if algo in DISCRETE_ALGOS:
        kw["discrete"] = True
    kw.update(extra)
    return kw


# ---------------------------------------------------------------- policies
def as_policy(policy) -> Any:
    """A policy object (``reset(env)``, ``__call__(obs)``) from a controller name, a
    model path or run folder, an SB3 model, a policy object or a plain callable."""
    from .factory import ControllerPolicy, SB3Policy, load_policy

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
class _EpisodeWatch:
    """What a formation episode measures beyond the env's episode metrics, fed by the
    shared loop (:func:`mjrescue.train.evaluation.run_episode`): the residual's action
    use (:func:`_action_use`), the robots' positions before the last step (where a
    failed group got stuck) and, with ``record``, the trajectory and the slots."""

    def __init__(self, record: bool):
        self.record = record
        self.power, self.noop, self.n_acts = 0.0, 0, 0
        self.traj: list | None = None
        self.slots: list | None = None

    def begin(self, env) -> None:
        if self.record:
            self.traj = [env.positions()]
            self.slots = [env.behaviors["slots"].copy()]
        self.last_pos = env.positions()

    def before(self, env, acts: dict) -> None:
        for act in acts.values():
            self.power, self.noop = _action_use(act, self.power, self.noop)
        self.n_acts += len(acts)
        self.last_pos = env.positions()

    def after(self, env) -> None:
        if self.record and env.agents:
            self.traj.append(env.positions())
            self.slots.append(env.behaviors["slots"].copy())


#: The env's per-robot episode metrics an episode reports (mean over the robots).
EPISODE_METRICS = ("success", "path_ratio", "obstacle_collision_frequency",
                   "avg_formation_displacement", "mean_reward")


def run_formation_episode(env, policy, seed: int, record: bool = False,
                          frames: list | None = None, frame_every: int = 1) -> dict:
    """One greedy episode through the shared loop (:func:`mjrescue.train.evaluation.
    run_episode`); per-episode metrics (and the trajectory when ``record``). ``frames``
    gets the frame after the reset and then every ``frame_every``-th step's while the
    episode runs."""
    from .evaluation import run_episode
    watch = _EpisodeWatch(record)

    def frame(e, step, _returns):
        if step == 0 or (e.agents and e.steps % frame_every == 0):
            return e.render_frame()
        return None

    from .evaluation import run_episode

    ep = run_episode(env, policy, seed, frames=frames, frame=frame, watch=watch)
    return _episode_result(env, ep, watch)


def _episode_result(env, ep: dict, watch: _EpisodeWatch, _rewards=None) -> dict:
    """An ended episode's metrics (:func:`run_formation_episode`'s), from the shared
    loop's ``ep``, the watch and ``env`` at the episode's last state."""
    out = {k: ep[k] for k in EPISODE_METRICS}
    out.update(episode_length=float(env.steps),
               action_power=watch.power / max(watch.n_acts, 1),
               do_nothing_share=watch.noop / max(watch.n_acts, 1))
    if out["success"] > 0:
        out["iterations_to_goal"] = float(env.steps)
    else:
        out["failure"] = failure_kind(watch.last_pos, env.circles, env.config)
    if watch.record:
        out["trajectory"] = np.array(watch.traj)
        out["slots"] = np.array(watch.slots)
        out["circles"] = env.circles.copy()
        out["goal"] = env.goal.copy()
    return out


#: The most episodes :func:`evaluate_formation` steps side by side (one env copy each).
EVAL_WIDTH = 128


def formation_episodes(env_kwargs: dict, policy, seeds) -> list[dict]:
    """The per-episode results (:func:`run_formation_episode`'s) of ``policy`` on the
    episodes of ``seeds``: side by side, all robots of all running episodes in one
    policy call per step, for a policy that acts on rows (a trained model,
    :func:`mjrescue.train.evaluation.run_episodes`: the same results as one after the
    other), else one after the other on one env."""
    from .evaluation import batches_rows, env_copies, run_episodes
    from mjrescue.envs.formation.env import FormationParallelEnv

    seeds = list(seeds)
    env = FormationParallelEnv(**env_kwargs)
    envs = env_copies(env, min(len(seeds), EVAL_WIDTH)) if batches_rows(policy) else [env]
    try:
        return run_episodes(envs, policy, seeds, watch=lambda: _EpisodeWatch(False),
                            finish=_episode_result)
    finally:
        for e in envs:
            e.close()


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


def fitting_env_kwargs(env_kwargs: dict, policy, version: int = VERSION) -> dict:
    """``env_kwargs`` for a formation env that ``policy`` (a policy object) acts in:
    a trained model's own action space (a DQN-family model acts in the study's
    Discrete(5) residual) and observation (the env version whose observation has the
    model's length: a model trained on ``formation_v0`` keeps v0's observation), and
    for anything else the fields of ``version`` (the formation env's ``VERSIONS``).
    Keys ``env_kwargs`` sets itself are kept."""
    import gymnasium
    from mjrescue.envs.formation.env import VERSIONS
    from mjrescue.envs.formation.task import observation_size
    from mjrescue.models.builder import AgentSpec

    kw = dict(env_kwargs)
    model = getattr(policy, "model", None)
    space = getattr(model, "action_space", None)
    if space is not None and "discrete" not in kw:
        kw["discrete"] = isinstance(space, gymnasium.spaces.Discrete)
    fields = VERSIONS[version]
    obs = getattr(model, "observation_space", None)
    if obs is not None and getattr(obs, "shape", None):
        fits = [f for f in VERSIONS.values()
                if observation_size(AgentSpec().n_rays, f["observe_goal_distance"]) ==
                obs.shape[0]]
        fields = fits[0] if fits else fields  # (none fits: the env's own error says so)
    return {**fields, **kw}


def evaluate_formation(env_kwargs: dict, policy, episodes: int = 50, seed: int = 0,
                       compare_fc: bool = True, version: int = VERSION) -> dict:
    """The study's metrics for ``policy`` over ``episodes`` greedy episodes.

    ``policy``: a controller name (``"bb"`` is the FC baseline), a model path, an
    SB3 model, a policy object (``reset(env)``, ``__call__(obs)``) or a plain
    callable ``obs -> actions``. The env is ``version``'s (the formation env's
    ``VERSIONS``), or the one a trained model's spaces fit (:func:`fitting_env_kwargs`).
    With ``compare_fc`` the FC baseline runs on the same env settings and seeds and
    ``mean_reward_change`` / ``iterations_to_goal_change`` (relative) are added. A
    trained model's episodes run side by side (:func:`formation_episodes`).
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    pol = as_policy(policy)
    env_kwargs = fitting_env_kwargs(env_kwargs, pol, version)
    eps = formation_episodes(env_kwargs, pol, range(seed, seed + episodes))
    out = summarize(eps)
    is_fc = (policy == "bb") if isinstance(policy, str) else getattr(policy, "name", "") == "bb"
    if compare_fc and not is_fc:
        # (FC reads no observation: its episodes are those of either version)
        fc_kwargs = {k: v for k, v in env_kwargs.items()
                     if k not in ("discrete", "observe_goal_distance")}
        key = json.dumps([fc_kwargs, episodes, seed, episode_code_hash()], sort_keys=True,
                         default=str)
        if key not in _FC_MEMO:  # FC's episodes are a function of the settings and seeds
            _FC_MEMO[key] = evaluate_formation(fc_kwargs, "bb", episodes, seed,
                                               compare_fc=False, version=version)
        add_change(out, _FC_MEMO[key])
    return out


def add_change(out: dict, fc: dict) -> None:
    out["mean_reward_change"] = out["mean_reward"] - fc["mean_reward"]
    a, b = out["iterations_to_goal"], fc["iterations_to_goal"]
    out["iterations_to_goal_change"] = (a - b) / b if (math.isfinite(a) and math.isfinite(b)
                                                       and b > 0) else float("nan")
    out["fc_iterations_to_goal"] = b
    out["fc_mean_reward"] = fc["mean_reward"]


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

