"""Env-steps/s of ParallelVecEnv vs BatchedVecEnv over the number of copies."""

import argparse

from mjrescue.envs import formation_v0
from mjrescue.envs.batched import BatchedVecEnv
from mjrescue.envs.vec import make_vec_env
from mjrescue.train.bench import copy_steps_per_s as rate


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
