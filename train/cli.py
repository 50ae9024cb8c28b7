"""The ``mjrescue`` command (also ``python -m mjrescue.train``).

Every command that measures writes ``DIR/metrics.json`` (flat keys, numbers) next
to its plots, config and logs. Run ``mjrescue COMMAND --help`` for the options.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import registry
from .runio import provenance, write_json


def _cmd_list(args) -> int:
    registry.load_all()
    import mjrescue.envs as menvs

    print("Gymnasium ids:")
    for i in sorted(menvs.GYM_IDS):
        print(f"  {i}")
    print("PettingZoo modules (mjrescue.envs.<name>.parallel_env):")
    for n in sorted(menvs.PARALLEL_ENVS):
        print(f"  {n}")
    print("Presets (mjrescue train/evaluate PRESET):")
    for name in sorted(registry.PRESETS):
        p = registry.PRESETS[name]
        print(f"  {name:28s} {p.description}")
    print("Reports (mjrescue reproduce REPORT):")
    for name in sorted(registry.REPORTS):
        print(f"  {name:28s} {registry.REPORTS[name].description}")
    return 0


def _cmd_reproduce(args) -> int:
    report = registry.get_report(args.report)
    out = registry.out_dir(args.out or f"runs/{args.report}{'-quick' if args.quick else ''}")
    t0 = time.time()
    metrics = report.run(out, quick=args.quick, backend=args.backend, seed=args.seed,
                         **({"address": args.address} if args.address else {}))
    metrics = dict(metrics or {})
    metrics.setdefault("wall_time_s", round(time.time() - t0, 3))
    write_json(out / "metrics.json", metrics)
    write_json(out / "config.json", {"report": args.report, "quick": args.quick,
                                     "backend": args.backend, "seed": args.seed,
                                     **provenance()})
    print(f"{args.report}: wrote {out}/report.md, results.csv, metrics.json "
          f"({metrics['wall_time_s']:.1f} s)")
    return 0


def _cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(Path(args.out), quick=args.quick)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mjrescue",
        description="Formation control, evacuation and fire rescue on MuJoCo. "
                    "Start with `mjrescue list`, then `mjrescue demo`.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("list", help="list envs, presets and reports")
    s.set_defaults(func=_cmd_list)

    s = sub.add_parser("reproduce", help="run a study's report (report.md, results.csv, figures)")
    s.add_argument("report", help="report name, see `mjrescue list`")
    s.add_argument("--quick", action="store_true", help="small budget, minutes or less")
    s.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where trials run: a local process pool or Ray")
    s.add_argument("--address", default=None, help="Ray address (auto or HOST:PORT)")
    s.add_argument("--seed", type=int, default=0, help="master seed; trial seeds derive from it")
    s.add_argument("--out", default=None, help="output folder (default runs/REPORT)")
    s.set_defaults(func=_cmd_reproduce)

    s = sub.add_parser("demo", help="a few-minute tour of the suite")
    s.add_argument("--out", default="runs/demo", help="output folder")
    s.add_argument("--quick", action="store_true", help="shorter still")
    s.set_defaults(func=_cmd_demo)

    for hook in _EXTRA_COMMANDS:
        hook(sub)
    return p


#: Other modules add subcommands here: a function ``(subparsers) -> None``.
_EXTRA_COMMANDS: list = []


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as err:
        print(f"mjrescue {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
