"""``mjrescue demo`` (``make demo``): a tour of the suite in a few minutes on 2 cores.

Four parts, each announced on a status line (with its own progress bars) and written
under the output folder; one table at the end sums them up, every value with its unit:

1. **formation, FC** (``scene.png``, ``episode.mp4``): the behaviour-based formation
   controller (FC, the study's baseline) drives three robots through the obstacles of
   the study's experiment 2 to the goal, rendered offscreen;
2. **formation, PPO residual vs FC** (``formation/``): a short PPO run of experiment 2
   through ``mjrescue train`` (a full run folder: config, metrics, TensorBoard,
   checkpoints), its residual force added to FC's, evaluated greedily against FC on the
   same episodes; a trajectory map and an MP4 of the trained policy;
3. **evacuation** (``evacuation/``): Q-learning in the study's simple room, both agents
   on one shared table against one table each, a few trials on the local process pool
   (learning curves), and two robots in the physical room following the shortest safe
   route (an MP4);
4. **rescue city** (``rescue/``): one 300-cycle episode with every fire brigade on the
   ``nearest`` behaviour against random behaviours, same seed; an MP4 of ``nearest``.

Every video is ``mjrescue video``'s (:func:`~mjrescue.train.evaluation.record_video`): the
project's video defaults (:data:`~mjrescue.envs.rendering.VIDEO_FPS` frames/s,
:data:`~mjrescue.envs.rendering.VIDEO_SIZE` pixels) and a side panel with the step, the
time and the return (the HUD) and a legend of the scene's colours. A part whose module
is missing or fails is reported as skipped and the tour goes on. The budgets are tiny on
purpose: the numbers show the machinery, not the studies' results (``mjrescue reproduce
REPORT`` does those). ``metrics.json`` holds every number of the table under flat keys.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .runio import provenance, save_figure, write_json

#: Seconds per env step of the physical tasks (formation, evacuation: 10 x 0.01 s).
DT = 0.1


def _first_frame_png(mp4: Path, png: Path) -> Path:
    """The video's first frame (scene, HUD and legend) as a PNG."""
    import imageio.v2 as imageio

    from mjrescue.envs.rendering import write_png

    reader = imageio.get_reader(str(mp4))
    try:
        frame = reader.get_data(0)
    finally:
        reader.close()
    return write_png(frame, png)


def _seconds(steps) -> str:
    return f"{float(steps) * DT:.1f} s"


def _share(v: float) -> str:
    return f"{100 * float(v):.0f} %"


def formation_scene_tour(out: Path, seed: int = 0, max_steps: int | None = None,
                         frame_every: int = 3) -> dict:
    """Part 1: FC alone on experiment 2 (``mjrescue video formation-exp2 --controller
    bb``), every ``frame_every``-th step a frame; ``max_steps`` shortens it for tests."""
    from .evaluation import record_video

    over = {"max_steps": max_steps} if max_steps else {}
    video, m = record_video("formation-exp2", out / "episode.mp4", controller="bb", seed=seed,
                            env_overrides=over, progress=True, frame_every=frame_every)
    png = _first_frame_png(video, out / "scene.png")
    steps = int(m["mean_episode_len"])
    reached = m.get("success", 0.0) == 1.0
    rows = [("formation", "FC (scripted)", "group at the goal",
             f"yes, after {_seconds(steps)}" if reached else
             f"no, {m['end']} after {_seconds(steps)}"),
            ("formation", "FC (scripted)", "robot-steps touching an obstacle",
             _share(m.get("obstacle_collision_frequency", 0.0)))]
    metrics = {"formation_demo_steps": steps, "formation_demo_reached_goal": float(reached),
               "formation_demo_path_ratio": m.get("path_ratio"),
               "formation_demo_collision_frequency": m.get("obstacle_collision_frequency"),
               "formation_demo_frames": m["frames"]}
    return {"metrics": metrics, "rows": rows, "files": [png, video]}


