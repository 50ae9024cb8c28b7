"""The ``mjrescue`` command (also ``python -m mjrescue.train``).

::

    mjrescue list
    mjrescue train PRESET [--algo ...] [--timesteps N] [--seed S] [--out DIR] [--resume]
    mjrescue evaluate PRESET [--policy PATH | --controller NAME] [--episodes N] [--seed S]
                             [--out DIR]
    mjrescue reproduce REPORT [--quick] [--backend local|ray] [--out DIR]
    mjrescue video PRESET [--policy PATH | --controller NAME] [--out FILE.mp4]
    mjrescue sweep PRESET [--seeds K] [--grid hp.NAME=V1,V2] [--backend local|ray] [--out DIR]
    mjrescue bench [--quick] [--out DIR]
    mjrescue demo [--out DIR]

Every command that measures writes ``DIR/metrics.json`` (flat keys, numbers) next
to its plots, config and logs. Run ``mjrescue COMMAND --help`` for the options.

Errors are one line on stderr naming the file, field or value and what to do:
exit code 2 for a usage error (a bad option, key or value), 1 for a runtime error
(a damaged, untrusted or locked run folder, a failed trial, a file that cannot be
written); ``--debug`` (before the command) shows the traceback instead. Ctrl-C
prints where the run stands and how to continue it, exit code 130.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from . import registry
from .runio import provenance, write_json


def _where(args, default: str | Path, rerun: str) -> Path:
    """The output path of a command, ``--out`` or ``default``, announced on the first
    line of output (``rerun``: what running the command again without ``--out`` does
    with it)."""
    out = Path(args.out) if args.out is not None else Path(default)
    note = "" if args.out is not None else f" (the default --out; {rerun})"
    what = getattr(args, "preset", None) or getattr(args, "report", None)
    print(f"mjrescue {args.command}{' ' + what if what else ''}: writing {out}{note}",
          flush=True)
    return out


def _cmd_list(args) -> int:
    """Everything by name, at once: the envs, presets and learners import no MuJoCo or
    torch, and the reports and controllers are read off their modules' source
    (:func:`~mjrescue.train.registry.declared_reports`)."""
    import mjrescue.envs as menvs

    registry.load_presets()
    reports = registry.declared_reports()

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
    for name in sorted(reports):
        print(f"  {name:28s} {reports[name]}")
    from .factory import ALGOS

    controllers = registry.declared_controllers()
    print(f"Learners (mjrescue train --algo): {', '.join(ALGOS)}")
    print(f"Controllers (mjrescue evaluate|video --controller): "
          f"{', '.join(sorted(controllers))}")
    return 0


def _cmd_reproduce(args) -> int:
    from .runio import writable_dir

    report = registry.get_report(args.report)
    out = writable_dir(_where(args, f"runs/{args.report}{'-quick' if args.quick else ''}",
                              "a rerun keeps its finished trials and redoes the rest"),
                       "reproduce --out")
    out = registry.out_dir(out)
    t0 = time.time()
    try:
        metrics = report.run(out, quick=args.quick, backend=args.backend, seed=args.seed,
                             **({"address": args.address} if args.address else {}))
    except KeyboardInterrupt:
        raise KeyboardInterrupt(
            f"reproduce {args.report}: interrupted; finished trials are kept in {out} "
            f"(.trials/ and run folders); continue with the same command: mjrescue "
            f"reproduce {' '.join(sys.argv[2:]) if sys.argv[1:2] == ['reproduce'] else args.report}"
        ) from None
    metrics = dict(metrics or {})
    metrics.setdefault("wall_time_s", round(time.time() - t0, 3))
    write_json(out / "metrics.json", metrics)
    write_json(out / "config.json", {"report": args.report, "quick": args.quick,
                                     "backend": args.backend, "seed": args.seed,
                                     **provenance()})
    print(f"{args.report}: wrote {out}/report.md, results.csv, metrics.json "
          f"({metrics['wall_time_s']:.1f} s)")
    return 0


def _parse_value(text: str):
    """A ``--grid`` value: JSON where it parses (numbers, lists), else the text (the
    trainer then types it by its field: ``false`` and ``False`` alike)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _pairs(items: list[str] | None, flag: str) -> dict[str, str]:
    """``KEY=VALUE`` items as texts; their fields type them (``parse_env_overrides``,
    ``parse_hp``)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"{flag} expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        if not k.strip():
            raise ValueError(f"{flag} expects KEY=VALUE, got {item!r}")
        out[k.strip()] = v
    return out


def _env_set(args) -> dict:
    from .factory import parse_env_overrides

    return parse_env_overrides(registry.get_preset(args.preset), _pairs(args.set, "--set"))


def _cmd_train(args) -> int:
    from . import trainer

    if args.resume:
        if args.out is None:
            raise ValueError("--resume needs --out DIR, the run folder to continue")
        if args.set or args.hp:
            raise ValueError("--resume continues the run as configured; --set and --hp "
                             "cannot change it (train into a new --out instead)")
        _where(args, args.out, "")
        metrics = trainer.resume(args.out, progress=not args.no_progress, preset=args.preset,
                                 algo=args.algo, timesteps=args.timesteps)
    else:
        from .runio import fresh_dir

        algo = args.algo or registry.get_preset(args.preset).algo  # (an unknown name: here)
        out = _where(args, fresh_dir(f"runs/train/{args.preset}-{algo}-s{args.seed}"),
                     "a new numbered folder for each run")
        cfg = trainer.resolve_config(
            args.preset, out,
            algo=args.algo, timesteps=args.timesteps, seed=args.seed, n_copies=args.n_copies,
            checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
            eval_episodes=args.eval_episodes, normalize=args.normalize,
            progress=not args.no_progress, video=args.video, best_metric=args.best_metric,
            best_rule=args.best_rule, env_overrides=_pairs(args.set, "--set"),
            hp_overrides=_pairs(args.hp, "--hp"))
        args.out = cfg.out
        metrics = trainer.train(cfg)
    evals = ", ".join(f"{k[5:]}={v:.4g}" for k, v in metrics.items()
                      if k.startswith("eval_") and k != "eval_timesteps"
                      and isinstance(v, (int, float)))
    print(f"train {args.preset}: {metrics['timesteps']} timesteps in "
          f"{metrics['wall_time_s']:.1f} s ({metrics['fps']:.0f} steps/s); eval: {evals}; "
          f"wrote {args.out}/metrics.json, model.zip, tb/")
    return 0


def _cmd_evaluate(args) -> int:
    from .evaluation import evaluate_command

    registry.get_preset(args.preset)
    out = _where(args, f"runs/evaluate/{args.preset}-{args.controller or 'policy'}",
                 "a rerun replaces its metrics.json")
    m = evaluate_command(args.preset, policy_path=args.policy, controller=args.controller,
                         episodes=args.episodes, seed=args.seed, out=out, algo=args.algo,
                         env_overrides=_env_set(args), trust=args.trust)
    shown = ", ".join(f"{k}={v:.4g}" for k, v in m.items() if k != "wall_time_s")
    print(f"evaluate {args.preset}: {shown} ({m['wall_time_s']:.1f} s); wrote {out}/metrics.json")
    return 0


def _cmd_export(args) -> int:
    from .evaluation import export_trajectories

    from .runio import fresh_dir

    registry.get_preset(args.preset)
    out = _where(args, fresh_dir(f"runs/trajectories/{args.preset}-"
                                 f"{args.controller or 'policy'}"),
                 "a new numbered folder for each export")
    paths = export_trajectories(args.preset, out, policy_path=args.policy,
                                controller=args.controller, seed=args.seed,
                                episodes=args.episodes, algo=args.algo,
                                env_overrides=_env_set(args), trust=args.trust,
                                force=args.force)
    print(f"export-trajectories {args.preset}: wrote {', '.join(str(p) for p in paths)}")
    return 0


def _size(text: str) -> tuple[int, int]:
    """``640x480`` -> ``(640, 480)``."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size wants WIDTHxHEIGHT, e.g. 640x480; got "
                                         f"{text!r}") from None
    return w, h


