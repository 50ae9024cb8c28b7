"""The bench's ``formation`` section run again and again, each run in a fresh process:
how far its ratios move from run to run on this machine (a shared host moves
them by some hundredths), beside the one run ``docs/benchmarks.md`` reports.

    python benchmarks/formation_repeats.py --runs 8 [--quick] --out runs/formation-repeats

Writes ``DIR/repeats.json``: each run's ``env_overhead_ratio``, ``ratio_vs_mpe2``,
the two steps' and the floor's microseconds, and min / median / max of each;
``benchmarks/write_doc.py --repeats-run DIR`` (:mod:`mjrescue.train.bench.doc`) puts them
into the page.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from mjrescue.train.runio import atomic_write_text

KEYS = ("env_overhead_ratio", "ratio_vs_mpe2", "formation_gym_step_us",
        "formation_parallel_step_us", "raw_physics_step_us", "formation_gym_reset_us")

_CHILD = ("import json, sys; from mjrescue.train.bench.formation import bench_formation; "
          "m = bench_formation(quick=sys.argv[1] == '1')['metrics']; "
          "print(json.dumps({k: m.get(k) for k in sys.argv[2:]}))")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=8)
    p.add_argument("--quick", action="store_true", help="the quick budget of the section")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error(f"--runs must be >= 1, got {args.runs}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    runs, t0 = [], time.time()
    for k in range(args.runs):
        res = subprocess.run([sys.executable, "-c", _CHILD, "1" if args.quick else "0", *KEYS],
                             capture_output=True, text=True, check=False)
        if res.returncode != 0:
            sys.exit(f"formation_repeats: run {k + 1} failed:\n{res.stderr.strip()[-2000:]}")
        runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
        print(f"run {k + 1}: env_overhead_ratio {runs[-1]['env_overhead_ratio']:.3f}",
              flush=True)
    summary = {}
    for key in KEYS:
        v = np.array([r[key] for r in runs if r.get(key) is not None], dtype=float)
        if len(v):
            summary[key] = {"min": float(v.min()), "median": float(np.median(v)),
                            "max": float(v.max())}
    doc = {"command": "python benchmarks/formation_repeats.py --runs "
                      f"{args.runs}{' --quick' if args.quick else ''} --out {args.out}",
           "runs": runs, "summary": summary, "wall_s": round(time.time() - t0, 1),
           "load_average_before": load,
           "started_utc": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t0))}
    atomic_write_text(out / "repeats.json", json.dumps(doc, indent=2) + "\n")
    print(f"wrote {out / 'repeats.json'}")


if __name__ == "__main__":
    main()
