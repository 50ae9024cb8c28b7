"""``mjrescue train``: one learner on one preset, into a run folder that survives a kill.

Run folder ``DIR``::

    config.json        the fully resolved config (preset, env and learner
                       settings), package versions, git commit, machine
    metrics.json       flat: ``timesteps``, ``wall_time_s``, ``fps``,
                       ``train_episodes``, ``train_ep_return_mean``, the task
                       metrics of the same training episodes as
                       ``train_<metric>_mean``, and the latest evaluation as
                       ``eval_timesteps`` + ``eval_<metric>``
    metrics.csv        one row per evaluation (``timesteps``, ``wall_time_s``,
                       then the metric names of the evaluator)
    model.zip          the final model (SB3 format; ``vecnormalize.npz`` beside
                       it when observations are normalized: VecNormalize's
                       statistics as arrays, no pickle)
    timings.json       where this process's time went, in seconds: ``setup_s`` (the
                       env copies and the learner built), ``learning_s`` (SB3's
                       ``learn`` less the evaluations and checkpoints it ran:
                       collecting experience and updating), ``evaluation_s``,
                       ``checkpoints_s`` (checkpoints, ``best_model.zip``), ``finish_s``
                       (the final model, metrics and plot) and ``run_s`` (all of
                       ``train``); the imports before are not in it
    manifest.json      SHA-256 checksums of config.json, model.zip,
                       best_model.zip and vecnormalize.npz: a folder loads
                       (``evaluate --policy DIR``) only when they match
    .lock              held (``fcntl.flock``) by the process writing the folder;
                       it holds its PID
    best_model.zip     with ``best_metric``: the model of the evaluation with the
                       highest ``best_metric`` so far (ties keep the earlier); with
                       ``best_rule="baselines"``, the model Baselines' deepq.learn
                       returns (:attr:`TrainConfig.best_rule`); metrics.json names
                       it (``best_timesteps``, ``best_<metric>``)
    plots/             ``evaluations.png``: the evaluations against agent-steps
    videos/            ``final.mp4``: one greedy episode of the final policy
                       (with ``--video``)
    tb/run_1/          TensorBoard: SB3's own scalars, the task metrics of every
                       training episode as ``task/<metric>`` (from the env's
                       ``info["episode_metrics"]``), evaluations as ``eval/<metric>``
    checkpoints/       ``model_<steps>.zip`` every ``checkpoint_every`` agent-steps
                       and at the end,
                       with ``replay_buffer_<steps>.npz`` for DQN-family learners and
                       ``vecnormalize_<steps>.npz`` and ``best_model_<steps>.zip``
                       (the best model as it stood), and ``evaluations_<steps>.json``
                       (the rows of metrics.csv so far: a resume reads them there,
                       under the checkpoint's checksums); ``latest.json`` names the newest
                       complete one with the SHA-256 of each of its files. Every file
                       is written to a temporary name and renamed, and ``latest.json``
                       last, so a kill at any moment leaves the previous checkpoint
                       intact.

``--resume`` reads ``config.json`` and the newest checkpoint and trains on to the
total budget (``timesteps``; ``--timesteps`` with ``--resume`` extends it, never
below the checkpoint). A checkpoint never changes the training: it is taken at the
start of a rollout, after the previous update (so no collected experience is
double-counted), and the run goes on from it untouched (episodes in progress run
on, no generator is reseeded), so the same seed gives the same parameters whatever
``--checkpoint-every`` is. A resume is exact: a run killed at any moment and resumed
ends with the same parameters as the uninterrupted run. The checkpoint holds the
weights, optimizer state, step counters, the (off-policy) replay buffer, the
learner's generators (``rng_<steps>.json``) and every action handed to the env
copies (``actions_<steps>.npy``), from which a resume rebuilds the env copies and
their statistics by replaying them (:mod:`mjrescue.train.run_state`). Every file a
resume reads is checked first: its name in ``latest.json`` must stay inside
``checkpoints/`` and its SHA-256 must match; and nothing pickled is read (the zip's
cloudpickled entries are rebuilt from the run's config,
:func:`mjrescue.train.factory.load_model`). A changed ``--algo`` or preset is
refused.

Timesteps are agent-steps: with parameter sharing a PettingZoo preset with 3
agents and ``n_copies`` copies advances ``3 * n_copies`` timesteps per env step.
"""

