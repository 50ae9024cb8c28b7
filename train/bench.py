"""``mjrescue bench [--quick] --out DIR``: speed of mjrescue against its neighbours.

One run on one machine. Each *section* runs in its own fresh Python process (so
its peak memory is its own and imports do not leak between sections) and
returns flat numbers; the parent writes them all to ``DIR/metrics.json``, a
Markdown table with the goals to ``DIR/bench.md``, profiles to
``DIR/profile_*.txt`` and the machine to ``DIR/config.json``. Nothing here is
ever asserted in a test (``tests/test_bench.py`` only checks that a tiny run
produces the keys).

Sections and their keys (times are medians of repeated blocks):

``formation``  (mpe2 runs in the same process)
    ``raw_physics_step_us``: one env step of raw MuJoCo for the formation scene:
    the motor commands written into ``data.ctrl``, ``mj_step`` x ``frame_skip``,
    ``mj_kinematics`` where the env senses the new state
    (``raw_physics_includes_kinematics`` = 1; ``raw_mj_kinematics_us`` alone), and
    the range sensing of all robots (``ray_sensing_us``; ``ray_sensing_mj_multiray_us``
    the same with two ``mj_multiRay`` calls per robot). The sensing is the env's
    sensor's :meth:`~mjrescue.envs.sensing.RaySensor.sense`: one call of the
    compiled entry of ``sense_kernel`` on arrays bound once (an address table), which
    runs the same compiled ray kernel (``cast_rays``, the same argument types) as
    the env's fused step and returns a fresh copy of the powers: the fastest
    sensing the library has, so that the ratio below measures only the task code
    and the API on top. It replays the motor
    commands of the Gymnasium env's own steps (recorded first on a twin env with
    the same seed and actions, restarting where its episodes restart), so that it
    senses the same states: sensing costs with the obstacles in range;
    ``formation_gym_step_us``: ``gym.make("mjrescue/Formation-v0").step``;
    ``env_overhead_ratio`` = the two divided (goal <= 1.08);
    ``formation_gym_reset_us``: the median ``reset()`` of that env after an episode's
    last step (what the step's timing pays once an episode), and
    ``formation_gym_episode_length``, the mean episode length of those episodes;
    ``formation_parallel_step_us``: ``formation_v0.parallel_env().step`` with all
    three robots acting; ``mpe2_step_us``: mpe2's ``simple_spread`` (v4, or v3 before
    mpe2 1.2; N = 3,
    continuous) parallel step; ``ratio_vs_mpe2`` = mpe2 / ours (goal >= 5);
    ``ratio_vs_mpe2_floor`` = mpe2 / raw physics and sensing, the most any task code
    could reach. These four are timed in interleaved blocks (``_interleaved_us``:
    each round times a block of each in turn; medians over
    ``formation_interleaved_rounds`` rounds) so that their ratios see the same
    machine load; ``..._cpu_us`` and the ratios ``..._cpu`` are the same from the
    process's CPU time; ``ratio_vs_mpe2_batched64``: the same against one env step
    amortized over 64 copies of the batched VecEnv (an extra, not the goal's
    measure).
``batched`` and ``vmas`` (separate processes: torch's and MuJoCo's threads never share one)
    env-steps/s of our :class:`~mjrescue.envs.batched.BatchedVecEnv` (Formation,
    vectorized step; ``..._physics_only_...``: the ``mujoco.rollout`` call alone) and of
    VMAS ``navigation`` (3 agents, CPU; torch with 1 thread
    and with one per core, the faster counts) at 1, 64 and 1024 copies;
    ``ratio_vs_vmas_1024`` = ours / VMAS at 1024 (goal >= 1). Also the physical
    evacuation scene at 64 copies through ``ParallelVecEnv`` and ``BatchedVecEnv``
    (``evacuation_<vecenv>_64_env_steps_per_s``; per-copy task hooks).
``ppo``
    SB3 PPO training throughput on Formation (agent-steps/s, rollouts and updates
    included) with ``ppo_n_copies`` copies through ``ParallelVecEnv`` and through
    ``BatchedVecEnv``.
``train``
    end-to-end ``mjrescue train`` throughput (agent-steps/s over the whole run: env
    steps, updates, checkpoints and greedy evaluations; the task kernels compiled
    before) of the formation presets as
    registered (``BatchedVecEnv``, their ``n_copies``): PPO on ``formation-exp2``
    (``train_ppo_agent_steps_per_s``, one update of 2048 env steps per ``--quick``
    run, 3 full) and DDQN on ``formation-exp7`` (``train_ddqn_agent_steps_per_s``).
``tabular``
    compiled Q-learning episodes/s per Table 2 cell (multi-agent evacuation, study 1), with the
    lookup-table kernel (the default for rooms without moving threats), the moving-threat
    kernel (``..._reference_...``) and the ``step_world`` one (``..._world_...``), the
    moving-threat and ``step_world`` kernels on study 2's room (``tabular_study2_...``),
    and ``table2_full_s``: the wall time of
    Table 2's 4 cells x 50 trials x 5000 episodes on all cores, one thread per core in
    one process, timed from building the tasks to the last trial (goal <= 10 s;
    ``table2_kernel_s``: the kernels' own seconds summed over threads). ``--quick``
    runs 2 trials per cell and scales to 50 (``table2_full_estimated`` = 1).
``city``
    ``city_300_cycles_s``: 300 cycles of the rescue simulation (fire model,
    brigades on their default behaviour, civilians) on the default 740-building
    city (goal <= 0.3 s); the same for 185 and 2960 buildings
    (``city_<n>_300_cycles_s``, the median of 3 episodes, sizes interleaved), the fire
    model alone (``city_<n>_fire_300_s``), the one-off map build with its radiation
    weights (``city_<n>_build_s``, after a 20-building map has paid the process's
    one-off imports) and both (``city_<n>_total_s``). ``city_scaling_<what><4n>_over_<n>``
    divides a size's figure by that of a map a quarter its size: 300 cycles (no
    ``<what>``), ``build_`` and ``total_`` (goal <= 5 from 740 to 2960 buildings: about
    linear).
``render``
    ``render_fps_640x480``: ``render_frame()`` of the formation scene with EGL
    (the env's default overlays: rays, sensor rings, formation links), and
    ``render_fps_640x480_no_overlays``; ``render_cpu_ms_640x480`` and
    ``render_cpu_ms_640x480_no_overlays``: the process's CPU time per frame (all
    threads, Mesa's rasterizer included), steadier than frames/s on a loaded machine.

Every section adds ``peak_rss_mb_<section>`` (``ru_maxrss`` of its process: the
interpreter and its imports included) and ``wall_s_<section>``. A comparison
package that is not installed (``pip install mjrescue[bench]``) leaves its keys
out, sets ``<package>_installed`` = 0 and says so in ``bench.md``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .runio import atomic_write_text, cpu_model, machine_description, provenance, write_json

GOALS = {  # key: (comparison, bound)
    "ratio_vs_mpe2": (">=", 5.0),
    "env_overhead_ratio": ("<=", 1.08),
    "ratio_vs_vmas_1024": (">=", 1.0),
    "table2_full_s": ("<=", 10.0),
    "city_300_cycles_s": ("<=", 0.3),
    "city_scaling_2960_over_740": ("<=", 5.0),
    "city_scaling_build_2960_over_740": ("<=", 5.0),
    "city_scaling_total_2960_over_740": ("<=", 5.0),
}
QUICK_GOAL_S = 600.0


def copy_steps_per_s(venv, steps: int, seed: int = 0) -> float:
    """Env-steps per second of a multi-copy VecEnv (``venv.n_copies`` copies) under zero
    actions: seeded, reset, one warm-up step, then ``steps`` timed steps."""
    venv.seed(seed)
    venv.reset()
    act = np.zeros((venv.num_envs, 2), np.float32)
    venv.step(act)
    t0 = time.perf_counter()
    for _ in range(steps):
        venv.step(act)
    return venv.n_copies * steps / (time.perf_counter() - t0)

def _median_us(fn: Callable[[], None], steps: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        times.append((time.perf_counter() - t0) / steps)
    return 1e6 * float(np.median(times))


def _interleaved_us(fns: dict[str, Callable[[], None]], block: int,
                    rounds: int) -> dict[str, tuple[float, float]]:
    """Per call of each of ``fns``: the median over ``rounds`` rounds of a block of
    ``block`` calls, the functions' blocks taking turns in each round, so that every
    function sees the same load of a shared machine (ratios between them stay fair
    when other processes come and go). Returns ``name -> (wall us, CPU us)``; CPU
    time (``time.process_time``) is not inflated by waiting for a core."""
    wall: dict[str, list[float]] = {n: [] for n in fns}
    cpu: dict[str, list[float]] = {n: [] for n in fns}
    for f in fns.values():
        f()
    for _ in range(rounds):
        for name, f in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            for _ in range(block):
                f()
            wall[name].append((time.perf_counter() - t0) / block)
            cpu[name].append((time.process_time() - c0) / block)
    return {n: (1e6 * float(np.median(wall[n])), 1e6 * float(np.median(cpu[n]))) for n in fns}


def _profile(fn: Callable[[], None], calls: int, top: int = 18) -> str:
    """cProfile of ``calls`` calls of ``fn``: the top functions by own time."""
    import cProfile
    import io
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    text = buf.getvalue()
    cwd = str(Path.cwd()) + os.sep
    return text.replace(cwd, "").replace(sys.prefix + os.sep, "<venv>/")


def _smoke() -> bool:
    """``MJRESCUE_BENCH_SMOKE=1``: tiny step counts, for the test that the keys come out."""
    return os.environ.get("MJRESCUE_BENCH_SMOKE") == "1"


def mpe2_simple_spread():
    """mpe2's ``simple_spread`` module under either name: ``simple_spread_v4`` (mpe2 >= 1.2)
    or ``simple_spread_v3`` (mpe2 1.1)."""
    import importlib

    for name in ("simple_spread_v4", "simple_spread_v3"):
        try:
            return importlib.import_module(f"mpe2.{name}")
        except ImportError:
            continue
    raise RuntimeError("mpe2 has neither simple_spread_v4 nor simple_spread_v3; install a "
                       "version the bench extra names: pip install 'mjrescue[bench]'")


def _installed(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


# ------------------------------------------------------------------ sections
def bench_formation(quick: bool, seed: int = 0) -> dict:
    import gymnasium as gym
    import mujoco

    import mjrescue.envs  # noqa: F401  (registers the ids)
    from mjrescue.envs import formation_v0

    steps, repeats = (300, 3) if quick else (1000, 5)
    block, rounds = (100, 9) if quick else (200, 25)  # the goals' figures, interleaved
    if _smoke():
        steps, repeats, block, rounds = 10, 1, 5, 2
    env = formation_v0.parallel_env()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(4096, env.n, 2)).astype(np.float32)
    raw_env = formation_v0.parallel_env()  # the same scene, stepped as raw MuJoCo
    raw_env.reset(seed=seed)
    model, data, fs = raw_env.model, raw_env.data, raw_env.frame_skip
    kin = bool(raw_env.kinematics_after_step)  # the env's split senses the new state
    active = np.ones(env.n, dtype=bool)
    k = [0]
    # The raw baseline replays the controls the Gymnasium env applies on the very
    # steps the timing gives it (a twin env, same seed and actions, recorded first),
    # restarting where its episodes restart: sensing costs with the robots' surroundings
    # (obstacles in range), so both see the same states.
    calls = 1 + rounds * block
    ctrl_log, restart = _twin_controls(raw_env, actions, calls, seed)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state0 = np.empty(mujoco.mj_stateSize(model, spec))
    kr = [0]

    def raw():
        t = kr[0] % calls
        data.ctrl[:] = ctrl_log[t]
        mujoco.mj_step(model, data, fs)
        if kin:
            mujoco.mj_kinematics(model, data)
        raw_env.sensor.sense(data, active)
        if restart[t]:
            mujoco.mj_setState(model, data, state0, spec)
        kr[0] += 1

    out = _raw_parts_us(raw_env, active, steps, repeats)
    raw_env.reset(seed=seed)
    mujoco.mj_getState(model, data, state0, spec)
    out["raw_physics_includes_kinematics"] = int(kin)

    def par_step():
        if not env.agents:
            env.reset()
        a = actions[k[0] % 4096]
        env.step({ag: a[env.agent_id[ag]] for ag in env.agents})
        k[0] += 1

    genv = gym.make("mjrescue/Formation-v0")
    genv.reset(seed=seed)
    kg = [0]

    def gym_step():
        _, _, term, trunc, _ = genv.step(actions[kg[0] % 4096, 0])
        kg[0] += 1
        if term or trunc:
            genv.reset()

    fns = {"raw_physics_step": raw, "formation_parallel_step": par_step,
           "formation_gym_step": gym_step}
    out["mpe2_installed"] = int(_installed("mpe2"))
    if out["mpe2_installed"]:
        fns["mpe2_step"] = mpe_step = _mpe2_step(rng, seed)
    times = _interleaved_us(fns, block, rounds)
    for name, (wall_us, cpu_us) in times.items():
        out[f"{name}_us"] = wall_us
        out[f"{name}_cpu_us"] = cpu_us
    out["formation_interleaved_rounds"] = rounds
    out["env_overhead_ratio"] = out["formation_gym_step_us"] / out["raw_physics_step_us"]
    out["env_overhead_ratio_cpu"] = \
        out["formation_gym_step_cpu_us"] / out["raw_physics_step_cpu_us"]
    out["formation_n_agents"] = env.n
    out["frame_skip"] = fs
    out.update(_gym_resets(genv, actions, kg))
    profiles = {"formation_parallel_step": _profile(par_step, steps),
                "formation_gym_step": _profile(gym_step, steps)}
    if out["mpe2_installed"]:
        out.update(_mpe2_ratios(out, repeats, seed))
        profiles["mpe2_step"] = _profile(mpe_step, steps, top=10)
    return {"metrics": out, "profiles": profiles}


def _twin_controls(raw_env, actions: np.ndarray, calls: int, seed: int):
    """The motor commands of ``calls`` steps of ``mjrescue/Formation-v0`` (a twin of the
    timed Gymnasium env: same seed and actions) and where its episodes restarted."""
    import gymnasium as gym

    twin = gym.make("mjrescue/Formation-v0")
    twin.reset(seed=seed)
    twin_par = twin.unwrapped.par
    ctrl_log = np.zeros((calls, raw_env.model.nu))
    restart = np.zeros(calls, dtype=bool)
    for t in range(calls):
        _, _, term, trunc, _ = twin.step(actions[t % 4096, 0])
        # the step's motor commands (data.ctrl is zeroed when an episode's robots park)
        ctrl_log[t, raw_env.index.agent_ctrl] = np.clip(twin_par.f_control, -1.0, 1.0)
        if term or trunc:
            twin.reset()
            restart[t] = True
    twin.close()
    return ctrl_log, restart


def _raw_parts_us(raw_env, active: np.ndarray, steps: int, repeats: int) -> dict:
    """One ``mj_step``, one ``mj_kinematics`` and the range sensing of the formation
    scene (compiled, and through MuJoCo's ``mj_multiRay``), us each."""
    import mujoco

    from mjrescue.envs.sensing import RaySensor

    model, data = raw_env.model, raw_env.data
    out: dict = {}
    out["raw_mj_step_us"] = _median_us(lambda: mujoco.mj_step(model, data), steps * 10, repeats)
    out["raw_mj_kinematics_us"] = _median_us(lambda: mujoco.mj_kinematics(model, data),
                                             steps * 10, repeats)
    out["ray_sensing_us"] = _median_us(lambda: raw_env.sensor.sense(data, active), steps,
                                       repeats)
    s = raw_env.sensor
    ref = RaySensor(model, s.agent_body, s.directions, s.radius, s.sensor_range,
                    backend="mujoco", mode=s.mode, agent_geom=s.agent_geom)  # MuJoCo's calls
    out["ray_sensing_mj_multiray_us"] = _median_us(lambda: ref.sense(data, active), steps,
                                                   repeats)
    return out


def _mpe2_step(rng: np.random.Generator, seed: int) -> Callable[[], None]:
    """One parallel step of mpe2's ``simple_spread`` (N = 3, continuous), resetting at
    its episodes' ends."""
    menv = mpe2_simple_spread().parallel_env(N=3, continuous_actions=True, max_cycles=25)
    menv.reset(seed=seed)
    m_act = {a: rng.uniform(0, 1, size=menv.action_space(a).shape).astype(np.float32)
             for a in menv.possible_agents}

    def mpe_step():
        if not menv.agents:
            menv.reset()
        menv.step({a: m_act[a] for a in menv.agents})

    return mpe_step


def _gym_resets(genv, actions: np.ndarray, kg: list[int]) -> dict:
    """The episode boundary the Gymnasium timing pays every episode: the median
    ``reset()`` after an episode's last step (the step loop's code and data just in the
    caches), and the mean episode length."""
    resets, lengths, length = [], [], 0
    while len(resets) < (2 if _smoke() else 15):
        _, _, term, trunc, _ = genv.step(actions[kg[0] % 4096, 0])
        kg[0] += 1
        length += 1
        if term or trunc:
            t0 = time.perf_counter()
            genv.reset()
            resets.append(time.perf_counter() - t0)
            lengths.append(length)
            length = 0
    return {"formation_gym_reset_us": float(np.median(resets)) * 1e6,
            "formation_gym_episode_length": float(np.mean(lengths))}


def _mpe2_ratios(out: dict, repeats: int, seed: int) -> dict:
    """mpe2's step against ours, against the physics and sensing alone (the most any
    task code could reach), and against one env step amortized over 64 batched copies
    (not the goal's measure)."""
    from mjrescue.envs import formation_v0
    from mjrescue.envs.batched import BatchedVecEnv

    r = {"ratio_vs_mpe2": out["mpe2_step_us"] / out["formation_parallel_step_us"],
         "ratio_vs_mpe2_cpu": out["mpe2_step_cpu_us"] / out["formation_parallel_step_cpu_us"],
         "ratio_vs_mpe2_floor": out["mpe2_step_us"] / out["raw_physics_step_us"],
         "ratio_vs_mpe2_floor_cpu": out["mpe2_step_cpu_us"] / out["raw_physics_step_cpu_us"]}
    venv = BatchedVecEnv(formation_v0.parallel_env, 4 if _smoke() else 64)
    rate = copy_steps_per_s(venv, 2 if _smoke() else 10 * repeats, seed)
    r["formation_batched64_env_step_us"] = 1e6 / rate
    r["ratio_vs_mpe2_batched64"] = out["mpe2_step_us"] / r["formation_batched64_env_step_us"]
    venv.close()
    return r


VEC_COUNTS = (1, 64, 1024)


_TIMER_STAGES = ("STEP", "FORWARD", "POSITION", "POS_KINEMATICS", "POS_INERTIA",
                 "POS_COLLISION", "COL_BROAD", "COL_NARROW", "POS_MAKE", "POS_PROJECT",
                 "VELOCITY", "ACTUATION", "CONSTRAINT", "ADVANCE")


def _cpu_s() -> float:
    """CPU seconds of this process, all threads (not inflated by waiting for a core)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _formation_substeps(frame_skip: int, timestep: float):
    """``formation_v0.parallel_env`` with another physics split of the 0.1 s env step."""
    from mjrescue.envs.formation.env import FormationParallelEnv

    cls = type(f"Formation{frame_skip}Substeps", (FormationParallelEnv,),
               {"frame_skip": frame_skip, "timestep": timestep})
    return cls


def _physics_profile(venv, act: np.ndarray, steps: int) -> tuple[str, dict]:
    """Where the batched physics goes at ``venv.n_copies`` copies: MuJoCo's own stage
    timers (``data.timer`` of the rollout threads' ``MjData``: wall time inside the
    threads), CPU time per ``mj_step`` (``getrusage``: what the copies cost whatever the
    load), one thread against all, and the main thread's task code beside the physics."""
    import mujoco
    from mujoco import rollout

    m, K, fs = venv.model, venv.n_copies, venv.frame_skip
    T = mujoco.mjtTimer
    keys: dict = {}
    for d in venv._thread_data:  # scratch data: rollout sets each copy's state into it
        mujoco.mj_resetData(m, d)  # zeroes the timers
    c0, t0 = _cpu_s(), time.perf_counter()
    for _ in range(steps):
        venv.rollout_all()
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    n_mj = K * steps * fs
    keys[f"batched_{K}_mj_step_cpu_us"] = 1e6 * cpu / n_mj
    keys[f"batched_{K}_mj_step_wall_us_per_thread"] = 1e6 * wall * venv.nthread / n_mj
    calls = sum(d.timer[int(T.mjTIMER_STEP)].number for d in venv._thread_data) or 1
    stage = {}
    for name in _TIMER_STAGES:
        tid = int(getattr(T, f"mjTIMER_{name}"))
        stage[name] = 1e6 * sum(d.timer[tid].duration for d in venv._thread_data) / calls
        keys[f"batched_{K}_timer_{name.lower()}_us"] = stage[name]
    # one rollout thread against venv.nthread (the copies' work is the same)
    one = [mujoco.MjData(m)]
    c1, t1 = _cpu_s(), time.perf_counter()
    for _ in range(max(1, steps // 2)):
        rollout.rollout(m, one, venv._state0, venv._ctrl, nstep=fs,
                        control_spec=mujoco.mjtState.mjSTATE_USER,
                        initial_warmstart=venv._warm, state=venv._traj)
    w1, cpu1 = time.perf_counter() - t1, _cpu_s() - c1
    keys[f"ours_batched_{K}_physics_only_1thread_env_steps_per_s"] = K * max(1, steps // 2) / w1
    keys[f"batched_{K}_mj_step_cpu_us_1thread"] = 1e6 * cpu1 / (K * max(1, steps // 2) * fs)
    # the task code and the VecEnv API: a whole step minus its rollout call
    spent = [0.0]
    inner = venv.rollout_all

    def timed():
        ta = time.perf_counter()
        inner()
        spent[0] += time.perf_counter() - ta

    venv.rollout_all = timed
    t2 = time.perf_counter()
    for _ in range(steps):
        venv.step(act)
    total = time.perf_counter() - t2
    venv.rollout_all = inner
    keys[f"batched_{K}_task_us_per_copy_step"] = 1e6 * (total - spent[0]) / (K * steps)
    keys[f"batched_{K}_physics_us_per_copy_step"] = 1e6 * spent[0] / (K * steps)
    lines = [f"mujoco.rollout of {K} formation copies, {fs} mj_step per env step, "
             f"{venv.nthread} threads, {steps} env steps; load average "
             + " ".join(f"{v:.2f}" for v in os.getloadavg()),
             f"CPU time per mj_step (all threads, getrusage): {keys[f'batched_{K}_mj_step_cpu_us']:.2f} us"
             f"; with 1 thread: {keys[f'batched_{K}_mj_step_cpu_us_1thread']:.2f} us",
             f"wall time per mj_step x threads: "
             f"{keys[f'batched_{K}_mj_step_wall_us_per_thread']:.2f} us",
             f"env-steps/s, physics only: {venv.nthread} threads "
             f"{K * steps / wall:,.0f}; 1 thread "
             f"{keys[f'ours_batched_{K}_physics_only_1thread_env_steps_per_s']:,.0f}",
             f"a whole batched step per copy: physics {keys[f'batched_{K}_physics_us_per_copy_step']:.1f} us"
             f" (wall), task code and VecEnv API beside it {keys[f'batched_{K}_task_us_per_copy_step']:.1f} us",
             "", "MuJoCo stage timers (data.timer of the rollout threads, wall us per mj_step; "
             "nested stages indented):"]
    for name in _TIMER_STAGES:
        depth = 0 if name == "STEP" else (2 if name.startswith(("POS_", "COL_")) else 1)
        depth += name.startswith("COL_")
        lines.append(f"{'  ' * depth}{name:<16s}{stage[name]:8.3f}")
    return "\n".join(lines) + "\n", keys


def _physics_floor(env, n: int, steps: int) -> dict:
    """CPU time per ``mj_step`` of the formation scene and of lighter scenes built from
    it, each as ``n`` copies through ``mujoco.rollout`` on every core (zero controls,
    no contact), and the env-steps/s that bounds at ``frame_skip`` steps per env
    step with no task code at all: what MuJoCo's C engine allows on this machine."""
    import mujoco
    from mujoco import rollout

    from mjrescue.models.builder import build_scene

    sc = env.scene
    scenes = {
        "formation": sc,  # 14 mocap cylinders, 4 border walls, 3 robots
        "no_obstacles": sc.replace(circles=()),  # walls and robots
        "bare_robots": sc.replace(circles=(), arena=dataclasses.replace(
            sc.arena, border_walls=False)),  # 3 point masses on slide joints, actuators
    }
    cores = os.cpu_count() or 1
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    user = mujoco.mjtState.mjSTATE_USER
    out: dict = {}
    for name, scene in scenes.items():
        model, _ = build_scene(scene, env.agent_spec, timestep=env.timestep,
                               integrator=getattr(env, "integrator", "implicitfast"))
        d = mujoco.MjData(model)
        mujoco.mj_forward(model, d)
        s0 = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, d, s0, spec)
        state0 = np.tile(s0, (n, 1))
        ctrl = np.zeros((n, 1, mujoco.mj_stateSize(model, user)))
        traj = np.zeros((n, env.frame_skip, s0.size))
        datas = [mujoco.MjData(model) for _ in range(cores)]
        run = dict(nstep=env.frame_skip, control_spec=user, state=traj, persistent_pool=True)
        rollout.rollout(model, datas, state0, ctrl, **run)
        c0, t0 = _cpu_s(), time.perf_counter()
        for _ in range(steps):
            rollout.rollout(model, datas, state0, ctrl, **run)
        cpu, wall = _cpu_s() - c0, time.perf_counter() - t0
        us = 1e6 * cpu / (n * steps * env.frame_skip)
        out[f"floor_{name}_nbody"] = int(model.nbody)
        out[f"floor_{name}_ngeom"] = int(model.ngeom)
        out[f"floor_{name}_mj_step_cpu_us"] = us
        out[f"floor_{name}_physics_env_steps_per_s"] = n * steps / wall
        out[f"floor_{name}_bound_env_steps_per_s"] = cores * 1e6 / (env.frame_skip * us)
        # the same model stepped in place by one mj_step(model, data, frame_skip) call per
        # env step on this thread (no state copies): MuJoCo's pipeline alone
        reps = max(200, n * steps // 4)
        mujoco.mj_step(model, d, env.frame_skip)
        c1 = time.thread_time()
        for _ in range(reps):
            mujoco.mj_step(model, d, env.frame_skip)
        direct = 1e6 * (time.thread_time() - c1) / (reps * env.frame_skip)
        out[f"floor_{name}_mj_step_direct_cpu_us"] = direct
        out[f"floor_{name}_direct_bound_env_steps_per_s"] = \
            cores * 1e6 / (env.frame_skip * direct)
    out["floor_cores"] = cores
    out["floor_frame_skip"] = env.frame_skip
    return out


def bench_batched(quick: bool, seed: int = 0) -> dict:
    from mjrescue.envs import formation_v0
    from mjrescue.envs.batched import BatchedVecEnv

    out: dict = {}
    profiles = {}
    for n in VEC_COUNTS:
        t0 = time.perf_counter()
        venv = BatchedVecEnv(formation_v0.parallel_env, n)
        out[f"batched_{n}_build_s"] = time.perf_counter() - t0
        venv.seed(seed)
        venv.reset()
        act = np.zeros((venv.num_envs, 2), np.float32)
        work = 3000 if quick else 20000  # copy-steps per measurement
        steps = min(300 if quick else 1500, max(3, work // n))
        venv.step(act)
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(act)
        dt = time.perf_counter() - t0
        out[f"ours_batched_{n}_env_steps_per_s"] = n * steps / dt
        t0 = time.perf_counter()  # the physics alone: one mujoco.rollout call per step
        for _ in range(steps):
            venv.rollout_all()
        out[f"ours_batched_{n}_physics_only_env_steps_per_s"] = \
            n * steps / (time.perf_counter() - t0)
        if n == 64:
            profiles["batched_64_step"] = _profile(lambda: venv.step(act), 20)
        if n == max(VEC_COUNTS):
            prof, keys = _physics_profile(venv, act, steps)
            out.update(keys)
            profiles[f"batched_{n}_physics"] = prof
            out.update(_physics_floor(venv.envs[0], n, max(2, steps // 2)))
        venv.close()
        del venv
    # An extra, NOT the goal's measure (other dynamics): VMAS integrates 2 substeps per
    # env step; the same formation task with 2 MuJoCo steps of 0.05 s (env dt 0.1 s as
    # by default), at the largest count.
    n = max(VEC_COUNTS)
    venv = BatchedVecEnv(_formation_substeps(2, 0.05), n)
    venv.seed(seed)
    venv.reset()
    act = np.zeros((venv.num_envs, 2), np.float32)
    steps = min(300 if quick else 1500, max(3, (3000 if quick else 20000) // n))
    venv.step(act)
    t0 = time.perf_counter()
    for _ in range(steps):
        venv.step(act)
    out[f"ours_batched_{n}_substeps2_env_steps_per_s"] = n * steps / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(steps):
        venv.rollout_all()
    out[f"ours_batched_{n}_substeps2_physics_only_env_steps_per_s"] = \
        n * steps / (time.perf_counter() - t0)
    venv.close()
    del venv
    # the physical evacuation scene (moving threats): batched physics, per-copy task hooks
    from mjrescue.envs import evacuation_v0
    from mjrescue.envs.vec import make_vec_env

    n = 64
    steps = 10 if _smoke() else (30 if quick else 100)
    for name, make in (("parallel", lambda: make_vec_env(evacuation_v0.parallel_env, n)),
                       ("batched", lambda: BatchedVecEnv(evacuation_v0.parallel_env, n))):
        venv = make()
        out[f"evacuation_{name}_{n}_env_steps_per_s"] = copy_steps_per_s(venv, steps, seed)
        venv.close()
    return {"metrics": out, "profiles": profiles}


def bench_vmas(quick: bool, seed: int = 0) -> dict:
    out: dict = {"vmas_installed": int(_installed("vmas"))}
    if not out["vmas_installed"]:
        return {"metrics": out, "profiles": {}}
    import torch
    import vmas

    cores = os.cpu_count() or 1
    for threads in sorted({1, cores}):
        torch.set_num_threads(threads)
        for n in VEC_COUNTS:
            env = vmas.make_env("navigation", num_envs=n, device="cpu",
                                continuous_actions=True, n_agents=3, seed=seed)
            env.reset()
            acts = [torch.zeros(n, 2) for _ in range(3)]
            for _ in range(3):
                env.step(acts)
            steps = (100 if quick else 400) if n < 1024 else (20 if quick else 60)
            if _smoke():
                steps = 2
            t0 = time.perf_counter()
            for _ in range(steps):
                env.step(acts)
            dt = time.perf_counter() - t0
            out[f"vmas_{n}_threads{threads}_env_steps_per_s"] = n * steps / dt
    for n in VEC_COUNTS:  # the faster thread setting, so the ratio is not flattered
        out[f"vmas_{n}_env_steps_per_s"] = max(
            v for k, v in out.items() if k.startswith(f"vmas_{n}_threads"))
    return {"metrics": out, "profiles": {}}


def bench_ppo(quick: bool, seed: int = 0) -> dict:
    import torch
    from stable_baselines3 import PPO

    from mjrescue.envs import formation_v0
    from mjrescue.envs.batched import BatchedVecEnv
    from mjrescue.envs.vec import make_vec_env

    torch.set_num_threads(1)
    n_copies = 4 if quick else 8
    n_steps = 128 if quick else 256
    rollouts = 2 if quick else 4
    out: dict = {"ppo_n_copies": n_copies, "ppo_torch_threads": 1}
    for name, make in (("parallel", lambda: make_vec_env(formation_v0.parallel_env, n_copies)),
                       ("batched", lambda: BatchedVecEnv(formation_v0.parallel_env, n_copies))):
        venv = make()
        model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=256, n_epochs=2,
                    seed=seed, device="cpu")
        total = n_steps * venv.num_envs * rollouts
        t0 = time.perf_counter()
        model.learn(total_timesteps=total)
        dt = time.perf_counter() - t0
        out[f"ppo_{name}_agent_steps_per_s"] = model.num_timesteps / dt
        venv.close()
    out["ppo_agent_steps_per_s"] = max(out["ppo_parallel_agent_steps_per_s"],
                                       out["ppo_batched_agent_steps_per_s"])
    return {"metrics": out, "profiles": {}}


def bench_train(quick: bool, seed: int = 0) -> dict:
    import tempfile as _tempfile

    from mjrescue.train import registry, trainer

    from mjrescue.train.factory import make_parallel, make_train_vec

    smoke = _smoke()
    out: dict = {}
    for preset, disc in (("formation-exp2", False), ("formation-exp7", True)):
        # compile the task kernels first (one-off, cached by numba): rates of training
        p = registry.get_preset(preset)
        kw = {"max_steps": 5, "discrete": disc}
        venv = make_train_vec(p, 2, kw)
        venv.reset()
        for _ in range(3):
            venv.step(np.array([venv.action_space.sample() for _ in range(venv.num_envs)]))
        venv.close()
        env = make_parallel(p, kw)
        env.reset(seed=0)
        env.step({a: env.action_space(a).sample() for a in env.agents})
        env.close()
    for key, preset, algo, steps in (
            # budgets long enough that the run, not its start-up, is timed: 20 PPO
            # updates (4 quick) and 8 000 gradient steps (2 000 quick)
            ("ppo", "formation-exp2", "ppo", 24_576 if quick else 122_880),
            ("ddqn", "formation-exp7", "ddqn", 6_000 if quick else 24_000)):
        p = registry.get_preset(preset)
        hp = ({"n_steps": 8} if algo == "ppo" else {"learning_starts": 48}) if smoke else {}
        budget = 192 if smoke else steps
        with _tempfile.TemporaryDirectory() as tmp:
            cfg = trainer.resolve_config(
                preset, Path(tmp) / "run", algo=algo, timesteps=budget, seed=seed,
                eval_every=max(budget // 2, 1), eval_episodes=1, checkpoint_every=budget,
                progress=False, hp_overrides=hp,
                env_overrides={"max_steps": 30} if smoke else None)
            t0 = time.perf_counter()
            trainer.train(cfg)
            dt = time.perf_counter() - t0
            done = json.loads((Path(tmp) / "run" / "metrics.json").read_text())["timesteps"]
        out[f"train_{key}_agent_steps_per_s"] = done / dt
        out[f"train_{key}_n_copies"] = cfg.n_copies
        out[f"train_{key}_batched"] = int(p.vec == "batched")
    return {"metrics": out, "profiles": {}}


_TABLE2_CELLS = (("simple", "collab"), ("simple", "independent"),
                 ("complex", "collab"), ("complex", "independent"))


def _table2_settings():
    """The evacuation report's Table 2 conditions and learner settings."""
    try:
        from mjrescue.train.reports import evacuation as ev
    except ImportError:  # older layout
        from mjrescue.train import evacuation as ev
    return ev.CONDITION_SHARING, ev.TABLE2_Q


def _table2_trials(tasks: dict, job: tuple[str, str, int, int, int]) -> float:
    """``trials`` Q-learning trials of one Table 2 cell; returns the kernel seconds.
    Called from worker threads: the compiled kernels release the GIL and numba's
    random state is per thread, seeded at the start of each trial, so every trial
    gives what it gives alone (``tests/test_tabular_kernels.py``)."""
    from mjrescue.agents.evacuation.tabular import train
    CONDITION_SHARING, TABLE2_Q = _table2_settings()
    layout, cond, first, trials, episodes = job
    spent = 0.0
    for k in range(first, first + trials):
        res = train(tasks[layout], episodes, sharing=CONDITION_SHARING[cond],
                    config=TABLE2_Q, seed=1000 * 0 + k)  # the report's trial seeds
        spent += res.wall_s
    return spent


def bench_tabular(quick: bool, seed: int = 0) -> dict:
    import concurrent.futures as cf

    from mjrescue.agents.evacuation.tabular import static_world, train
    from mjrescue.envs.evacuation.grid import EvacuationGridConfig, make_task
    CONDITION_SHARING, TABLE2_Q = _table2_settings()
    episodes, full_trials = 5000, 50
    trials = 2 if quick else full_trials
    out: dict = {}
    t0 = time.perf_counter()  # numba loads the kernels from its cache (compiles if none)
    train(make_task(EvacuationGridConfig(layout="simple")), 2, sharing="shared", seed=0)
    train(make_task(EvacuationGridConfig(layout="simple")), 2, sharing="shared", seed=0,
          kernel="reference")
    out["tabular_kernel_load_s"] = time.perf_counter() - t0
    train(make_task(EvacuationGridConfig(layout="simple")), 2, sharing="shared", seed=0,
          kernel="world")  # the tests' kernel, loaded outside the timing
    total_eps = 0
    total_s = 0.0
    for layout, cond in _TABLE2_CELLS:
        task = make_task(EvacuationGridConfig(layout=layout))
        # the default lookup-table kernel, the moving-threat kernel and the one that
        # calls step_world (the same results bit for bit)
        for kernel in ("world", "reference", "static"):
            res = train(task, episodes, sharing=CONDITION_SHARING[cond], config=TABLE2_Q,
                        seed=seed, kernel=kernel)
            tag = "" if kernel == "static" else f"_{kernel}"
            out[f"tabular_{layout}_{cond}{tag}_episodes_per_s"] = episodes / res.wall_s
            out[f"tabular_{layout}_{cond}{tag}_ms_per_episode"] = 1e3 * res.wall_s / episodes
        out[f"tabular_{layout}_{cond}_agent_moves_per_episode"] = \
            float(res.time_s.sum()) / episodes
        total_eps += episodes
        total_s += res.wall_s
    out["tabular_episodes_per_s"] = total_eps / total_s
    # a room with a moving threat (study 2's room, its learning rates): the moving-threat
    # kernel, the default there, against the step_world one
    from mjrescue.agents.evacuation.tabular import QConfig

    task = make_task(EvacuationGridConfig(layout="study2"))
    n_tr = 2 if quick else 6
    for kernel in ("world", "reference"):
        wall = moves = 0.0
        for k in range(n_tr):
            res = train(task, episodes, sharing="shared", config=QConfig(alpha=0.1, gamma=0.99),
                        seed=seed + k, kernel=kernel)
            wall += res.wall_s
            moves += float(res.time_s.sum())
        out[f"tabular_study2_{kernel}_episodes_per_s"] = n_tr * episodes / wall
        out[f"tabular_study2_{kernel}_us_per_agent_move"] = 1e6 * wall / moves
    out["tabular_study2_trials"] = n_tr
    # The whole table, timed from scratch (tasks, lookup tables, threads): each cell's
    # trials split over one thread per core, trial k seeded as in the report.
    workers = os.cpu_count() or 1
    t0 = time.perf_counter()
    tasks = {lay: make_task(EvacuationGridConfig(layout=lay)) for lay in ("simple", "complex")}
    for task in tasks.values():
        static_world(task)
    jobs = []
    for layout, cond in _TABLE2_CELLS:
        per = -(-trials // workers)
        for first in range(0, trials, per):
            jobs.append((layout, cond, first, min(per, trials - first), episodes))
    with cf.ThreadPoolExecutor(max_workers=workers) as pool:
        kernel_s = sum(pool.map(lambda job: _table2_trials(tasks, job), jobs))
    wall = time.perf_counter() - t0
    out["table2_workers"] = workers
    out["table2_trials_run"] = trials
    out["table2_run_s"] = wall
    out["table2_kernel_s"] = kernel_s
    out["table2_full_s"] = wall * full_trials / trials
    out["table2_full_estimated"] = int(trials != full_trials)
    return {"metrics": out, "profiles": {}}


def bench_city(quick: bool, seed: int = 0) -> dict:
    from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

    out: dict = {}
    # one-off process costs (numba's cached kernels, the MuJoCo builder's imports) are
    # paid on a small map first, so that each size's build is the map's own cost
    RescueSim(RescueConfig(n_buildings=20))
    sizes = (185, 740, 2960)
    sims = {}
    for n in sizes:
        t0 = time.perf_counter()
        sims[n] = RescueSim(RescueConfig(n_buildings=n))
        out[f"city_{n}_build_s"] = time.perf_counter() - t0
        sims[n].reset(np.random.default_rng(seed))
        sims[n].run(2)  # warm
    reps = 1 if quick else 3
    runs = {n: [] for n in sizes}
    fire_runs = {n: [] for n in sizes}
    burning = {n: [] for n in sizes}
    for r in range(reps):  # sizes interleaved: a load change hits all of them alike
        for n in sizes:
            sim = sims[n]
            sim.reset(np.random.default_rng(seed + 1 + r))
            t0 = time.perf_counter()
            sim.run(300)
            runs[n].append(time.perf_counter() - t0)
            burning[n].append(len(sim.burning_idx))
            sim.reset(np.random.default_rng(seed + 1 + r))
            rng = np.random.default_rng(seed)
            t0 = time.perf_counter()
            for _ in range(300):
                sim.fire.step(rng)
            fire_runs[n].append(time.perf_counter() - t0)
    for n in sizes:
        out[f"city_{n}_300_cycles_s"] = float(np.median(runs[n]))
        out[f"city_{n}_fire_300_s"] = float(np.median(fire_runs[n]))
        out[f"city_{n}_burning_at_300"] = float(np.median(burning[n]))
        out[f"city_{n}_total_s"] = out[f"city_{n}_build_s"] + out[f"city_{n}_300_cycles_s"]
    sim = sims[740]
    sim.reset(np.random.default_rng(seed + 1))
    prof = _profile(lambda: sim.step_cycle(), 300, top=15)
    out["city_300_cycles_s"] = out["city_740_300_cycles_s"]
    for big, small in ((2960, 740), (740, 185)):
        for what, key in (("", "300_cycles_s"), ("build_", "build_s"), ("total_", "total_s")):
            out[f"city_scaling_{what}{big}_over_{small}"] = \
                out[f"city_{big}_{key}"] / out[f"city_{small}_{key}"]
    out["city_reps"] = reps
    return {"metrics": out, "profiles": {"city_cycle": prof}}


def bench_render(quick: bool, seed: int = 0) -> dict:
    from mjrescue.envs import formation_v0

    n = 3 if _smoke() else (20 if quick else 60)
    out: dict = {}
    for key, overlays in (("render_fps_640x480", True), ("render_fps_640x480_no_overlays", False)):
        env = formation_v0.parallel_env(render_mode="rgb_array", render_overlays=overlays)
        env.reset(seed=seed)
        frame = env.render_frame()
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            frame = env.render_frame()
        out[key] = n / (time.perf_counter() - t0)
        out[key.replace("render_fps", "render_cpu_ms")] = 1e3 * (time.process_time() - c0) / n
        env.close()
    out.update({"render_width": int(frame.shape[1]), "render_height": int(frame.shape[0]),
                "render_backend_egl": int(os.environ.get("MUJOCO_GL") == "egl")})
    return {"metrics": out, "profiles": {}}


#: name -> function(quick) -> {"metrics": flat dict, "profiles": name -> text}
SUITE: dict[str, Callable[..., dict]] = {
    "formation": bench_formation,
    "batched": bench_batched,
    "vmas": bench_vmas,
    "ppo": bench_ppo,
    "train": bench_train,
    "tabular": bench_tabular,
    "city": bench_city,
    "render": bench_render,
}


# ------------------------------------------------------------- GPU figures
#: the JSON ``benchmarks/gpu_check.sh`` writes on a GPU machine (from the project root)
GPU_CHECK_JSON = Path("docs/results/gpu_check.json")


def gpu_check_figures(path: str | Path | None = None) -> tuple[dict, str]:
    """The GPU check's figures for ``metrics.json`` and a paragraph for ``bench.md``.

    Reads ``path`` (default :data:`GPU_CHECK_JSON` under the working directory, else
    under the project root) as ``benchmarks/gpu_check.sh`` writes it. A run on a CUDA
    device gives ``gpu_check_found`` = 1, ``ratio_vs_vmas_gpu_<n>`` (Warp backend
    env-steps/s over VMAS's on the same GPU, ``n`` copies), ``warp_gpu_<n>_...`` /
    ``vmas_gpu_<n>_env_steps_per_s`` and ``ppo_warp_gpu_agent_steps_per_s``; no file,
    or a ``--dry`` / CPU run, gives ``gpu_check_found`` = 0 and says that no GPU
    figures exist. The figures are the GPU machine's, not this run's.
    """
    if path is None:
        root = Path(__file__).resolve().parents[1]
        path = next((p for p in (GPU_CHECK_JSON, root / GPU_CHECK_JSON) if p.exists()),
                    GPU_CHECK_JSON)
    path = Path(path)
    none = ({"gpu_check_found": 0},
            f"\n**No GPU figures exist**: `{path}` is missing (or not a run on a CUDA "
            "device); `ratio_vs_vmas_gpu_<n>` needs `benchmarks/gpu_check.sh` on a GPU "
            "machine (DEVELOPERS.md).\n")
    if not path.exists():
        return none
    try:
        res = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        return none[0], f"\n**No GPU figures**: `{path}` is unreadable ({err}).\n"
    if res.get("dry_run") or not str(res.get("device", "")).startswith("cuda"):
        return none
    out: dict = {"gpu_check_found": 1}
    for n in res.get("sizes", []):
        for key, new in ((f"ratio_vs_vmas_gpu_{n}", f"ratio_vs_vmas_gpu_{n}"),
                         (f"warp_{n}_env_steps_per_s", f"warp_gpu_{n}_env_steps_per_s"),
                         (f"vmas_{n}_env_steps_per_s", f"vmas_gpu_{n}_env_steps_per_s")):
            if isinstance(res.get(key), (int, float)):
                out[new] = float(res[key])
    if isinstance(res.get("ppo_warp_agent_steps_per_s"), (int, float)):
        out["ppo_warp_gpu_agent_steps_per_s"] = float(res["ppo_warp_agent_steps_per_s"])
    ratios = ", ".join(f"{n}: {_fmt(out[f'ratio_vs_vmas_gpu_{n}'])}" for n in res["sizes"]
                       if f"ratio_vs_vmas_gpu_{n}" in out)
    text = (f"\nGPU figures (`{path}`, {res.get('device_name', '?')}, "
            f"{res.get('started_utc', '?')} UTC, `{res.get('command', '?')}`): Warp backend "
            f"/ VMAS env-steps/s by copies: {ratios}.\n")
    return out, text


# ------------------------------------------------------------------ driver
def _child(name: str, quick: bool, seed: int, out_file: str) -> None:
    t0 = time.perf_counter()
    res = SUITE[name](quick, seed)
    res["metrics"][f"wall_s_{name}"] = time.perf_counter() - t0
    res["metrics"][f"peak_rss_mb_{name}"] = \
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    atomic_write_text(out_file, json.dumps(res))


def run_section(name: str, quick: bool, seed: int = 0, timeout: float | None = None) -> dict:
    """Run one section in a fresh interpreter; returns its metrics and profiles."""
    if name not in SUITE:
        raise ValueError(f"unknown bench section {name!r}; valid: {', '.join(SUITE)}")
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    with tempfile.TemporaryDirectory() as tmp:
        out_file = os.path.join(tmp, "res.json")
        code = ("import sys; from mjrescue.train.bench import _child; "
                f"_child({name!r}, {bool(quick)!r}, {int(seed)}, {out_file!r})")
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, timeout=timeout)
        if proc.returncode != 0 or not os.path.exists(out_file):
            tail = (proc.stderr or proc.stdout)[-2000:]
            raise RuntimeError(f"bench section {name!r} failed (exit {proc.returncode}):\n{tail}")
        return json.loads(Path(out_file).read_text())


def _load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:  # pragma: no cover
        return "n/a"


def _mem_gb() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2**20, 1)
    except OSError:  # pragma: no cover
        pass
    return None


def _fmt(v: float) -> str:
    if isinstance(v, int) or float(v).is_integer() and abs(v) < 1e6:
        return str(int(v))
    return f"{v:.4g}"


def markdown(metrics: dict, quick: bool, sections: list[str], loads: dict[str, str],
             missing: list[str], cpu: str | None = None) -> str:
    lines = ([f"CPU: {cpu}", ""] if cpu else []) + ["| goal | value | target | met |",
                                                    "|---|---|---|---|"]
    for key, (op, bound) in GOALS.items():
        if key in metrics:
            v = metrics[key]
            ok = v >= bound if op == ">=" else v <= bound
            lines.append(f"| `{key}` | {_fmt(v)} | {op} {bound:g} | {'yes' if ok else 'NO'} |")
        else:
            lines.append(f"| `{key}` | not measured | {op} {bound:g} | - |")
    if quick:
        ok = metrics["wall_time_s"] <= QUICK_GOAL_S
        lines.append(f"| `wall_time_s` (--quick) | {_fmt(metrics['wall_time_s'])} | <= 600 "
                     f"| {'yes' if ok else 'NO'} |")
    lines += ["", "| metric | value |", "|---|---|"]
    lines += [f"| `{k}` | {_fmt(v)} |" for k, v in sorted(metrics.items())]
    lines += ["", "Load average (1, 5, 15 min) before each section: "
              + "; ".join(f"{s}: {loads[s]}" for s in sections if s in loads)]
    for pkg in missing:
        lines.append(f"\n**{pkg}: not installed** (`pip install mjrescue[bench]`); "
                     "its comparison was skipped.")
    return "\n".join(lines) + "\n"


def run(out: str | Path, quick: bool = False, sections: list[str] | None = None,
        seed: int = 0) -> dict:
    """Run the suite (or ``sections`` of it); write metrics.json, bench.md, profiles."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(sections or SUITE)
    for n in names:
        if n not in SUITE:
            raise ValueError(f"unknown bench section {n!r}; valid: {', '.join(SUITE)}")
    t0 = time.time()
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(t0))
    metrics: dict = {}
    loads: dict[str, str] = {}
    failed: dict[str, str] = {}
    for name in names:
        loads[name] = _load()
        print(f"bench: {name} ...", flush=True)
        try:
            res = run_section(name, quick, seed)
        except (RuntimeError, subprocess.TimeoutExpired) as err:  # keep the other sections
            print(f"bench: section {name} failed: {err}", file=sys.stderr, flush=True)
            failed[name] = str(err).strip().splitlines()[-1][:300]
            metrics[f"{name}_failed"] = 1
            continue
        metrics.update(res["metrics"])
        for pname, text in res["profiles"].items():
            atomic_write_text(out / f"profile_{pname}.txt", text)
    for n in VEC_COUNTS:
        ours, theirs = metrics.get(f"ours_batched_{n}_env_steps_per_s"), \
            metrics.get(f"vmas_{n}_env_steps_per_s")
        if ours and theirs:
            metrics[f"ratio_vs_vmas_{n}"] = ours / theirs
    gpu, gpu_text = gpu_check_figures()
    metrics.update(gpu)
    metrics["wall_time_s"] = round(time.time() - t0, 3)
    metrics["quick"] = int(bool(quick))
    metrics["cpu_count"] = os.cpu_count() or 1
    missing = [p for p in ("mpe2", "vmas") if metrics.get(f"{p}_installed") == 0]
    write_json(out / "metrics.json", metrics)
    write_json(out / "config.json", {"command": f"mjrescue bench{' --quick' if quick else ''} "
                                                f"--out {out}",
                                     "quick": quick, "sections": names, "seed": seed,
                                     "load_average": loads, "machine": machine_description(),
                                     "cpu_model": cpu_model(),
                                     "started_utc": started, "mem_total_gb": _mem_gb(),
                                     "platform": platform.platform(), **provenance()})
    md = markdown(metrics, quick, names, loads, missing, cpu=cpu_model())
    md += "".join(f"\n**section {n} failed**: `{e}`\n" for n, e in failed.items())
    md += gpu_text
    atomic_write_text(out / "bench.md", md)
    return metrics


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m mjrescue.train.bench")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default="runs/bench")
    p.add_argument("--sections", nargs="*", default=None, help=f"subset of {list(SUITE)}")
    args = p.parse_args(argv)
    m = run(args.out, quick=args.quick, sections=args.sections)
    print(f"bench: wrote {args.out}/metrics.json, bench.md ({m['wall_time_s']:.1f} s)")
    return exit_code(m)


def exit_code(metrics: dict) -> int:
    """1 when a section failed (its ``<section>_failed`` key is set), else 0."""
    failed = sorted(k[:-len("_failed")] for k, v in metrics.items()
                    if k.endswith("_failed") and v)
    if failed:
        print(f"bench: section(s) failed: {', '.join(failed)} (see bench.md)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
