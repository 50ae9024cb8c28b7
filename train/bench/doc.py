"""Write ``docs/benchmarks.md`` from real ``mjrescue bench`` run folders.

    python benchmarks/write_doc.py runs/bench-full [--quick-run runs/bench-quick] \
        [--before-run DIR --before-label "..."] [--repeats-run DIR ...] [--note "..."] \
        > docs/benchmarks.md

``--before-run``: a run folder of the bench (any of its sections) measured on the code
before a change, the same day on the same machine (``python -m
mjrescue.train.bench.interleave`` makes both folders, section by section in turn); its
figures go into the before columns of the goals and of sections 1 to 3.

Every number comes from the run folders (``metrics.json``, ``config.json``,
``profile_*.txt``); the prose around them says what was measured and, where a
goal is missed, why, with the profile.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import NamedTuple

from . import doc_train

GOALS = {
    "ratio_vs_mpe2": (">=", 10.0, "mpe2 simple_spread step / our formation parallel step"),
    "ratio_vs_vmas_1024": (">=", 1.5, "our batched env-steps/s (as `mjrescue train` steps "
                           "it) / VMAS navigation, 1024 envs"),
    "train_ppo_vs_chain_ratio": (">=", 3.0, "`mjrescue train formation-exp2 --algo ppo` / "
                                 "SB3 PPO + SuperSuit on MPE2, end to end, interleaved"),
    "train_ddqn_vs_chain_ratio": (">=", 2.0, "`mjrescue train formation-exp7 --algo ddqn` / "
                                  "SB3 DQN + SuperSuit on MPE2, end to end, interleaved"),
    "train_readme_outside_learning_share": ("<=", 0.25, "the README's 30k-step PPO line: "
                                            "share of its wall time outside learning"),
    "table2_full_s": ("<=", 10.0, "Table 2: 4 cells x 50 trials x 5000 episodes, all cores"),
    "city_300_cycles_s": ("<=", 0.3, "300 rescue cycles, 740 buildings"),
    "train_ppo_agent_steps_per_s": (">=", 6000.0, "`mjrescue train formation-exp2 --algo ppo`"
                                    " end to end (the preset's batched copies)"),
    "train_ddqn_agent_steps_per_s": (">=", 1000.0, "`mjrescue train formation-exp7 --algo "
                                     "ddqn` end to end, one gradient step per 3 transitions"),
    "render_fps_640x480": (">=", 15.0, "`render_frame()` with overlays, 640 x 480"),
}


from .doc_common import _before, f, gpu_section, profile_head, repeats_paragraph  # noqa: E402,F401


class _Runs(NamedTuple):
    """The run folders the page is written from, and the command line."""

    run: Path
    m: dict
    cfg: dict
    q: dict | None
    qcfg: dict | None
    args: argparse.Namespace


def _header(w, r: _Runs) -> None:
    """The page's title and the machine, commands and loads of the runs."""
    g, q, qcfg, cfg, args = r.m.get, r.q, r.qcfg, r.cfg, r.args
    w("# Benchmarks\n")
    w("Measured by `mjrescue bench` (`mjrescue.train.bench`), one run on one machine; "
      "this page is written from the run folder by `benchmarks/write_doc.py`. Numbers are "
      "measurements of that run, never test asserts.\n")
    w(f"- command: `{cfg['command']}` (full budgets), wall time {f(g('wall_time_s'))} s")
    if q:
        w(f"- and `{qcfg['command']}`: wall time {f(q['wall_time_s'])} s "
          f"(goal: under 600 s)")
    w(f"- CPU: {cfg.get('cpu_model') or cfg['machine'].split(',')[0]}")
    w(f"- machine: {cfg['machine']}; {cfg.get('platform', '')}")
    mem = cfg.get("mem_total_gb")
    if mem:
        w(f"- memory: {mem} GiB")
    w(f"- run at: {cfg.get('started_utc', 'n/a')} UTC; git commit `{cfg.get('git_commit', 'n/a')}`")
    w("- load average (1, 5, 15 min) before each section: "
      + "; ".join(f"{k} {v}" for k, v in cfg["load_average"].items()))
    w("- **other work on the 2 cores**: " + (args.note or "see the load averages")
      + ". A load average above 2 means every section got only part of the CPU, so "
      "absolute times are inflated (ratios measured within one process, in interleaved "
      "blocks, are less affected).")
    if qcfg:
        w("- load average before each section of the quick run: "
          + "; ".join(f"{k} {v}" for k, v in qcfg["load_average"].items()))
    w("")


