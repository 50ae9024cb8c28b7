"""Rescue-city map build and 300-cycle wall time over city sizes."""

import argparse
import time

import numpy as np

from mjrescue.envs.rescue.sim import RescueConfig, RescueSim


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--sizes", type=int, nargs="*", default=[185, 740, 2960])
    args = p.parse_args()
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


if __name__ == "__main__":
    main()
