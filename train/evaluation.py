"""``mjrescue evaluate`` and ``mjrescue video``: greedy episodes of a policy or a controller.

A *policy* (built by :mod:`mjrescue.train.factory`) is an object with ``reset(env)`` (called after every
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

A study may register its own evaluator (its metrics need the whole trajectory)
with :func:`mjrescue.train.registry.register_evaluator`; :func:`evaluate_policy`
uses it where one is registered for the preset's task (formation:
:func:`mjrescue.train.formation_study.evaluate_formation`, physical evacuation:
:func:`mjrescue.train.presets.evacuation.evaluate_evacuation`), else the generic one.
Both task evaluators step their episodes side by side (:func:`run_episodes`: one policy
call per step for every robot of every running episode, the same results as the
episodes one after the other through :func:`run_episode`).
"""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import registry
from .factory import ControllerPolicy, make_parallel, make_policy, task_name
from .runio import provenance, writable_dir, write_json

# -------------------------------------------------------------- episodes
def run_episode(env, policy, seed: int, frames: list | None = None,
                max_steps: int | None = None,
                frame: Callable[[Any, int, dict], np.ndarray | None] | None = None,
                watch: Any = None, rewards: list | None = None) -> dict:
    """One episode; returns its generic metrics (see the module docstring).

    ``frames``: a list the rendered frames are appended to (``frame(env, step,
    returns)`` makes each one where given, else ``env.render()``; a ``frame`` that
    returns None skips that step); ``max_steps``: stop after that many env steps (the
    metrics are then of the steps run). ``watch``: an observer of the loop, for a
    study's own per-step measures (the formation study's action use and trajectory,
    :func:`mjrescue.train.formation_study.run_formation_episode`):
    ``watch.begin(env)`` after the reset, ``watch.before(env, actions)`` before each
    env step and ``watch.after(env)`` after it. ``rewards``: a list each step's reward
    dict (agent -> reward) is appended to, for a task evaluator that sums the episode
    its own way. :func:`run_episodes` runs many episodes side by side with the same
    loop."""
    obs, _ = env.reset(seed=int(seed))
    policy.reset(env)
    agents = list(env.agents)
    returns = dict.fromkeys(agents, 0.0)
    task: dict[str, dict] = {}
    steps = 0

    def grab():
        if frames is not None:
            img = frame(env, steps, returns) if frame is not None else env.render()
            if img is not None:
                frames.append(img)

    if watch is not None:
        watch.begin(env)
    grab()
    while env.agents and (max_steps is None or steps < max_steps):
        acts = policy({a: obs[a] for a in env.agents})
        if watch is not None:
            watch.before(env, acts)
        obs, rew, term, trunc, info = env.step(acts)
        steps += 1
        _tally(returns, task, rewards, rew, info)
        if watch is not None:
            watch.after(env)
        grab()
    return _episode_metrics(returns, steps, task)


def _tally(returns: dict, task: dict, rewards: list | None, rew: dict, info: dict) -> None:
    """One step's rewards and episode metrics into an episode's running records."""
    if rewards is not None:
        rewards.append(rew)
    for a, r in rew.items():
        returns[a] = returns.get(a, 0.0) + float(r)
    for a, inf in info.items():
        if isinstance(inf, dict) and isinstance(inf.get("episode_metrics"), dict):
            task[a] = inf["episode_metrics"]


def _episode_metrics(returns: dict, steps: int, task: dict) -> dict:
    out: dict[str, float] = {"mean_return": float(np.mean(list(returns.values()))),
                             "mean_episode_len": float(steps)}
    for key in sorted({k for m in task.values() for k in m}):
        vals = [float(m[key]) for m in task.values()
                if key in m and isinstance(m[key], (int, float, np.number, bool))]
        if vals:
            out[key] = float(np.mean(vals))
    return out


