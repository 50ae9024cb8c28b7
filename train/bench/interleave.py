"""Two checkouts measured side by side on one machine: every ``mjrescue bench`` section
run by this checkout's interpreter and by another's (the code before a change), one
after the other, section by section (which goes first alternates), so that both see
about the same load of a shared machine; then each checkout's sections are merged into
one run folder that ``benchmarks/write_doc.py`` reads (``--before-run`` for the other's).

    python -m mjrescue.train.bench.interleave --other-python ../before/.venv/bin/python \\
        --out runs/bench-v5 --other-out runs/bench-v5-before [--quick] [--sections ...]

The other checkout runs its own code with its own ``mjrescue.train.bench`` (copy this
package into it to measure the old code with the same bench). Each section still runs
in its own fresh process (``mjrescue bench --sections NAME``); a merged folder has the
union of the ``metrics.json`` of every section its ``sections/`` holds (a rerun of some
sections replaces theirs and keeps the others), the ratios made across sections
(:func:`~.suite.derived`), their profiles, and a ``config.json`` whose command names
this module and whose load averages are each section's own.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from ..runio import write_json
from .suite import SUITE, derived


def run_section_with(python: str, section: str, out: Path, quick: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    cmd = [python, "-m", "mjrescue.train.bench", "--sections", section, "--out", str(out)]
    subprocess.run(cmd + (["--quick"] if quick else []), check=False, env=env)


def merge(parts: list[Path], out: Path, command: str, started: str, wall: float) -> dict:
    """The sections' run folders ``parts`` as one run folder ``out``."""
    metrics: dict = {}
    cfg: dict = {}
    loads: dict = {}
    for part in parts:
        m = json.loads((part / "metrics.json").read_text())
        c = json.loads((part / "config.json").read_text())
        metrics.update({k: v for k, v in m.items() if k not in ("wall_time_s",)})
        loads.update(c.get("load_average", {}))
        cfg = cfg or c
        for prof in part.glob("profile_*.txt"):
            shutil.copyfile(prof, out / prof.name)
    metrics.update(derived(metrics))
    metrics["wall_time_s"] = round(wall, 3)
    cfg = {**cfg, "command": command, "sections": [p.name for p in parts],
           "load_average": loads, "started_utc": started}
    write_json(out / "metrics.json", metrics)
    write_json(out / "config.json", cfg)
    return metrics


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjrescue.train.bench.interleave")
    ap.add_argument("--other-python", required=True,
                    help="the other checkout's Python (its venv's bin/python)")
    ap.add_argument("--out", required=True, help="run folder of this checkout")
    ap.add_argument("--other-out", required=True, help="run folder of the other")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--sections", nargs="*", default=None, help=f"subset of {list(SUITE)}")
    args = ap.parse_args(argv)
    names = list(args.sections or SUITE)
    trees = [(sys.executable, Path(args.out)), (args.other_python, Path(args.other_out))]
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    walls = [0.0, 0.0]
    for i, name in enumerate(names):
        order = (0, 1) if i % 2 == 0 else (1, 0)
        for t in order:
            py, out = trees[t]
            t0 = time.perf_counter()
            print(f"interleave: {name} with {py}", flush=True)
            run_section_with(py, name, out / "sections" / name, args.quick)
            walls[t] += time.perf_counter() - t0
    q = " --quick" if args.quick else ""
    for t, (py, out) in enumerate(trees):
        # every section the folder holds (a rerun of some sections keeps the others)
        parts = [out / "sections" / n for n in SUITE if (out / "sections" / n /
                                                         "metrics.json").exists()]
        merge(parts, out, f"python -m mjrescue.train.bench.interleave{q} (sections of "
              f"`mjrescue bench{q}` with {py}, alternating with the other checkout)",
              started, walls[t])
    print(f"interleave: wrote {trees[0][1]} and {trees[1][1]}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
