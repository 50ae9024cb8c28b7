"""``mjrescue train``: one learner on one preset, into a run folder that survives a kill.

Run folder ``DIR``::

    config.json        the fully resolved config (preset, env and learner
                       settings), package versions, git commit, machine
    metrics.json       flat: ``timesteps``, ``wall_time_s``, ``fps``,
                       ``train_episodes``, ``train_ep_return_mean``, and the latest
                       evaluation as ``eval_timesteps`` + ``eval_<metric>``
    metrics.csv        one row per evaluation (``timesteps``, ``wall_time_s``,
                       then the metric names of the evaluator)
    model.zip          the final model (SB3 format; ``vecnormalize.pkl`` beside
                       it when observations are normalized)
    best_model.zip     with ``best_metric``: the model of the evaluation with the
                       highest ``best_metric`` so far (ties keep the earlier);
                       metrics.json names it (``best_timesteps``, ``best_<metric>``)
    plots/             ``evaluations.png``: the evaluations against agent-steps
    videos/            ``final.mp4``: one greedy episode of the final policy
                       (with ``--video``)
    tb/run_1/          TensorBoard: SB3's own scalars, the task metrics of every
                       training episode as ``task/<metric>`` (from the env's
                       ``info["episode_metrics"]``), evaluations as ``eval/<metric>``
    checkpoints/       ``model_<steps>.zip`` every ``checkpoint_every`` agent-steps
                       and at the end,
                       with ``replay_buffer_<steps>.pkl`` for DQN-family learners and
                       ``vecnormalize_<steps>.pkl`` and ``best_model_<steps>.zip``
                       (the best model as it stood); ``latest.json`` names the newest
                       complete one. Every file is written to a temporary name and
                       renamed, and ``latest.json`` last, so a kill at any moment
                       leaves the previous checkpoint intact.

``--resume`` reads ``config.json`` and the newest checkpoint and trains on to the
same total budget (``timesteps``). It continues from the saved weights, optimizer
state, step counter and (off-policy) replay buffer; the env copies start fresh
episodes, so a resumed run is reproducible from its checkpoint but not
bit-identical to an uninterrupted one. A checkpoint is taken at the start of a
rollout, after the previous update, so no collected experience is double-counted.

Timesteps are agent-steps: with parameter sharing a PettingZoo preset with 3
agents and ``n_copies`` copies advances ``3 * n_copies`` timesteps per env step.
"""

from __future__ import annotations

import copy
import csv
import io
import os
import pickle
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from . import registry
from .evaluation import evaluate_policy, record_video
from .factory import (ALGOS, DISCRETE_ONLY, OFF_POLICY, SB3Policy, algo_class, config_fields,
                      find_vecnormalize, make_train_vec)
from .runio import atomic_write_text, provenance, read_json, save_figure, write_json
from .sweep import grid as product
from .sweep import make_trials, run_trials, write_results_csv

