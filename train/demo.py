"""``mjrescue demo``: a short tour that writes a run folder.

It drives the formation scene with a plain go-to-goal controller for one
episode, renders it offscreen, and writes ``scene.png``, ``episode.mp4`` and
``metrics.json`` under the output folder, then prints a summary table.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .runio import provenance, write_json


def _go_to_goal(obs: dict) -> dict:
    out = {}
    for a, o in obs.items():
        g = o[0:2].astype(np.float64)
        n = np.linalg.norm(g)
        out[a] = (g / n if n > 1e-9 else np.zeros(2)).astype(np.float32)
    return out


def formation_scene_tour(out: Path, seed: int = 0, max_steps: int = 300) -> dict:
    from mjrescue.envs import formation_v0
    from mjrescue.envs.rendering import write_mp4, write_png

    env = formation_v0.parallel_env(render_mode="rgb_array", max_steps=max_steps)
    obs, _ = env.reset(seed=seed)
    frames = [env.render()]
    write_png(frames[0], out / "scene.png")
    total, steps, reached, collisions, agent_steps = 0.0, 0, 0, 0, 0
    t_step = 0.0
    while env.agents:
        acts = _go_to_goal({a: obs[a] for a in env.agents})
        t0 = time.perf_counter()
        obs, rew, term, trunc, info = env.step(acts)
        t_step += time.perf_counter() - t0
        steps += 1
        total += sum(rew.values())
        reached += sum(bool(i.get("reached_goal")) for i in info.values())
        collisions += sum(bool(i.get("collision")) for i in info.values())
        agent_steps += len(rew)
        if env.agents:
            frames.append(env.render())
    video = write_mp4(frames, out / "episode.mp4", fps=env.metadata["render_fps"])
    env.close()
    return {
        "formation_demo_steps": steps,
        "formation_demo_success_rate": reached / env.n,
        "formation_demo_collision_frequency": collisions / max(agent_steps, 1),
        "formation_demo_return_per_agent": total / env.n,
        "formation_env_step_us": 1e6 * t_step / max(steps, 1),
        "formation_demo_frames": len(frames),
        "_png": str(out / "scene.png"),
        "_mp4": str(video),
    }


def run_demo(out: Path, quick: bool = False) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    res = formation_scene_tour(out, max_steps=150 if quick else 300)
    metrics = {k: v for k, v in res.items() if not k.startswith("_")}
    metrics["wall_time_s"] = round(time.time() - t0, 3)
    write_json(out / "metrics.json", metrics)
    write_json(out / "config.json", {"command": "mjrescue demo", "quick": quick, **provenance()})
    print("mjrescue demo")
    print(f"  {'metric':40s} value")
    for k, v in metrics.items():
        print(f"  {k:40s} {v:.4g}" if isinstance(v, float) else f"  {k:40s} {v}")
    print(f"  image: {res['_png']}")
    print(f"  video: {res['_mp4']}")
    print(f"  metrics: {out / 'metrics.json'}")
    return metrics
