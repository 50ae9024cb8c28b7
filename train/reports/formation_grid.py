"""The formation report's training grid: what it trains (tables 4.2-4.5 with their
seeds, the PPO success rule's runs, the DDQN budget check), how each run trains
through the project trainer (:mod:`mjrescue.train.trainer`, one run folder each, a
finished run reused, a cut one resumed), and the evaluation cache the report keys
by the episode code (:func:`mjrescue.train.formation_study.episode_code_hash`).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path

from .. import trainer
from ..factory import load_policy
from ..formation_study import episode_code_hash, experiment_env_kwargs
from ..runio import read_json, write_json
from ..sweep import Trial
from .toolkit import ReportRun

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


def grid_plan() -> tuple[tuple, ...]:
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
FULL_PLAN: tuple[tuple, ...] = grid_plan()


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


# ---------------------------------------------------------------- training
def plan_entry(entry: tuple) -> tuple[int, str, int, dict | None, int]:
    if len(entry) not in (4, 5):
        raise ValueError(f"plan entry must be (exp, algo, steps, hp[, seed offset]), got "
                         f"{entry!r}")
    exp, algo, steps, hp = entry[:4]
    return int(exp), str(algo), int(steps), (dict(hp) if hp else None), \
        int(entry[4]) if len(entry) == 5 else 0


def trainer_options(exp: int, quick: bool) -> dict:
    """How a plan entry trains when its run is missing: greedy evaluations during
    training (one episode in a fixed world, where a greedy episode is deterministic,
    else 5), the best model by mean reward kept, the newest two checkpoints kept."""
    episodes = 1 if fixed_world(experiment_env_kwargs(exp)) else 5
    every = 768 if quick else 50_000
    # quick runs keep one copy: their small budgets (n_steps=256 for 1 536 steps) then
    # still hold two PPO updates
    return dict(n_copies=1 if quick else None,
                checkpoint_every=every if quick else 100_000, eval_every=every,
                eval_episodes=episodes, keep_checkpoints=2, best_metric="mean_reward")


def fixed_world(env_kwargs: dict) -> bool:
    return not env_kwargs.get("random_obstacles") and not env_kwargs.get("random_start_goal")


def finished(run_dir: Path, steps: int) -> bool:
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
    if not finished(run_dir, steps):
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
                     **trainer_options(exp, bool(params.get("quick"))))
    return {"timesteps": info["timesteps"], "wall_time_s": info["wall_time_s"]}


def train_missing(run: ReportRun, entries, models_dir: Path, seed: int,
                   quick: bool) -> dict[str, float]:
    """Train the plan's unfinished runs side by side on the report's backend (a
    process per core, or Ray), before the report evaluates them one by one; each
    run folder is its own cache (a finished run is skipped, a cut one resumes).
    Returns the wall time of each run trained here."""
    trials = []
    for exp, algo, steps, hp, offset in entries:
        tag = run_tag(exp, algo, steps, seed + offset, hp)
        if not finished(models_dir / tag, steps):
            trials.append(Trial(tag, {"exp": exp, "algo": algo, "steps": steps, "hp": hp,
                                      "run_dir": str(models_dir / tag), "quick": quick},
                                seed + offset))
    if not trials:
        return {}
    rows = run.trials(train_trial, trials, workers=0 if quick else None,
                      desc="training runs", cached=False)
    return {f"train_{r['key']}_s": round(float(r["wall_time_s"]), 1) for r in rows}


def run_tag(exp: int, algo: str, steps: int, seed: int, hp: dict | None = None) -> str:
    """Folder name of a training run: ``exp7-ddqn-s0-t150000[-n_steps10]``."""
    tag = f"exp{exp}-{algo}-s{seed}-t{steps}"
    return tag + "".join(f"-{k}{v}" for k, v in sorted((hp or {}).items()))


def curve(run_dir: Path) -> list[dict]:
    """A learning curve: the run's greedy evaluations during training (metrics.csv)."""
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: (float(v) if v not in ("", None) else float("nan")) for k, v in r.items()}
                for r in csv.DictReader(f)]