# -------------------------------------------------------------- config
@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (written to ``config.json``)."""

    preset: str
    """Preset name (``mjrescue list``)."""
    out: str
    """Run folder."""
    algo: str = "ppo"
    """Learner: a key of :data:`ALGOS`."""
    timesteps: int = 100_000
    """Total training budget in agent-steps."""
    seed: int = 0
    """Seed of the learner, the env copies and the evaluation episodes."""
    n_copies: int = 1
    """Env copies in the training VecEnv."""
    checkpoint_every: int = 10_000
    """Agent-steps between checkpoints."""
    keep_checkpoints: int = 3
    """Newest checkpoints kept on disk (older ones are deleted)."""
    eval_every: int = 10_000
    """Agent-steps between greedy evaluations (each one a row of metrics.csv)."""
    eval_episodes: int = 5
    """Greedy episodes per evaluation."""
    normalize: bool = False
    """Wrap the VecEnv in SB3's VecNormalize (statistics saved with checkpoints)."""
    best_metric: str | None = None
    """Keep ``best_model.zip``: the model of the evaluation with the highest value of
    this evaluator metric (e.g. ``mean_reward``); None keeps none."""
    progress: bool = True
    """Show SB3's progress bar."""
    video: bool = False
    """Render one greedy episode of the final policy to ``videos/final.mp4``."""
    torch_threads: int = 1
    """Threads torch may use. One is fastest for these small networks: on 2 shared
    cores, 2 threads made a small PPO run ten times slower (2.2 s vs 26 s)."""
    env_kwargs: dict = field(default_factory=dict)
    """Env config: the preset's, updated by ``--set``."""
    algo_kwargs: dict = field(default_factory=dict)
    """Learner hyper-parameters: the preset's for this algo, updated by ``--hp``
    (``policy`` picks the SB3 policy class, default ``MlpPolicy``; for PPO
    ``n_minibatches`` sets ``batch_size = n_steps * n_envs // n_minibatches``;
    ``lr_schedule``: ``constant`` or ``linear``, see :data:`LR_SCHEDULES`)."""
    env_overrides: dict = field(default_factory=dict)
    """The ``--set`` values alone (``--resume`` re-resolves from preset + these)."""
    hp_overrides: dict = field(default_factory=dict)
    """The ``--hp`` values alone."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {', '.join(sorted(ALGOS))}, got {self.algo!r}")
        for key in ("timesteps", "n_copies", "checkpoint_every", "eval_every",
                    "eval_episodes", "keep_checkpoints", "torch_threads"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{key} must be an integer >= 1, got {v!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")


def resolve_config(preset_name: str, out: str | Path, *, algo: str | None = None,
                   timesteps: int | None = None, seed: int = 0, n_copies: int | None = None,
                   checkpoint_every: int | None = None, eval_every: int | None = None,
                   eval_episodes: int = 5, keep_checkpoints: int = 3,
                   normalize: bool | None = None, progress: bool = True,
                   video: bool = False, best_metric: str | None = None,
                   env_overrides: dict | None = None,
                   hp_overrides: dict | None = None) -> TrainConfig:
    """Fill every field of :class:`TrainConfig` from the preset and the overrides."""
    preset = registry.get_preset(preset_name)
    algo = algo or preset.algo
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; valid algos: {', '.join(sorted(ALGOS))}")
    timesteps = int(timesteps if timesteps is not None else preset.timesteps)
    algo_kwargs = copy.deepcopy(preset.algo_kwargs.get(algo, {}))
    algo_kwargs.update(hp_overrides or {})
    norm = algo_kwargs.pop("vec_normalize", False)
    return TrainConfig(
        preset=preset_name, out=str(out), algo=algo, timesteps=timesteps, seed=int(seed),
        n_copies=int(n_copies or preset.n_copies),
        checkpoint_every=int(checkpoint_every or max(1, timesteps // 10)),
        keep_checkpoints=int(keep_checkpoints),
        eval_every=int(eval_every or max(1, timesteps // 5)),
        eval_episodes=int(eval_episodes),
        normalize=bool(norm if normalize is None else normalize), progress=progress,
        video=bool(video), best_metric=best_metric,
        env_kwargs={**preset.env_kwargs, **preset.algo_env_kwargs.get(algo, {}),
                    **(env_overrides or {})},
        algo_kwargs=algo_kwargs,
        env_overrides=dict(env_overrides or {}), hp_overrides=dict(hp_overrides or {}),
    )


def config_jsonable(x):
    """``x`` with classes and functions (e.g. ``activation_fn``) as dotted names."""
    if isinstance(x, dict):
        return {str(k): config_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [config_jsonable(v) for v in x]
    if isinstance(x, type) or callable(x):
        return f"{getattr(x, '__module__', '?')}.{getattr(x, '__qualname__', repr(x))}"
    return x


# ------------------------------------------------------------ schedules
#: Learning-rate schedules of the ``lr_schedule`` hyper-parameter: ``constant`` (SB3's
#: default) or ``linear`` (from ``learning_rate`` down to 0 over the budget; SB3
#: calls a schedule with the remaining progress, 1 -> 0).
LR_SCHEDULES = ("constant", "linear")


class LinearSchedule:
    """``lr0 * progress_remaining``: linear annealing to 0 (a class, so SB3 can save it)."""

    def __init__(self, lr0: float):
        self.lr0 = float(lr0)

    def __call__(self, progress_remaining: float) -> float:
        return self.lr0 * max(float(progress_remaining), 0.0)


# ------------------------------------------------------------- helpers
def _atomic_binary(path: Path, write) -> None:
    """``write(fileobj)`` into a temporary file beside ``path``, fsync, rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _read_csv(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: _num(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _num(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return v
    return int(f) if f.is_integer() and "." not in str(v) and "e" not in str(v) else f


def _write_csv(path: Path, rows: list[dict]) -> None:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_text(path, buf.getvalue())


# ------------------------------------------------------------ callback
def _make_callback(run: Run):
    from stable_baselines3.common.callbacks import BaseCallback

    class PlatformCallback(BaseCallback):
        """Task metrics to TensorBoard, periodic evaluation and checkpoints."""

        def _on_training_start(self) -> None:
            n = self.model.num_timesteps
            self.next_ckpt = (n // run.cfg.checkpoint_every + 1) * run.cfg.checkpoint_every
            self.next_eval = (n // run.cfg.eval_every + 1) * run.cfg.eval_every

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                ep = info.get("episode")
                if not ep:
                    continue
                run.train_episodes += 1
                for k, v in ep.items():
                    if k not in ("r", "l", "t") and isinstance(v, (int, float, np.number)):
                        self.logger.record_mean(f"task/{k}", float(v))
            return True

        def _on_rollout_start(self) -> None:
            n = self.model.num_timesteps
            if n >= self.next_eval:
                run.evaluate(self.model, self.logger)
                self.next_eval = (n // run.cfg.eval_every + 1) * run.cfg.eval_every
            if n >= self.next_ckpt:
                run.checkpoint(self.model)
                self.next_ckpt = (n // run.cfg.checkpoint_every + 1) * run.cfg.checkpoint_every

    return PlatformCallback()


# ----------------------------------------------------------------- run
class Run:
    """One run folder: creates or resumes the model, trains, writes the files."""

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.ckpt_dir = self.out / "checkpoints"
        self.preset = registry.get_preset(cfg.preset)
        self.rows: list[dict] = []
        self.train_episodes = 0
        self.wall_before = 0.0
        self.t_start = time.time()
        self._eval_env = None
        self.best: dict | None = None
        """The best evaluation so far (``timesteps``, ``value``) under ``best_metric``."""

    # ----------------------------------------------------------- pieces
    def wall(self) -> float:
        return self.wall_before + time.time() - self.t_start

    def evaluate(self, model, logger=None) -> dict:
        policy = SB3Policy(model, find_vecnormalize(model.get_env()))
        res = evaluate_policy(self.preset, policy, episodes=self.cfg.eval_episodes,
                              seed=self.cfg.seed + 10_000, env_overrides=self.cfg.env_kwargs)
        row = {"timesteps": int(model.num_timesteps), "wall_time_s": round(self.wall(), 3)}
        row.update({k: float(v) for k, v in res.items()
                    if isinstance(v, (int, float, np.number)) and k != "wall_time_s"})
        self.rows = [r for r in self.rows if r["timesteps"] != row["timesteps"]] + [row]
        _write_csv(self.out / "metrics.csv", self.rows)
        self._keep_best(model, row)
        if logger is not None:
            for k, v in row.items():
                if k not in ("timesteps", "wall_time_s"):
                    logger.record(f"eval/{k}", v)
            logger.dump(row["timesteps"])
        self.write_metrics(model)
        return row

    def _keep_best(self, model, row: dict) -> None:
        key = self.cfg.best_metric
        if key is None:
            return
        if key not in row:
            raise ValueError(f"best_metric {key!r} is not a metric of this task's evaluator; "
                             f"its metrics: {', '.join(k for k in row if k != 'timesteps')}")
        value = float(row[key])
        if self.best is None or value > self.best["value"]:
            self.best = {"timesteps": int(row["timesteps"]), "value": value}
            _atomic_binary(self.out / "best_model.zip", model.save)

    def checkpoint(self, model) -> dict:
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        n = int(model.num_timesteps)
        tag = f"{n:012d}"
        rec: dict[str, Any] = {"timesteps": n, "wall_time_s": round(self.wall(), 3),
                               "train_episodes": self.train_episodes,
                               "eval_rows": len(self.rows)}
        name = f"model_{tag}.zip"
        _atomic_binary(self.ckpt_dir / name, model.save)
        rec["model"] = name
        if self.cfg.algo in OFF_POLICY and getattr(model, "replay_buffer", None) is not None:
            name = f"replay_buffer_{tag}.pkl"
            _atomic_binary(self.ckpt_dir / name, model.save_replay_buffer)
            rec["replay_buffer"] = name
        vn = find_vecnormalize(model.get_env())
        if vn is not None:
            name = f"vecnormalize_{tag}.pkl"
            _atomic_binary(self.ckpt_dir / name, lambda f: pickle.dump(vn, f))
            rec["vecnormalize"] = name
        if self.best is not None and (self.out / "best_model.zip").exists():
            name = f"best_model_{tag}.zip"
            data = (self.out / "best_model.zip").read_bytes()
            _atomic_binary(self.ckpt_dir / name, lambda f: f.write(data))
            rec["best_model"] = name
            rec["best"] = dict(self.best)
        write_json(self.ckpt_dir / "latest.json", rec)
        self._prune()
        return rec

    def _prune(self) -> None:
        tags = sorted({p.stem.rsplit("_", 1)[-1] for p in self.ckpt_dir.glob("model_*.zip")})
        for old in tags[:-self.cfg.keep_checkpoints]:
            for p in self.ckpt_dir.glob(f"*_{old}.*"):
                p.unlink(missing_ok=True)

    def write_metrics(self, model) -> dict:
        n = int(model.num_timesteps)
        wall = self.wall()
        m: dict[str, Any] = {"timesteps": n, "wall_time_s": round(wall, 3),
                             "fps": round(n / wall, 3) if wall > 0 else 0.0,
                             "train_episodes": self.train_episodes,
                             "n_evaluations": len(self.rows)}
        buf = getattr(model, "ep_info_buffer", None)
        if buf:
            m["train_ep_return_mean"] = float(np.mean([e["r"] for e in buf]))
            m["train_ep_length_mean"] = float(np.mean([e["l"] for e in buf]))
        if self.best is not None:
            m["best_timesteps"] = self.best["timesteps"]
            m[f"best_{self.cfg.best_metric}"] = self.best["value"]
        if self.rows:
            last = self.rows[-1]
            m["eval_timesteps"] = last["timesteps"]
            m.update({f"eval_{k}": v for k, v in last.items()
                      if k not in ("timesteps", "wall_time_s")})
        write_json(self.out / "metrics.json", m)
        return m

    # ----------------------------------------------------- create / load
    def _new_model(self, venv):
        kwargs = dict(self.cfg.algo_kwargs)
        policy = kwargs.pop("policy", "MlpPolicy")
        if "n_minibatches" in kwargs:
            nmb = int(kwargs.pop("n_minibatches"))
            kwargs["batch_size"] = max(kwargs.get("n_steps", 2048) * venv.num_envs // nmb, 1)
        schedule = kwargs.pop("lr_schedule", "constant")
        if schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, "
                             f"got {schedule!r}")
        if schedule == "linear":
            if "learning_rate" not in kwargs:
                raise ValueError("lr_schedule linear needs a learning_rate to start from "
                                 "(add --hp learning_rate=...)")
            kwargs["learning_rate"] = LinearSchedule(kwargs["learning_rate"])
        Algo = algo_class(self.cfg.algo)
        return Algo(policy, venv, seed=self.cfg.seed, verbose=0, device="cpu",
                    tensorboard_log=str(self.out / "tb"), **kwargs)

    def _load_model(self, venv, latest: dict):
        from stable_baselines3.common.vec_env import VecNormalize

        Algo = algo_class(self.cfg.algo)
        current = None
        try:
            if latest.get("vecnormalize"):
                current = self.ckpt_dir / latest["vecnormalize"]
                venv = VecNormalize.load(str(current), venv)
            current = self.ckpt_dir / latest["model"]
            model = Algo.load(str(current), env=venv, device="cpu",
                              tensorboard_log=str(self.out / "tb"))
            if latest.get("replay_buffer"):
                current = self.ckpt_dir / latest["replay_buffer"]
                model.load_replay_buffer(str(current))
        except Exception as err:  # noqa: BLE001 - re-raised with what to do
            raise ValueError(
                f"checkpoint file {current} is corrupt or unreadable "
                f"({type(err).__name__}: {err}); remove it and point "
                f"{self.ckpt_dir / 'latest.json'} at an older checkpoint, or rerun "
                "without --resume into a new --out") from err
        model.set_random_seed(self.cfg.seed + int(model.num_timesteps))
        return model

    def _restore_best(self, latest: dict) -> None:
        """The best model as it stood at the checkpoint (a later one died with the kill)."""
        best_path = self.out / "best_model.zip"
        if latest.get("best_model"):
            data = (self.ckpt_dir / latest["best_model"]).read_bytes()
            _atomic_binary(best_path, lambda f: f.write(data))
            self.best = dict(latest["best"])
        else:
            best_path.unlink(missing_ok=True)
            self.best = None

    def _check_spaces(self, venv) -> None:
        if self.cfg.algo in DISCRETE_ONLY and not isinstance(venv.action_space,
                                                              gymnasium.spaces.Discrete):
            hint = (" (this env has a discrete option: add --set discrete=true)"
                    if "discrete" in config_fields(venv) else "")
            raise ValueError(
                f"algo {self.cfg.algo!r} needs a Discrete action space, but preset "
                f"{self.cfg.preset!r} has {venv.action_space}{hint}")

    # --------------------------------------------------------------- train
    def train(self, resume: bool = False) -> dict:
        import torch
        from stable_baselines3.common.vec_env import VecNormalize

        torch.set_num_threads(self.cfg.torch_threads)

        self.out.mkdir(parents=True, exist_ok=True)
        latest = None
        if resume:
            for p in self.ckpt_dir.glob(".*.tmp"):
                p.unlink(missing_ok=True)  # a write cut by the kill
            if (self.ckpt_dir / "latest.json").exists():
                latest = read_json(self.ckpt_dir / "latest.json")
        elif (self.out / "config.json").exists():
            raise ValueError(f"out {self.out} already holds a run; pass --resume to continue "
                             "it, or choose another --out")
        venv = make_train_vec(self.preset, self.cfg.n_copies, self.cfg.env_kwargs)
        self._check_spaces(venv)
        if latest is not None:
            model = self._load_model(venv, latest)
            self.wall_before = float(latest.get("wall_time_s", 0.0))
            self.train_episodes = int(latest.get("train_episodes", 0))
            self.rows = [r for r in _read_csv(self.out / "metrics.csv")
                         if int(r["timesteps"]) <= int(latest["timesteps"])]
            _write_csv(self.out / "metrics.csv", self.rows)
            self._restore_best(latest)
        else:
            if self.cfg.normalize:
                venv = VecNormalize(venv)
            model = self._new_model(venv)
            self.rows = []
        if not (self.out / "config.json").exists():
            config = {"command": "train", "argv": sys.argv[1:],
                      "train": config_jsonable(asdict(self.cfg)),
                      "preset": {"name": self.preset.name, "env_id": self.preset.env_id,
                                 "description": self.preset.description},
                      "agents_per_copy": getattr(venv, "n_agents", 1),
                      "num_envs": venv.num_envs, **provenance()}
            write_json(self.out / "config.json", config)
        self.t_start = time.time()
        remaining = self.cfg.timesteps - int(model.num_timesteps)
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=_make_callback(self),
                        reset_num_timesteps=latest is None, tb_log_name="run",
                        progress_bar=self.cfg.progress)
        if remaining > 0:
            self.checkpoint(model)  # the final state, so --resume on a finished run is a no-op
        _atomic_binary(self.out / "model.zip", model.save)
        vn = find_vecnormalize(model.get_env())
        if vn is not None:
            _atomic_binary(self.out / "vecnormalize.pkl", lambda f: pickle.dump(vn, f))
        if not self.rows or self.rows[-1]["timesteps"] != int(model.num_timesteps):
            self.evaluate(model, model.logger if remaining > 0 else None)
        metrics = self.write_metrics(model)
        model.get_env().close()
        plot_curves(self.rows, self.out / "plots" / "evaluations.png", title=self.cfg.preset)
        if self.cfg.video:
            record_video(self.cfg.preset, self.out / "videos" / "final.mp4",
                         policy_path=str(self.out), seed=self.cfg.seed + 10_000,
                         env_overrides=self.cfg.env_overrides)
        return metrics


#: Metrics drawn by :func:`plot_curves`, first found first (at most four).
CURVE_METRICS = ("success_rate", "mean_return", "mean_reward", "path_ratio",
                 "obstacle_collision_frequency", "iterations_to_goal", "mean_episode_len")


def plot_curves(rows: list[dict], path: Path, title: str = "") -> Path | None:
    """The evaluations of ``metrics.csv`` against timesteps, one panel per metric."""
    keys = [k for k in CURVE_METRICS if any(k in r for r in rows)][:4]
    if not rows or not keys:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 2.8), squeeze=False)
    x = [r["timesteps"] for r in rows]
    for ax, k in zip(axes[0], keys):
        ax.plot(x, [r.get(k, float("nan")) for r in rows], marker="o")
        ax.set_xlabel("agent-steps")
        ax.set_title(k.replace("_", " "), fontsize=9)
    fig.suptitle(f"{title}: greedy evaluations", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def train(cfg: TrainConfig, resume: bool = False) -> dict:
    """Train (or resume) the run described by ``cfg``; returns metrics.json's dict."""
    return Run(cfg).train(resume=resume)


def load_run_config(out: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` saved in ``out/config.json`` (for ``--resume``)."""
    path = Path(out) / "config.json"
    if not path.exists():
        raise ValueError(f"--resume: {path} does not exist; start the run without --resume")
    data = read_json(path)
    if data.get("command") != "train" or "train" not in data:
        raise ValueError(f"--resume: {path} is not a training run's config")
    t = data["train"]
    known = {f.name for f in fields(TrainConfig)}
    if unknown := sorted(set(t) - known):
        raise ValueError(f"--resume: {path} has unknown fields {unknown}")
    return resolve_config(
        t["preset"], out, algo=t["algo"], timesteps=t["timesteps"], seed=t["seed"],
        n_copies=t["n_copies"], checkpoint_every=t["checkpoint_every"],
        eval_every=t["eval_every"], eval_episodes=t["eval_episodes"],
        keep_checkpoints=t["keep_checkpoints"], normalize=t["normalize"],
        progress=t["progress"], video=t.get("video", False),
        best_metric=t.get("best_metric"), env_overrides=t.get("env_overrides", {}),
        hp_overrides=t.get("hp_overrides", {}))


def resume(out: str | Path, progress: bool | None = None, preset: str | None = None) -> dict:
    """Continue the run in ``out`` to its budget (``preset``, if given, must match)."""
    cfg = replace(load_run_config(out), out=str(out))
    if preset is not None and preset != cfg.preset:
        raise ValueError(f"--resume: {out} is a run of preset {cfg.preset!r}, not {preset!r}")
    if progress is not None:
        cfg = replace(cfg, progress=progress)
    return train(cfg, resume=True)


# ----------------------------------------------------------------- sweeps
def train_trial(params: dict, seed: int) -> dict:
    """A sweep trial: one training run into ``params["run_dir"]`` (resumed if it exists).

    ``params``: ``preset``, ``algo``, ``timesteps``, ``run_dir``, and grid values
    named ``hp.<name>`` (learner hyper-parameters) or ``env.<name>`` (env config).
    Returns the run's flat ``metrics.json`` without its timings.
    """
    run_dir = Path(params["run_dir"])
    hp = {k[3:]: v for k, v in params.items() if k.startswith("hp.")}
    env = {k[4:]: v for k, v in params.items() if k.startswith("env.")}
    if (run_dir / "config.json").exists():
        m = resume(run_dir, progress=False)
    else:
        cfg = resolve_config(params["preset"], run_dir, algo=params.get("algo"),
                             timesteps=params.get("timesteps"), seed=int(seed),
                             eval_episodes=int(params.get("eval_episodes", 5)),
                             progress=False, env_overrides=env, hp_overrides=hp)
        m = train(cfg)
    return {k: v for k, v in m.items()
            if isinstance(v, (int, float)) and k not in ("wall_time_s", "fps")}


def run_sweep(preset: str, out: str | Path, *, algo: str | None = None,
              timesteps: int | None = None, seeds: int = 3, seed: int = 0,
              grid: dict[str, list] | None = None, backend: str = "local",
              address: str | None = None, workers: int | None = None,
              eval_episodes: int = 5) -> dict:
    """``mjrescue sweep``: ``seeds`` training runs per grid cell, as one sweep.

    Writes ``out/results.csv`` (one row per trial), ``out/summary.csv`` (mean and
    SD over seeds per cell), ``out/metrics.json`` and one run folder per trial
    under ``out/runs/``. Trial seeds come from ``seed`` and the trial's key.
    """
    registry.get_preset(preset)
    if not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds must be an integer >= 1, got {seeds!r}")
    for k in grid or {}:
        if not (k.startswith("hp.") or k.startswith("env.")):
            raise ValueError(f"grid key {k!r} must start with hp. (learner) or env. (env config)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    cells = product(**(grid or {}))
    params, keys = [], []
    for cell in cells:
        for rep in range(seeds):
            key = "/".join([*(f"{k}={v}" for k, v in cell.items()), f"rep={rep}"])
            safe = "".join(c if c.isalnum() or c in "-_=." else "_" for c in key)
            params.append({"preset": preset, "algo": algo, "timesteps": timesteps,
                           "eval_episodes": eval_episodes, **cell, "rep": rep,
                           "run_dir": str(out / "runs" / safe)})
            keys.append(key)
    trials = make_trials(params, seed, keys=keys)
    rows = run_trials(train_trial, trials, backend=backend, address=address, workers=workers,
                      cache_dir=out / ".trials", desc=f"sweep {preset}")
    rows = [{k: v for k, v in r.items() if k != "run_dir"} for r in rows]
    write_results_csv(rows, out / "results.csv")
    metric_keys = [k for k in rows[0] if k.startswith("eval_") or k == "timesteps"]
    summary = []
    for cell in cells:
        mine = [r for r in rows if all(r.get(k) == v for k, v in cell.items())]
        s = {**cell, "seeds": len(mine)}
        for k in metric_keys:
            vals = np.array([r[k] for r in mine if k in r], dtype=float)
            s[f"{k}_mean"] = float(np.mean(vals)) if len(vals) else float("nan")
            s[f"{k}_sd"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        summary.append(s)
    write_results_csv(summary, out / "summary.csv")
    metrics: dict[str, float] = {"trials": len(rows), "cells": len(cells),
                                 "wall_time_s": round(time.time() - t0, 3)}
    for i, s in enumerate(summary):
        for k in metric_keys:
            metrics[f"cell{i}_{k}_mean"] = s[f"{k}_mean"]
    write_json(out / "metrics.json", metrics)
    write_json(out / "config.json", {"command": "sweep", "preset": preset, "algo": algo,
                                     "timesteps": timesteps, "seeds": seeds, "seed": seed,
                                     "grid": grid or {}, "backend": backend,
                                     "cells": cells, **provenance()})
    return {"metrics": metrics, "summary": summary}
