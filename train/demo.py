"""``mjrescue demo`` (``make demo``): a few-minute tour of the suite on 2 cores.

Parts, each written under the output folder and summed up in one table:

1. **formation scene** (``scene.png``, ``episode.mp4``): one episode of the
   formation scene with a plain go-to-goal controller, rendered offscreen;
2. **formation, PPO residual vs FC** (``formation/``): a short PPO training run
   of the study's experiment 2 through ``mjrescue train`` (a full run folder:
   config, metrics, TensorBoard, checkpoints), evaluated greedily against the
   behaviour-based formation controller (FC) on the same episodes; a trajectory
   map and an MP4 of the trained policy;
3. **evacuation, collab vs independent** (``evacuation/``): Q-learning in the
   study's simple room, both agents on one shared table against one table each,
   a few trials run as a sweep on the local process pool; learning curves;
4. **rescue city** (``rescue/``): one 300-cycle episode with the brigades on the
   ``nearest`` behaviour against random behaviours, same seed; an MP4.

A part whose module is missing or fails is reported as skipped and the tour goes
on. The budgets are tiny on purpose: the numbers show the machinery, not the
studies' results (``mjrescue reproduce REPORT`` does those).
``metrics.json`` holds every number of the table under flat keys.

The three MP4s share the project's video defaults (:data:`~mjrescue.envs.rendering.
VIDEO_FPS` frames/s, :data:`~mjrescue.envs.rendering.VIDEO_SIZE` pixels, the ones of
``mjrescue video``): the reports' own video settings do not reach the demo.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .runio import provenance, save_figure, write_json


def _go_to_goal(obs: dict, move_to_goal: slice) -> dict:
    """Each robot pushed along its observed move-to-goal vector (the ``move_to_goal``
    slot of the formation observation's layout), at full force."""
    out = {}
    for a, o in obs.items():
        g = o[move_to_goal].astype(np.float64)
        n = np.linalg.norm(g)
        out[a] = (g / n if n > 1e-9 else np.zeros(2)).astype(np.float32)
    return out


def formation_scene_tour(out: Path, seed: int = 0, max_steps: int = 300,
                         frame_every: int = 2) -> dict:
    from mjrescue.envs import formation_v1
    from mjrescue.envs.rendering import VIDEO_FPS, VIDEO_SIZE, write_mp4, write_png

    env = formation_v1.parallel_env(render_mode="rgb_array", max_steps=max_steps,
                                    render_size=VIDEO_SIZE)
    obs, _ = env.reset(seed=seed)
    frames = [env.render()]
    write_png(frames[0], out / "scene.png")
    total, steps, reached, collisions, agent_steps = 0.0, 0, 0, 0, 0
    t_step = 0.0
    while env.agents:
        sp = env.action_space(env.agents[0])
        if getattr(sp, "shape", None) == (2,):
            acts = _go_to_goal({a: obs[a] for a in env.agents}, env.obs_layout["move_to_goal"])
        else:
            acts = {a: env.action_space(a).sample() for a in env.agents}
        t0 = time.perf_counter()
        obs, rew, term, trunc, info = env.step(acts)
        t_step += time.perf_counter() - t0
        steps += 1
        total += sum(rew.values())
        reached += sum(bool(i.get("reached_goal")) for i in info.values())
        collisions += sum(bool(i.get("collision")) for i in info.values())
        agent_steps += len(rew)
        if env.agents and steps % frame_every == 0:
            frames.append(env.render())
    video = write_mp4(frames, out / "episode.mp4", fps=VIDEO_FPS)
    env.close()
    return {
        "metrics": {
            "formation_demo_steps": steps,
            "formation_demo_success_rate": reached / env.n,
            "formation_demo_collision_frequency": collisions / max(agent_steps, 1),
            "formation_demo_return_per_agent": total / env.n,
            "formation_env_step_us": 1e6 * t_step / max(steps, 1),
            "formation_demo_frames": len(frames),
        },
        "rows": [("formation scene", "go-to-goal", "env step (us)", 1e6 * t_step / max(steps, 1)),
                 ("formation scene", "go-to-goal", "robots at goal", reached / env.n)],
        "files": [out / "scene.png", Path(video)],
    }


def formation_rl_tour(out: Path, quick: bool = False, seed: int = 0,
                      preset_name: str = "formation-exp2", timesteps: int | None = None,
                      env_overrides: dict | None = None) -> dict:
    """Part 2: ``mjrescue train formation-exp2 --algo ppo`` briefly, then PPO vs FC.

    The MP4 is ``mjrescue video formation-exp2 --policy RUN`` (:func:`~mjrescue.train.
    evaluation.record_video`, the project's video defaults); the trajectory map comes
    from the formation report. ``preset_name``, ``timesteps`` and ``env_overrides``
    shrink the part for tests."""
    from . import registry
    from .evaluation import record_video
    from .reports.formation_figures import record_episode
    from .trainer import resolve_config, train

    preset = registry.get_preset(preset_name)
    if timesteps is None:
        timesteps = 6144 if quick else 12288  # one / two PPO rollouts of 2048 steps x 3 robots
    run_dir = out / "formation" / "ppo-exp2"
    if run_dir.exists():
        import shutil

        shutil.rmtree(run_dir)
    cfg = resolve_config(preset.name, run_dir, algo="ppo", timesteps=timesteps, seed=seed,
                         eval_every=timesteps, checkpoint_every=timesteps // 2,
                         eval_episodes=2 if quick else 3, progress=False,
                         env_overrides=env_overrides)
    t0 = time.time()
    m = train(cfg)
    wall = time.time() - t0
    from .factory import load_policy

    policy = load_policy(run_dir)
    png, mp4 = out / "formation" / "ppo_trajectory.png", out / "formation" / "ppo_episode.mp4"
    record_episode(cfg.env_kwargs, policy, seed + 10_000, png, None,
                   title=f"PPO residual after {m['timesteps']} agent-steps")
    record_video(preset.name, mp4, policy_path=str(run_dir), seed=seed + 10_000,
                 env_overrides=cfg.env_kwargs, frame_every=4)
    from .formation_study import evaluate_formation

    # FC on the same env settings and episode seeds as the run's final evaluation
    fc = evaluate_formation(cfg.env_kwargs, "bb", cfg.eval_episodes, cfg.seed + 10_000,
                            compare_fc=False)
    ppo = f"PPO {m['timesteps']} steps"
    rows = []
    for key, label in (("success_rate", "success rate"),
                       ("iterations_to_goal", "iterations to goal"),
                       ("mean_reward", "mean reward"), ("path_ratio", "path ratio")):
        if key in fc:
            rows.append(("formation exp. 2", "FC (bb)", label, fc[key]))
        if f"eval_{key}" in m:
            rows.append(("formation exp. 2", ppo, label, m[f"eval_{key}"]))
    metrics = {"formation_ppo_timesteps": m["timesteps"], "formation_ppo_train_s": round(wall, 2)}
    for k in ("success_rate", "iterations_to_goal", "mean_reward", "path_ratio",
              "obstacle_collision_frequency", "mean_reward_change",
              "iterations_to_goal_change"):
        if f"eval_{k}" in m:
            metrics[f"formation_ppo_{k}"] = m[f"eval_{k}"]
        if k in fc:
            metrics[f"formation_fc_{k}"] = fc[k]
    metrics["formation_eval_episodes"] = cfg.eval_episodes
    return {"metrics": metrics, "rows": rows,
            "files": [png, mp4, run_dir / "metrics.json", run_dir / "tb"]}


def evacuation_tour(out: Path, quick: bool = False, seed: int = 0) -> dict:
    """Part 3: collab (one shared table) vs independent tables, simple room."""
    from .reports.evacuation import TABLE2_Q, _summary, run_conditions

    trials, episodes = (2, 300) if quick else (3, 500)
    specs = {c: ("simple", c, TABLE2_Q, {}) for c in ("collab", "independent")}
    runs = run_conditions(specs, trials, episodes, seed)
    d = out / "evacuation"
    d.mkdir(parents=True, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    w = max(episodes // 20, 1)
    for c, r in runs.items():
        y = np.convolve(r["curve_reward"], np.ones(w) / w, mode="valid")
        ax.plot(np.arange(len(y)) + w, y, label=c)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"reward per agent ({w}-episode mean)")
    ax.set_title(f"evacuation, simple room: {trials} trials x {episodes} episodes")
    ax.legend()
    fig.tight_layout()
    png = d / "learning_curves.png"
    save_figure(fig, png, dpi=110)
    plt.close(fig)
    rows, metrics = [], {}
    for c, r in runs.items():
        s = _summary(r)
        for key, label in (("time_mean", "time (s)"), ("deaths_mean", "deaths / agent"),
                           ("reward_mean", "reward / agent")):
            rows.append(("evacuation simple", c, label, float(s[key])))
            metrics[f"evacuation_{c}_{key}"] = float(s[key])
    metrics["evacuation_trials"], metrics["evacuation_episodes"] = trials, episodes
    return {"metrics": metrics, "rows": rows, "files": [png]}


def rescue_tour(out: Path, quick: bool = False, seed: int = 0, **config) -> dict:
    """Part 4: one rescue-city episode, ``nearest`` vs random behaviours (``config``:
    :class:`~mjrescue.envs.rescue.sim.RescueConfig` fields, to shrink it for tests)."""
    from mjrescue.envs.rendering import VIDEO_FPS, VIDEO_SIZE
    from mjrescue.envs.rescue.behaviors import BEHAVIORS
    from mjrescue.agents.rescue.learners import FixedBehavior, RandomBehavior, run_episode
    from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

    from .reports.rescue import write_episode_video
    from .reports.rescue_trials import EVAL_SEED0

    ep_seed = EVAL_SEED0 + seed
    sim = RescueSim(RescueConfig(**config))
    rows, metrics = [], {}
    for name, sel in (("nearest", FixedBehavior(BEHAVIORS.index("nearest"))),
                      ("random behaviour", RandomBehavior())):
        t0 = time.time()
        m = run_episode(sim, sel, np.random.default_rng(ep_seed))
        tag = name.split()[0]
        metrics[f"rescue_{tag}_episode_s"] = round(time.time() - t0, 3)
        for key, label in (("fiery_buildings", "fiery buildings"),
                           ("burned_civilians", "burnt civilians")):
            rows.append(("rescue city", name, label, float(m[key])))
            metrics[f"rescue_{tag}_{key}"] = float(m[key])
    mp4 = write_episode_video(out / "rescue" / "nearest_episode.mp4", behavior="nearest",
                              seed=ep_seed, every=6 if quick else 3, fps=VIDEO_FPS,
                              **{**config, "render_width": VIDEO_SIZE[0],
                                 "render_height": VIDEO_SIZE[1]})
    return {"metrics": metrics, "rows": rows, "files": [Path(mp4)]}


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if v != v else f"{v:.4g}"
    return str(v)


def run_demo(out: Path, quick: bool = False, seed: int = 0) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.time()
    parts: list[tuple[str, Callable[[], dict]]] = [
        ("formation scene", lambda: formation_scene_tour(out, seed,
                                                          max_steps=150 if quick else 300)),
        ("formation PPO vs FC", lambda: formation_rl_tour(out, quick, seed)),
        ("evacuation collab vs independent", lambda: evacuation_tour(out, quick, seed)),
        ("rescue city episode", lambda: rescue_tour(out, quick, seed)),
    ]
    metrics: dict = {}
    rows: list[tuple] = []
    files: list[Path] = []
    skipped: list[str] = []
    for name, fn in parts:
        t0 = time.time()
        print(f"demo: {name} ...", flush=True)
        try:
            res = fn()
        except Exception as err:  # a missing or broken part must not stop the tour
            skipped.append(f"{name}: {type(err).__name__}: {err}")
            (out / "skipped.log").open("a").write(f"== {name}\n{traceback.format_exc()}\n")
            continue
        metrics.update(res["metrics"])
        rows.extend(res["rows"])
        files.extend(res["files"])
        key = name.split()[0] + "_" + name.split()[1]
        metrics[f"part_{key}_wall_s"] = round(time.time() - t0, 2)
    metrics["parts_skipped"] = len(skipped)
    metrics["wall_time_s"] = round(time.time() - t_all, 3)
    write_json(out / "metrics.json", metrics)
    write_json(out / "config.json", {"command": "mjrescue demo", "quick": quick, "seed": seed,
                                     "skipped": skipped, **provenance()})
    w = max([len(r[0]) for r in rows] + [4])
    p = max([len(r[1]) for r in rows] + [6])
    mw = max([len(r[2]) for r in rows] + [6])
    print()
    print(f"mjrescue demo: {metrics['wall_time_s']:.0f} s"
          + (f", {len(skipped)} part(s) skipped" if skipped else ""))
    print(f"  {'task':{w}s}  {'policy':{p}s}  {'metric':{mw}s}  value")
    print(f"  {'-' * w}  {'-' * p}  {'-' * mw}  -----")
    for task, pol, metric, v in rows:
        print(f"  {task:{w}s}  {pol:{p}s}  {metric:{mw}s}  {_fmt(v)}")
    for s in skipped:
        print(f"  skipped: {s}")
    print("files:")
    for f in files:
        print(f"  {f}")
    print(f"  {out / 'metrics.json'}")
    return metrics