def _goals(w, r: _Runs) -> None:
    """The goals table: each goal's figure in the full and the quick run (and before)."""
    g, q = r.m.get, r.q
    bm, bg = _before(r.args)
    w("## Goals\n")
    if bm:
        w(f"Before: {r.args.before_label}.\n")
    w("| goal | measured | target | met |" + (" before | met (before) |" if bm else "")
      + " quick run | met (quick) | what |")
    w("|---|---|---|---|" + ("---|---|" if bm else "") + "---|---|---|")

    def met(v, op, bound):
        if v is None:
            return "-"
        return "yes" if (v >= bound if op == ">=" else v <= bound) else "**no**"

    for k, (op, bound, what) in GOALS.items():
        v, vq, vb = g(k), (q or {}).get(k), bg(k)
        w(f"| `{k}` | {f(v) if v is not None else 'not measured'} | {op} {bound:g} | "
          f"{met(v, op, bound)} |"
          + (f" {f(vb) if vb is not None else '-'} | {met(vb, op, bound)} |" if bm else "")
          + f" {f(vq) if vq is not None else '-'} | {met(vq, op, bound)} | {what} |")
    if q:
        ok = q["wall_time_s"] <= 600
        w("| `mjrescue bench --quick` wall time | - | <= 600 s | - |"
          + (" - | - |" if bm else "")
          + f" {f(q['wall_time_s'])} s | {'yes' if ok else '**no**'} | the whole quick suite |")
    w("")


def _formation(w, r: _Runs) -> None:
    """Section 1: one formation env step, raw MuJoCo, our env and mpe2; its table."""
    g, args = r.m.get, r.args
    w("## 1. One formation env step: raw MuJoCo, our env, mpe2\n")
    bm, bg = _before(args)
    fsk = g("frame_skip")
    kin = g("raw_physics_includes_kinematics")
    w("Formation scene defaults (3 robots, 10 m arena, 11 % circular obstacles, 8 sectors x 2 "
      f"channels per robot, `frame_skip` = {f(fsk)} physics step(s) per 0.1 s env step). The "
      "raw figure is what any code must do for one env step: write the motor commands into "
      f"`data.ctrl`, `mujoco.mj_step(model, data, {f(fsk)})`"
      + (", `mj_kinematics` (the env senses the state after the step)" if kin else "")
      + " and the compiled range sensing of all robots (`RaySensor.sense`: one call of the "
      "compiled entry of `sense_kernel` on arrays bound once as a table of addresses, "
      "running the same compiled `cast_rays` code as the env's own step, and a fresh copy "
      "of the powers: the fastest sensing the library has, so that `env_overhead_ratio` "
      "measures only the task code and the API on top); it replays the motor commands of the "
      "Gymnasium env's own steps (recorded first on a twin env with the same seed and "
      "actions, restarting where its episodes restart), so that both sense the same states "
      "(sensing costs with the obstacles in range). The "
      "four figures of the goals (raw physics, our parallel and Gymnasium steps, mpe2) are "
      f"timed in interleaved blocks: {f(g('formation_interleaved_rounds'))} rounds, each "
      "timing a block of steps of every one in turn, medians over the rounds, so that their "
      "ratios see the same load of the shared machine; the CPU column is the same from the "
      "process's CPU time (not inflated by waiting for a core)"
      + (f". The last column: {args.before_label}" if bm else "") + ".\n")
    head = "| measure | us per env step | CPU us |" + (" before: us per env step |" if bm else "")
    w(head)
    w("|---|---|---|" + ("---|" if bm else ""))
    rows = [
        ("one `mj_step`", "raw_mj_step_us", None),
        ("ray sensing, compiled kernel (all robots, both channels)", "ray_sensing_us", None),
        ("ray sensing, `mj_multiRay` x 2 per robot", "ray_sensing_mj_multiray_us", None),
        ("`mj_kinematics`", "raw_mj_kinematics_us", None),
        ("raw physics and sensing (the floor, see above)", "raw_physics_step_us",
         "raw_physics_step_cpu_us"),
        ("`formation_v0.parallel_env().step` (3 robots act)", "formation_parallel_step_us",
         "formation_parallel_step_cpu_us"),
        ("`gym.make('mjrescue/Formation-v0').step`", "formation_gym_step_us",
         "formation_gym_step_cpu_us"),
        ("its `reset()` after an episode's last step", "formation_gym_reset_us", None),
        ("one env step amortized over 64 batched copies", "formation_batched64_env_step_us",
         None),
        ("`mpe2.simple_spread_v3` (N = 3, continuous) parallel step", "mpe2_step_us",
         "mpe2_step_cpu_us"),
    ]
    for name, key, ckey in rows:
        w(f"| {name} | {f(g(key))} | {f(g(ckey)) if ckey else ''} |"
          + (f" {f(bg(key))} |" if bm else ""))
    w("")


