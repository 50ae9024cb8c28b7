"""FC's success in the formation study's random worlds under each generator rule tried.

The study's behavior-based FC reached the goal in 91 % of its episodes with random
start/goal (experiment 8, Table 4.3) and with random obstacles too (experiment 9,
Table 4.4). The world rules are written in
:class:`mjrescue.envs.formation.env.FormationParallelEnv`'s docstring; this script
measures FC under every variant of rule 3/4 that was tried, in the order tried,
then the fixed-layout search and the final check on held-out episodes:

1. ``rules``: FC on experiments 8 and 9, 200 episodes each (seeds 10000-10199),
   for every rule tried (the last is the default);
2. ``layouts``: under the default rule, for fixed layouts 0-31, FC in the fixed
   world (one episode: the world is deterministic) and on 100 experiment-8
   episodes (seeds 10000-10099); the layout rule (``layout_seed``'s docstring):
   FC succeeds in the fixed world, experiment 8 lies in [0.85, 0.95], closest to
   549 iterations;
3. ``held_out``: the defaults on 200 episodes each with seeds 20000-20199, which no
   choice above looked at; failures classified by
   :func:`mjrescue.train.formation_study.failure_kind`.

Run: ``MUJOCO_GL=egl python benchmarks/formation_worlds.py [--out docs]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mjrescue.train.runio import git_commit, machine_description

#: every rule tried, in order: (name, what changed, env settings)
RULES = (
    ("A", "no gap between obstacles, none to the borders beyond the old 0.3 m, no "
          "start/goal clearance", dict(obstacle_gap=0.0, wall_gap=0.3)),
    ("B", "A with a 0.2 m gap (a robot's diameter) between obstacles",
     dict(obstacle_gap=0.2, wall_gap=0.3)),
    ("C", "A with a 0.05 m gap", dict(obstacle_gap=0.05, wall_gap=0.3)),
    ("D", "A with a 0.1 m gap", dict(obstacle_gap=0.1, wall_gap=0.3)),
    ("E", "D with the borders as obstacles: 0.1 m from the walls too (the default)",
     dict(obstacle_gap=0.1, wall_gap=0.1)),
)
WORLDS = {8: dict(random_start_goal=True), 9: dict(random_start_goal=True,
                                                    random_obstacles=True)}
KEYS = ("success_rate", "path_ratio", "obstacle_collision_frequency",
        "avg_formation_displacement", "iterations_to_goal", "failures_between_obstacles",
        "failures_at_wall", "failures_at_one_obstacle", "failures_open_space")


def _fc(kw: dict, episodes: int, seed: int) -> dict:
    from mjrescue.train.formation_study import evaluate_formation

    r = evaluate_formation(kw, "bb", episodes=episodes, seed=seed)
    return {k: r[k] for k in ("episodes", *KEYS)}


def main(argv=None) -> int:
    from mjrescue.train.runio import atomic_write_text, write_json

    from mjrescue.envs.formation.env import FormationConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs")
    ap.add_argument("--layouts", type=int, default=32)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    base = dict(start_clearance=0.0, goal_clearance=0.0)
    rules = []
    for name, what, kw in RULES:
        for exp, w in WORLDS.items():
            layout = 1 if name != "E" else FormationConfig().layout_seed
            r = _fc({**base, **kw, **w, "layout_seed": layout}, 200, 10_000)
            rules.append(dict(rule=name, what=what, exp=exp, layout_seed=layout, **r))
            print(name, exp, r["success_rate"], flush=True)
    layouts = []
    for s in range(args.layouts):
        f = _fc(dict(layout_seed=s), 1, 0)
        e8 = _fc(dict(layout_seed=s, **WORLDS[8]), 100, 10_000)
        layouts.append(dict(layout_seed=s, fixed_success=f["success_rate"],
                            fixed_iterations=f["iterations_to_goal"],
                            fixed_ocf=f["obstacle_collision_frequency"],
                            exp8_success=e8["success_rate"]))
    ok = [r for r in layouts if r["fixed_success"] == 1 and 0.85 <= r["exp8_success"] <= 0.95]
    pick = min(ok, key=lambda r: abs(r["fixed_iterations"] - 549)) if ok else None
    held = {exp: _fc(dict(w), 200, 20_000) for exp, w in WORLDS.items()}
    wall = time.perf_counter() - t0
    commit = (git_commit() or "")[:7]
    meta = dict(command="MUJOCO_GL=egl python benchmarks/formation_worlds.py " +
                " ".join(argv if argv is not None else sys.argv[1:]),
                machine=machine_description(), wall_s=wall,
                git_commit=commit)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "formation_worlds.json",
               dict(meta=meta, rules=rules, layouts=layouts, layout_pick=pick,
                    held_out={str(k): v for k, v in held.items()}))

    def pct(v):
        return f"{100 * v:.1f} %"
    L = ["# Formation worlds: FC's success under the generator rules", "",
         "Written by `benchmarks/formation_worlds.py` (its docstring says what each part "
         "measures; the world rules are in `FormationParallelEnv`'s docstring). The "
         "study's FC: 91 % on experiments 8 and 9 (Tables 4.3, 4.4); the target band "
         "[85 %, 95 %].", "",
         f"- command: `{meta['command']}`", f"- machine: {meta['machine']}",
         f"- wall time: {wall:.0f} s; commit {commit}", "",
         "## Rules tried (FC, 200 episodes each, seeds 10000-10199)", "",
         "| rule | what | exp | layout | success | OCF | AFD m | failures: between "
         "obstacles / at wall / at one obstacle / open space |", "|---|---|---|---|---|---|---|---|"]
    for r in rules:
        L.append(f"| {r['rule']} | {r['what']} | {r['exp']} | "
                 f"{r['layout_seed'] if r['exp'] == 8 else 'random'} | "
                 f"{pct(r['success_rate'])} | {pct(r['obstacle_collision_frequency'])} | "
                 f"{r['avg_formation_displacement']:.3f} | "
                 f"{r['failures_between_obstacles']:.0f} / {r['failures_at_wall']:.0f} / "
                 f"{r['failures_at_one_obstacle']:.0f} / {r['failures_open_space']:.0f} |")
    L += ["", "## Fixed layouts under rule E", "",
          "FC in the fixed world (one deterministic episode) and on experiment 8 (100 "
          "episodes, seeds 10000-10099).", "",
          "| layout_seed | fixed world | iterations | OCF | exp 8 success |",
          "|---|---|---|---|---|"]
    for r in layouts:
        L.append(f"| {r['layout_seed']} | {'reached' if r['fixed_success'] else 'failed'} | "
                 f"{r['fixed_iterations']:.0f} | {pct(r['fixed_ocf'])} | "
                 f"{pct(r['exp8_success'])} |")
    L += ["", f"Layouts that qualify: {', '.join(str(r['layout_seed']) for r in ok) or 'none'}"
          f"; picked (closest to 549 iterations): "
          f"{pick['layout_seed'] if pick else 'none'} (the default is "
          f"{FormationConfig().layout_seed}).", "",
          "## Held out: the defaults on seeds 20000-20199 (200 episodes each)", "",
          "| exp | success | PR | OCF | AFD m | iterations | failures: between obstacles "
          "/ at wall / at one obstacle / open space |", "|---|---|---|---|---|---|---|"]
    for exp, r in held.items():
        L.append(f"| {exp} | {pct(r['success_rate'])} | {r['path_ratio']:.3f} | "
                 f"{pct(r['obstacle_collision_frequency'])} | "
                 f"{r['avg_formation_displacement']:.3f} | {r['iterations_to_goal']:.0f} | "
                 f"{r['failures_between_obstacles']:.0f} / {r['failures_at_wall']:.0f} / "
                 f"{r['failures_at_one_obstacle']:.0f} / {r['failures_open_space']:.0f} |")
    atomic_write_text(out / "formation_worlds.md", "\n".join(L) + "\n")
    print("\n".join(L[-4:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