from __future__ import annotations

import dataclasses

import os
import sys
import time
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from . import registry
from .evaluation import evaluate_policy, record_video
from .factory import (ALGOS, DISCRETE_ONLY, LR_SCHEDULES, OFF_POLICY, VECNORMALIZE_FILE,  # noqa: F401
                      LinearSchedule, SB3Policy, algo_class, config_fields, find_vecnormalize,
                      load_model, load_replay_buffer, load_vecnormalize, make_train_vec,
                      new_model, parse_env_overrides, parse_hp, recorded_algo_kwargs, recorded_env_id,
                      save_replay_buffer, save_vecnormalize)
from .run_config import (normalize_flags, BASELINES_CHECK_EVERY, BASELINES_METRIC,  # noqa: F401
                         BEST_RULES,
                         TrainConfig, config_jsonable, resolve_config)
from .run_state import ActionLog, load_actions, replay, rng_state, set_rng_state
from .runio import (RunError, RunLock, inside, plot_curves, provenance, read_csv_rows,
                    read_json, run_subdir, sha256_file, update_manifest, verify_checksums, writable_dir,
                    write_csv_rows, write_json)
from .sweep import grid as product
from .sweep import make_trials, run_trials, write_results_csv

# ------------------------------------------------------------- helpers
def _atomic_binary(path: Path, write) -> None:
    """``write(fileobj)`` into a temporary file beside ``path``, fsync, rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.unlink(missing_ok=True)  # a leftover (or a planted link): never written through
        tmp_fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
                         | os.O_CLOEXEC, 0o644)
        with os.fdopen(tmp_fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


# ------------------------------------------------------------ callback
def rollout_steps(model) -> int:
    """Agent-steps between two rollout starts, where evaluations and checkpoints run:
    ``n_steps * n_envs`` for PPO/A2C, ``train_freq * n_envs`` for the DQN family."""
    n_envs = int(getattr(model, "n_envs", 1) or 1)
    if hasattr(model, "n_steps") and not hasattr(model, "train_freq"):
        return int(model.n_steps) * n_envs
    freq = getattr(model, "train_freq", None)
    return int(getattr(freq, "frequency", 1) or 1) * n_envs


def default_schedule(cfg: TrainConfig, rollout: int) -> dict[str, int]:
    """The intervals ``cfg`` leaves to the default (None): checkpoints every tenth and
    evaluations every fifth of the budget, each rounded to the nearest whole number of
    rollouts (at least one), since both run at rollout starts
    (:func:`schedule_notes`): a default never falls between two of them."""
    out = {}
    for key, share in (("checkpoint_every", 10), ("eval_every", 5)):
        if getattr(cfg, key) is None:
            out[key] = rollout * max(1, round(cfg.timesteps / share / rollout))
    return out


def planned_timesteps(done: int, remaining: int, rollout: int) -> int:
    """Where SB3's ``learn(remaining)`` stops when started at ``done``: it collects whole
    rollouts while it is short of the budget (``OnPolicyAlgorithm.learn``: ``while
    self.num_timesteps < total_timesteps``; the off-policy loop likewise in steps of
    ``train_freq``), so the budget is rounded up to whole rollouts."""
    return done + -(-remaining // rollout) * rollout


def schedule_notes(cfg: TrainConfig, rollout: int) -> list[str]:
    """How the evaluation and checkpoint frequencies fall on rollout starts: one line
    for each that is not a multiple of the rollout (it then runs at the first rollout
    start at or after each multiple, so the gaps are rounded up to rollouts)."""
    out = []
    for name, every in (("--eval-every", cfg.eval_every),
                        ("--checkpoint-every", cfg.checkpoint_every)):
        if every % rollout:
            out.append(f"{name} {every} is not a multiple of the rollout ({rollout} "
                       f"agent-steps): it runs at the first rollout start at or after each "
                       f"multiple of {every}")
    return out


def _make_callback(run: Run):
    from stable_baselines3.common.callbacks import BaseCallback

    class PlatformCallback(BaseCallback):
        """Task metrics to TensorBoard, periodic evaluation and checkpoints."""

        def _on_training_start(self) -> None:
            n = self.model.num_timesteps
            self.next_ckpt = (n // run.cfg.checkpoint_every + 1) * run.cfg.checkpoint_every
            self.next_eval = (n // run.cfg.eval_every + 1) * run.cfg.eval_every
            self.next_check = (n // BASELINES_CHECK_EVERY + 1) * BASELINES_CHECK_EVERY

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
            if run.cfg.best_rule == "baselines" and n >= self.next_check:
                run.baselines_check(self.model)
                self.next_check = (n // BASELINES_CHECK_EVERY + 1) * BASELINES_CHECK_EVERY
            if n >= self.next_eval:
                run.evaluate(self.model, self.logger)
                self.next_eval = (n // run.cfg.eval_every + 1) * run.cfg.eval_every
            if n >= self.next_ckpt:
                run.checkpoint(self.model)
                self.next_ckpt = (n // run.cfg.checkpoint_every + 1) * run.cfg.checkpoint_every

    return PlatformCallback()


def _progress_callback(cfg: TrainConfig, planned: int, rollout: int):
    """A tqdm bar over the agent-steps the learner will run (``planned``: the budget in
    whole rollouts, :func:`planned_timesteps`), so it ends at 100 %; where the budget
    was rounded up the bar's label says so. tqdm, as ``video`` and the sweeps: one
    progress library (SB3's own ``progress_bar`` draws with rich, and its total is the
    budget, which whole rollouts overrun)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            start = int(self.model.num_timesteps)
            label = f"train {cfg.preset}"
            if planned != cfg.timesteps and planned > start:
                label += f" (budget {cfg.timesteps:,} in whole rollouts of {rollout:,})"
            self.bar = tqdm(total=planned, initial=start, desc=label, unit="step",
                            unit_scale=False, dynamic_ncols=True)

        def _on_step(self) -> bool:
            self.bar.update(int(self.model.num_timesteps) - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            n = int(self.model.num_timesteps)
            if n != self.bar.total:  # (a learner that stepped otherwise: end at 100 %)
                self.bar.total = n
            self.bar.update(n - self.bar.n)
            self.bar.close()

    return Progress()


# ----------------------------------------------------------------- run
class Run:
    """One run folder: creates or resumes the model, trains, writes the files."""

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.ckpt_dir = self.out / "checkpoints"
        self.preset = registry.run_preset(cfg.preset, cfg.env_id)
        self.rows: list[dict] = []
        self.train_episodes = 0
        self.wall_before = 0.0
        self.t_start = time.time()
        self._eval_env = None
        self.best: dict | None = None
        """The best evaluation so far (``timesteps``, ``value``) under ``best_metric``."""
        self.resumed = False
        self.timings = dict.fromkeys(("setup_s", "learning_s", "evaluation_s",
                                      "checkpoints_s", "finish_s", "run_s"), 0.0)
        """Seconds of this process by phase (``timings.json``, see the module doc)."""

    # ----------------------------------------------------------- pieces
    def wall(self) -> float:
        return self.wall_before + time.time() - self.t_start

    def evaluate(self, model, logger=None) -> dict:
        t0 = time.perf_counter()
        try:
            return self._evaluate(model, logger)
        finally:
            self.timings["evaluation_s"] += time.perf_counter() - t0

    def _evaluate(self, model, logger=None) -> dict:
        policy = SB3Policy(model, find_vecnormalize(model.get_env()))
        res = evaluate_policy(self.preset, policy, episodes=self.cfg.eval_episodes,
                              seed=self.cfg.seed + 10_000, env_overrides=self.cfg.env_kwargs)
        row = {"timesteps": int(model.num_timesteps), "wall_time_s": round(self.wall(), 3)}
        row.update({k: float(v) for k, v in res.items()
                    if isinstance(v, (int, float, np.number)) and k != "wall_time_s"})
        self.rows = [r for r in self.rows if r["timesteps"] != row["timesteps"]] + [row]
        write_csv_rows(self.out / "metrics.csv", self.rows)
        self._keep_best(model, row)
        if logger is not None:
            for k, v in row.items():
                if k not in ("timesteps", "wall_time_s"):
                    logger.record(f"eval/{k}", v)
            logger.dump(row["timesteps"])
        self.write_metrics(model)
        return row

    def baselines_check(self, model) -> None:
        """``best_rule="baselines"`` (see :attr:`TrainConfig.best_rule`)."""
        buf = list(getattr(model, "ep_info_buffer", None) or [])
        if model.num_timesteps <= getattr(model, "learning_starts", 0) \
                or self.train_episodes < 100 or len(buf) < 100:
            return
        value = round(float(np.mean([e["r"] for e in buf[-100:]])), 1)
        self._keep(model, int(model.num_timesteps), value)

    def _keep(self, model, timesteps: int, value: float) -> None:
        if self.best is None or value > self.best["value"]:
            t0 = time.perf_counter()
            self.best = {"timesteps": timesteps, "value": value}
            _atomic_binary(self.out / "best_model.zip", model.save)
            update_manifest(self.out, ["best_model.zip"])
            self.timings["checkpoints_s"] += time.perf_counter() - t0

    def _best_name(self) -> str | None:
        return BASELINES_METRIC if self.cfg.best_rule == "baselines" else self.cfg.best_metric

    def _keep_best(self, model, row: dict) -> None:
        key = self.cfg.best_metric
        if key is None or self.cfg.best_rule != "eval":
            return
        if key not in row:
            raise ValueError(f"best_metric {key!r} is not a metric of this task's evaluator; "
                             f"its metrics: {', '.join(k for k in row if k != 'timesteps')}")
        self._keep(model, int(row["timesteps"]), float(row[key]))

    def checkpoint(self, model) -> dict:
        t0 = time.perf_counter()
        try:
            return self._checkpoint(model)
        finally:
            self.timings["checkpoints_s"] += time.perf_counter() - t0

    def _checkpoint(self, model) -> dict:
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        n = int(model.num_timesteps)
        tag = f"{n:012d}"
        rec: dict[str, Any] = {"timesteps": n, "algo": self.cfg.algo, "preset": self.cfg.preset,
                               "wall_time_s": round(self.wall(), 3),
                               "train_episodes": self.train_episodes,
                               "eval_rows": len(self.rows)}
        name = f"model_{tag}.zip"
        _atomic_binary(self.ckpt_dir / name, model.save)
        rec["model"] = name
        if self.cfg.algo in OFF_POLICY and getattr(model, "replay_buffer", None) is not None:
            name = f"replay_buffer_{tag}.npz"
            _atomic_binary(self.ckpt_dir / name,
                           lambda f: save_replay_buffer(model.replay_buffer, f))
            rec["replay_buffer"] = name
        vn = find_vecnormalize(model.get_env())
        if vn is not None:
            name = f"vecnormalize_{tag}.npz"
            _atomic_binary(self.ckpt_dir / name, lambda f: save_vecnormalize(vn, f))
            rec["vecnormalize"] = name
        name = f"actions_{tag}.npy"
        _atomic_binary(self.ckpt_dir / name, _action_log(model).save)
        rec["actions"] = name
        name = f"rng_{tag}.json"
        write_json(self.ckpt_dir / name, rng_state(model))
        rec["rng"] = name
        name = f"evaluations_{tag}.json"  # a resume reads these, not metrics.csv
        # each row as [key, value] pairs: the columns keep their order (write_json sorts
        # the keys of objects)
        write_json(self.ckpt_dir / name, [[[k, v] for k, v in r.items()] for r in self.rows],
                   exact=True)
        rec["evaluations"] = name
        buf = getattr(model, "ep_info_buffer", None)
        rec["ep_info"] = [{k: float(v) for k, v in e.items()
                           if isinstance(v, (int, float, np.number))} for e in (buf or [])]
        if self.best is not None and (self.out / "best_model.zip").exists():
            name = f"best_model_{tag}.zip"
            data = (self.out / "best_model.zip").read_bytes()
            _atomic_binary(self.ckpt_dir / name, lambda f: f.write(data))
            rec["best_model"] = name
            rec["best"] = dict(self.best)
        rec["sha256"] = {rec[k]: sha256_file(self.ckpt_dir / rec[k])
                         for k in _CHECKPOINT_FILES if k in rec}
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
            # the task metrics of the same episodes (TensorBoard's task/<metric>)
            for key in sorted({k for e in buf for k in e} - {"r", "l", "t"}):
                vals = [float(e[key]) for e in buf
                        if isinstance(e.get(key), (int, float, np.number))]
                if vals:
                    m[f"train_{key}_mean"] = float(np.mean(vals))
        if self.best is not None:
            m["best_timesteps"] = self.best["timesteps"]
            m[f"best_{self._best_name()}"] = self.best["value"]
        if self.rows:
            last = self.rows[-1]
            m["eval_timesteps"] = last["timesteps"]
            m.update({f"eval_{k}": v for k, v in last.items()
                      if k not in ("timesteps", "wall_time_s")})
        write_json(self.out / "metrics.json", m)
        return m

    # ----------------------------------------------------- create / load
    def _new_model(self, venv, tensorboard: bool = True):
        return new_model(self.cfg.algo, self.cfg.algo_kwargs, venv, self.cfg.seed,
                         str(self.out / "tb") if tensorboard else None)

    def _read_latest(self) -> dict | None:
        """``latest.json``, checked: typed fields, file names inside ``checkpoints/``,
        checksums that match (before anything is loaded)."""
        run_subdir(self.out, "checkpoints")
        path = self.ckpt_dir / "latest.json"
        if not path.exists() and not path.is_symlink():
            return None
        latest = read_json(path)
        if not isinstance(latest, dict):
            raise RunError(f"{path} is not an object; delete it to restart the run, or "
                           "rerun into a new --out")
        for key, typ in (("timesteps", int), ("model", str)):
            if not isinstance(latest.get(key), typ) or isinstance(latest.get(key), bool):
                raise RunError(f"{path}: {key} is missing or not a {typ.__name__}; delete it "
                               "to restart the run, or rerun into a new --out")
        if latest["timesteps"] < 0:
            raise RunError(f"{path}: timesteps is {latest['timesteps']}, a negative step "
                           "count; the file is damaged: delete it to restart the run, or "
                           "rerun into a new --out")
        for key in ("algo", "preset"):
            if latest.get(key, getattr(self.cfg, key)) != getattr(self.cfg, key):
                raise RunError(f"{path}: the checkpoint is of {key} {latest[key]!r}, but "
                               f"config.json says {getattr(self.cfg, key)!r}; refusing to "
                               "load one into the other")
        names = [latest[k] for k in _CHECKPOINT_FILES if latest.get(k) is not None]
        for key in ("actions", "rng"):
            if not isinstance(latest.get(key), str):
                raise RunError(f"{path}: the checkpoint has no {key} file (written by an older "
                               "mjrescue, which restarted episodes at checkpoints); it cannot "
                               "be resumed exactly: rerun into a new --out")
        for name in names:
            inside(self.ckpt_dir, name, path)
        verify_checksums(self.ckpt_dir, latest.get("sha256"), path, names)
        return latest

    def _load_model(self, venv, latest: dict):
        """The learner of ``latest`` on ``venv``, which is rebuilt as the run had it
        (:func:`mjrescue.train.run_state.replay`), the generators restored last."""
        from collections import deque

        reference = self._new_model(venv, tensorboard=False)
        model = load_model(self.cfg.algo, self.ckpt_dir / latest["model"], env=venv,
                           reference=reference, tensorboard_log=str(self.out / "tb"))
        if latest.get("replay_buffer"):
            load_replay_buffer(model, self.ckpt_dir / latest["replay_buffer"])
        info = latest.get("ep_info")
        if isinstance(info, list):
            window = getattr(model, "_stats_window_size", 100)
            model.ep_info_buffer = deque((e for e in info if isinstance(e, dict)),
                                         maxlen=window)
            model.ep_success_buffer = deque(maxlen=window)
        n = int(latest["timesteps"])
        actions = load_actions(self.ckpt_dir / latest["actions"], venv.num_envs, n,
                               venv.num_envs)
        replay(model, actions, self.cfg.seed)
        if latest.get("vecnormalize"):  # the replay rebuilt them; the file must agree
            saved = load_vecnormalize(self.ckpt_dir / latest["vecnormalize"])
            vn = find_vecnormalize(venv)
            if vn is None or vn.norm_obs != saved.norm_obs or (
                    vn.norm_obs and not np.array_equal(saved.obs_rms.mean, vn.obs_rms.mean)) \
                    or not np.array_equal(saved.ret_rms.var, vn.ret_rms.var):
                raise RunError(f"{self.ckpt_dir / latest['vecnormalize']}: the replayed env "
                               "copies do not give the saved normalization statistics (the "
                               "env or its code changed since the checkpoint); rerun into a "
                               "new --out")
        rng_path = self.ckpt_dir / latest["rng"]
        set_rng_state(model, read_json(rng_path), rng_path)
        return model

    def _evaluations(self, latest: dict) -> list[dict]:
        """The evaluation rows as they stood at the checkpoint: its ``evaluations`` file
        (under ``latest.json``'s checksums); a checkpoint of an older trainer, which
        has none, reads them from ``metrics.csv`` (rows up to the checkpoint)."""
        if not latest.get("evaluations"):
            return [r for r in read_csv_rows(self.out / "metrics.csv")
                    if isinstance(r.get("timesteps"), int)
                    and r["timesteps"] <= int(latest["timesteps"])]
        path = self.ckpt_dir / latest["evaluations"]
        data = read_json(path, exact=True)
        try:
            rows = [dict((str(k), v) for k, v in r) for r in data]
        except (TypeError, ValueError):
            rows = None
        if not (isinstance(data, list) and rows is not None and all(
                isinstance(r.get("timesteps"), int) and not isinstance(r["timesteps"], bool)
                for r in rows)):
            raise RunError(f"{path} is not a list of evaluation rows with integer timesteps; "
                           "the file is damaged: delete latest.json to restart the run, or "
                           "rerun into a new --out")
        return rows

    def _restore_best(self, latest: dict) -> None:
        """The best model as it stood at the checkpoint (a later one died with the kill)."""
        best_path = self.out / "best_model.zip"
        if latest.get("best_model"):
            data = (self.ckpt_dir / latest["best_model"]).read_bytes()
            _atomic_binary(best_path, lambda f: f.write(data))
            best = latest.get("best")
            if not (isinstance(best, dict) and isinstance(best.get("timesteps"), int)
                    and isinstance(best.get("value"), (int, float))):
                raise RunError(f"{self.ckpt_dir / 'latest.json'}: best is not "
                               "{timesteps, value}; the file is damaged")
            self.best = {"timesteps": best["timesteps"], "value": float(best["value"])}
        else:
            best_path.unlink(missing_ok=True)
            self.best = None
        update_manifest(self.out, ["best_model.zip"])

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
        writable_dir(self.out, "--out")
        with RunLock(self.out):
            try:
                return self._train(resume)
            except KeyboardInterrupt:
                raise Interrupted(self._interrupted_text()) from None

    def _interrupted_text(self) -> str:
        latest = None
        try:
            latest = read_json(self.ckpt_dir / "latest.json")
        except (OSError, ValueError):
            pass
        at = (f"the newest checkpoint is at {latest.get('timesteps')} of "
              f"{self.cfg.timesteps} timesteps" if isinstance(latest, dict)
              else "no checkpoint was written yet")
        return (f"train {self.cfg.preset}: interrupted; {at}; continue with: mjrescue train "
                f"{self.cfg.preset} --resume --out {self.out}")

    def _train(self, resume: bool) -> dict:
        t_run = time.perf_counter()
        import torch
        from stable_baselines3.common.vec_env import VecNormalize

        torch.set_num_threads(self.cfg.torch_threads)

        self.out.mkdir(parents=True, exist_ok=True)
        run_subdir(self.out, "checkpoints")  # written below: never through a link
        latest = None
        if resume:
            for p in self.ckpt_dir.glob(".*.tmp"):
                p.unlink(missing_ok=True)  # a write cut by the kill
            latest = self._read_latest()
        elif (self.out / "config.json").exists():
            raise ValueError(f"out {self.out} already holds a run; pass --resume to continue "
                             "it, or choose another --out")
        venv = make_train_vec(self.preset, self.cfg.n_copies, self.cfg.env_kwargs)
        self._check_spaces(venv)
        norm_obs, norm_reward = normalize_flags(self.cfg.normalize)
        if norm_obs or norm_reward:
            venv = VecNormalize(venv, norm_obs=norm_obs, norm_reward=norm_reward,
                                gamma=float(self.cfg.algo_kwargs.get("gamma", 0.99)))
        venv = ActionLog(venv)
        if latest is not None:
            model = self._load_model(venv, latest)
            self.resumed = True
            self.wall_before = float(latest.get("wall_time_s", 0.0))
            self.train_episodes = int(latest.get("train_episodes", 0))
            self.rows = self._evaluations(latest)
            write_csv_rows(self.out / "metrics.csv", self.rows)
            self._restore_best(latest)
        else:
            model = self._new_model(venv)
            self.rows = []
        rollout = rollout_steps(model)
        if sched := default_schedule(self.cfg, rollout):
            self.cfg = replace(self.cfg, **sched)
        config = {"command": "train", "argv": sys.argv[1:],
                  "train": config_jsonable(asdict(self.cfg)),
                  "preset": {"name": self.preset.name, "env_id": self.preset.env_id,
                             "description": self.preset.description},
                  "agents_per_copy": getattr(venv, "n_agents", 1),
                  "num_envs": venv.num_envs, **provenance()}
        if not (self.out / "config.json").exists():
            write_json(self.out / "config.json", config)
        else:  # a resume: the budget may have been extended
            old = read_json(self.out / "config.json")
            if old["train"].get("timesteps") != self.cfg.timesteps:
                old["train"]["timesteps"] = self.cfg.timesteps
                old.setdefault("resumes", []).append({"argv": sys.argv[1:],
                                                      "timesteps": self.cfg.timesteps})
                write_json(self.out / "config.json", old)
        update_manifest(self.out, ["config.json"])
        self.t_start = time.time()
        tm = self.timings
        tm["setup_s"] = time.perf_counter() - t_run
        remaining = self.cfg.timesteps - int(model.num_timesteps)
        for note in schedule_notes(self.cfg, rollout):
            print(f"train: {note}", file=sys.stderr)
        if remaining > 0:
            t_learn, aside = time.perf_counter(), tm["evaluation_s"] + tm["checkpoints_s"]
            from stable_baselines3.common.callbacks import CallbackList

            callbacks = [_make_callback(self)]
            if self.cfg.progress:
                callbacks.append(_progress_callback(
                    self.cfg, planned_timesteps(int(model.num_timesteps), remaining, rollout),
                    rollout))
            model.learn(total_timesteps=remaining, callback=CallbackList(callbacks),
                        reset_num_timesteps=latest is None, tb_log_name="run")
            tm["learning_s"] = (time.perf_counter() - t_learn
                                - (tm["evaluation_s"] + tm["checkpoints_s"] - aside))
        t_finish, aside = time.perf_counter(), tm["evaluation_s"] + tm["checkpoints_s"]
        if not self.rows or self.rows[-1]["timesteps"] != int(model.num_timesteps):
            self.evaluate(model, model.logger if remaining > 0 else None)
        if remaining > 0:
            # the final state with its final evaluation (and best model), so --resume on
            # a finished run is a no-op
            self.checkpoint(model)
        _atomic_binary(self.out / "model.zip", model.save)
        vn = find_vecnormalize(model.get_env())
        if vn is not None:
            _atomic_binary(self.out / VECNORMALIZE_FILE, lambda f: save_vecnormalize(vn, f))
        update_manifest(self.out, ["model.zip", VECNORMALIZE_FILE, "best_model.zip"])
        metrics = self.write_metrics(model)
        model.get_env().close()
        plot_curves(self.rows, self.out / "plots" / "evaluations.png", title=self.cfg.preset)
        if self.cfg.video:
            record_video(self.cfg.preset, self.out / "videos" / "final.mp4",
                         policy_path=str(self.out), seed=self.cfg.seed + 10_000,
                         env_overrides=self.cfg.env_overrides)
        tm["finish_s"] = (time.perf_counter() - t_finish
                          - (tm["evaluation_s"] + tm["checkpoints_s"] - aside))
        tm["run_s"] = time.perf_counter() - t_run
        write_json(self.out / "timings.json", {k: round(v, 4) for k, v in tm.items()})
        return metrics


#: The files of a checkpoint, by their key in ``latest.json``.
_CHECKPOINT_FILES = ("model", "replay_buffer", "vecnormalize", "best_model", "actions", "rng",
                     "evaluations")


def _action_log(model) -> ActionLog:
    env = model.get_env()
    while not isinstance(env, ActionLog):
        env = env.venv
    return env


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a run: the message says where it stands and how to continue."""


def train(cfg: TrainConfig, resume: bool = False) -> dict:
    """Train (or resume) the run described by ``cfg``; returns metrics.json's dict."""
    return Run(cfg).train(resume=resume)


#: Fields of config.json's ``train`` section a resume needs, with their types.
_RESUME_FIELDS = {"preset": str, "algo": str, "timesteps": int, "seed": int, "n_copies": int,
                  "checkpoint_every": int, "eval_every": int, "eval_episodes": int,
                  "keep_checkpoints": int, "normalize": (bool, str), "progress": bool}


def load_run_config(out: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` saved in ``out/config.json`` (for ``--resume``), checked
    against its checksum in ``manifest.json`` when the run has one."""
    from .runio import MANIFEST, read_manifest

    path = Path(out) / "config.json"
    if not path.exists():
        raise ValueError(f"--resume: {path} does not exist; start the run without --resume")
    sums = read_manifest(out)
    if sums is not None and "config.json" in sums:
        verify_checksums(out, sums, Path(out) / MANIFEST, ["config.json"])
    data = read_json(path)
    if not isinstance(data, dict) or data.get("command") != "train" \
            or not isinstance(data.get("train"), dict):
        raise RunError(f"--resume: {path} is not a training run's config (an object with "
                       "command \"train\" and a train section); rerun into a new --out")
    t = data["train"]
    known = {f.name for f in fields(TrainConfig)}
    if unknown := sorted(set(t) - known):
        raise RunError(f"--resume: {path} has unknown fields {unknown}")
    for key, typ in _RESUME_FIELDS.items():
        v = t.get(key)
        if not isinstance(v, typ) or (typ is int and isinstance(v, bool)):
            raise RunError(f"--resume: {path}: train.{key} is "
                           f"{'missing' if key not in t else repr(v)}, not a "
                           f"{' or '.join(x.__name__ for x in (typ if isinstance(typ, tuple) else (typ,)))}; "
                           "the file is damaged: rerun into a new --out")
    for key in ("env_overrides", "hp_overrides"):
        if not isinstance(t.get(key, {}), dict):
            raise RunError(f"--resume: {path}: train.{key} is not an object")
    cfg = resolve_config(
        t["preset"], out, algo=t["algo"], timesteps=t["timesteps"], seed=t["seed"],
        n_copies=t["n_copies"], checkpoint_every=t["checkpoint_every"],
        eval_every=t["eval_every"], eval_episodes=t["eval_episodes"],
        keep_checkpoints=t["keep_checkpoints"], normalize=t["normalize"],
        progress=t["progress"], video=bool(t.get("video", False)),
        best_metric=t.get("best_metric"), best_rule=str(t.get("best_rule", "eval")),
        env_overrides=t.get("env_overrides", {}),
        hp_overrides=t.get("hp_overrides", {}), env_id=recorded_env_id(data))
    recorded = recorded_algo_kwargs(t, path)  # the run goes on with its own settings
    return cfg if recorded is None else dataclasses.replace(cfg, algo_kwargs=recorded)


def resume(out: str | Path, progress: bool | None = None, preset: str | None = None,
           algo: str | None = None, timesteps: int | None = None) -> dict:
    """Continue the run in ``out`` to its budget.

    ``preset`` and ``algo``, if given, must be the run's (else a ``ValueError``: a
    checkpoint of one learner is never loaded into another). ``timesteps``, if
    given, is the new total budget: it extends the run (it may not be below the
    newest checkpoint's timesteps)."""
    cfg = replace(load_run_config(out), out=str(out))
    if preset is not None and preset != cfg.preset:
        raise ValueError(f"--resume: {out} is a run of preset {cfg.preset!r}, not {preset!r}")
    if algo is not None and algo != cfg.algo:
        raise ValueError(f"--resume: {out} is a run of algo {cfg.algo!r}, not {algo!r}; a "
                         "checkpoint is never loaded into another learner: train into a new "
                         "--out")
    if progress is not None:
        cfg = replace(cfg, progress=progress)
    if timesteps is not None:
        done = Run(cfg)._read_latest()
        if done is not None and int(timesteps) < done["timesteps"]:
            raise ValueError(f"--timesteps {timesteps}: the run in {out} already has "
                             f"{done['timesteps']}; give at least that to extend it")
        cfg = replace(cfg, timesteps=int(timesteps))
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
        # a rerun with a new budget trains on to it (a smaller one is refused), so a
        # sweep never hands back the rows of an earlier budget
        m = resume(run_dir, progress=False, timesteps=params.get("timesteps"))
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
    for cell in cells:  # a bad grid value fails here, in one line, before any trial runs
        resolve_config(preset, out, algo=algo, timesteps=timesteps, eval_episodes=eval_episodes,
                       env_overrides={k[4:]: v for k, v in cell.items() if k.startswith("env.")},
                       hp_overrides={k[3:]: v for k, v in cell.items() if k.startswith("hp.")})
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
