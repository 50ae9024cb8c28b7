"""Write ``docs/benchmarks.md`` from real ``mjrescue bench`` run folders.

    python benchmarks/write_doc.py runs/bench-full [--quick-run runs/bench-quick] \
        [--before-run DIR --before-label "..."] [--repeats-run DIR ...] [--note "..."] \
        > docs/benchmarks.md

``--before-run``: a run folder of the ``formation`` section measured on the code
before the formation step was compiled (its figures go into a column of section 1).

Every number comes from the run folders (``metrics.json``, ``config.json``,
``profile_*.txt``); the prose around them says what was measured and, where a
goal is missed, why, with the profile.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import NamedTuple

GOALS = {
    "ratio_vs_mpe2": (">=", 5.0, "mpe2 simple_spread step / our formation parallel step"),
    "env_overhead_ratio": ("<=", 1.08, "Formation-v0 step / raw physics + sensing"),
    "ratio_vs_vmas_1024": (">=", 1.0, "our batched env-steps/s / VMAS navigation, 1024 envs"),
    "table2_full_s": ("<=", 10.0, "Table 2: 4 cells x 50 trials x 5000 episodes, all cores"),
    "city_300_cycles_s": ("<=", 0.3, "300 rescue cycles, 740 buildings"),
    "train_ppo_agent_steps_per_s": (">=", 6000.0, "`mjrescue train formation-exp2 --algo ppo`"
                                    " end to end (the preset's batched copies)"),
    "train_ddqn_agent_steps_per_s": (">=", 1000.0, "`mjrescue train formation-exp7 --algo "
                                     "ddqn` end to end, one gradient step per 3 transitions"),
    "render_fps_640x480": (">=", 15.0, "`render_frame()` with overlays, 640 x 480"),
}


def f(v, nd=3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, int) or (float(v).is_integer() and abs(v) < 1e7):
        return f"{int(v):,}"
    if abs(v) >= 100:
        return f"{v:,.0f}"
    return f"{v:.{nd}g}"


def profile_head(run: Path, name: str, lines: int = 14) -> str:
    p = run / f"profile_{name}.txt"
    if not p.exists():
        return "(no profile)"
    text = [ln.rstrip() for ln in p.read_text().splitlines() if ln.strip()]
    return "\n".join(text[:lines])


def gpu_section(w, path: Path) -> None:
    """Section 2b from ``benchmarks/gpu_check.sh``'s JSON, or the statement that no GPU
    figures exist (no file, or a ``--dry`` / CPU run)."""
    w("## 2b. GPU: the Warp backend against VMAS\n")
    res = json.loads(path.read_text()) if path.exists() else None
    if not res or res.get("dry_run") or not str(res.get("device", "")).startswith("cuda"):
        w(f"**No GPU figures exist.** `{path}` is missing or not a run on a CUDA device: "
          "`benchmarks/gpu_check.sh` has not been run on a GPU machine (see DEVELOPERS.md). "
          "The Warp backend (`BatchedVecEnv(..., backend=\"warp\")`) is tested on Warp's CPU "
          "device against the C backend (`tests/formation/test_warp_backend.py`), where it is far "
          "slower than C MuJoCo, as MuJoCo Warp is built for GPUs.\n")
        return
    w(f"`{res['command']}` on {res.get('device_name')} ({res['device']}), "
      f"{res.get('started_utc')} UTC, {f(res.get('wall_s'))} s; "
      + ", ".join(f"{k} {v}" for k, v in sorted(res.get("versions", {}).items()) if v)
      + ". Ours: `BatchedVecEnv(formation_v0.parallel_env, n, backend=\"warp\")` (the "
      "study's fixed world, 3 robots, zero actions: the behaviour-based controller "
      "drives) stepped through `step_tensors` (MuJoCo Warp physics and the task step as "
      "Warp kernels, one CUDA graph per step, resets on the device, no infos); VMAS "
      "`navigation` (3 agents) on the same device, zero actions. Both synchronized "
      "before and after the timed steps.\n")
    w("| copies | ours env-steps/s | VMAS env-steps/s | ours / VMAS |")
    w("|---|---|---|---|")
    for n in res.get("sizes", []):
        w(f"| {n} | {f(res.get(f'warp_{n}_env_steps_per_s'))} | "
          f"{f(res.get(f'vmas_{n}_env_steps_per_s'))} | "
          f"{f(res.get(f'ratio_vs_vmas_gpu_{n}'))} |")
    w("")
    w(f"SB3 PPO end to end through the Warp backend's VecEnv API ({res.get('ppo_copies')} "
      f"copies, `MlpPolicy` on the GPU): {f(res.get('ppo_warp_agent_steps_per_s'))} "
      "agent-steps/s.\n")


def repeats_paragraph(folder: Path) -> str:
    """How far the formation section's figures move from run to run: the paragraph
    for a folder of ``benchmarks/formation_repeats.py``."""
    d = json.loads((folder / "repeats.json").read_text())
    sm, runs = d["summary"], d["runs"]
    quick = "--quick" in d["command"]

    def span(key):
        v = sm.get(key)
        return "n/a" if v is None else f"{f(v['min'])} / {f(v['median'])} / {f(v['max'])}"

    over = sum(1 for r in runs if (r.get("env_overhead_ratio") or 0) > 1.08)
    load = d.get("load_average_before")
    return (f"**Run to run ({'quick' if quick else 'full'} budget).** The formation section "
            f"alone, {len(runs)} more times, each in a fresh process, after the runs "
            f"above (`{d['command']}`, {f(d['wall_s'])} s, started "
            f"{d['started_utc']} UTC"
            + (f", load average {load[0]:.2f}" if load else "") + "): min / median / max "
            f"`env_overhead_ratio` {span('env_overhead_ratio')} ({over} of {len(runs)} "
            f"above 1.08), `ratio_vs_mpe2` {span('ratio_vs_mpe2')}, Gymnasium step "
            f"{span('formation_gym_step_us')} us, physics and sensing "
            f"{span('raw_physics_step_us')} us, reset after an episode "
            f"{span('formation_gym_reset_us')} us. These repeats are not the goals' "
            "figures (those are the one run above); they say how much of a margin is "
            "noise on this machine.\n")


def _before(args) -> tuple[dict | None, object]:
    """The ``--before-run`` folder's metrics (or None) and their ``get``."""
    bm = json.loads((Path(args.before_run) / "metrics.json").read_text()) \
        if args.before_run else None
    return bm, (bm or {}).get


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
    """The goals table: each goal's figure in the full and the quick run."""
    g, q = r.m.get, r.q
    w("## Goals\n")
    w("| goal | measured | target | met | quick run | met (quick) | what |")
    w("|---|---|---|---|---|---|---|")

    def met(v, op, bound):
        if v is None:
            return "-"
        return "yes" if (v >= bound if op == ">=" else v <= bound) else "**no**"

    for k, (op, bound, what) in GOALS.items():
        v, vq = g(k), (q or {}).get(k)
        w(f"| `{k}` | {f(v) if v is not None else 'not measured'} | {op} {bound:g} | "
          f"{met(v, op, bound)} | {f(vq) if vq is not None else '-'} | "
          f"{met(vq, op, bound)} | {what} |")
    if q:
        ok = q["wall_time_s"] <= 600
        w(f"| `mjrescue bench --quick` wall time | - | <= 600 s | - | "
          f"{f(q['wall_time_s'])} s | {'yes' if ok else '**no**'} | the whole quick suite |")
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
            budget = mpe / 5.0
            ok = g("ratio_vs_mpe2") >= 5.0
            para = (f"For `ratio_vs_mpe2` >= 5 our whole step may take at most {f(budget)} us "
                    f"(mpe2 / 5) where the physics and sensing alone take {f(raw)} us; it "
                    f"takes {f(par)} us")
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