def _cmd_video(args) -> int:
    from .evaluation import record_video

    registry.get_preset(args.preset)
    out = _where(args, f"runs/video/{args.preset}-{args.controller or 'policy'}.mp4",
                 "a rerun replaces the video")
    path, m = record_video(args.preset, out, policy_path=args.policy, controller=args.controller,
                           seed=args.seed, algo=args.algo, env_overrides=_env_set(args),
                           trust=args.trust, max_steps=args.max_steps, fps=args.fps,
                           size=args.size, hud=not args.no_hud, progress=not args.no_progress)
    print(f"video {args.preset}: {m['frames']} frames ({m['end']}), return "
          f"{m['mean_return']:.3g}; wrote {path}")
    return 0


def _cmd_sweep(args) -> int:
    from . import trainer

    grid = {}
    for item in args.grid or []:
        if "=" not in item:
            raise ValueError(f"--grid expects KEY=V1,V2,..., got {item!r}")
        k, vals = item.split("=", 1)
        grid[k.strip()] = [_parse_value(v) for v in vals.split(",")]
    registry.get_preset(args.preset)
    out = _where(args, f"runs/sweep/{args.preset}",
                 "a rerun keeps its finished runs and redoes the rest")
    from .runio import writable_dir

    writable_dir(out, "sweep --out")
    try:
        res = trainer.run_sweep(args.preset, out, algo=args.algo, timesteps=args.timesteps,
                                seeds=args.seeds, seed=args.seed, grid=grid,
                                backend=args.backend, address=args.address,
                                workers=args.workers, eval_episodes=args.eval_episodes)
    except KeyboardInterrupt:
        done = len(list(Path(out, ".trials").glob("*.json")))
        raise KeyboardInterrupt(
            f"sweep {args.preset}: interrupted with {done} finished runs cached in "
            f"{out}/.trials (a run cut short resumes from its checkpoint); continue with "
            "the same command") from None
    for s in res["summary"]:
        cell = ", ".join(f"{k}={v}" for k, v in s.items() if k.startswith(("hp.", "env.")))
        shown = ", ".join(f"{k[5:-5]}={v:.4g}" for k, v in s.items()
                          if k.startswith("eval_") and k.endswith("_mean")
                          and k != "eval_timesteps_mean")
        print(f"  {cell or 'preset defaults'} ({s['seeds']} seeds): {shown}")
    print(f"sweep {args.preset}: {res['metrics']['trials']} runs in "
          f"{res['metrics']['wall_time_s']:.1f} s; wrote {out}/results.csv, summary.csv")
    return 0


