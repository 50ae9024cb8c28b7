"""The formation report's figures: trajectory maps like the study's figure 4.1 and
episode videos (:func:`record_episode`), FC's failures by kind, every seed's final
model, and the learning curves of the trainer's evaluations during training."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..formation_study import FAILURE_KINDS, as_policy, fitting_env_kwargs, run_formation_episode
from .formation_grid import GRID_BUDGET
from .toolkit import pyplot, save_plot


#: The map's colours: those the renders give the same things (the scene builder's goal
#: site, ``models/builder.py``; the robots' tab10 palette), so a figure and a video of
#: one episode read alike.
GOAL_COLOUR = (0.1, 0.8, 0.2)
OBSTACLE_COLOUR = (0.66, 0.66, 0.69)


def plot_trajectory(ep: dict, env_kwargs: dict, path: Path, title: str = "") -> Path:
    """A trajectory map like the study's figure 4.1: each robot's path in its render
    colour, fading in over time, sensor circles at the start and the end, formation links
    at a few instants, obstacles, borders and the goal (green, as in the renders), with a
    legend."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch, Rectangle

    from mjrescue.envs.formation.env import FormationConfig

    plt = pyplot()
    cfg = FormationConfig(**env_kwargs)
    L = cfg.arena_size
    traj = ep["trajectory"]  # (T, n, 2)
    T, n, _ = traj.shape
    palette = plt.get_cmap("tab10")
    fig, ax = plt.subplots(figsize=(6.8, 6))
    ax.add_patch(Rectangle((0, 0), L, L, fill=False, lw=4, ec=(0.3, 0.3, 0.35)))
    for c in ep["circles"]:
        ax.add_patch(Circle(c, cfg.obstacle_radius, color=OBSTACLE_COLOUR))
    ax.add_patch(Circle(ep["goal"], max(cfg.goal_radius, 0.15), color=GOAL_COLOUR, zorder=3))
    t = np.linspace(0.15, 1.0, T)
    step = max(1, T // 150)
    for i in range(n):
        rgba = np.tile(palette(i % 10), (len(t[::step]), 1))
        rgba[:, 3] = t[::step]
        ax.scatter(traj[::step, i, 0], traj[::step, i, 1], c=rgba, s=5, lw=0)
    for k in np.linspace(0, T - 1, 5).astype(int):
        p = traj[k]
        ax.plot(p[:, 0], p[:, 1], "-", color=(0.2, 0.4, 1.0), lw=0.8, alpha=0.7)
        for i in range(n):
            ax.add_patch(Circle(p[i], cfg.agent_radius, color=palette(i % 10)))
            if k == T - 1 or k == 0:
                ax.add_patch(Circle(p[i], cfg.agent_radius + cfg.sensor_range,
                                    color="gray", alpha=0.12))
    handles = [Line2D([], [], ls="", marker="o", color=palette(i % 10),
                      label=f"robot {i} and its path") for i in range(n)]
    handles += [Line2D([], [], ls="", marker="o", ms=9, color=GOAL_COLOUR, label="goal"),
                Patch(color=OBSTACLE_COLOUR, label="obstacle"),
                Patch(color="gray", alpha=0.25, label="sensor range (start, end)"),
                Line2D([], [], color=(0.2, 0.4, 1.0), label="formation line")]
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0),
              frameon=False, title="paths fade in with time;\nrobots at 5 instants",
              title_fontsize=7)
    ax.set_xlim(-0.2, L + 0.2)
    ax.set_ylim(-0.2, L + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    fig.subplots_adjust(left=0.09, right=0.70, bottom=0.09, top=0.93)
    return save_plot(fig, path, dpi=110)


def record_episode(env_kwargs: dict, policy, seed: int, png: Path | None, mp4: Path | None,
                   title: str = "", frame_every: int = 2) -> dict:
    """One episode as a trajectory map (``png``) and an MP4 (``mp4``), on the study's env
    version or the one a trained model fits (:func:`~mjrescue.train.formation_study.
    fitting_env_kwargs`)."""
    from mjrescue.envs.formation.env import FormationParallelEnv
    from mjrescue.envs.rendering import VIDEO_FPS, VIDEO_SIZE, write_mp4

    pol = as_policy(policy)
    kw = fitting_env_kwargs(env_kwargs, pol)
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


def record_once(env_kwargs, policy, seed, png: Path, mp4: Path | None, title: str,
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


def plot_failures(fc_res: dict, path: Path) -> Path | None:
    """FC's failed episodes on experiments 8 and 9 by where the formation got stuck."""
    exps = [e for e in (8, 9) if e in fc_res]
    if not exps:
        return None
    plt = pyplot()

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
    return save_plot(fig, path, dpi=100)


def plot_seeds(rows: list[dict], path: Path) -> Path | None:
    grid = [r for r in rows if r["algorithm"] != "fc" and not r.get("hp")
            and r.get("budget") == GRID_BUDGET.get(r["algorithm"])]
    if not grid:
        return None
    plt = pyplot()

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
    return save_plot(fig, path, dpi=100)


def plot_grid_curves(trains: list[dict], path: Path) -> Path | None:
    """Greedy success and dMR during training (the trainer's evaluations, mean over
    the grid's seeds) for every experiment and learner."""
    grid = [t for t in trains if not t.get("hp_overrides") and t.get("curve")
            and t.get("tag", "").endswith(f"-t{GRID_BUDGET.get(t['algo'])}")]
    if not grid:
        return None
    plt = pyplot()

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
    return save_plot(fig, path, dpi=100)


def plot_curves(trains: list[dict], fc: dict | None, path: Path) -> Path | None:
    """Iterations to goal and success of the PPO runs' learning curves, FC beside."""
    if not trains:
        return None
    plt = pyplot()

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
    return save_plot(fig, path, dpi=100)