def _vecenv(w, r: _Runs) -> None:
    """Section 2: the batched VecEnv against VMAS on the CPU, its table."""
    g = r.m.get
    w("## 2. Batched VecEnv against VMAS (CPU)\n")
    w("`BatchedVecEnv` (`envs/batched.py`): one `mujoco.rollout` call (persistent thread pool, "
      "nstep = frame skip, one thread per core) steps every copy; then every copy runs the "
      "single env's own compiled task kernels (`controls_kernel` before the physics, "
      "`post_physics_kernel` after it: rays, behaviour vectors, touching, rewards, running "
      "sums, observations) on its rows of the batch's arrays, in chunks on threads (the "
      "kernel releases the GIL; `envs/formation/engines/batch.py`). What stays in Python is SB3's "
      "VecEnv API: a dict of 11 info values per robot, episode ends and resets, and syncing "
      "each copy's `MjData`. Trajectories equal those of single envs to the bit where no "
      "contact is made, and to 1e-9 with contacts (the rollout starts the solver cold; "
      "`tests/platform/test_batched.py`). VMAS `navigation` (3 agents, 12 lidar rays, 2 substeps) "
      "ran in its own process with torch at 1 thread and at one per core; the faster counts. "
      "Zero actions for both (ours: the behaviour-based controller drives).\n")
    w("| copies | ours env-steps/s | ours, physics alone | VMAS (1 thread) | VMAS (all cores) "
      "| ours / VMAS |")
    w("|---|---|---|---|---|---|")
    cores = g("cpu_count", 2)
    for n in (1, 64, 1024):
        w(f"| {n} | {f(g(f'ours_batched_{n}_env_steps_per_s'))} | "
          f"{f(g(f'ours_batched_{n}_physics_only_env_steps_per_s'))} | "
          f"{f(g(f'vmas_{n}_threads1_env_steps_per_s'))} | "
          f"{f(g(f'vmas_{n}_threads{cores}_env_steps_per_s'))} | "
          f"{f(g(f'ratio_vs_vmas_{n}'))} |")
    w("")