def batches_rows(policy) -> bool:
    """Whether ``policy`` acts on many agents' observations in one call
    (``act_rows(batch) -> actions`` and ``actions_for(agents, actions) -> dict``, as
    :class:`~mjrescue.train.factory.SB3Policy` does), so that :func:`run_episodes` can
    step episodes side by side."""
    return callable(getattr(policy, "act_rows", None)) and \
        callable(getattr(policy, "actions_for", None))


def env_copies(first, n: int) -> list:
    """``first`` and ``n - 1`` deep copies of it that share its ``MjModel`` where it has
    one (one compile, as :class:`~mjrescue.envs.batched.BatchedVecEnv` makes its copies),
    each with its own generator (seeded by its episode's ``reset(seed=...)``)."""
    model = getattr(first, "model", None)
    out = [first]
    for _ in range(n - 1):
        e = copy.deepcopy(first, memo={id(model): model} if model is not None else None)
        if hasattr(e, "_np_random"):
            e._np_random = None
        out.append(e)
    return out


class _Running:
    """An episode in progress in :func:`run_episodes`."""

    __slots__ = ("k", "env", "obs", "returns", "task", "steps", "watch", "rewards", "agents")

    def __init__(self, k, env, obs, watch, rewards):
        self.k, self.env, self.obs, self.watch, self.rewards = k, env, obs, watch, rewards
        self.returns = dict.fromkeys(env.agents, 0.0)
        self.task: dict[str, dict] = {}
        self.steps = 0
        self.agents: list = []


def run_episodes(envs: list, policy, seeds, *, watch: Callable[[], Any] | None = None,
                 finish: Callable[..., dict] | None = None,
                 rewards: bool = False) -> list[dict]:
    """The episodes of ``seeds`` (one per seed, in order), stepped side by side on
    ``envs`` (independent envs of one task, e.g. :func:`env_copies`): at every step all
    active agents of all running episodes act through **one** ``policy.act_rows`` call
    (:func:`batches_rows`), then every env steps; an env whose episode ended starts the
    next seed's. Returns what :func:`run_episode` returns for each episode, or what
    ``finish(env, metrics, watch, rewards)`` makes of it while the env still holds the
    episode's last state (``watch``: a factory of one observer per episode, as
    :func:`run_episode`'s; ``rewards``: keep each episode's reward dicts for ``finish``).

    Each episode runs exactly as :func:`run_episode` runs it on its own (the same reset,
    the same steps, the agents' rows in the env's agent order), so the results are the
    same as one episode after the other whenever a row's action does not depend on the
    other rows of its call: true of a greedy :class:`~mjrescue.train.factory.SB3Policy`
    (it pads every call to the same kernel, see there), not of sampled actions, which
    draw from the generator in another order. A policy that does not act on rows runs
    its episodes one after the other on ``envs[0]``."""
    seeds = [int(s) for s in seeds]
    if not batches_rows(policy):
        out = []
        for k, s in enumerate(seeds):
            w = watch() if watch is not None else None
            rew: list | None = [] if rewards else None
            ep = run_episode(envs[0], policy, s, watch=w, rewards=rew)
            out.append(finish(envs[0], ep, w, rew) if finish is not None else ep)
        return out
    results: list[dict | None] = [None] * len(seeds)
    nxt = 0

    def start(env) -> _Running | None:
        nonlocal nxt
        if nxt >= len(seeds):
            return None
        k, nxt = nxt, nxt + 1
        obs, _ = env.reset(seed=seeds[k])
        policy.reset(env)
        w = watch() if watch is not None else None
        if w is not None:
            w.begin(env)
        return _Running(k, env, obs, w, [] if rewards else None)

    running = []
    for e in envs[:len(seeds)]:
        r = start(e)
        while r is not None and not r.env.agents:  # an episode over at its reset
            r = _finish(r, results, finish, start)
        if r is not None:
            running.append(r)
    while running:
        rows = []
        for r in running:
            obs = r.obs
            r.agents = [a for a in r.env.agents if a in obs]
            rows.extend(obs[a] for a in r.agents)
        acts = policy.act_rows(np.stack(rows)) if rows else None
        i = 0
        still = []
        for r in running:
            n = len(r.agents)
            a = policy.actions_for(r.agents, acts[i:i + n]) if n else {}
            i += n
            env = r.env
            if r.watch is not None:
                r.watch.before(env, a)
            r.obs, rew, _term, _trunc, info = env.step(a)
            r.steps += 1
            _tally(r.returns, r.task, r.rewards, rew, info)
            if r.watch is not None:
                r.watch.after(env)
            if env.agents:
                still.append(r)
                continue
            r = _finish(r, results, finish, start)
            while r is not None and not r.env.agents:
                r = _finish(r, results, finish, start)
            if r is not None:
                still.append(r)
        running = still
    return results  # type: ignore[return-value]