def _cmd_bench(args) -> int:
    from . import bench

    out = _where(args, "runs/bench", "a rerun replaces its files")
    kw = {"sections": args.sections} if args.sections else {}
    m = bench.run(out, quick=args.quick, **kw)
    for k, v in m.items():
        print(f"  {k:32s} {v:.4g}" if isinstance(v, float) else f"  {k:32s} {v}")
    print(f"bench: wrote {out}/metrics.json, bench.md ({m.get('wall_time_s', 0):.1f} s)")
    return bench.exit_code(m)


def _add_episode_args(s, episodes: int) -> None:
    """PRESET, the policy or controller, --episodes and --seed (evaluate, export)."""
    s.add_argument("preset", help="preset name, see `mjrescue list`")
    _add_policy_args(s)
    s.add_argument("--episodes", type=int, default=episodes, help="number of episodes")
    s.add_argument("--seed", type=int, default=0, help="seed of the first episode")


def _add_policy_args(s) -> None:
    g = s.add_mutually_exclusive_group(required=True)
    g.add_argument("--policy", default=None,
                   help="a trained model: a run folder of `mjrescue train` or its model.zip")
    g.add_argument("--controller", default=None,
                   help="a scripted controller instead: random, zero, bb (formation), ...")
    s.add_argument("--algo", default=None,
                   help="learner of --policy when it is a bare .zip without config.json")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override an env config field (repeatable), e.g. --set n_agents=5")
    s.add_argument("--trust", action="store_true",
                   help="load a --policy that is not a run folder with matching checksums "
                        "written by `mjrescue train` (an SB3 model.zip stores cloudpickled "
                        "Python objects: loading them runs any code they carry)")


def _cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(_where(args, "runs/demo", "a rerun replaces its files"), quick=args.quick)
    return 0


class _Help(argparse.RawDescriptionHelpFormatter):
    """Help that shows each option's default (where it has one and the text does not
    already say it) and keeps the description's lines."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """Every subcommand: defaults in its help; its description falls back to its help;
    no abbreviated options (``--timestep`` is not taken for ``--timesteps``)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Help)
        kwargs.setdefault("allow_abbrev", False)
        if kwargs.get("description") is None and kwargs.get("help"):
            kwargs["description"] = kwargs["help"][0].upper() + kwargs["help"][1:] + "."
        super().__init__(*args, **kwargs)


def _add_list_command(sub) -> None:
    """`mjrescue list`."""
    s = sub.add_parser("list", help="list envs, presets, reports, learners and controllers",
                       description="List the Gymnasium ids, the PettingZoo modules, the "
                                   "presets (for train, evaluate, video), the reports (for "
                                   "reproduce), the learners and the scripted controllers.",
                       epilog="example: mjrescue list")
    s.set_defaults(func=_cmd_list)


