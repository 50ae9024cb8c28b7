"""The bench's ``batched``, ``vmas`` and ``ppo`` sections (their keys:
:mod:`mjrescue.train.bench.suite`): many env copies per step, the physics floor MuJoCo
itself allows, VMAS on the CPU, and SB3's PPO throughput on our VecEnvs (the ``train``
section, ``mjrescue train`` against the usual chain: :mod:`.peers`)."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from .timing import copy_steps_per_s, cpu_s, installed, profile_top, smoke


VEC_COUNTS = (1, 64, 1024)


_TIMER_STAGES = ("STEP", "FORWARD", "POSITION", "POS_KINEMATICS", "POS_INERTIA",
                 "POS_COLLISION", "COL_BROAD", "COL_NARROW", "POS_MAKE", "POS_PROJECT",
                 "VELOCITY", "ACTUATION", "CONSTRAINT", "ADVANCE")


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
    c0, t0 = cpu_s(), time.perf_counter()
    for _ in range(steps):
        venv.rollout_all()
    wall, cpu = time.perf_counter() - t0, cpu_s() - c0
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
    c1, t1 = cpu_s(), time.perf_counter()
    for _ in range(max(1, steps // 2)):
        rollout.rollout(m, one, venv._state0, venv._ctrl, nstep=fs,
                        control_spec=mujoco.mjtState.mjSTATE_USER,
                        initial_warmstart=venv._warm, state=venv._traj)
    w1, cpu1 = time.perf_counter() - t1, cpu_s() - c1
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


def physics_floor(env, n: int, steps: int) -> dict:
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
        c0, t0 = cpu_s(), time.perf_counter()
        for _ in range(steps):
            rollout.rollout(model, datas, state0, ctrl, **run)
        cpu, wall = cpu_s() - c0, time.perf_counter() - t0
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


def _lean(cls, make, n: int):
    """The batched VecEnv as the trainer steps it (``step_infos=False``); a
    ``BatchedVecEnv`` without that option (older code) as it is."""
    try:
        return cls(make, n, step_infos=False)
    except TypeError:
        return cls(make, n)


def bench_batched(quick: bool, seed: int = 0) -> dict:
    from mjrescue.envs import formation_v0
    from mjrescue.envs.batched import BatchedVecEnv

    out: dict = {}
    profiles = {}
    for n in VEC_COUNTS:
        t0 = time.perf_counter()
        venv = _lean(BatchedVecEnv, formation_v0.parallel_env, n)
        out[f"batched_{n}_build_s"] = time.perf_counter() - t0
        infos = BatchedVecEnv(formation_v0.parallel_env, n)  # every robot's step infos
        act = np.zeros((venv.num_envs, 2), np.float32)
        for v in (venv, infos):
            v.seed(seed)
            v.reset()
            v.step(act)
        work = 3000 if quick else 20000  # copy-steps per measurement
        steps = min(300 if quick else 1500, max(3, work // n))
        rounds = 3  # blocks of the two taking turns, medians (the same load for both)
        block = max(1, steps // rounds)
        times: dict = {"": [], "_infos": []}
        for _ in range(rounds):
            for tail, v in (("", venv), ("_infos", infos)):
                t0 = time.perf_counter()
                for _ in range(block):
                    v.step(act)
                times[tail].append((time.perf_counter() - t0) / block)
        for tail, ts in times.items():
            out[f"ours_batched_{n}{tail}_env_steps_per_s"] = n / float(np.median(ts))
        infos.close()
        t0 = time.perf_counter()  # the physics alone: one mujoco.rollout call per step
        for _ in range(steps):
            venv.rollout_all()
        out[f"ours_batched_{n}_physics_only_env_steps_per_s"] = \
            n * steps / (time.perf_counter() - t0)
        if n == 64:
            profiles["batched_64_step"] = profile_top(lambda: venv.step(act), 20)
        if n == max(VEC_COUNTS):
            prof, keys = _physics_profile(venv, act, steps)
            out.update(keys)
            profiles[f"batched_{n}_physics"] = prof
            out.update(physics_floor(venv.envs[0], n, max(2, steps // 2)))
        venv.close()
        del venv
    # An extra, NOT the goal's measure (other dynamics): VMAS integrates 2 substeps per
    # env step; the same formation task with 2 MuJoCo steps of 0.05 s (env dt 0.1 s as
    # by default), at the largest count.
    n = max(VEC_COUNTS)
    venv = _lean(BatchedVecEnv, _formation_substeps(2, 0.05), n)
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
    steps = 10 if smoke() else (30 if quick else 100)
    for name, make in (("parallel", lambda: make_vec_env(evacuation_v0.parallel_env, n)),
                       ("batched", lambda: BatchedVecEnv(evacuation_v0.parallel_env, n))):
        venv = make()
        out[f"evacuation_{name}_{n}_env_steps_per_s"] = copy_steps_per_s(venv, steps, seed)
        venv.close()
    return {"metrics": out, "profiles": profiles}


def bench_vmas(quick: bool, seed: int = 0) -> dict:
    out: dict = {"vmas_installed": int(installed("vmas"))}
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
            if smoke():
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