def formation_rl_tour(out: Path, quick: bool = False, seed: int = 0,
                      preset_name: str = "formation-exp2", timesteps: int | None = None,
                      env_overrides: dict | None = None) -> dict:
    """Part 2: ``mjrescue train formation-exp2 --algo ppo`` briefly, then PPO vs FC on
    the run's evaluation episodes. The MP4 is ``mjrescue video formation-exp2 --policy
    RUN``; the trajectory map comes from the formation report. ``preset_name``,
    ``timesteps`` and ``env_overrides`` shrink the part for tests."""
    from . import registry
    from .evaluation import record_video
    from .formation_study import evaluate_formation
    from .reports.formation_figures import record_episode
    from .trainer import resolve_config, train

    preset = registry.get_preset(preset_name)
    if timesteps is None:  # one / two PPO rollouts: 8 copies x 256 steps x 3 robots
        timesteps = 6144 if quick else 12288
    run_dir = out / "formation" / "ppo-exp2"
    if run_dir.exists():
        import shutil

        shutil.rmtree(run_dir)
    cfg = resolve_config(preset.name, run_dir, algo="ppo", timesteps=timesteps, seed=seed,
                         eval_every=timesteps, eval_episodes=2 if quick else 3,
                         progress=True, env_overrides=env_overrides)
    t0 = time.time()
    m = train(cfg)
    wall = time.time() - t0
    from .factory import load_policy

    policy = load_policy(run_dir)
    png, mp4 = out / "formation" / "ppo_trajectory.png", out / "formation" / "ppo_episode.mp4"
    record_episode(cfg.env_kwargs, policy, seed + 10_000, png, None,
                   title=f"PPO residual after {m['timesteps']:,} agent-steps (seed "
                         f"{seed + 10_000})")
    record_video(preset.name, mp4, policy_path=str(run_dir), seed=seed + 10_000,
                 env_overrides=cfg.env_overrides, frame_every=4, progress=True)
    # FC on the same env settings and episode seeds as the run's final evaluation
    fc = evaluate_formation(cfg.env_kwargs, "bb", cfg.eval_episodes, cfg.seed + 10_000,
                            compare_fc=False)
    n = cfg.eval_episodes
    ppo = f"PPO, {m['timesteps']:,} agent-steps"
    rows = []
    for who, get in ((f"FC, the same {n} episodes", lambda k: fc.get(k)),
                     (ppo, lambda k: m.get(f"eval_{k}"))):
        sr, itg = get("success_rate"), get("iterations_to_goal")
        rows.append(("formation", who, f"episodes reaching the goal (of {n})",
                     "n/a" if sr is None else f"{round(sr * n)}"))
        rows.append(("formation", who, "time to the goal, mean",
                     "never reached" if itg is None or itg != itg else _seconds(itg)))
        if get("path_ratio") is not None:
            rows.append(("formation", who, "path length / straight line",
                         f"{get('path_ratio'):.2f}"))
    metrics = {"formation_ppo_timesteps": m["timesteps"], "formation_ppo_train_s": round(wall, 2)}
    for k in ("success_rate", "iterations_to_goal", "mean_reward", "path_ratio",
              "obstacle_collision_frequency", "mean_reward_change",
              "iterations_to_goal_change"):
        if f"eval_{k}" in m:
            metrics[f"formation_ppo_{k}"] = m[f"eval_{k}"]
        if k in fc:
            metrics[f"formation_fc_{k}"] = fc[k]
    metrics["formation_eval_episodes"] = n
    return {"metrics": metrics, "rows": rows,
            "files": [png, mp4, run_dir / "metrics.json", run_dir / "tb"]}


