"""Scaling tables printed as Markdown (numbers for ``docs/``, never for asserts):
env-steps/s of ``ParallelVecEnv`` and ``BatchedVecEnv`` over the number of copies
(:func:`batched_main`, ``benchmarks/scaling_batched.py``), and the rescue city's map
build and 300-cycle wall time over city sizes (:func:`city_main`,
``benchmarks/scaling_city.py``)."""

from __future__ import annotations

import argparse
import time

import numpy as np

from .timing import copy_steps_per_s as rate


def batched_main(argv: list[str] | None = None) -> None:
    """Env-steps/s of ParallelVecEnv vs BatchedVecEnv over the number of copies."""
    from mjrescue.envs import formation_v0
    from mjrescue.envs.batched import BatchedVecEnv
    from mjrescue.envs.vec import make_vec_env

    p = argparse.ArgumentParser(description=batched_main.__doc__)
    p.add_argument("--copies", type=int, nargs="*", default=[1, 16, 64, 256, 1024])
    p.add_argument("--work", type=int, default=2000, help="copy-steps per measurement")
    args = p.parse_args(argv)
    print("| copies | ParallelVecEnv | BatchedVecEnv (per-copy hooks) | BatchedVecEnv (vectorized) |")
    print("|---|---|---|---|")
    for n in args.copies:
        steps = max(3, args.work // n)
        plain = rate(make_vec_env(formation_v0.parallel_env, n), steps) if n <= 256 else float("nan")
        hooks = rate(BatchedVecEnv(formation_v0.parallel_env, n, vectorized=False), steps)
        vec = rate(BatchedVecEnv(formation_v0.parallel_env, n), steps)
        print(f"| {n} | {plain:.0f} | {hooks:.0f} | {vec:.0f} |", flush=True)


def city_main(argv: list[str] | None = None) -> None:
    """Rescue-city map build and 300-cycle wall time over city sizes."""
    from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

    p = argparse.ArgumentParser(description=city_main.__doc__)
    p.add_argument("--sizes", type=int, nargs="*", default=[185, 740, 2960])
    args = p.parse_args(argv)
    print("| buildings | map build s | 300 cycles s | fire model alone s | burning at 300 |")
    print("|---|---|---|---|---|")
    for n in args.sizes:
        t0 = time.perf_counter()
        sim = RescueSim(RescueConfig(n_buildings=n))
        build = time.perf_counter() - t0
        sim.reset(np.random.default_rng(0))
        sim.run(2)
        sim.reset(np.random.default_rng(1))
        t0 = time.perf_counter()
        sim.run(300)
        cycles = time.perf_counter() - t0
        burning = len(sim.burning_idx)
        sim.reset(np.random.default_rng(1))
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        for _ in range(300):
            sim.fire.step(rng)
        fire = time.perf_counter() - t0
        print(f"| {n} | {build:.2f} | {cycles:.3f} | {fire:.3f} | {burning} |", flush=True)