def _formation_analysis(w, r: _Runs) -> None:
    """Section 1 continued: the ratios, what one step does, where the time goes."""
    g, args, run = r.m.get, r.args, r.run
    bm, bg = _before(args)
    par, raw, mpe = g("formation_parallel_step_us"), g("raw_physics_step_us"), g("mpe2_step_us")
    if raw and par:
        w(f"`env_overhead_ratio` = {f(g('env_overhead_ratio'))} (CPU time: "
          f"{f(g('env_overhead_ratio_cpu'))}"
          + (f"; before: {f(bg('env_overhead_ratio'))}" if bm else "")
          + f"), `ratio_vs_mpe2` = {f(g('ratio_vs_mpe2'))} (CPU time: "
          f"{f(g('ratio_vs_mpe2_cpu'))}" + (f"; before: {f(bg('ratio_vs_mpe2'))}" if bm else "")
          + f"; batched, amortized over 64 copies: {f(g('ratio_vs_mpe2_batched64'))}, not the "
          "goal's measure). `ratio_vs_mpe2_floor` = mpe2 / raw physics and sensing = "
          f"{f(g('ratio_vs_mpe2_floor'))} (CPU time: {f(g('ratio_vs_mpe2_floor_cpu'))}): "
          "the most any task code could reach on this CPU, with the task and the API "
          "costing nothing.\n")
        w("**What one step does now.** `FormationParallelEnv.step` (`envs/formation/env.py`) "
          "checks the action dict in Python (one action per active robot, each a float32 or "
          "float64 array of shape (2,), or an int for `discrete`; anything else goes "
          "through the base env's validation, with its errors), then makes two compiled "
          "calls around one `mujoco.mj_step` and `mj_kinematics`: `step_controls_kernel` "
          "(finite check and box clipping of the actions, the study's Algorithm 2, the "
          "motor commands written into `data.ctrl`) and `step_post_kernel` (the "
          "physics-fault check, the ray sensing through the same `cast_rays` kernel as the "
          "raw figure, the four behaviour vectors, touching checks, formation "
          "displacement, every reward term, the episode's running sums and the "
          "observations), both in `envs/formation/engines/kernels.py`, writing into arrays passed "
          "in. The arrays that stay for an episode (the views of `data`, the episode's "
          "sums, the packed constants, the sensor's buffers) reach both as one table of "
          "addresses (`array_table`: a compiled call pays about 0.05 us per array "
          "argument), and both are called through numba's compiled entry for their "
          "types (`compiled_entry`), without the dispatcher's typing of each argument. "
          "A reset senses the new state and makes the behaviour vectors and every "
          "robot's observation in one compiled call on the same table "
          "(`reset_post_kernel`), after rewriting only the table's two entries for the "
          "new episode's arrays; a fixed world's resets after the first make that one's "
          "writes with the numbers it made (the episode array, the start slots, the "
          "obstacles), and an episode's last step parks every robot at once with one "
          "`mj_kinematics`"
          + (f" (reset after an episode: {f(g('formation_gym_reset_us'))} us, the median "
             "of 15 episodes in a row, about a tenth of a second, so a slow stretch of "
             "the host moves it; once per "
             f"{g('formation_gym_episode_length'):.0f} steps on average"
             + (f"; before: {f(bg('formation_gym_reset_us'))} us"
                if bg('formation_gym_reset_us') is not None else "") + ")"
             if g('formation_gym_reset_us') is not None else "") + ". "
          "The Gymnasium view (`mjrescue/Formation-v0`, its teammates on the zero action, "
          "registered without Gymnasium's `OrderEnforcing` and `PassiveEnvChecker` "
          "wrappers: the env refuses a step before reset itself) steps through "
          "`FormationParallelEnv._step_agent`: the same two calls with the controlled "
          "robot's action handed to the kernel as it is (a float32 or float64 array, "
          "whose two numbers the kernel reads; an int for `discrete`), and only that "
          "robot's outputs built. What is left in Python is the API: "
          "for PettingZoo the observation, reward, termination and truncation dicts and "
          "the per-robot info dicts with every reward term, `f_bb` and `f_control`; for "
          "Gymnasium one observation, reward and info. The numbers are those of the numpy "
          "code before, operation by operation (sums in numpy's order): "
          "`tests/formation/test_formation_speed.py` replays observations, rewards, every info "
          "value, the episode metrics and the render trail of 6 cases x 200 steps "
          "(continuous and discrete actions, fixed and random worlds, the direct action, "
          "the leader reference) recorded from the numpy implementation, and they are "
          "equal (to 0 in practice; the test allows 1e-9); it also holds the Gymnasium "
          "view's one-robot step to the dict path bit for bit. The references other than "
          "unit-center with fixed slots, subclasses that override a hook the kernels "
          "stand in for, and the step after a physics fault run the numpy hooks as "
          "before.\n")
        task = par - raw
        gym = g("formation_gym_step_us")
        w(f"Physics and sensing are {100 * raw / par:.0f} % of our parallel step and "
          f"{100 * raw / gym:.0f} % of the Gymnasium step; the task code and the API beside "
          f"them cost {f(task)} us per parallel step and {f(gym - raw)} us per Gymnasium "
          "step"
          + (f" (before: {f(bg('formation_parallel_step_us') - bg('raw_physics_step_us'))} "
             "us per parallel step)" if bm else "")
          + ". The profiles of the two steps (cProfile, own time; it cannot see inside the "
          "compiled kernels, and its own overhead inflates the Python share):\n")
        w("```\n" + profile_head(run, "formation_parallel_step", 24) + "\n```\n")
        w("```\n" + profile_head(run, "formation_gym_step", 24) + "\n```\n")
        if mpe:
            bound = GOALS["ratio_vs_mpe2"][1]
            budget = mpe / bound
            ok = g("ratio_vs_mpe2") >= bound
            para = (f"For `ratio_vs_mpe2` >= {bound:g} our whole step may take at most "
                    f"{f(budget)} us (mpe2 / {bound:g}) where the physics and sensing alone "
                    f"take {f(raw)} us; it takes {f(par)} us")
            if ok:
                para += f", so the goal is met with {f(budget - par)} us to spare. "
            else:
                para += (f", {f(par - budget)} us too many: what is left beside the physics "
                         "is the Python of the profile above (the API's dicts, the action "
                         "checks) and the two compiled calls' argument passing. ")
            para += (f"The margin is set by the physics and sensing: {f(raw)} us of them "
                     f"against mpe2's {f(mpe)} us of numpy cap the ratio at "
                     f"`ratio_vs_mpe2_floor` = {f(g('ratio_vs_mpe2_floor'))} on this CPU.")
            w(para + "\n")
        if gym:
            cap = 1.08 * raw
            para = (f"For `env_overhead_ratio` <= 1.08 the Gymnasium step may take at most "
                    f"{f(cap)} us (1.08 x the {f(raw)} us of physics and sensing); it takes "
                    f"{f(gym)} us")
            para += (f", within it by {f(cap - gym)} us." if gym <= cap else
                     f", {f(gym - cap)} us too many (from the process's CPU time: "
                     f"{f(g('formation_gym_step_cpu_us'))} us against "
                     f"{f(g('raw_physics_step_cpu_us'))} us, a ratio of "
                     f"{f(g('env_overhead_ratio_cpu'))}).")
            w(para + "\n")
        for folder in args.repeats_run:
            w(repeats_paragraph(Path(folder)))