def _add_reproduce_command(sub) -> None:
    """`mjrescue reproduce REPORT`."""
    s = sub.add_parser(
        "reproduce", help="run a study's report (report.md, results.csv, figures)",
        description="Run one study's report into a folder: report.md with the paper's "
                    "numbers beside ours, results.csv, figures, metrics.json. Finished "
                    "trials wait in DIR/.trials, so an interrupted report redoes only what "
                    "did not finish.")
    s.add_argument("report", help="report name, see `mjrescue list`")
    s.add_argument("--quick", action="store_true", help="small budget, minutes or less")
    s.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where trials run: a local process pool or Ray")
    s.add_argument("--address", default=None, help="Ray address (auto or HOST:PORT)")
    s.add_argument("--seed", type=int, default=0, help="master seed; trial seeds derive from it")
    s.add_argument("--out", default=None, help="output folder (default runs/REPORT, runs/REPORT-quick with --quick)")
    s.epilog = "example: mjrescue reproduce evacuation-table-2 --quick --backend ray"
    s.set_defaults(func=_cmd_reproduce)


def _add_train_command(sub) -> None:
    """`mjrescue train PRESET`."""
    s = sub.add_parser(
        "train", help="train a learner on a preset into a run folder",
        description="Train one learner on a preset. The run folder gets config.json, "
                    "metrics.json, metrics.csv, model.zip, TensorBoard files (tb/) and "
                    "checkpoints/; a run killed at any moment continues with --resume.",
        epilog="example: mjrescue train formation-smoke --timesteps 3000 --out runs/smoke")
    s.add_argument("preset", help="preset name, see `mjrescue list`")
    s.add_argument("--algo", default=None, help="learner: ppo, a2c, dqn, ddqn (default: the "
                   "preset's)")
    s.add_argument("--timesteps", type=int, default=None,
                   help="total budget in agent-steps (default: the preset's)")
    s.add_argument("--seed", type=int, default=0, help="seed of learner, envs and evaluations")
    s.add_argument("--out", default=None,
                   help="run folder (default runs/train/PRESET-ALGO-sS, numbered -2, -3, "
                        "... when it holds an earlier run)")
    s.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its newest checkpoint to its budget "
                        "(with --timesteps: to that new, larger budget; --algo, if given, "
                        "must be the run's)")
    s.add_argument("--n-copies", type=int, default=None, help="env copies (default: preset's)")
    s.add_argument("--checkpoint-every", type=int, default=None,
                   help="agent-steps between checkpoints (default: a tenth of the budget, "
                        "rounded to whole rollouts)")
    s.add_argument("--eval-every", type=int, default=None,
                   help="agent-steps between greedy evaluations (default: a fifth of the "
                        "budget, rounded to whole rollouts)")
    s.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation")
    s.add_argument("--normalize", nargs="?", const="both", default=None,
                   choices=("none", "obs", "reward", "both"),
                   help="wrap the training env in SB3's VecNormalize: 'obs' normalizes the "
                        "observations, 'reward' scales the rewards by the running std of the "
                        "discounted return, 'both' (the flag alone) does both")
    s.add_argument("--best-metric", default=None,
                   help="keep best_model.zip: the evaluated model with the highest value of "
                        "this metric (e.g. mean_reward)")
    s.add_argument("--best-rule", default="eval", choices=("eval", "baselines"),
                   help="how best_model.zip is chosen: eval (by --best-metric over the "
                        "evaluations) or baselines (OpenAI Baselines deepq.learn: the mean "
                        "return of the last 100 training episodes, checked every 10000 "
                        "agent-steps)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override an env config field (repeatable)")
    s.add_argument("--hp", action="append", metavar="KEY=VALUE",
                   help="override a learner hyper-parameter (JSON value), e.g. --hp n_steps=256")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.add_argument("--video", action="store_true",
                   help="render one greedy episode of the final policy to videos/final.mp4")
    s.set_defaults(func=_cmd_train)


def _add_evaluate_command(sub) -> None:
    """`mjrescue evaluate PRESET`."""
    s = sub.add_parser(
        "evaluate", help="greedy episodes of a policy or controller -> metrics.json",
        description="Run greedy episodes (seeds SEED, SEED+1, ...) and write the averaged "
                    "task metrics to DIR/metrics.json.",
        epilog="example: mjrescue evaluate formation-smoke --controller zero --episodes 5 "
               "--out runs/eval")
    _add_episode_args(s, episodes=10)
    s.add_argument("--out", default=None,
                   help="output folder (default runs/evaluate/PRESET-CONTROLLER)")
    s.set_defaults(func=_cmd_evaluate)


