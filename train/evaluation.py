"""``mjrescue evaluate`` and ``mjrescue video``: greedy episodes of a policy or a controller.

A *policy* here is an object with ``reset(env)`` (called after every
``env.reset``) and ``__call__(obs) -> actions`` for the env's active agents:
:class:`ControllerPolicy` wraps a scripted controller of
:data:`mjrescue.agents.controllers.CONTROLLERS`, :class:`SB3Policy` a trained SB3
model (greedy: ``deterministic=True``; the run's VecNormalize statistics applied
to observations when it has them).

The generic evaluator runs the episodes through the PettingZoo parallel env with
seeds ``seed, seed + 1, ...`` and reports, averaged over episodes:

====================  =========================================================
``episodes``          number of episodes
``mean_return``       undiscounted return per agent (mean over agents)
``mean_episode_len``  env steps per episode
``<metric>``          every key of the env's ``info["episode_metrics"]``,
                      averaged over the agents of an episode, then over episodes
====================  =========================================================

A task module may provide its own evaluator (the study's metrics need the whole
trajectory): :data:`TASK_EVALUATORS` maps a task to candidate
``(module, function, takes_names)`` entries, ``function(env_kwargs, policy,
episodes, seed) -> dict``; the first one that imports is used (formation:
``mjrescue.train.reports.formation.evaluate_formation``, physical evacuation:
``mjrescue.train.reports.evacuation.evaluate_evacuation``), else the generic one.
"""

from __future__ import annotations

import importlib
import pkgutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import registry
from .runio import provenance, read_json, write_json

#: task (PettingZoo module name) -> candidate task evaluators ``(module, function,
#: takes_names)``, first found wins; ``takes_names``: the function also accepts a
#: controller's name (and knows its baseline by name), else it gets the policy object.
TASK_EVALUATORS: dict[str, list[tuple[str, str, bool]]] = {
    "formation_v0": [("mjrescue.train.reports.formation", "evaluate_formation", True),
                     ("mjrescue.train.reports.formation", "evaluate_formation", True)],
    "evacuation_v0": [("mjrescue.train.reports.evacuation", "evaluate_evacuation", False)],
}


# ------------------------------------------------------------- policies
def load_controllers() -> None:
    """Import every ``mjrescue.agents`` module so that all controllers register."""
    import mjrescue.agents as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        try:
            importlib.import_module(f"{pkg.__name__}.{info.name}")
        except ImportError:
            continue


class ControllerPolicy:
    """A registered scripted controller, rebuilt for every episode."""

    def __init__(self, name: str):
        from mjrescue.agents.controllers import CONTROLLERS

        if name not in CONTROLLERS:
            load_controllers()
        if name not in CONTROLLERS:
            raise ValueError(f"unknown controller {name!r}; valid controllers: "
                             f"{', '.join(sorted(CONTROLLERS))}")
        self.name = name
        self._act: Callable | None = None

    def reset(self, env) -> None:
        from mjrescue.agents.controllers import get_controller

        self._act = get_controller(self.name, env)

    def __call__(self, obs: dict) -> dict:
        return self._act(obs)

    def __repr__(self) -> str:
        return f"ControllerPolicy({self.name!r})"


class SB3Policy:
    """A trained SB3 model acting greedily for every active agent (parameter sharing)."""

    def __init__(self, model, vecnormalize=None, deterministic: bool = True):
        self.model = model
        self.vecnormalize = vecnormalize
        self.deterministic = deterministic
        self.env = None

    def reset(self, env) -> None:
        self.env = env

    def __call__(self, obs: dict) -> dict:
        agents = [a for a in (self.env.agents if self.env is not None else obs) if a in obs]
        if not agents:
            return {}
        batch = np.stack([np.asarray(obs[a]) for a in agents])
        if self.vecnormalize is not None:
            batch = self.vecnormalize.normalize_obs(batch)
        act, _ = self.model.predict(batch, deterministic=self.deterministic)
        return {a: (int(act[i]) if np.ndim(act[i]) == 0 else act[i])
                for i, a in enumerate(agents)}

    def __repr__(self) -> str:
        return f"SB3Policy({type(self.model).__name__})"


def load_policy(path: str | Path, algo: str | None = None) -> SB3Policy:
    """An :class:`SB3Policy` from a model ``.zip`` or a run folder of ``mjrescue train``."""
    from .trainer import ALGOS, algo_class

    path = Path(path)
    run_dir = path if path.is_dir() else path.parent
    zip_path = path / "model.zip" if path.is_dir() else path
    if not zip_path.exists():
        raise ValueError(f"--policy {path}: no model found (expected a .zip or a run folder "
                         "with model.zip)")
    if algo is None and (run_dir / "config.json").exists():
        algo = read_json(run_dir / "config.json").get("train", {}).get("algo")
    candidates = [algo] if algo else list(ALGOS)
    errors = []
    for name in candidates:
        try:
            model = algo_class(name).load(str(zip_path), device="cpu")
            break
        except Exception as err:  # wrong class for this zip: try the next
            errors.append(f"{name}: {err}")
    else:
        raise ValueError(f"--policy {zip_path}: could not load it as {', '.join(candidates)} "
                         f"({'; '.join(errors)[:300]})")
    vn = None
    if (run_dir / "vecnormalize.pkl").exists():
        import pickle

        with open(run_dir / "vecnormalize.pkl", "rb") as f:
            vn = pickle.load(f)
        vn.training = False
    return SB3Policy(model, vn)