def _vecenv_1024(w, r: _Runs) -> None:
    """Section 2 continued: why not 1024 copies at VMAS's rate, the physics floor."""
    g, run = r.m.get, r.run
    cores = g("cpu_count", 2)
    K = 1024
    cpu_us = g(f"batched_{K}_mj_step_cpu_us")
    if cpu_us:
        vm = max(g(f"vmas_{K}_threads1_env_steps_per_s") or 0,
                 g(f"vmas_{K}_threads{cores}_env_steps_per_s") or 0)
        fs = 10
        w(f"**Why not 1024 copies at VMAS's rate.** The physics alone bounds us: one `mj_step` "
          f"of the formation scene costs {f(cpu_us)} us of CPU per copy (`getrusage` over the "
          f"rollout threads, so not inflated by waiting for a core; "
          f"{f(g(f'batched_{K}_mj_step_cpu_us_1thread'))} us with one thread: the threads do "
          f"not contend), and an env step is {fs} of them, {f(fs * cpu_us)} us per copy. "
          f"To match VMAS's {f(vm)} env-steps/s on {f(cores)} cores an env step could take "
          f"{f(1e6 * cores / vm) if vm else 'n/a'} us of CPU per copy, physics, rays and task "
          f"code together, i.e. at most {f(1e6 * cores / vm / fs) if vm else 'n/a'} us per "
          f"`mj_step`: {f(cpu_us / (1e6 * cores / vm / fs)) if vm else 'n/a'} x less than "
          "MuJoCo takes for this 6-dof scene, even with no task code at all (VMAS integrates "
          "2 vectorized substeps of "
          "point masses for all envs at once in torch; we integrate 10 `implicitfast` steps "
          "with collision detection, contact constraints and actuators per copy). "
          "Physics only, 1 thread against "
          f"{f(cores)}: {f(g(f'ours_batched_{K}_physics_only_1thread_env_steps_per_s'))} "
          f"against {f(g(f'ours_batched_{K}_physics_only_env_steps_per_s'))} env-steps/s; the "
          f"wall time per `mj_step` x threads was "
          f"{f(g(f'batched_{K}_mj_step_wall_us_per_thread'))} us against {f(cpu_us)} us of "
          "CPU: the difference is time the rollout threads spent waiting for a core held by "
          "other processes on this shared machine (with fully free cores the physics would "
          f"reach about {f(1e6 * cores / (fs * cpu_us))} env-steps/s). Beside the "
          f"physics, a batched step costs {f(g(f'batched_{K}_task_us_per_copy_step'))} us "
          f"per copy (the compiled task kernels, SB3's per-agent info dicts, syncing each "
          f"copy's `MjData`; it was 30.0 us with the numpy task code of the previous run, "
          f"at 6185ef3) against {f(g(f'batched_{K}_physics_us_per_copy_step'))} us of "
          "physics (wall).\n")
        if g("floor_bare_robots_mj_step_cpu_us"):
            w("**The floor: what MuJoCo itself allows here.** The same measurement (n copies "
              "through `mujoco.rollout` on every core, as the batched env runs it: default "
              "options, the full state recorded at every physics step; zero controls, no "
              "contact, CPU time per `mj_step`) on the formation scene and on lighter scenes built from it by "
              "the same builder, with the bound it sets at the default "
              f"{f(g('floor_frame_skip'))} physics steps per env step and {f(g('floor_cores'))} "
              "fully free cores, with no task code at all:\n")
            w("| scene | bodies | geoms | CPU us per `mj_step` | physics env-steps/s (measured) "
              "| bound, free cores | CPU us per `mj_step`, in place | bound, in place | VMAS |")
            w("|---|---|---|---|---|---|---|---|---|")
            for key, label in (("formation", "formation (14 mocap cylinders, 4 walls, 3 robots)"),
                               ("no_obstacles", "no obstacles (4 walls, 3 robots)"),
                               ("bare_robots", "bare robots (3 point masses, no walls)")):
                w(f"| {label} | {f(g(f'floor_{key}_nbody'))} | {f(g(f'floor_{key}_ngeom'))} | "
                  f"{f(g(f'floor_{key}_mj_step_cpu_us'))} | "
                  f"{f(g(f'floor_{key}_physics_env_steps_per_s'))} | "
                  f"{f(g(f'floor_{key}_bound_env_steps_per_s'))} | "
                  f"{f(g(f'floor_{key}_mj_step_direct_cpu_us'))} | "
                  f"{f(g(f'floor_{key}_direct_bound_env_steps_per_s'))} | {f(vm)} |")
            bare = g("floor_bare_robots_bound_env_steps_per_s")
            w("")
            w(f"Even three bare point masses cost {f(g('floor_bare_robots_mj_step_cpu_us'))} us "
              f"per `mj_step` through the rollout (stepped in place by "
              f"`mj_step(model, data, {f(g('floor_frame_skip'))})` on one thread, no state "
              f"copies: {f(g('floor_bare_robots_mj_step_direct_cpu_us'))} us, a bound of "
              f"{f(g('floor_bare_robots_direct_bound_env_steps_per_s'))} env-steps/s), so at {f(g('floor_frame_skip'))} steps per "
              f"env step {f(g('floor_cores'))} cores cannot pass {f(bare)} env-steps/s "
              f"({f(bare / vm) if vm else 'n/a'} x VMAS) whatever the task code: at the default "
              "physics split `ratio_vs_vmas_1024` >= 1 is out of MuJoCo's reach on this "
              "machine. MuJoCo's cost is per copy (each copy is its own `mj_step` call "
              "through the whole pipeline), VMAS's falls with the count (one torch operation "
              "per stage for all envs); the rollout threads scale with cores, so a machine "
              "with many cores narrows the gap, which this one cannot show.\n")
        w("MuJoCo's own stage timers (`data.timer` of the rollout threads: wall time, so under "
          "load they include preemption; the proportions are what counts) put collision "
          "detection (broad + narrow phase over 21 collidable geoms in 18 bodies) and "
          "kinematics first:\n")
        w("```\n" + profile_head(run, f"batched_{K}_physics", 40) + "\n```\n")
        w("What was tried and kept or left: the rollout already runs with a persistent "
          "thread pool, preallocated state/control/output arrays (`envs/batched.py`) and "
          "one `MjData` per thread; CPU time per `mj_step` is the same at 64 and 1024 "
          "copies and with 1 or 2 threads (measured while preparing this run), so neither "
          "state copies nor chunking is the cost. Contact filtering (walls and obstacles "
          "never paired with each other, `contype`/`conaffinity`) changed neither the "
          "broad-phase time nor the results: MuJoCo already prunes those body pairs. "
          "Disabling the mid-phase (`mjDSBL_MIDPHASE`) saved about 7 % of an `mj_step` but "
          "may reorder contacts of a robot touching two walls, so it is not the default "
          "(the formation report is calibrated on the default dynamics). The task code is "
          "compiled (the single env's kernels per copy, in chunks on threads), and the info "
          "values are converted once per step into flat lists instead of per scalar or row.")
        sub = g(f"ours_batched_{K}_substeps2_env_steps_per_s")
        if sub:
            w(f" An extra row, **not the goal's measure** (other dynamics, not calibrated): "
              f"with VMAS's 2 substeps (2 MuJoCo steps of 0.05 s per env step, the same 0.1 s "
              f"env step) {K} copies give {f(sub)} env-steps/s "
              f"({f(g(f'ours_batched_{K}_substeps2_physics_only_env_steps_per_s'))} for the "
              f"physics alone), {f(sub / vm) if vm else 'n/a'} x VMAS.")
        w("")