def _tabular(w, r: _Runs) -> None:
    """Section 4: tabular Q-learning (Table 2)."""
    g = r.m.get
    w("## 4. Tabular Q-learning (evacuation study 1, Table 2)\n")
    w("The compiled learner of `agents/evacuation/tabular.py` (numba, whole trials in one call), "
      "study-1 settings of the `evacuation-table-2` report (alpha 0.01, gamma 0.9, "
      "epsilon 0.5 x 0.9999^episode), one 5000-episode trial per cell, with the default "
      "lookup-table kernel (rooms without moving threats), with the moving-threat kernel "
      "(`reference`, the default where threats move: the world's rules written out in its "
      "loop) and with the `world` kernel that steps the world through `step_world` (all "
      "three give the same results bit for bit, `tests/evacuation/test_tabular_kernels.py`):\n")
    w("| cell | episodes/s | ms per episode | agent-moves per episode | moving-threat kernel "
      "episodes/s | `step_world` kernel episodes/s | speed-up over `step_world` |")
    w("|---|---|---|---|---|---|---|")
    for lay in ("simple", "complex"):
        for cond in ("collab", "independent"):
            fast, ref, world = (g(f"tabular_{lay}_{cond}{t}_episodes_per_s")
                                for t in ("", "_reference", "_world"))
            w(f"| {lay} / {cond} | {f(fast)} | "
              f"{f(g(f'tabular_{lay}_{cond}_ms_per_episode'))} | "
              f"{f(g(f'tabular_{lay}_{cond}_agent_moves_per_episode'))} | {f(ref)} | "
              f"{f(world)} | {f(fast / world) if fast and world else 'n/a'} |")
    w("")
    s2r, s2w = g("tabular_study2_reference_episodes_per_s"), g("tabular_study2_world_episodes_per_s")
    if s2r and s2w:
        w(f"A room with a moving threat (study 2's room, alpha 0.1, gamma 0.99, shared table, "
          f"{f(g('tabular_study2_trials'))} trials x 5000 episodes): the moving-threat kernel "
          f"{f(s2r)} episodes/s ({f(g('tabular_study2_reference_us_per_agent_move'))} us per "
          f"agent-move), the `step_world` kernel {f(s2w)} "
          f"({f(g('tabular_study2_world_us_per_agent_move'))} us), {f(s2r / s2w)} x.\n")
    w("")
    est = g("table2_full_estimated")
    w(f"`table2_full_s` = {f(g('table2_full_s'))} s: the 4 cells x "
      f"{f(g('table2_trials_run'))} trials x 5000 episodes on {f(g('table2_workers'))} "
      f"threads of one process{' (scaled from the trials run to 50)' if est else ' (all 50 trials run)'}"
      ", timed from building the tasks to the last trial (the kernels release the GIL; "
      "numba's random state is per thread and every trial seeds it, so each trial gives "
      f"what it gives alone); the kernels' own time summed over threads: "
      f"{f(g('table2_kernel_s'))} s. Loading the compiled kernels from numba's cache "
      f"took {f(g('tabular_kernel_load_s'))} s once per process. The study reports "
      "5-7.5 ms per episode (about two hours for this table).")
    ms = [g(f"tabular_{lay}_{cond}_ms_per_episode") for lay in ("simple", "complex")
          for cond in ("collab", "independent")]
    if all(ms):
        ideal = 50 * 5000 * sum(ms) / 1000.0 / max(g("table2_workers") or 1, 1)
        w(f" At the single-trial rates above, {f(g('table2_workers'))} fully free cores "
          f"would need {f(ideal)} s for the table (1 000 000 episodes).")
    w("\nWhat made it faster: `perf record` of the kernel that calls `step_world` (20 trials "
      "of complex / independent, before the change) put 42 % of its samples in numba's `NRT_incref` / "
      "`NRT_decref` (two `lock`-prefixed instructions): every call of `step_world`, "
      "`encode_state` and `_argmax_row` from the loop passes numba arrays, and each array "
      "argument costs an atomic reference-count update in and out (dozens per agent-move). "
      "The lookup-table kernel (`_train_kernel_static`) reads `try_move`, `encode_state` "
      "and the danger/exit checks from tables built with those same functions, inlines the "
      "greedy arg-max, and draws the same random numbers in the same order, so the table "
      "and every committed report are unchanged bit for bit; what is left per agent-move "
      "(about 60 ns) is numba's Mersenne Twister (`random()` for epsilon, `randint` for "
      "exploration and greedy ties) and the data-dependent branches of the arg-max. The "
      "moving-threat kernel (`_train_kernel`) does the same for rooms whose threats move: "
      "`step_world`, `encode_state`, the threat reset and the arg-max written out in its "
      "loop with the same statements in the same order, moves and threat fits from tables "
      "built once per trial with `try_move` / `rect_fits`, so no call in the loop takes an "
      "array; a fixture recorded before the change (study 2's room in all four sharing "
      "modes, airports) and the `step_world` kernel check it bit for bit.")
    w("")