def _finish(r: _Running, results: list, finish, start) -> _Running | None:
    """Record ``r``'s ended episode; its env's next episode (None when none is left)."""
    ep = _episode_metrics(r.returns, r.steps, r.task)
    results[r.k] = finish(r.env, ep, r.watch, r.rewards) if finish is not None else ep
    return start(r.env)


def average(episodes: list[dict]) -> dict:
    keys = sorted({k for e in episodes for k in e})
    out: dict[str, float] = {"episodes": len(episodes)}
    for k in keys:
        vals = [e[k] for e in episodes if k in e]
        out[k] = float(np.mean(vals))
    return out


def task_evaluator(preset: registry.Preset) -> Callable | None:
    """The task's own evaluator, called as ``fn(env_kwargs, policy, episodes, seed)``."""
    ev = registry.get_evaluator(task_name(preset))
    if ev is None:
        return None
    if not ev.takes_names:
        return ev.fn

    def by_name(env_kwargs, policy, episodes, seed, _fn=ev.fn):
        arg = policy.name if isinstance(policy, ControllerPolicy) else policy
        return _fn(env_kwargs, arg, episodes, seed)

    by_name.__module__ = ev.fn.__module__
    return by_name


def evaluate_policy(preset: registry.Preset | str, policy, episodes: int = 10, seed: int = 0,
                    env_overrides: dict | None = None, generic: bool = False) -> dict:
    """Greedy episodes of ``policy`` on ``preset``: the task's evaluator, else the generic one."""
    if isinstance(preset, str):
        preset = registry.get_preset(preset)
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    _check_seed(seed, "seed")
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


def evaluate_command(preset_name: str, *, policy_path: str | None = None,
                     controller: str | None = None, episodes: int = 10, seed: int = 0,
                     out: str | Path | None = None, algo: str | None = None,
                     env_overrides: dict | None = None, trust: bool = False) -> dict:
    """What ``mjrescue evaluate`` does: metrics.json + config.json in ``out``."""
    preset = registry.get_preset(preset_name)
    if out is not None:
        writable_dir(out, "evaluate --out")
    policy = make_policy(policy_path, controller, algo, trust)
    preset = preset_for_policy(preset, policy)
    check_controller_fits(controller, preset)
    if policy_path is not None:
        env = make_parallel(preset, env_overrides)
        try:
            check_policy_fits(policy, preset, env)
        finally:
            env.close()
    t0 = time.time()
    metrics = evaluate_policy(preset, policy, episodes, seed, env_overrides)
    metrics = {k: v for k, v in metrics.items() if isinstance(v, (int, float, np.number))}
    metrics["wall_time_s"] = round(time.time() - t0, 3)
    if out is not None:
        out = registry.out_dir(out)
        write_json(out / "metrics.json", metrics)
        write_json(out / "config.json", {
            "command": "evaluate", "preset": preset_name, "env_id": preset.env_id,
            "policy": policy_path,
            "controller": controller, "episodes": episodes, "seed": seed,
            "env_kwargs": {**preset.env_kwargs, **(env_overrides or {})},
            "evaluator": getattr(task_evaluator(preset), "__module__", "generic"),
            **provenance()})
    return metrics


