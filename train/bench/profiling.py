"""cProfile of the formation env step and of a batched step (top functions by own time):
``benchmarks/profile_formation.py [--steps N] [--copies N]``."""

from __future__ import annotations

import argparse

import numpy as np

from mjrescue.envs import formation_v0
from mjrescue.envs.batched import BatchedVecEnv

from .timing import profile_top


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--copies", type=int, default=64)
    args = p.parse_args(argv)

    env = formation_v0.parallel_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def step():
        if not env.agents:
            env.reset()
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})

    print(f"== formation_v0.parallel_env().step x {args.steps}")
    print(profile_top(step, args.steps))
    venv = BatchedVecEnv(formation_v0.parallel_env, args.copies)
    venv.reset()
    act = np.zeros((venv.num_envs, 2), np.float32)
    venv.step(act)
    n = max(3, args.steps // args.copies)
    print(f"== BatchedVecEnv({args.copies} copies).step x {n}")
    print(profile_top(lambda: venv.step(act), n))


if __name__ == "__main__":
    main()
