"""``docs/benchmarks.md``'s sections 2 and 3 (:mod:`.doc` writes the page): the batched
VecEnv against VMAS, and ``mjrescue train`` against the usual chain, each with the
``--before-run``'s figures beside this run's where it has them."""

from __future__ import annotations

from pathlib import Path


def _ratio(a, b):
    return a / b if a and b else None


def vecenv(w, r: "_Runs") -> None:
    """Section 2: the batched VecEnv against VMAS on the CPU, its table."""
    from .doc_common import _before, f, gpu_section, profile_head

    g = r.m.get
    bm, bg = _before(r.args)
    w("## 2. Batched VecEnv against VMAS (CPU)\n")
    w("`BatchedVecEnv` (`envs/batched.py`): one `mujoco.rollout` call steps every copy "
      "(nstep = frame skip; a persistent thread pool with one thread per core from 32 "
      "copies, the calling thread below); then one compiled call runs every copy's task "
      "step (`batch_post_all`: the copies spread over numba's threads with `prange`, each "
      "running the single env's own `post_physics_kernel` on its rows of the batch's "
      "arrays: rays, behaviour vectors, touching, rewards, running sums, observations; "
      "`envs/formation/engines/batch.py`), and one more writes every copy's `qpos` and "
      "`qvel` into its `MjData`. What stays in Python is SB3's VecEnv API: episode ends "
      "and resets and, unless `step_infos=False`, a dict of 11 info values per robot per "
      "step. `mjrescue train` steps it with `step_infos=False` (neither SB3 nor the "
      "trainer reads those values), and that is the goal's figure; the column beside it "
      "keeps them. Trajectories equal those of single envs to the bit where no contact is "
      "made, and to 1e-9 with contacts (the rollout starts the solver cold; "
      "`tests/platform/test_batched.py`). VMAS `navigation` (3 agents, 12 lidar rays, 2 "
      "substeps) ran in its own process with torch at 1 thread and at one per core; the "
      "faster counts. Zero actions for both (ours: the behaviour-based controller drives). "
      "Ours with and without infos are timed in interleaved blocks (3 rounds, medians)"
      + (f"; the before column: {r.args.before_label}" if bm else "") + ".\n")
    head = ("| copies | ours env-steps/s (as trained) | ours, every robot's step infos | "
            + ("before | " if bm else "")
            + "ours, physics alone | VMAS (1 thread) | VMAS (all cores) | ours / VMAS | "
            "with infos / VMAS |" + (" before / VMAS |" if bm else ""))
    w(head)
    w("|" + "---|" * (head.count("|") - 1))
    cores = g("cpu_count", 2)
    for n in (1, 64, 1024):
        b = bg(f"ours_batched_{n}_env_steps_per_s")
        vm = g(f"vmas_{n}_env_steps_per_s")
        w(f"| {n} | {f(g(f'ours_batched_{n}_env_steps_per_s'))} | "
          f"{f(g(f'ours_batched_{n}_infos_env_steps_per_s'))} | "
          + (f"{f(b)} | " if bm else "")
          + f"{f(g(f'ours_batched_{n}_physics_only_env_steps_per_s'))} | "
          f"{f(g(f'vmas_{n}_threads1_env_steps_per_s'))} | "
          f"{f(g(f'vmas_{n}_threads{cores}_env_steps_per_s'))} | "
          f"{f(g(f'ratio_vs_vmas_{n}'))} | {f(g(f'ratio_vs_vmas_{n}_infos'))} |"
          + (f" {f(_ratio(b, vm))} |" if bm else ""))
    w("")