# -------------------------------------------------------------- episodes
def run_episode(env, policy, seed: int, frames: list | None = None) -> dict:
    """One episode; returns its generic metrics (see the module docstring)."""
    obs, _ = env.reset(seed=int(seed))
    policy.reset(env)
    agents = list(env.agents)
    returns = dict.fromkeys(agents, 0.0)
    task: dict[str, dict] = {}
    steps = 0
    if frames is not None:
        frames.append(env.render())
    while env.agents:
        acts = policy({a: obs[a] for a in env.agents})
        obs, rew, term, trunc, info = env.step(acts)
        steps += 1
        for a, r in rew.items():
            returns[a] = returns.get(a, 0.0) + float(r)
        for a, inf in info.items():
            if isinstance(inf, dict) and isinstance(inf.get("episode_metrics"), dict):
                task[a] = inf["episode_metrics"]
        if frames is not None:
            frames.append(env.render())
    out: dict[str, float] = {"mean_return": float(np.mean(list(returns.values()))),
                             "mean_episode_len": float(steps)}
    for key in sorted({k for m in task.values() for k in m}):
        vals = [float(m[key]) for m in task.values()
                if key in m and isinstance(m[key], (int, float, np.number, bool))]
        if vals:
            out[key] = float(np.mean(vals))
    return out


def average(episodes: list[dict]) -> dict:
    keys = sorted({k for e in episodes for k in e})
    out: dict[str, float] = {"episodes": len(episodes)}
    for k in keys:
        vals = [e[k] for e in episodes if k in e]
        out[k] = float(np.mean(vals))
    return out


def task_evaluator(preset: registry.Preset) -> Callable | None:
    """The task's own evaluator, called as ``fn(env_kwargs, policy, episodes, seed)``."""
    from .trainer import task_name

    for mod_name, fn_name, takes_names in TASK_EVALUATORS.get(task_name(preset), []):
        try:
            mod = importlib.import_module(mod_name)
        except ImportError:
            continue
        fn = getattr(mod, fn_name, None)
        if fn is None:
            continue
        if not takes_names:
            return fn

        def by_name(env_kwargs, policy, episodes, seed, _fn=fn):
            arg = policy.name if isinstance(policy, ControllerPolicy) else policy
            return _fn(env_kwargs, arg, episodes, seed)

        by_name.__module__ = fn.__module__
        return by_name
    return None


def evaluate_policy(preset: registry.Preset | str, policy, episodes: int = 10, seed: int = 0,
                    env_overrides: dict | None = None, generic: bool = False) -> dict:
    """Greedy episodes of ``policy`` on ``preset``: the task's evaluator, else the generic one."""
    from .trainer import make_parallel

    if isinstance(preset, str):
        preset = registry.get_preset(preset)
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    env_kwargs = {**preset.env_kwargs, **(env_overrides or {})}
    fn = None if generic else task_evaluator(preset)
    if fn is not None:
        return dict(fn(env_kwargs, policy, episodes, seed))
    env = make_parallel(preset, env_overrides)
    try:
        eps = [run_episode(env, policy, seed + k) for k in range(episodes)]
    finally:
        env.close()
    return average(eps)


def evaluate_controller(preset: str, controller: str, episodes: int = 10, seed: int = 0,
                        env_overrides: dict | None = None) -> dict:
    return evaluate_policy(preset, ControllerPolicy(controller), episodes, seed, env_overrides)


def make_policy(policy_path: str | None, controller: str | None, algo: str | None = None):
    if (policy_path is None) == (controller is None):
        raise ValueError("give exactly one of --policy PATH and --controller NAME")
    return load_policy(policy_path, algo) if policy_path else ControllerPolicy(controller)


def evaluate_command(preset_name: str, *, policy_path: str | None = None,
                     controller: str | None = None, episodes: int = 10, seed: int = 0,
                     out: str | Path | None = None, algo: str | None = None,
                     env_overrides: dict | None = None) -> dict:
    """What ``mjrescue evaluate`` does: metrics.json + config.json in ``out``."""
    preset = registry.get_preset(preset_name)
    policy = make_policy(policy_path, controller, algo)
    t0 = time.time()
    metrics = evaluate_policy(preset, policy, episodes, seed, env_overrides)
    metrics = {k: v for k, v in metrics.items() if isinstance(v, (int, float, np.number))}
    metrics["wall_time_s"] = round(time.time() - t0, 3)
    if out is not None:
        out = registry.out_dir(out)
        write_json(out / "metrics.json", metrics)
        write_json(out / "config.json", {
            "command": "evaluate", "preset": preset_name, "policy": policy_path,
            "controller": controller, "episodes": episodes, "seed": seed,
            "env_kwargs": {**preset.env_kwargs, **(env_overrides or {})},
            "evaluator": getattr(task_evaluator(preset), "__module__", "generic"),
            **provenance()})
    return metrics


def record_video(preset_name: str, out_file: str | Path, *, policy_path: str | None = None,
                 controller: str | None = None, seed: int = 0, algo: str | None = None,
                 env_overrides: dict | None = None) -> tuple[Path, dict[str, Any]]:
    """One rendered episode as MP4 (``mjrescue video``); returns the path and its metrics."""
    from mjrescue.envs.rendering import write_mp4

    from .trainer import make_parallel

    preset = registry.get_preset(preset_name)
    policy = make_policy(policy_path, controller, algo)
    env = make_parallel(preset, env_overrides, render_mode="rgb_array")
    frames: list = []
    try:
        metrics = run_episode(env, policy, seed, frames)
        fps = env.metadata.get("render_fps", 10)
    finally:
        env.close()
    path = write_mp4(frames, out_file, fps=fps)
    metrics["frames"] = len(frames)
    return Path(path), metrics