def evacuation_tour(out: Path, quick: bool = False, seed: int = 0,
                    max_steps: int | None = None) -> dict:
    """Part 3: collab (one shared table) vs independent tables, simple room, on the
    grid; then the physical room with ``evac_guide`` (``mjrescue video evacuation-ppo
    --controller evac_guide``)."""
    from .evaluation import record_video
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
        ax.plot(np.arange(len(y)) + w, y, label={"collab": "collab (one shared table)",
                                                 "independent": "independent (a table each)"}[c])
    ax.set_xlabel("episode")
    ax.set_ylabel(f"reward per agent ({w}-episode mean)")
    ax.set_title(f"grid evacuation, simple room: Q-learning, {trials} trials x {episodes} "
                 "episodes", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    png = d / "learning_curves.png"
    save_figure(fig, png, dpi=110)
    plt.close(fig)
    rows, metrics = [], {}
    for c, r in runs.items():
        s = _summary(r)
        who = f"Q-learning, {c}"
        rows += [("evacuation, grid", who, f"walking time per episode ({episodes}-episode mean)",
                  f"{float(s['time_mean']):.1f} s"),
                 ("evacuation, grid", who, "deaths per agent per episode",
                  f"{float(s['deaths_mean']):.2f}")]
        for key in ("time_mean", "deaths_mean", "reward_mean"):
            metrics[f"evacuation_{c}_{key}"] = float(s[key])
    metrics["evacuation_trials"], metrics["evacuation_episodes"] = trials, episodes
    over = {"max_steps": max_steps} if max_steps else {}
    mp4, m = record_video("evacuation-ppo", d / "guide_episode.mp4", controller="evac_guide",
                          seed=seed, env_overrides=over, frame_every=2, progress=True)
    out_n = round(m.get("evacuated", 0.0) * 2)
    rows.append(("evacuation, physical", "evac_guide (scripted)", "robots out of the room",
                 f"{out_n} of 2, after {_seconds(m['mean_episode_len'])}"))
    metrics["evacuation_guide_evacuated_share"] = m.get("evacuated", 0.0)
    metrics["evacuation_guide_steps"] = int(m["mean_episode_len"])
    return {"metrics": metrics, "rows": rows, "files": [png, mp4]}


def rescue_tour(out: Path, quick: bool = False, seed: int = 0, **config) -> dict:
    """Part 4: one rescue-city episode, ``nearest`` vs random behaviours (``config``:
    :class:`~mjrescue.envs.rescue.sim.RescueConfig` fields, to shrink it for tests)."""
    from mjrescue.agents.rescue.learners import FixedBehavior, RandomBehavior, run_episode
    from mjrescue.envs.rescue.behaviors import BEHAVIORS
    from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

    from .evaluation import record_video
    from .reports.rescue_trials import EVAL_SEED0

    ep_seed = EVAL_SEED0 + seed
    sim = RescueSim(RescueConfig(**config))
    n = sim.city.n_buildings if hasattr(sim.city, "n_buildings") else len(
        sim.city.scene.buildings)
    rows, metrics = [], {}
    for name, sel in (("nearest", FixedBehavior(BEHAVIORS.index("nearest"))),
                      ("random behaviour", RandomBehavior())):
        t0 = time.time()
        m = run_episode(sim, sel, np.random.default_rng(ep_seed))
        tag = name.split()[0]
        metrics[f"rescue_{tag}_episode_s"] = round(time.time() - t0, 3)
        who = f"brigades on {name}" if tag == "nearest" else "brigades on random behaviours"
        rows.append(("rescue city", who, f"buildings burning or burnt at the end (of {n})",
                     f"{float(m['fiery_buildings']):.0f}"))
        rows.append(("rescue city", who, "civilians burnt", f"{float(m['burned_civilians']):.0f}"))
        for key in ("fiery_buildings", "burned_civilians"):
            metrics[f"rescue_{tag}_{key}"] = float(m[key])
    mp4, _ = record_video("rescue-ppo", out / "rescue" / "nearest_episode.mp4",
                          controller="nearest", seed=ep_seed, env_overrides=dict(config),
                          frame_every=2 if quick else 1, progress=True)
    return {"metrics": metrics, "rows": rows, "files": [Path(mp4)]}


def run_demo(out: Path, quick: bool = False, seed: int = 0) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.time()
    parts: list[tuple[str, str, Callable[[], dict]]] = [
        ("formation", "FC drives three robots to the goal",
         lambda: formation_scene_tour(out, seed, max_steps=None)),
        ("formation PPO", "a short PPO run learns a residual on top of FC, then both are "
                          "evaluated on the same episodes",
         lambda: formation_rl_tour(out, quick, seed)),
        ("evacuation", "Q-learning, one shared table against one each; then robots in the "
                       "physical room",
         lambda: evacuation_tour(out, quick, seed)),
        ("rescue city", "fire brigades on the nearest fire against random behaviours",
         lambda: rescue_tour(out, quick, seed)),
    ]
    metrics: dict = {}
    rows: list[tuple] = []
    files: list[Path] = []
    skipped: list[str] = []
    for k, (name, what, fn) in enumerate(parts, 1):
        t0 = time.time()
        print(f"demo [{k}/{len(parts)}] {name}: {what} ...", flush=True)
        try:
            res = fn()
        except Exception as err:  # a missing or broken part must not stop the tour
            skipped.append(f"{name}: {type(err).__name__}: {err}")
            with open(out / "skipped.log", "a") as log:
                log.write(f"== {name}\n{traceback.format_exc()}\n")
            print(f"demo [{k}/{len(parts)}] {name}: skipped ({type(err).__name__}: {err}; "
                  f"traceback in {out / 'skipped.log'})", flush=True)
            continue
        metrics.update(res["metrics"])
        rows.extend(res["rows"])
        files.extend(res["files"])
        wall = round(time.time() - t0, 2)
        metrics[f"part_{name.replace(' ', '_')}_wall_s"] = wall
        print(f"demo [{k}/{len(parts)}] {name}: done in {wall:.0f} s", flush=True)
    metrics["parts_skipped"] = len(skipped)
    metrics["wall_time_s"] = round(time.time() - t_all, 3)
    write_json(out / "metrics.json", metrics)
    write_json(out / "config.json", {"command": "mjrescue demo", "quick": quick, "seed": seed,
                                     "skipped": skipped, **provenance()})
    heads = ("task", "who", "measure", "value")
    widths = [max([len(h)] + [len(str(r[i])) for r in rows]) for i, h in enumerate(heads)]
    print()
    print(f"mjrescue demo: {metrics['wall_time_s']:.0f} s"
          + (f", {len(skipped)} part(s) skipped" if skipped else "")
          + " (tiny budgets: the machinery, not the studies' results)")
    print("  " + "  ".join(f"{h:{w}s}" for h, w in zip(heads, widths)))
    print("  " + "  ".join("-" * w for w in widths))
    for r in rows:
        print("  " + "  ".join(f"{str(v):{w}s}" for v, w in zip(r, widths)))
    for s in skipped:
        print(f"  skipped: {s}")
    print("files:")
    for f in files:
        print(f"  {f}")
    print(f"  {out / 'metrics.json'}")
    return metrics