def _add_video_command(sub) -> None:
    """`mjrescue video PRESET`."""
    s = sub.add_parser(
        "video", help="render one episode of a policy or controller to MP4",
        description="Render one episode (seed SEED) of a trained policy or a scripted "
                    "controller to an MP4, with a side panel showing the step, time, agents "
                    "in play and return, and a legend of the scene's colours.",
        epilog="example: mjrescue video formation-smoke --controller random --out runs/ep.mp4")
    s.add_argument("preset", help="preset name, see `mjrescue list`")
    _add_policy_args(s)
    s.add_argument("--seed", type=int, default=0, help="episode seed")
    s.add_argument("--out", default=None,
                   help="output file FILE.mp4 (default runs/video/PRESET-CONTROLLER.mp4)")
    s.add_argument("--max-steps", type=int, default=None,
                   help="stop after this many env steps (default: the whole episode)")
    s.add_argument("--fps", type=float, default=None,
                   help="frames per second of the video (default 10, every task)")
    s.add_argument("--size", type=_size, default=None, metavar="WxH",
                   help="frame size, e.g. 640x480 (the default); frames are fitted, aspect kept")
    s.add_argument("--no-hud", action="store_true",
                   help="leave out the side panel (step, time, return, legend): the scene "
                        "fills the frame")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_video)


def _add_sweep_command(sub) -> None:
    """`mjrescue sweep PRESET`."""
    s = sub.add_parser(
        "sweep", help="several training runs (seeds x a grid) on a process pool or Ray",
        description="Train SEEDS runs per grid cell as one sweep; results.csv has one row "
                    "per run, summary.csv mean and SD per cell. Finished runs are not redone "
                    "after an interruption, and a run cut short resumes from its checkpoint.",
        epilog="example: mjrescue sweep formation-smoke --seeds 3 --grid hp.learning_rate="
               "3e-4,1e-3 --backend local --out runs/sweep")
    s.add_argument("preset", help="preset name, see `mjrescue list`")
    s.add_argument("--algo", default=None, help="learner (default: the preset's)")
    s.add_argument("--timesteps", type=int, default=None, help="budget of each run")
    s.add_argument("--seeds", type=int, default=3, help="runs per grid cell")
    s.add_argument("--seed", type=int, default=0, help="master seed; run seeds derive from it")
    s.add_argument("--grid", action="append", metavar="KEY=V1,V2",
                   help="a grid axis: hp.NAME (learner) or env.NAME (env config); repeatable")
    s.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation")
    s.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="a local process pool or Ray")
    s.add_argument("--address", default=None, help="Ray address (auto or HOST:PORT)")
    s.add_argument("--workers", type=int, default=None,
                   help="concurrent runs (default: CPU cores; 0 = in this process)")
    s.add_argument("--out", default=None, help="output folder (default runs/sweep/PRESET)")
    s.set_defaults(func=_cmd_sweep)


def _add_bench_command(sub) -> None:
    """`mjrescue bench`."""
    from .bench import SUITE

    s = sub.add_parser("bench", help="measure env and kernel speed -> metrics.json, bench.md",
                       description="Time the envs, the batched step, the learners' kernels, "
                                   "the city and rendering against their goals (and mpe2 / "
                                   "VMAS where installed: make bench installs them); exit 1 "
                                   "when a section failed.",
                       epilog="example: mjrescue bench --quick --out runs/bench")
    s.add_argument("--quick", action="store_true", help="fewer steps")
    s.add_argument("--out", default=None, help="output folder (default runs/bench)")
    s.add_argument("--sections", nargs="*", default=None, choices=list(SUITE),
                   metavar="SECTION",
                   help=f"run only these sections of the suite: {', '.join(SUITE)} "
                        "(default: all)")
    s.set_defaults(func=_cmd_bench)


def _add_demo_command(sub) -> None:
    """`mjrescue demo`."""
    s = sub.add_parser("demo", help="a few-minute tour of the suite",
                       description="A few-minute tour in four parts: FC drives a formation "
                                   "to the goal (scene.png, episode.mp4), a short PPO run "
                                   "against FC, evacuation collab vs independent and robots "
                                   "in the physical room, the rescue city's brigades; what "
                                   "`make demo` runs.",
                       epilog="example: mjrescue demo --out runs/demo")
    s.add_argument("--out", default=None, help="output folder (default runs/demo)")
    s.add_argument("--quick", action="store_true", help="shorter still")
    s.set_defaults(func=_cmd_demo)