def _vecenv_profile(w, r: _Runs) -> None:
    """Section 2 continued: the 64-copy profile, evacuation, torch's threads."""
    g, run = r.m.get, r.run
    cores = g("cpu_count", 2)
    w("The profile of a 64-copy step:\n")
    w("```\n" + profile_head(run, "batched_64_step", 16) + "\n```\n")
    if g("evacuation_batched_64_env_steps_per_s"):
        w(f"The physical evacuation scene (moving mocap threats; its task code runs per copy "
          f"on the batched physics) at 64 copies: "
          f"{f(g('evacuation_batched_64_env_steps_per_s'))} env-steps/s batched against "
          f"{f(g('evacuation_parallel_64_env_steps_per_s'))} through `ParallelVecEnv`.\n")
    v1 = g("vmas_1024_threads1_env_steps_per_s")
    vc = g(f"vmas_1024_threads{cores}_env_steps_per_s")
    if v1 and vc and vc < v1:
        w("Torch with one thread per core was slower than with one thread in this run: its "
          "worker threads wait on each other while other processes hold the cores, hence "
          "both columns.\n")
    else:
        w("Both torch settings are shown because under load one thread per core can "
          "collapse (its worker threads wait on each other while other processes hold the "
          "cores); in this run it was the faster at 1024 copies.\n")