def vecenv_1024(w, r: "_Runs") -> None:
    """Section 2 continued: 1024 copies, the task step against the physics, the floor."""
    from .doc_common import _before, f, gpu_section, profile_head

    g, run = r.m.get, r.run
    bm, bg = _before(r.args)
    cores = g("cpu_count", 2)
    K = 1024
    cpu_us = g(f"batched_{K}_mj_step_cpu_us")
    if not cpu_us:
        return
    vm = g(f"vmas_{K}_env_steps_per_s")
    task, phys = g(f"batched_{K}_task_us_per_copy_step"), \
        g(f"batched_{K}_physics_us_per_copy_step")
    w(f"**At {K} copies.** Per copy-step the task step and the VecEnv API beside the physics "
      f"cost {f(task)} us against {f(phys)} us of physics (wall; the trainer's step, without "
      "step infos)"
      + (f"; before: {f(bg(f'batched_{K}_task_us_per_copy_step'))} us against "
         f"{f(bg(f'batched_{K}_physics_us_per_copy_step'))} us" if bm else "")
      + f". One `mj_step` of the formation scene costs {f(cpu_us)} us of CPU per copy "
      f"(`getrusage` over the rollout threads, not inflated by waiting for a core; "
      f"{f(g(f'batched_{K}_mj_step_cpu_us_1thread'))} us with one thread); the wall time "
      f"per `mj_step` x threads was {f(g(f'batched_{K}_mj_step_wall_us_per_thread'))} us: "
      "the difference is time the threads waited for a core held by other processes. "
      f"Physics only, 1 thread against {f(cores)}: "
      f"{f(g(f'ours_batched_{K}_physics_only_1thread_env_steps_per_s'))} against "
      f"{f(g(f'ours_batched_{K}_physics_only_env_steps_per_s'))} env-steps/s. VMAS "
      f"integrates 2 vectorized substeps of point masses for all envs at once in torch; we "
      "integrate an `implicitfast` step with collision detection, contact constraints and "
      "actuators per copy.\n")
    if g("floor_bare_robots_mj_step_cpu_us"):
        w("**The floor: what MuJoCo itself allows here.** The same measurement (n copies "
          "through `mujoco.rollout` on every core, as the batched env runs it: default "
          "options, the full state recorded at every physics step; zero controls, no "
          "contact, CPU time per `mj_step`) on the formation scene and on lighter scenes "
          "built from it by the same builder, with the bound it sets at the default "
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
        bound = g("floor_formation_bound_env_steps_per_s")
        w("")
        w(f"The formation scene's physics alone bounds 2 free cores at {f(bound)} "
          f"env-steps/s, {f(_ratio(bound, vm))} x VMAS: the task step has to cost no more "
          "than the physics to keep half of that.\n")
    w("MuJoCo's own stage timers (`data.timer` of the rollout threads: wall time, so under "
      "load they include preemption; the proportions are what counts):\n")
    w("```\n" + profile_head(run, f"batched_{K}_physics", 40) + "\n```\n")
    sub = g(f"ours_batched_{K}_substeps2_env_steps_per_s")
    if sub:
        w(f"An extra figure, **not the goal's measure** (other dynamics, not calibrated): "
          f"with VMAS's 2 substeps (2 MuJoCo steps of 0.05 s per env step) {K} copies give "
          f"{f(sub)} env-steps/s "
          f"({f(g(f'ours_batched_{K}_substeps2_physics_only_env_steps_per_s'))} for the "
          f"physics alone), {f(_ratio(sub, vm))} x VMAS.\n")


def vecenv_profile(w, r: "_Runs") -> None:
    """Section 2 continued: the 64-copy profile, evacuation, torch's threads."""
    from .doc_common import _before, f, gpu_section, profile_head

    g, run = r.m.get, r.run
    cores = g("cpu_count", 2)
    w("The profile of a 64-copy step (the trainer's, without step infos):\n")
    w("```\n" + profile_head(run, "batched_64_step", 16) + "\n```\n")
    if g("evacuation_batched_64_env_steps_per_s"):
        w(f"The physical evacuation scene (moving mocap threats; its task code runs per copy "
          f"on the batched physics) at 64 copies: "
          f"{f(g('evacuation_batched_64_env_steps_per_s'))} env-steps/s batched against "
          f"{f(g('evacuation_parallel_64_env_steps_per_s'))} through `ParallelVecEnv`.\n")
    v1 = g("vmas_1024_threads1_env_steps_per_s")
    vc = g(f"vmas_1024_threads{cores}_env_steps_per_s")
    if v1 and vc:
        w("VMAS with one torch thread per core was "
          + ("slower" if vc < v1 else "faster") + " than with one thread at 1024 copies in "
          "this run; the goal takes the faster.\n")


def training(w, r: "_Runs") -> None:
    """Section 2b (GPU) and section 3: PPO, and ``mjrescue train`` against the chain."""
    from .doc_common import _before, f, gpu_section, profile_head

    g, args, run = r.m.get, r.args, r.run
    bm, bg = _before(args)
    gpu_section(w, Path(args.gpu_json))

    w("## 3. Training: `mjrescue train` against SB3 + SuperSuit\n")
    w(f"SB3 PPO alone on our VecEnvs (`MlpPolicy`, n_steps per copy as in the bench, 2 "
      f"epochs, torch 1 thread), {f(g('ppo_n_copies'))} copies x 3 robots = "
      f"{3 * (g('ppo_n_copies') or 0)} parameter-sharing slots, rollouts and updates "
      "included:\n")
    w("| VecEnv | agent-steps/s |" + (" before |" if bm else ""))
    w("|---|---|" + ("---|" if bm else ""))
    for name, key in (("`ParallelVecEnv` (one env per copy)", "ppo_parallel_agent_steps_per_s"),
                      ("`BatchedVecEnv` (every robot's step infos)",
                       "ppo_batched_agent_steps_per_s")):
        w(f"| {name} | {f(g(key))} |" + (f" {f(bg(key))} |" if bm else ""))
    w("")
    if g("train_ppo_agent_steps_per_s") is None:
        return
    w("End to end, `mjrescue train` on the formation presets (section `train`, "
      "`mjrescue.train.bench.peers`: the preset's learner settings, its 8 batched copies, "
      "two greedy evaluations of one episode, a checkpoint, the model, metrics and plot "
      "written; PPO's 2048 env steps per update, DDQN's one gradient step per 3 "
      "transitions) against the usual chain with the same learner settings: SB3 on "
      "SuperSuit's vectorized MPE2 `simple_spread` (3 agents, 8 copies in the process, 24 "
      "slots; SB3 PPO, and SB3 DQN against our Double DQN), both built and run in the "
      f"same process in {f(g('train_ppo_rounds'))} interleaved rounds of "
      f"{f(g('train_ppo_budget'))} (PPO) and {f(g('train_ddqn_budget'))} (DDQN) "
      "agent-steps, medians; each learner ran once before the clock started. "
      "*Learning* is SB3's `learn` (ours less its evaluations and checkpoints, "
      "`timings.json`).\n")
    head = ("| learner | ours agent-steps/s | chain agent-steps/s | ours / chain | "
            "learning: ours | learning: chain | learning: ours / chain |"
            + (" before: ours | before: ours / chain |" if bm else ""))
    w(head)
    w("|" + "---|" * (head.count("|") - 1))
    for key, what in (("ppo", "PPO (formation-exp2 / PPO)"),
                      ("ddqn", "DDQN (formation-exp7) / DQN")):
        k = f"train_{key}"
        w(f"| {what} | {f(g(f'{k}_agent_steps_per_s'))} | "
          f"{f(g(f'{k}_chain_agent_steps_per_s'))} | {f(g(f'{k}_vs_chain_ratio'))} | "
          f"{f(g(f'{k}_learning_agent_steps_per_s'))} | "
          f"{f(g(f'{k}_chain_learning_agent_steps_per_s'))} | "
          f"{f(g(f'{k}_vs_chain_learning_ratio'))} |"
          + (f" {f(bg(f'{k}_agent_steps_per_s'))} | {f(bg(f'{k}_vs_chain_ratio'))} |"
             if bm else ""))
    w("")
    lines = []
    for key, name in (("ppo", "PPO"), ("ddqn", "DDQN")):
        k = f"train_{key}"
        ol, oe = g(f"{k}_learning_agent_steps_per_s"), g(f"{k}_ours_env_agent_steps_per_s")
        cl, ce = g(f"{k}_chain_learning_agent_steps_per_s"), \
            g(f"{k}_chain_env_agent_steps_per_s")
        if not (ol and oe and cl and ce):
            continue
        own, chain_own = 1e6 * (1 / ol - 1 / oe), 1e6 * (1 / cl - 1 / ce)
        lines.append(
            f"{name}: the VecEnvs alone (random actions, interleaved) make {f(oe)} (ours) "
            f"and {f(ce)} (the chain's) agent-steps/s, so the learner itself (SB3's "
            f"rollout loop, forward passes, buffer and updates) costs about {f(own)} us "
            f"per agent-step in ours and {f(chain_own)} us in the chain; with an env that "
            f"cost nothing at all ours could reach {f((1 / cl) / (1 / ol - 1 / oe))} x the "
            "chain in learning.")
    if lines:
        w("Where SB3's loop is the cost: " + " ".join(lines)
          + " The DQN family's one gradient step per 3 transitions (8 per VecEnv step, each "
          "a replay batch of 32, two forward passes and a backward pass through SB3 and "
          "torch) is the same work in both, so past the env it bounds the DDQN ratio.\n")
    if g("train_readme_wall_s"):
        parts = (("interpreter start and imports", "start_s"), ("setup: env copies, learner",
                                                                "setup_s"),
                 ("learning", "learning_s"), ("greedy evaluations", "evaluation_s"),
                 ("checkpoints", "checkpoints_s"), ("final model, metrics, plot", "finish_s"))
        w("The README's line, `mjrescue train formation-exp2 --algo ppo --timesteps 30000 "
          f"--seed 1`, in a fresh process: {f(g('train_readme_wall_s'))} s"
          + (f" (before: {f(bg('train_readme_wall_s'))} s)" if bm else "")
          + f"; outside learning {f(100 * (g('train_readme_outside_learning_share') or 0))} "
          "% of it (goal: under 25 %):\n")
        w("| part | s |")
        w("|---|---|")
        for label, key in parts:
            w(f"| {label} | {f(g(f'train_readme_{key}'))} |")
        w("")
    for algo in ("ppo", "ddqn"):
        text = profile_head(run, f"train_{algo}", 30)
        if text != "(no profile)":
            w(f"Where a short {algo.upper()} run's time goes (cProfile, own time; "
              f"`mjrescue train` in process, {'12,288' if algo == 'ppo' else '3,000'} "
              "agent-steps):\n")
            w("```\n" + text + "\n```\n")
