"""Time rescue-city episodes (fire-brigade study): the fire model alone, the full simulation
(fire, civilians, 5 brigades on 'nearest'), and ``RescueCity-v0`` with random actions,
for the default 740-building map and scaled maps (buildings x 0.25 ... x 2).

    .venv/bin/python benchmarks/rescue_episode.py --out docs/results/rescue-bench

Writes ``results.csv`` and ``report.md``; numbers go to docs, never to asserts.
The first episode of each map is a warm-up (numba compilation, caches) and not timed.
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="runs/rescue-bench")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--sizes", default="185,740,2960")
    args = ap.parse_args(argv)
    from mjrescue.agents.rescue.learners import FixedBehavior, run_episode
    from mjrescue.envs.rescue.env import RescueCityEnv
    from mjrescue.envs.rescue.sim import RescueConfig, RescueSim
    from mjrescue.train.runio import atomic_path, atomic_write_text, machine_description

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    load0 = os.getloadavg()
    for n in [int(v) for v in args.sizes.split(",")]:
        cfg = RescueConfig(n_buildings=n, n_civilians=max(1, round(72 * n / 740)))
        t = time.time()
        sim = RescueSim(cfg)
        setup = time.time() - t
        fire_t, sim_t, env_t = [], [], []
        env = RescueCityEnv(cfg)
        for e in range(args.episodes + 1):
            rng = np.random.default_rng(e)
            sim.reset(rng)
            t, c = time.perf_counter(), time.process_time()
            for _ in range(cfg.n_cycles):
                sim.fire.step(rng)
            ft = (time.perf_counter() - t, time.process_time() - c)
            t, c = time.perf_counter(), time.process_time()
            run_episode(sim, FixedBehavior(0), np.random.default_rng(e))
            st = (time.perf_counter() - t, time.process_time() - c)
            env.reset(seed=e)
            env.action_space.seed(e)
            t, c = time.perf_counter(), time.process_time()
            done = False
            while not done:
                _, _, done, _, _ = env.step(env.action_space.sample())
            et = (time.perf_counter() - t, time.process_time() - c)
            if e > 0:
                fire_t.append(ft)
                sim_t.append(st)
                env_t.append(et)
        row = {"buildings": n, "setup_s": setup}
        for name, ts in (("fire_only", fire_t), ("simulation", sim_t), ("env", env_t)):
            ts = np.asarray(ts)
            row[f"{name}_wall_s_mean"] = float(ts[:, 0].mean())
            row[f"{name}_wall_s_sd"] = float(ts[:, 0].std())
            row[f"{name}_cpu_s_mean"] = float(ts[:, 1].mean())
        rows.append(row)
        print(rows[-1], flush=True)
    with atomic_path(out / "results.csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
    lines = [
        "# rescue-bench: one 300-cycle rescue-city episode",
        "",
        f"Command: `.venv/bin/python benchmarks/rescue_episode.py --out {args.out} "
        f"--episodes {args.episodes} --sizes {args.sizes}`.  ",
        f"Machine: {machine_description()}, shared with other jobs while it ran: "
        f"load average {load0[0]:.1f} at the start and {os.getloadavg()[0]:.1f} at the end "
        "on 2 cores, so the numbers are upper bounds.  ",
        f"Timed episodes: seeds 1..{args.episodes} per map (seed 0 is the warm-up).",
        "",
        "Per 300-cycle episode: CPU time of this process (what one free core would take) "
        "and wall time (mean ± SD).",
        "",
        "| buildings | map setup, wall (s, once) | fire model only: CPU / wall (s) | "
        "simulation (fire + civilians + 5 brigades): CPU / wall (s) | RescueCity-v0, "
        "random actions: CPU / wall (s) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [f"{r[k + '_cpu_s_mean']:.3f} / {r[k + '_wall_s_mean']:.3f} ± "
                 f"{r[k + '_wall_s_sd']:.3f}" for k in ("fire_only", "simulation", "env")]
        lines.append(f"| {r['buildings']} | {r['setup_s']:.2f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Map setup is paid once per map and process (city generation, the road graph's "
        "shortest paths: all pairs up to 1024 road nodes, else one source at a time when "
        "first read; compiling the MuJoCo scene and casting the wall rays against its "
        "geoms). The env column adds the observation (the eight behaviours' targets for "
        "every decision, 300 decisions per episode).",
    ]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