def _city(w, r: _Runs) -> None:
    """Section 5: the rescue city, 300 cycles and scaling."""
    g, run = r.m.get, r.run
    w("## 5. Rescue city: 300 cycles and scaling\n")
    w("`RescueSim` (`envs/rescue/sim.py`): the ResQ fire model (numba kernel, air grid and "
      "radiation through precomputed wall-ray weights), 5 brigades on their default "
      "behaviour and 72 civilians; the map (generator, MuJoCo wall rays for the radiation "
      "weights) is built once per map and cached.\n")
    w("| buildings | map build s | 300 cycles s | fire model alone s | burning at cycle 300 |")
    w("|---|---|---|---|---|")
    for n in (185, 740, 2960):
        w(f"| {n} | {f(g(f'city_{n}_build_s'))} | {f(g(f'city_{n}_300_cycles_s'))} | "
          f"{f(g(f'city_{n}_fire_300_s'))} | {f(g(f'city_{n}_burning_at_300'))} |")
    w("")
    w(f"Cost grows by x{f(g('city_scaling_740_over_185'))} from 185 to 740 buildings and "
      f"x{f(g('city_scaling_2960_over_740'))} from 740 to 2960 (4x the buildings each): "
      + ("about linear or less (small cities burn out sooner). "
         if max(g('city_scaling_740_over_185') or 9, g('city_scaling_2960_over_740') or 9) <= 4.5
         else "faster than linear. ")
      + "RoboCup Rescue takes 1 s or more per cycle. "
      "Profile of 300 cycles at 740 buildings:\n")
    w("```\n" + profile_head(run, "city_cycle", 16) + "\n```\n")