def _add_export_command(sub) -> None:
    """`mjrescue export-trajectories PRESET`."""
    s = sub.add_parser(
        "export-trajectories",
        help="episodes of a physical task as JuPedSim SQLite trajectories (PedPy reads them)",
        description="Write greedy episodes (seeds SEED, SEED+1, ...) of a formation or "
                    "physical evacuation preset as OUT/episode_<seed>.sqlite in JuPedSim's "
                    "trajectory format: robot positions per frame (fps = 1 / dt) and the "
                    "walkable area. Read them with pedpy.load_trajectory_from_jupedsim_sqlite.",
        epilog="example: mjrescue export-trajectories evacuation-ppo --controller "
               "evac_guide --episodes 2 --out runs/traj")
    _add_episode_args(s, episodes=1)
    s.add_argument("--out", default=None,
                   help="output folder (default runs/trajectories/PRESET-CONTROLLER, "
                        "numbered -2, -3, ... when it holds an earlier export)")
    s.add_argument("--force", action="store_true",
                   help="overwrite the episodes of an earlier export in --out")
    s.set_defaults(func=_cmd_export)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mjrescue",
        description="Formation control, evacuation and fire rescue on MuJoCo. "
                    "Start with `mjrescue list`, then `mjrescue demo`.",
        allow_abbrev=False,
    )
    p.add_argument("--debug", action="store_true",
                   help="show the traceback of an error instead of one line")
    from mjrescue import __version__

    p.add_argument("--version", action="version", version=f"mjrescue {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                           parser_class=_Parser)
    for add in (_add_list_command, _add_reproduce_command, _add_train_command,
                _add_evaluate_command, _add_video_command, _add_sweep_command, _add_bench_command,
                _add_demo_command, _add_export_command):
        add(sub)
    for hook in _EXTRA_COMMANDS:
        hook(sub)
    return p


#: Other modules add subcommands here: a function ``(subparsers) -> None``.
_EXTRA_COMMANDS: list = []


def _quiet_closed_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's final flush of a pipe the
    reader closed raises nothing (Python's documented way, "Note on SIGPIPE")."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _unknown_options(parser: argparse.ArgumentParser, args, extra: list[str]) -> None:
    """argparse's "unrecognized arguments" error (exit 2), from the subcommand's parser
    and with the closest option of that command for each unknown one (``--timestep``:
    did you mean ``--timesteps``?). Python 3.14's ``suggest_on_error`` does this for
    choices only, and only from 3.14 on."""
    import difflib

    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    cmd = sub.choices.get(getattr(args, "command", None), parser)
    known = [s for p in dict.fromkeys((cmd, parser)) for a in p._actions
             for s in a.option_strings if s.startswith("--")]
    hints = []
    for word in extra:
        if word.startswith("-"):
            close = difflib.get_close_matches(word.split("=", 1)[0], known, n=1, cutoff=0.6)
            if close:
                hints.append(f"{word.split('=', 1)[0]}: did you mean {close[0]}?")
    cmd.error(f"unrecognized arguments: {' '.join(extra)}"
              + (f" ({'; '.join(hints)})" if hints else ""))


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


def main(argv: list[str] | None = None) -> int:
    """Run one command; errors as one line on stderr (see the module docstring)."""
    from .runio import RunError
    from .sweep import TrialError

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        _unknown_options(parser, args, extra)
    if args.debug:
        return int(args.func(args) or 0)
    name = f"mjrescue {args.command}"
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # the reader left (`mjrescue list | head -1`): nothing to say
        _quiet_closed_stdout()
        return 0
    except KeyboardInterrupt as err:
        text = _one_line(err) if str(err) else (
            "interrupted; run the same command again to continue (finished work is kept)")
        print(f"{name}: {text}", file=sys.stderr)
        return 130
    except (RunError, TrialError) as err:
        print(f"{name}: error: {_one_line(err)}", file=sys.stderr)
        return 1
    except ValueError as err:
        print(f"{name}: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except OSError as err:
        where = f" {err.filename}" if getattr(err, "filename", None) else ""
        print(f"{name}: error:{where}: {err.strerror or _one_line(err)}; check the path "
              "and its permissions", file=sys.stderr)
        return 1
    except Exception as err:  # noqa: BLE001 - one line; --debug shows the traceback
        print(f"{name}: error: {type(err).__name__}: {_one_line(err)} (rerun with "
              "mjrescue --debug ... for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