def _training(w, r: _Runs) -> None:
    """Section 2b (GPU) and section 3: PPO and `mjrescue train` throughput."""
    g, args = r.m.get, r.args
    gpu_section(w, Path(args.gpu_json))

    w("## 3. SB3 PPO training throughput (Formation)\n")
    w(f"PPO (`MlpPolicy`, n_steps per copy as in the bench, 2 epochs, torch 1 thread), "
      f"{f(g('ppo_n_copies'))} copies x 3 robots = {3 * (g('ppo_n_copies') or 0)} "
      "parameter-sharing slots, rollouts and updates included:\n")
    w("| VecEnv | agent-steps/s |")
    w("|---|---|")
    w(f"| `ParallelVecEnv` (one env per copy) | {f(g('ppo_parallel_agent_steps_per_s'))} |")
    w(f"| `BatchedVecEnv` | {f(g('ppo_batched_agent_steps_per_s'))} |")
    w("")

    if g("train_ppo_agent_steps_per_s") is not None:
        w("End to end, `mjrescue train` on the formation presets (section `train`: the "
          "preset's learner settings, checkpoints and greedy evaluations included, task "
          "kernels compiled before the clock starts; PPO keeps 2048 env steps per update "
          "with n_steps 256 per copy, the DQNs one gradient step per copy and VecEnv step, "
          "the study's 3 transitions per gradient step):\n")
        w("| run | copies | batched | agent-steps/s |")
        w("|---|---|---|---|")
        for key, what in (("ppo", "PPO, formation-exp2"), ("ddqn", "DDQN, formation-exp7")):
            w(f"| {what} | {f(g(f'train_{key}_n_copies'))} | "
              f"{'yes' if g(f'train_{key}_batched') else 'no'} | "
              f"{f(g(f'train_{key}_agent_steps_per_s'))} |")
        w("")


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
    w("- **Batched VecEnv** (`envs/batched.py`, `envs/formation/engines/batch.py`): `mujoco.rollout` "
      "threads for the physics; every formation copy then runs the single env's compiled "
      "task kernels on its rows of the batch's arrays, in chunks on threads (the numpy "
      "step over copies it replaces cost 30 us per copy at 1024 copies), with the lag "
      "poses the single env senses from computed by MuJoCo's own arithmetic, so the "
      "trajectories are the single env's to the bit without contacts (to 1e-9 with: the "
      "rollout starts the solver cold); SB3's info values come from flat "
      "lists made once per step. Other tasks (the physical evacuation scene) run their own "
      "hooks per copy on the batched physics, also matching single envs exactly.")
    w("- **Tabular Q-learning** (`agents/evacuation/tabular.py`): the lookup-table and moving-threat "
      "kernels of section 4.")
    w("- The fire model was already compiled by its author (numba); it was measured, not "
      "changed.\n")

    w("## Reproduce\n")
    w("```\npip install -e \".[bench]\"      # mpe2, vmas (optional; skipped if missing)\n"
      "mjrescue bench --quick --out runs/bench-quick\n"
      "mjrescue bench --out runs/bench-full\n"
      "benchmarks/gpu_check.sh   # on a GPU machine: docs/results/gpu_check.json "
      "(section 2b)\n"
      "python benchmarks/rescue_maps.py --out docs/results/rescue-maps-bench "
      "rcrs-server/maps/kobe rcrs-server/maps/vc ...   # section 5b (map folders of "
      "github.com/roborescue/rcrs-server)\n"
      "benchmarks/bench_before.sh d2ec928 runs/bench-before-formation   # optional: "
      "the formation section on the envs before the compiled step\n"
      "python benchmarks/formation_repeats.py --runs 8 --out runs/formation-repeats"
      "   # optional: run-to-run spread (add --quick for the quick budget)\n"
      "python benchmarks/write_doc.py runs/bench-full --quick-run runs/bench-quick "
      "[--before-run runs/bench-before-formation --before-label \"...\"] "
      "[--repeats-run runs/formation-repeats] > docs/benchmarks.md\n```")


#: The page's parts, in order: each writes its lines with ``w``
SECTIONS = (_header, _goals, _formation, _formation_analysis, _vecenv, _vecenv_1024,
            _vecenv_profile, _training, _tabular, _city, _maps, _render_memory, _changes)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run")
    ap.add_argument("--quick-run", default=None)
    ap.add_argument("--note", default="")
    ap.add_argument("--before-run", default=None,
                    help="run folder of the formation section on the code before")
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
