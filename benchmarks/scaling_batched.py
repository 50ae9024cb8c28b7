"""Env-steps/s of ParallelVecEnv vs BatchedVecEnv over the number of copies."""

import argparse
import time

import numpy as np

from mjrescue.envs import formation_v0
from mjrescue.envs.batched import BatchedVecEnv
from mjrescue.envs.vec import make_vec_env


def rate(venv, steps: int) -> float:
    venv.seed(0)
    venv.reset()
    act = np.zeros((venv.num_envs, 2), np.float32)
    venv.step(act)
    t0 = time.perf_counter()
    for _ in range(steps):
        venv.step(act)
    return venv.n_copies * steps / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--copies", type=int, nargs="*", default=[1, 16, 64, 256, 1024])
    p.add_argument("--work", type=int, default=2000, help="copy-steps per measurement")
    args = p.parse_args()
    print("| copies | ParallelVecEnv | BatchedVecEnv (per-copy hooks) | BatchedVecEnv (vectorized) |")
    print("|---|---|---|---|")
    for n in args.copies:
        steps = max(3, args.work // n)
        plain = rate(make_vec_env(formation_v0.parallel_env, n), steps) if n <= 256 else float("nan")
        hooks = rate(BatchedVecEnv(formation_v0.parallel_env, n, vectorized=False), steps)
        vec = rate(BatchedVecEnv(formation_v0.parallel_env, n), steps)
        print(f"| {n} | {plain:.0f} | {hooks:.0f} | {vec:.0f} |", flush=True)


if __name__ == "__main__":
    main()
