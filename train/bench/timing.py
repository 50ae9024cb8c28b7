"""The bench's measuring tools, shared by its sections (:mod:`mjrescue.train.bench.suite`)
and scripts: medians of repeated blocks, blocks interleaved between the functions
compared (so that their ratios see the same load of a shared machine), cProfile
tops, the env-steps/s of a VecEnv, and the comparison packages' lookups.
"""

from __future__ import annotations

import os
import resource
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np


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


def median_us(fn: Callable[[], None], steps: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        times.append((time.perf_counter() - t0) / steps)
    return 1e6 * float(np.median(times))


def interleaved_us(fns: dict[str, Callable[[], None]], block: int,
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


def profile_top(fn: Callable[[], None], calls: int, top: int = 18) -> str:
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


def smoke() -> bool:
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


def installed(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


def cpu_s() -> float:
    """CPU seconds of this process, all threads (not inflated by waiting for a core)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