def record_video(preset_name: str, out_file: str | Path, *, policy_path: str | None = None,
                 controller: str | None = None, seed: int = 0, algo: str | None = None,
                 env_overrides: dict | None = None, trust: bool = False,
                 max_steps: int | None = None, fps: float | None = None,
                 size: tuple[int, int] | None = None, hud: bool = True,
                 progress: bool = False, frame_every: int = 1) -> tuple[Path, dict[str, Any]]:
    """One rendered episode as MP4 (``mjrescue video``); returns the path and its metrics.

    Every frame is fitted into ``size`` (default :data:`~mjrescue.envs.rendering.
    VIDEO_SIZE`, aspect kept) and, with ``hud``, has a side panel
    (:func:`~mjrescue.envs.rendering.compose_frame`) with the step, the simulated time,
    the agents still in the episode and their mean return so far, and the env's legend
    (what each colour is, :meth:`legend`, where the env has one), the scene trimmed of
    the render's empty margins (:func:`~mjrescue.envs.rendering.content_box`) and
    fitted beside the panel; ``fps`` defaults to
    :data:`~mjrescue.envs.rendering.VIDEO_FPS` for every task; ``max_steps`` cuts the
    episode short; ``progress`` shows a bar over the episode's steps; ``frame_every``
    keeps every n-th step's frame (the first and the last always)."""
    from mjrescue.envs.rendering import (VIDEO_FPS, VIDEO_SIZE, check_fps, compose_frame,
                                         content_box, fit_frame, mp4_writer)

    out_file = Path(out_file)
    if out_file.suffix.lower() != ".mp4" or out_file.is_dir():
        raise ValueError(f"video --out {out_file}: give a file name ending in .mp4 "
                         f"({'a folder' if out_file.is_dir() else 'not an .mp4 name'})")
    for name, v in (("max_steps", max_steps), ("frame_every", frame_every)):
        if v is not None and not v > 0:
            raise ValueError(f"video --{name.replace('_', '-')} must be > 0, got {v!r}")
    fps = check_fps(VIDEO_FPS if fps is None else fps, "video --fps")
    _check_seed(seed, "video --seed")
    size = tuple(size or VIDEO_SIZE)
    if len(size) != 2 or not all(isinstance(s, int) and 16 <= s <= 4096 for s in size):
        raise ValueError(f"video --size must be WIDTHxHEIGHT with sides in [16, 4096], "
                         f"got {size!r}")
    writable_dir(out_file.parent, "video --out")
    policy = make_policy(policy_path, controller, algo, trust)
    preset = preset_for_policy(registry.get_preset(preset_name), policy)
    check_controller_fits(controller, preset)
    env = make_parallel(preset, env_overrides, render_mode="rgb_array")
    try:
        check_policy_fits(policy, preset, env)
    except ValueError:
        env.close()
        raise
    dt = float(getattr(env, "dt", 0.0) or 0.0)
    limit = max_steps or _episode_limit(env)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=limit, desc=f"video {preset_name}", unit="step")

    legend: list = []
    box: list = []

    def frame(e, step, returns):
        if bar is not None and step:
            bar.update(1)
        if step % frame_every and e.agents and (max_steps is None or step < max_steps):
            return None  # a skipped step
        scene = e.render()
        if not hud:
            return fit_frame(scene, size)
        if step == 0:  # the scene's extent and its colours, as the first frame shows them
            box[:] = content_box(scene)
            if hasattr(e, "legend"):
                legend[:] = e.legend()
        y0, y1, x0, x1 = box
        scene = scene[y0:y1, x0:x1]
        ret = float(np.mean(list(returns.values()))) if returns else 0.0
        lines = [preset_name, f"step {step}" + (f" of {limit}" if limit else "")]
        if dt:
            lines.append(f"time {step * dt:.1f} s")
        cycle = getattr(getattr(e, "sim", None), "cycle", None)
        if isinstance(cycle, (int, np.integer)):  # the rescue city's clock
            lines.append(f"cycle {int(cycle)} of {e.config.n_cycles}")
        lines += [f"agents in play {len(e.agents)}/{len(e.possible_agents)}",
                  f"mean return {ret:+.3g}"]
        if not e.agents:
            lines.append("episode over")
        return compose_frame(scene, size, lines, legend)

    try:  # every frame goes to the encoder as it is made (none is kept in memory)
        with mp4_writer(out_file, fps) as video:
            metrics = run_episode(env, policy, seed, video, max_steps=max_steps, frame=frame)
        steps = int(metrics["mean_episode_len"])
        metrics["end"] = episode_end(env, metrics, steps, _episode_limit(env), max_steps)
        if bar is not None:  # the bar ends at 100 % of the steps run, and says why
            bar.total = steps
            bar.set_postfix_str(metrics["end"], refresh=False)
            bar.update(steps - bar.n)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(
            f"interrupted; {out_file} was not written (the previous file, if any, is kept); "
            "the same command records the episode again from its start") from None
    finally:
        env.close()
        if bar is not None:
            bar.close()
    metrics["frames"] = video.frames
    return out_file, metrics


