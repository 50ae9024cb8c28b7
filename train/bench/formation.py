"""The bench's ``formation`` section (its keys: :mod:`mjrescue.train.bench.suite`): one
formation env step as raw MuJoCo and sensing, through PettingZoo and Gymnasium, and
mpe2's ``simple_spread`` beside them, timed in interleaved blocks."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .timing import (copy_steps_per_s, installed, interleaved_us, median_us, mpe2_simple_spread,
                     profile_top, smoke)


# ------------------------------------------------------------------ sections
def bench_formation(quick: bool, seed: int = 0) -> dict:
    import gymnasium as gym
    import mujoco

    import mjrescue.envs  # noqa: F401  (registers the ids)
    from mjrescue.envs import formation_v0

    steps, repeats = (300, 3) if quick else (1000, 5)
    block, rounds = (100, 9) if quick else (200, 25)  # the goals' figures, interleaved
    if smoke():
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
    out["mpe2_installed"] = int(installed("mpe2"))
    if out["mpe2_installed"]:
        fns["mpe2_step"] = mpe_step = _mpe2_step(rng, seed)
    times = interleaved_us(fns, block, rounds)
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
    profiles = {"formation_parallel_step": profile_top(par_step, steps),
                "formation_gym_step": profile_top(gym_step, steps)}
    if out["mpe2_installed"]:
        out.update(_mpe2_ratios(out, repeats, seed))
        profiles["mpe2_step"] = profile_top(mpe_step, steps, top=10)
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
    out["raw_mj_step_us"] = median_us(lambda: mujoco.mj_step(model, data), steps * 10, repeats)
    out["raw_mj_kinematics_us"] = median_us(lambda: mujoco.mj_kinematics(model, data),
                                             steps * 10, repeats)
    out["ray_sensing_us"] = median_us(lambda: raw_env.sensor.sense(data, active), steps,
                                       repeats)
    s = raw_env.sensor
    ref = RaySensor(model, s.agent_body, s.directions, s.radius, s.sensor_range,
                    backend="mujoco", mode=s.mode, agent_geom=s.agent_geom)  # MuJoCo's calls
    out["ray_sensing_mj_multiray_us"] = median_us(lambda: ref.sense(data, active), steps,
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
    while len(resets) < (2 if smoke() else 15):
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
    venv = BatchedVecEnv(formation_v0.parallel_env, 4 if smoke() else 64)
    rate = copy_steps_per_s(venv, 2 if smoke() else 10 * repeats, seed)
    r["formation_batched64_env_step_us"] = 1e6 / rate
    r["ratio_vs_mpe2_batched64"] = out["mpe2_step_us"] / r["formation_batched64_env_step_us"]
    venv.close()
    return r