def policy_std(run_dir: Path, algo: str) -> float | None:
    """The final PPO policy's action standard deviation (mean over the action's axes)."""
    if algo != "ppo" or not (Path(run_dir) / "model.zip").exists():
        return None
    model = load_policy(run_dir, algo).model
    log_std = getattr(model.policy, "log_std", None)
    return None if log_std is None else float(log_std.detach().exp().mean())


# ------------------------------------------------------------ evaluation cache
def cached_eval(cache: dict, cache_path: Path, key: list, fn: Callable[[], dict]) -> dict:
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



# ------------------------------------------------------------ the protocol grid
#: The grid on the study's protocol (fixed before any of its runs): the formation
#: presets' learners as they stand (PPO as ``formation_study.PPO_PROTOCOL``, the pick
#: of the formation-ppo-protocol report; DDQN with Baselines' deepq defaults counted
#: in steps of the study's env, ``formation_study.dqn_kwargs``), on ``formation_v1``.
#: Budgets: PPO 200 updates of the study's 2048-step segments (1 228 800 agent-steps;
#: the protocol report's curves are flat by about half of it); DDQN Baselines'
#: ``deepq.learn`` default ``total_timesteps=100000`` steps of the study's 3-robot env
#: (300 000 agent-steps). Each curve is judged by :func:`mjrescue.train.reports.
#: formation_protocol.flat` at the cap.
PROTOCOL_BUDGET = {"ppo": 1_228_800, "ddqn": 300_000}
#: Training seeds: five in the fixed worlds (experiments 1-7 and 10), three in the
#: random ones (8, 9, 11), whose held-out evaluation has 100 episodes per seed.
PROTOCOL_SEEDS = {"fixed": (0, 1, 2, 3, 4), "random": (0, 1, 2)}
#: Agent-steps between greedy evaluations (and checkpoints): PPO every 8 updates, as
#: the protocol report; DDQN every 30 000 agent-steps, Baselines' ``checkpoint_freq``
#: of 10 000 steps of the study's env.
PROTOCOL_EVAL_EVERY = {"ppo": 8 * 2048 * 3, "ddqn": 30_000}


def protocol_plan() -> tuple[tuple, ...]:
    """The protocol grid's runs, ``(exp, algo, steps, None, seed)``: PPO on exps 1-9,
    then DDQN on exps 1-11 (10-11 without a hidden layer), each seed by seed, so a cut
    grid holds whole seeds of PPO first."""
    plan: list[tuple] = []
    for algo in ("ppo", "ddqn"):
        exps = range(1, 10) if algo == "ppo" else range(1, 12)
        for off in PROTOCOL_SEEDS["fixed"]:
            for exp in exps:
                world = "fixed" if fixed_world(experiment_env_kwargs(exp)) else "random"
                if off in PROTOCOL_SEEDS[world]:
                    plan.append((exp, algo, PROTOCOL_BUDGET[algo], None, off))
    return tuple(plan)


def protocol_trainer_options(exp: int, algo: str) -> dict:
    """How a protocol run trains: greedy evaluations every :data:`PROTOCOL_EVAL_EVERY`
    agent-steps (one episode in a fixed world, where a greedy episode is deterministic,
    else 5), a checkpoint at each; PPO keeps the best evaluation's model beside the
    final one; DDQN keeps the model of Baselines' restore-best rule (``best_rule
    "baselines"``) beside the final one. The preset's env copies (PPO one, DDQN 8)."""
    every = PROTOCOL_EVAL_EVERY["ppo" if algo == "ppo" else "ddqn"]
    episodes = 1 if fixed_world(experiment_env_kwargs(exp)) else 5
    best = {"best_metric": "mean_reward"} if algo == "ppo" else {"best_rule": "baselines"}
    return dict(checkpoint_every=every, eval_every=every, eval_episodes=episodes,
                keep_checkpoints=2, **best)


def protocol_train_trial(params: dict, seed: int) -> dict:
    """One protocol run as a trial of :func:`mjrescue.train.sweep.run_trials`."""
    exp, algo, steps = int(params["exp"]), str(params["algo"]), int(params["steps"])
    info = train_run(exp, algo, steps, int(seed), Path(params["run_dir"]),
                     **protocol_trainer_options(exp, algo))
    return {"timesteps": info["timesteps"], "wall_time_s": info["wall_time_s"]}