def maps_section(w, path: Path, heading: str = "## 5b. Rescue city on RoboCup Rescue maps") -> None:
    """Section 5b from ``benchmarks/rescue_maps.py``'s ``results.json``, or the statement
    that it has not been run."""
    w(heading + "\n")
    res = json.loads(path.read_text()) if path.exists() else None
    if not res:
        w(f"**No map figures exist.** `{path}` is missing: run `benchmarks/rescue_maps.py` "
          "on map folders of the RoboCup Rescue server (see its docstring).\n")
        return
    la0, la1 = res.get("load_average_start", [0])[0], res.get("load_average_end", [0])[0]
    code = (f"git `{res['git_commit']}`" + (" with uncommitted changes" if res.get("git_dirty")
                                             else "")) if res.get("git_commit") else "n/a"
    w(f"Command: `{res['command']}`, {res['started_utc']} UTC, {f(res.get('wall_s'))} s in "
      f"all; code: {code}. Machine: {res['machine']}; load average {f(la0, 2)} at the start and "
      f"{f(la1, 2)} at the end (other jobs shared the cores: wall times are upper bounds; "
      "CPU times are this process's own). Maps: "
      + (f"{res['source']}" if res.get("source") else "the folders named in the command")
      + f". Episodes: seeds 1..{res['episodes']} per map (seed 0 a warm-up), brigades on "
      "`nearest`, the scenario's civilians, 3 fires drawn per episode where the scenario "
      "has none.\n")
    w("Build: the task as the env builds it (`RescueSim(RescueConfig.for_map(...))`: GML "
      "parse and geometry, road graph, wall rays, air-cell cover, fire model); cold with "
      "an empty disk cache, warm with the cache that the cold build filled (keyed by the "
      "SHA-256 of `map.gml`). The generated city has no disk cache: its warm build is a "
      "second build. Scene: compiling the MuJoCo scene (polygon prisms as meshes).\n")
    bs = res.get("brigades", [5, 10])
    head = ("| map | buildings | areas (road-graph nodes) | walls | cold build s | of it rays s | "
            "warm build s | scene s | "
            + " | ".join(f"300 cycles, {b} brigades: wall s (CPU s)" for b in bs)
            + f" | fiery at 300 ({bs[0]} brigades) |")
    w(head)
    w("|" + "---|" * (9 + len(bs)))
    for r in res["maps"]:
        eps = " | ".join(f"{f(r.get(f'b{b}_wall_s_mean'))} ± {f(r.get(f'b{b}_wall_s_sd'), 2)} "
                         f"({f(r.get(f'b{b}_cpu_s_mean'))})" for b in bs)
        w(f"| {r['map']} | {r.get('buildings')} | {r.get('nodes')} | {r.get('walls', '-')} | "
          f"{f(r.get('cold_build_s'))} | {f(r.get('rays_s')) if r.get('rays_s') else '-'} | "
          f"{f(r.get('warm_build_s'))} | {f(r.get('scene_compile_s'))} | {eps} | "
          f"{f(r.get(f'b{bs[0]}_fiery_mean'), 4)} |")
    w("")
    shas = [f"{r['map']} `{r['map_sha256'][:12]}`" for r in res["maps"] if r.get("map_sha256")]
    if shas:
        w("`map.gml` SHA-256 (first 12 hex digits): " + ", ".join(shas) + ".\n")