def episode_end(env, metrics: dict, steps: int, limit: int | None,
                max_steps: int | None) -> str:
    """Why an episode of ``steps`` env steps stopped, in words: cut by ``--max-steps``, at
    the env's step limit, or because every agent finished before it (with what the
    task's episode metrics say: the formation's group at the goal, robots evacuated)."""
    if env.agents and max_steps is not None and steps >= max_steps:
        return f"stopped by --max-steps {max_steps}"
    if env.agents or (limit is not None and steps >= limit):
        return f"time limit: {steps} steps" if limit is None else f"time limit: {limit} steps"
    n = len(env.possible_agents)
    detail = []
    if metrics.get("success") == 1.0:
        detail.append("the group reached the goal")
    for key, word in (("evacuated", "evacuated"), ("died", "died")):
        if key in metrics:
            detail.append(f"{round(metrics[key] * n)} of {n} robots {word}")
    why = f": {', '.join(detail)}" if detail else ""
    return f"every agent finished at step {steps}" + (f" of {limit}" if limit else "") + why


def _space_text(space) -> str:
    return f"{type(space).__name__}{tuple(space.shape) if space.shape else ''}" + (
        f"({space.n})" if hasattr(space, "n") else "")


def preset_for_policy(preset: registry.Preset, policy) -> registry.Preset:
    """``preset`` on the env ``policy`` was trained on, where ``policy`` is a run of that
    preset whose ``config.json`` records another env (a run of an older env version,
    e.g. ``pz:formation_v0`` after the preset moved to ``pz:formation_v1``:
    :func:`~mjrescue.train.registry.run_preset`); else ``preset`` itself."""
    env_id = getattr(policy, "run_env_id", None)
    if env_id and getattr(policy, "run_preset", None) == preset.name:
        return registry.run_preset(preset.name, env_id)
    return preset
def check_controller_fits(controller: str | None, preset: registry.Preset) -> None:
    """A scripted controller must drive the preset's task: else a one-line ``ValueError``
    naming the preset and the controllers that fit it, before an env is built."""
    if controller is None:
        return
    from mjrescue.agents.controllers import misfit

    why = misfit(controller, task_name(preset))
    if why is not None:
        raise ValueError(f"--controller {controller} does not fit preset {preset.name!r}: {why}")


def check_policy_fits(policy, preset: registry.Preset, env) -> None:
    """A trained policy (:class:`SB3Policy`) must take ``env``'s observations and give its
    actions: else a one-line ``ValueError`` naming the preset it was trained on and
    ``preset``, before an episode runs (a controller fits every task it knows)."""
    model = getattr(policy, "model", None)
    if model is None or not getattr(env, "possible_agents", None):
        return
    agent = env.possible_agents[0]
    obs, act = env.observation_space(agent), env.action_space(agent)
    m_obs, m_act = model.observation_space, model.action_space
    if (type(m_obs) is type(obs) and m_obs.shape == obs.shape and type(m_act) is type(act)
            and m_act.shape == act.shape and getattr(m_act, "n", None) == getattr(act, "n", None)):
        return
    run = getattr(policy, "run_preset", None)
    trained = f"was trained on preset {run!r}" if run else "was trained"
    raise ValueError(
        f"--policy {getattr(policy, 'source', '')}: it {trained} (observations "
        f"{_space_text(m_obs)}, actions {_space_text(m_act)}), but preset {preset.name!r} has "
        f"observations {_space_text(obs)}, actions {_space_text(act)}; evaluate it on "
        + (f"{run!r} or " if run else "") + "a preset with the same spaces")


