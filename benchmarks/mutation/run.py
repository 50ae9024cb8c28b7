"""``make mutation``: cosmic-ray over the typed-config core, the score to docs/mutation.md.

    python benchmarks/mutation/run.py [--sample N] [--seed S]

Mutants are applied to the file in place, one at a time (cosmic-ray restores it), so
nothing else may run in this worktree meanwhile. ``--sample N`` tests a uniform random
sample of N mutants (seeded), for machines where all of them take too long; the score
is then given with its 95 % Wilson interval. Needs ``pip install cosmic-ray``.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
CONFIG = HERE / "cosmic-ray.toml"
BIN = Path(sys.executable).parent


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sample", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--db", default=str(ROOT / "runs" / "mutation" / "session.sqlite"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "mutation-results.json"))
    ap.add_argument("--report-only", action="store_true",
                    help="summarize the session in --db without running it")
    args = ap.parse_args()
    db = Path(args.db)
    t0 = time.time()
    if not args.report_only:
        db.parent.mkdir(parents=True, exist_ok=True)
        db.unlink(missing_ok=True)
        subprocess.run([BIN / "cosmic-ray", "init", CONFIG, db], cwd=ROOT, check=True)
    con = sqlite3.connect(db)
    ids = [r[0] for r in con.execute("select job_id from mutation_specs order by job_id")]
    total_file = db.with_suffix(".total")
    if args.report_only and total_file.exists():
        total = int(total_file.read_text())
    else:
        total = len(ids)
        total_file.write_text(str(total))
    if not args.report_only and args.sample is not None and args.sample < total:
        keep = set(random.Random(args.seed).sample(sorted(ids), args.sample))
        drop = [(i,) for i in ids if i not in keep]
        con.executemany("delete from work_items where job_id = ?", drop)
        con.executemany("delete from mutation_specs where job_id = ?", drop)
        con.commit()
    if not args.report_only:
        subprocess.run([BIN / "cosmic-ray", "exec", CONFIG, db], cwd=ROOT, check=True)
    subprocess.run(["git", "diff", "--exit-code", "--", "envs/config.py"], cwd=ROOT, check=True)
    rows = con.execute(
        "select s.job_id, s.operator_name, s.start_pos_row, s.definition_name, "
        "r.test_outcome, r.worker_outcome, r.diff from mutation_specs s "
        "join work_results r on r.job_id = s.job_id order by s.start_pos_row").fetchall()
    killed = sum(1 for r in rows if str(r[4]).lower() == "killed")
    survived = [dict(line=r[2], function=r[3], operator=r[1], diff=r[6]) for r in rows
                if str(r[4]).lower() != "killed"]
    lo, hi = wilson(killed, len(rows))
    res = {"module": "envs/config.py", "tests": "tests/test_config_parsing.py",
           "mutants_total": total, "mutants_tested": len(rows), "killed": killed,
           "score": killed / len(rows) if rows else None, "wilson95": [lo, hi],
           "sample_seed": args.seed if args.sample else None,
           "wall_time_s": round(time.time() - t0, 1), "survived": survived}
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(f"mutation: {killed}/{len(rows)} killed ({100 * killed / max(len(rows), 1):.1f} %, "
          f"95 % interval {100 * lo:.1f}-{100 * hi:.1f} %) of {total} mutants; "
          f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
