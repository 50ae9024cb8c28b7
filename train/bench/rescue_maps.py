"""Time the rescue city on RoboCup Rescue maps beside the generated city: building a map
(cold: nothing cached on disk; warm: the disk cache of
:mod:`mjrescue.models.rescue.map_city` filled) and 300-cycle episodes with 5 and 10
brigades on their default behaviour (``nearest``).

    .venv/bin/python benchmarks/rescue_maps.py --out docs/results/rescue-maps-bench \\
        --source "roborescue/rcrs-server@<commit>" rcrs-server/maps/sakae rcrs-server/maps/test

Each map folder is timed in this process after a warm-up on the project's own small map
(numba's compiled kernels loaded from its cache, so that a cold build measures the
map's tables, not compilation). Cold: a fresh temporary cache folder and the in-process
caches cleared, then the task built as the env builds it (``RescueSim`` of
``RescueConfig.for_map``: GML parse and geometry, road graph, wall rays, air-cell
cover, fire model); warm: the in-process caches cleared again, the disk cache kept.
Episodes: seeds ``1..--episodes`` (seed 0 a warm-up), CPU time of this process and
wall time; the scenario's civilians, ``n_ignitions`` (3) fires drawn per episode
where the scenario has none. The generated city (the study's 740 buildings) is timed
the same way in the same process.

Writes ``results.json``, ``results.csv`` and ``report.md``; numbers go to docs, never to
asserts. ``docs/benchmarks.md`` section 5b is written from ``results.json``
(:func:`mjrescue.train.bench.doc.maps_section`).
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import hashlib
import json
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TINY = Path(__file__).resolve().parents[2] / "tests" / "data" / "rescue_gml" / "tiny"


def _clear_caches() -> None:
    from mjrescue.models.rescue import city, map_city

    map_city.clear_memory_caches()
    city.cached_city.cache_clear()
    city._RAY_CACHE.clear()


def _episodes(sim, episodes: int) -> dict:
    from mjrescue.agents.rescue.learners import FixedBehavior, run_episode

    wall, cpu, fiery, burning = [], [], [], []
    for e in range(episodes + 1):
        rng = np.random.default_rng(e)
        t, c = time.perf_counter(), time.process_time()
        m = run_episode(sim, FixedBehavior(0), rng)
        if e > 0:
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
            fiery.append(m["fiery_buildings"])
            burning.append(m["burning_buildings"])
    return {"wall_s_mean": float(np.mean(wall)), "wall_s_sd": float(np.std(wall)),
            "cpu_s_mean": float(np.mean(cpu)), "fiery_mean": float(np.mean(fiery)),
            "burning_mean": float(np.mean(burning))}


def time_map(folder: str | None, episodes: int, brigades: tuple[int, ...]) -> dict:
    """Cold and warm builds, scene compilation and episodes of one map (``None``: the
    generated city)."""
    from mjrescue.envs.rescue.sim import RescueConfig, RescueSim
    from mjrescue.models.rescue.city import build_city_model

    def config(n):
        return RescueConfig.for_map(folder, n_brigades=n) if folder else RescueConfig(n_brigades=n)

    row: dict = {}
    with tempfile.TemporaryDirectory() as cache:
        old = os.environ.get("MJRESCUE_CACHE_DIR")
        os.environ["MJRESCUE_CACHE_DIR"] = cache
        try:
            _clear_caches()
            t, c = time.perf_counter(), time.process_time()
            sim = RescueSim(config(brigades[0]))
            row["cold_build_s"] = time.perf_counter() - t
            row["cold_build_cpu_s"] = time.process_time() - c
            info = getattr(sim.city, "build_info", {})
            row["rays_s"] = info.get("rays_s")
            _clear_caches()  # warm: a new process would find the disk cache alone
            t = time.perf_counter()
            sim = RescueSim(config(brigades[0]))
            row["warm_build_s"] = time.perf_counter() - t
            t = time.perf_counter()
            build_city_model(sim.city)  # a fresh compile (the generated city's build has one)
            row["scene_compile_s"] = time.perf_counter() - t
            city = sim.city
            row.update(buildings=int(city.n_buildings), ordinary=int(len(city.ordinary)),
                       nodes=int(len(city.node_xy)), edges=int(city.graph.nnz // 2),
                       civilians=int(sim.config.n_civilians),
                       refuges=int(len(city.refuge_nodes)))
            if folder:
                row.update(roads=int(len(city.node_xy) - city.n_buildings),
                           walls=int(len(city.wall_owner)), map_sha256=city.map_hash,
                           problems="; ".join(city.problems) or "none")
            for n in brigades if episodes else ():
                s = sim if n == brigades[0] else RescueSim(config(n))
                for k, v in _episodes(s, episodes).items():
                    row[f"b{n}_{k}"] = v
        finally:
            if old is None:
                os.environ.pop("MJRESCUE_CACHE_DIR", None)
            else:
                os.environ["MJRESCUE_CACHE_DIR"] = old
            _clear_caches()
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("maps", nargs="+", help="RoboCup Rescue map folders (maps/<name>)")
    ap.add_argument("--out", default="runs/rescue-maps-bench")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--brigades", default="5,10")
    ap.add_argument("--source", default="",
                    help="where the maps came from (e.g. roborescue/rcrs-server@<commit>)")
    args = ap.parse_args(argv)
    from mjrescue.train.runio import atomic_write_text, machine_description

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    brigades = tuple(int(v) for v in args.brigades.split(","))
    started = _dt.datetime.now(_dt.timezone.utc)
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    # warm-up: numba kernels from their cache, imports, on the project's small map
    time_map(str(TINY), 0, (1,))
    rows = []
    for folder in [None, *args.maps]:
        name = "generated (study's map)" if folder is None else Path(folder).resolve().name
        row = {"map": name, **time_map(folder, args.episodes, brigades)}
        if folder:
            gml = Path(folder) / "map" / "map.gml"
            row["gml_bytes"] = gml.stat().st_size if gml.exists() else None
        rows.append(row)
        print(json.dumps(row), flush=True)
    cmd = " ".join(shlex.quote(a) for a in [".venv/bin/python", "benchmarks/rescue_maps.py",
                                            *(argv if argv is not None else sys.argv[1:])])
    import subprocess

    root = Path(__file__).resolve().parents[2]
    git = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                         text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--",
                                 ".", f":!{out.resolve()}"], capture_output=True,
                                text=True).stdout.strip())
    res = {"command": cmd, "machine": machine_description(), "source": args.source,
           "git_commit": git or None, "git_dirty": dirty,
           "started_utc": started.strftime("%Y-%m-%d %H:%M:%S"),
           "wall_s": time.perf_counter() - t0, "load_average_start": list(load0),
           "load_average_end": list(os.getloadavg()), "episodes": args.episodes,
           "brigades": list(brigades), "maps": rows,
           "script_sha256": hashlib.sha256(Path(__file__).read_bytes()).hexdigest()}
    atomic_write_text(out / "results.json", json.dumps(res, indent=1) + "\n")
    keys = sorted({k for r in rows for k in r}, key=lambda k: (k != "map", k))
    lines = []
    with tempfile.SpooledTemporaryFile(mode="w+", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
        fh.seek(0)
        atomic_write_text(out / "results.csv", fh.read())
    from .doc import maps_section

    maps_section(lines.append, out / "results.json", heading="# rescue-maps-bench: "
                 "RoboCup Rescue maps beside the generated city")
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    print(f"wrote {out}/results.json, results.csv, report.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