def _check_seed(seed, where: str = "--seed") -> int:
    """``seed`` as an episode seed (an integer >= 0), else a one-line ``ValueError``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{where} must be an integer >= 0, got {seed!r}")
    return int(seed)


def _episode_limit(env) -> int | None:
    """The env's step limit (for a progress bar), when its config has one: ``max_steps``,
    or the rescue city's ``n_cycles`` in decision rounds of ``decision_period`` cycles
    (one parallel step each)."""
    cfg = getattr(env, "config", None)
    v = getattr(cfg, "max_steps", None)
    if isinstance(v, int):
        return v
    v, period = getattr(cfg, "n_cycles", None), getattr(cfg, "decision_period", 1)
    if isinstance(v, int) and isinstance(period, int) and period > 0:
        return -(-v // period)
    return None


def export_trajectories(preset_name: str, out: str | Path, *, policy_path: str | None = None,
                        controller: str | None = None, seed: int = 0, episodes: int = 1,
                        algo: str | None = None, env_overrides: dict | None = None,
                        trust: bool = False, force: bool = False) -> list[Path]:
    """``mjrescue export-trajectories``: ``episodes`` greedy episodes of a physical task
    (formation, physical evacuation) as JuPedSim SQLite files, which PedPy reads
    (:mod:`mjrescue.envs.trajectory_io`): ``out/episode_<seed>.sqlite``, one per episode
    seed ``seed, seed + 1, ...``. An earlier export of any of those episodes in ``out``
    is refused (a ``ValueError`` before anything runs) unless ``force``, which
    overwrites them; Ctrl-C keeps the episodes written so far and says which."""
    from mjrescue.envs.base import PhysicalParallelEnv
    from mjrescue.envs.trajectory_io import record_episode

    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    _check_seed(seed, "export-trajectories --seed")
    out = Path(out)
    writable_dir(out, "export-trajectories --out")
    earlier = [f"episode_{seed + k}.sqlite" for k in range(episodes)
               if os.path.lexists(out / f"episode_{seed + k}.sqlite")]
    if earlier and not force:
        raise ValueError(f"export-trajectories --out {out} already holds {earlier[0]}"
                         + (f" and {len(earlier) - 1} more" if len(earlier) > 1 else "")
                         + " of an earlier export; pass --force to overwrite them, or choose "
                         "another --out")
    policy = make_policy(policy_path, controller, algo, trust)
    preset = preset_for_policy(registry.get_preset(preset_name), policy)
    check_controller_fits(controller, preset)
    env = make_parallel(preset, env_overrides)
    try:
        if not isinstance(env, PhysicalParallelEnv):
            raise ValueError(f"export-trajectories: preset {preset_name!r} is not a physical "
                             "task (robots in MuJoCo); use a formation or physical "
                             "evacuation preset")
        check_policy_fits(policy, preset, env)
        paths = []
        try:
            for k in range(episodes):
                path = out / f"episode_{seed + k}.sqlite"
                record_episode(env, policy, seed + k, path)
                paths.append(path)
        except KeyboardInterrupt:
            kept = (f"{len(paths)} written ({', '.join(p.name for p in paths)}) are kept"
                    if paths else "none was written")
            raise KeyboardInterrupt(
                f"interrupted after {len(paths)} of {episodes} episodes in {out} ({kept}; "
                "the episode in progress left no file); to write them all: the same command "
                "with --force") from None
    finally:
        env.close()
    return paths