def _maps(w, r: _Runs) -> None:
    """Section 5b: the rescue city on RoboCup Rescue maps (its own run's JSON)."""
    maps_section(w, Path(r.args.maps_json))


def _render_memory(w, r: _Runs) -> None:
    """Sections 6 and 7: rendering and peak memory."""
    g, cfg = r.m.get, r.cfg
    w("## 6. Rendering (EGL, 640 x 480)\n")
    w(f"`render_frame()` of the formation scene: {f(g('render_fps_640x480'))} frames/s with "
      f"the env's overlays (rays, sensor rings, formation links, drawn in 2D onto the frame), "
      f"{f(g('render_fps_640x480_no_overlays'))} frames/s without; CPU per frame "
      f"{f(g('render_cpu_ms_640x480'))} ms with, {f(g('render_cpu_ms_640x480_no_overlays'))} "
      "ms without. This machine has no GPU: "
      "EGL renders through Mesa's llvmpipe on the shared CPU; the same code uses a GPU "
      "where there is one.\n")

    w("## 7. Peak memory\n")
    w("Peak resident set of the fresh process that ran each section (interpreter and imports "
      "included; `ru_maxrss`):\n")
    w("| section | peak RSS MB | section wall s |")
    w("|---|---|---|")
    for s in cfg["sections"]:
        w(f"| {s} | {f(g(f'peak_rss_mb_{s}'))} | {f(g(f'wall_s_{s}'))} |")
    w("")


def _changes(w, r: _Runs) -> None:
    """What was done for speed, and how to reproduce the page."""
    g = r.m.get
    w("## What was done for speed\n")
    w(f"- **Ray sensing**: a numba kernel (`envs/sensing.py:cast_rays`) casts all rays of all "
      f"robots (and of all batched copies) against sphere, box and cylinder geoms with "
      f"MuJoCo's rules (geom-group masks kept apart, own body excluded, invisible geoms "
      f"skipped), bit-identical to `mj_multiRay` in the tests: "
      f"{f(g('ray_sensing_mj_multiray_us'))} -> {f(g('ray_sensing_us'))} us per env step. "
      "`mj_multiRay` stays as the reference and the fallback for other geom types.")
    w("- **Formation step** (`envs/formation/env.py`, `envs/formation/engines/kernels.py`): the "
      "task's per-step work in two numba calls around one `mj_step(model, data, 10)` call "
      "(section 1): Algorithm 2 and the motor commands; then the physics-fault check, rays, "
      "the Balch & Arkin behaviour vectors (unit-center reference, fixed slots: the study's "
      "set-up), touching checks, formation displacement, reward terms and observations, "
      "with the sensor's and the model's fixed arrays packed into two flat arrays, the "
      "single env's episode arrays handed over as one table of addresses and both "
      "kernels called through their compiled entries (a compiled call pays per "
      "argument), and the outputs passed in; the behaviours dict "
      "and the powers are made when read. Same numbers as the numpy code "
      "(`tests/formation/test_formation_speed.py`, a fixture recorded before the change); the other "
      "references still use the numpy original (`envs/formation/behaviors.py`).")
    w("- **Env step** (`envs/base.py`): split into `_apply_actions` / physics / `_finish_step` "
      "so batching reuses the task's hooks; `frame_skip` MuJoCo steps in one "
      "`mj_step(..., nstep)` call; the physics-fault check (warning counters and "
      "finiteness) in one compiled call on views of `data` made once (each access of a "
      "binding property builds a new array, 0.2-1 us); fast path for float action "
      "validation; no double copy in `positions()`.")
    w("- **Batched VecEnv** (`envs/batched.py`, `envs/formation/engines/batch.py`): "
      "`mujoco.rollout` for the physics (its thread pool from 32 copies, the calling "
      "thread below, where the threads' hand-offs cost more than the work); every "
      "formation copy then runs the single env's compiled task kernels on its rows of the "
      "batch's arrays, all copies in one `prange` call over numba's threads, with the lag "
      "poses the single env senses from computed by MuJoCo's own arithmetic, so the "
      "trajectories are the single env's to the bit without contacts (to 1e-9 with: the "
      "rollout starts the solver cold); every copy's `qpos` and `qvel` written by one "
      "compiled call (an `mj_setState` per copy cost more than its physics); the "
      "per-robot step infos only where asked for (`step_infos`; the trainer does without). "
      "Other tasks (the physical evacuation scene) run their own hooks per copy on the "
      "batched physics, also matching single envs exactly.")
    w("- **Training** (`train/trainer.py`, `train/evaluation.py`, `agents/ddqn.py`): greedy "
      "evaluations step all their episodes side by side with one policy call per step for "
      "every robot (`run_episodes`), the policy's `_predict` called directly in eval mode "
      "(SB3's `predict` switched every module's mode on each call), rows padded to 8 so a "
      "robot's action never depends on the rows beside it "
      "(`tests/formation/test_batched_evaluation.py`); Double DQN draws a train call's "
      "replay batches in one gather, the same values in the generator's order "
      "(`tests/formation/test_ddqn_replay.py`); the learner is SB3's, and for a fixed seed "
      "the trainer ends with the parameters it learned before this work, bit for bit "
      "(`tests/platform/test_same_learning.py`). `timings.json` in each run folder says "
      "where a run's time went.")
    w("- **Tabular Q-learning** (`agents/evacuation/tabular.py`): the lookup-table and moving-threat "
      "kernels of section 4.")
    w("- The fire model was already compiled by its author (numba); it was measured, not "
      "changed.\n")

    w("## Reproduce\n")
    w("```\npip install -e \".[bench]\"      # mpe2, vmas, supersuit (optional; skipped if "
      "missing)\n"
      "mjrescue bench --quick --out runs/bench-quick\n"
      "mjrescue bench --out runs/bench-full\n"
      "benchmarks/gpu_check.sh   # on a GPU machine: docs/results/gpu_check.json "
      "(section 2b)\n"
      "python benchmarks/rescue_maps.py --out docs/results/rescue-maps-bench "
      "rcrs-server/maps/kobe rcrs-server/maps/vc ...   # section 5b (map folders of "
      "github.com/roborescue/rcrs-server)\n"
      "python -m mjrescue.train.bench.interleave --other-python ../before/.venv/bin/python "
      "--out runs/bench-full --other-out runs/bench-before   # optional: every section "
      "alternately on this checkout and on another (the code before), for the before "
      "columns\n"
      "python benchmarks/formation_repeats.py --runs 8 --out runs/formation-repeats"
      "   # optional: run-to-run spread (add --quick for the quick budget)\n"
      "python benchmarks/write_doc.py runs/bench-full --quick-run runs/bench-quick "
      "[--before-run runs/bench-before --before-label \"...\"] "
      "[--repeats-run runs/formation-repeats] > docs/benchmarks.md\n```")


#: The page's parts, in order: each writes its lines with ``w``
SECTIONS = (_header, _goals, _formation, _formation_analysis, doc_train.vecenv,
            doc_train.vecenv_1024, doc_train.vecenv_profile, doc_train.training, _tabular,
            _city, _maps, _render_memory, _changes)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run")
    ap.add_argument("--quick-run", default=None)
    ap.add_argument("--note", default="")
    ap.add_argument("--before-run", default=None,
                    help="run folder of the bench (any of its sections) on the code "
                         "before, e.g. the other folder of mjrescue.train.bench.interleave")
    ap.add_argument("--before-label", default="before",
                    help="what --before-run measured (code, time, load)")
    ap.add_argument("--repeats-run", action="append", default=[],
                    help="a folder of benchmarks/formation_repeats.py (full or quick "
                         "budget; may be given twice)")
    ap.add_argument("--gpu-json", default="docs/results/gpu_check.json",
                    help="the JSON of benchmarks/gpu_check.sh (section 2b)")
    ap.add_argument("--maps-json", default="docs/results/rescue-maps-bench/results.json",
                    help="the JSON of benchmarks/rescue_maps.py (section 5b)")
    ap.add_argument("--only-maps", action="store_true",
                    help="write section 5b alone (to update it in the page without "
                         "re-running the bench)")
    args = ap.parse_args(argv)
    if args.only_maps:
        out: list[str] = []
        maps_section(out.append, Path(args.maps_json))
        print("\n".join(out))
        return
    run = Path(args.run)
    m = json.loads((run / "metrics.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    q = qcfg = None
    if args.quick_run:
        q = json.loads((Path(args.quick_run) / "metrics.json").read_text())
        qcfg = json.loads((Path(args.quick_run) / "config.json").read_text())
    out: list[str] = []
    runs = _Runs(run, m, cfg, q, qcfg, args)
    for section in SECTIONS:
        section(out.append, runs)
    print("\n".join(out))


if __name__ == "__main__":
    main()
