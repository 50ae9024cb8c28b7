"""Sweeps: many independent trials on a local process pool or on Ray.

A *trial* is one call ``fn(params, seed) -> dict`` of a module-level function
(it must be importable by name, so worker processes can find it). A sweep is a
list of trials with unique keys; :func:`run_trials` runs them and returns one
row per trial, in the order given, each ``{"key", "seed", **params, **result}``.

Properties the reports and tests rely on:

- **Seeds**: a trial's seed comes from the master ``--seed`` and the trial's key
  (``numpy.random.SeedSequence(master, spawn_key=(crc32(key),))``), never from
  the order or the worker it ran on, so the same sweep gives the same numbers on
  any backend and with any number of workers. Inside a trial torch runs on one
  thread (floating-point sums then do not depend on the worker's thread count).
- **Cache**: with ``cache_dir``, each finished trial is written there as JSON
  (atomically; strict JSON, NaN/inf kept exactly as ``{"__float__": "nan"}``),
  in a file named by the trial function, key, seed and parameters; an interrupted
  sweep run again skips the trials it finished. A fresh result is returned as the
  cache gives it back (plain JSON values: lists, not tuples or arrays), so a
  resumed sweep returns the same rows as an uninterrupted one
  (:func:`rows_equal`, in which NaN equals NaN and None).
- **Worker loss**: if a worker process dies (killed, out of memory), the local
  backend starts a new pool and reruns the trials that were in flight, up to
  ``max_retries`` times each; Ray does the same with its task retries.
- **Backends**: ``local`` (default) is a ``ProcessPoolExecutor``; its workers
  are forked where the OS can (they start in milliseconds with everything the
  parent imported, where ``spawn`` re-imports mjrescue in every worker, seconds
  each; ``MJRESCUE_START_METHOD=spawn`` picks that); ``ray`` needs the optional extra
  ``pip install 'mjrescue[ray]'`` and connects to ``address`` (``auto`` or
  ``HOST:PORT``) or starts a local Ray instance.

Example::

    from mjrescue.train.sweep import grid, make_trials, run_trials, write_results_csv
    trials = make_trials(grid(controller=["zero", "random"], episode=range(3)), seed=0)
    rows = run_trials(episode_trial, trials, backend="local", cache_dir="runs/s/trials")
    write_results_csv(rows, "runs/s/results.csv")
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import sys
import time
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .runio import atomic_write_text, dumps_strict, from_exact_json, loads_strict, to_exact_json

BACKENDS = ("local", "ray")

RAY_MISSING = (
    "the ray backend needs Ray, an optional extra: pip install 'mjrescue[ray]' "
    "(or run with --backend local)"
)


class MissingExtra(ValueError):
    """An optional dependency (an extra of the package) is not installed."""


class TrialError(RuntimeError):
    """A trial failed, its worker died too often, or the Ray cluster is unreachable."""


#: Seconds a ``--backend ray --address HOST:PORT`` waits for the cluster before giving up.
RAY_CONNECT_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class Trial:
    """One unit of a sweep."""

    key: str
    """Unique, stable name of the trial, e.g. ``"method=shared/rep=2"``."""
    params: dict[str, Any] = field(default_factory=dict)
    """Keyword parameters handed to the trial function (JSON-serializable)."""
    seed: int = 0
    """The trial's own seed (see :func:`trial_seed`)."""


def trial_seed(master_seed: int, key: str) -> int:
    """The seed of trial ``key`` in a sweep with master seed ``master_seed``."""
    if not isinstance(master_seed, (int, np.integer)) or master_seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {master_seed!r}")
    ss = np.random.SeedSequence(int(master_seed), spawn_key=(zlib.crc32(key.encode()),))
    return int(ss.generate_state(1, np.uint32)[0] & 0x7FFFFFFF)


def grid(**axes: Iterable[Any]) -> list[dict[str, Any]]:
    """The Cartesian product of the axes, as a list of parameter dicts (in order)."""
    names = list(axes)
    values = [list(v) for v in axes.values()]
    return [dict(zip(names, combo)) for combo in itertools.product(*values)]


def trial_key(params: Mapping[str, Any]) -> str:
    return "/".join(f"{k}={params[k]}" for k in params) or "trial"


def make_trials(param_list: Sequence[Mapping[str, Any]], seed: int,
                keys: Sequence[str] | None = None) -> list[Trial]:
    """Trials for a list of parameter dicts; seeds derived from ``seed`` and each key."""
    keys = list(keys) if keys is not None else [trial_key(p) for p in param_list]
    if len(keys) != len(param_list):
        raise ValueError("keys must have one entry per parameter dict")
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})
        raise ValueError(f"trial keys must be unique; repeated: {dup[:5]}")
    return [Trial(k, dict(p), trial_seed(seed, k)) for k, p in zip(keys, param_list)]


# ----------------------------------------------------------------- execution
def _fn_name(fn: Callable) -> str:
    return f"{fn.__module__}:{fn.__qualname__}"


def cache_path(cache_dir: Path, fn: Callable, trial: Trial) -> Path:
    ident = json.dumps([_fn_name(fn), trial.key, trial.seed, trial.params], sort_keys=True,
                       default=str)
    h = hashlib.sha1(ident.encode()).hexdigest()[:16]
    safe = "".join(c if c.isalnum() or c in "-_=." else "_" for c in trial.key)[:80]
    return cache_dir / f"{safe}.{h}.json"


def load_cached(path: Path, trial: Trial | None = None, fn: Callable | None = None) -> dict | None:
    """The cached result in ``path``, or None (missing, damaged, or, with ``trial``, a
    record of another trial: its key, seed, parameters or function differ)."""
    try:
        rec = loads_strict(path.read_text(), exact=True)
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or not isinstance(rec.get("result"), dict):
        return None
    if trial is not None:
        same = (rec.get("key") == trial.key and rec.get("seed") == trial.seed
                and _same(rec.get("params"), _as_cached(trial.params))
                and (fn is None or rec.get("function") == _fn_name(fn)))
        if not same:
            return None
    return rec["result"]


def clean_cache_dir(cache_dir: Path) -> int:
    """Remove what an interrupted sweep left in ``cache_dir``: temporary files of
    writes cut short (``.*.tmp*``). Returns how many were removed."""
    n = 0
    for p in Path(cache_dir).glob(".*.tmp*"):
        try:
            p.unlink()
            n += 1
        except OSError:
            pass
    return n


def _as_cached(result: dict) -> dict:
    """``result`` as a cache hit would give it back (plain JSON values, NaN kept)."""
    try:
        return from_exact_json(json.loads(json.dumps(to_exact_json(result), allow_nan=False)))
    except (TypeError, ValueError):
        return result  # not JSON-serializable: only a cached sweep needs it to be


def _same(a, b) -> bool:
    undefined = (lambda v: v is None or (isinstance(v, (float, np.floating)) and math.isnan(v)))
    if undefined(a) or undefined(b):
        return undefined(a) and undefined(b)
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple, np.ndarray)) and isinstance(b, (list, tuple, np.ndarray)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return bool(a == b)


def rows_equal(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]]) -> bool:
    """Whether two lists of rows hold the same values (NaN equals NaN and None).

    ``==`` cannot compare a fresh row with a cached one: NaN != NaN, and a file
    written as plain strict JSON holds ``null`` where the fresh row had NaN.
    """
    return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))


def call_trial(fn: Callable, params: dict, seed: int) -> tuple[dict, float]:
    """Run one trial in this process (what every backend's worker does)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # torch reads it when imported
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    t0 = time.perf_counter()
    result = fn(dict(params), int(seed))
    if not isinstance(result, Mapping):
        raise TypeError(f"trial function {_fn_name(fn)} returned {type(result).__name__}, "
                        "expected a dict")
    return dict(result), time.perf_counter() - t0


def _progress(total: int, initial: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    # disable=None: no bar when stderr is not a terminal (logs, pipes keep one line per error)
    return tqdm(total=total, initial=initial, desc=desc, unit="trial", leave=False,
                disable=None)


def run_trials(fn: Callable[[dict, int], dict], trials: Sequence[Trial], *,
               backend: str = "local", address: str | None = None,
               workers: int | None = None, cache_dir: str | Path | None = None,
               max_retries: int = 2, progress: bool = True,
               desc: str = "trials") -> list[dict]:
    """Run ``trials`` through ``fn`` and return one row per trial, in order.

    ``workers``: processes (local) or concurrent tasks (ray); default the number
    of CPU cores. ``workers=0`` runs the trials in this process (local only).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers is not None and (not isinstance(workers, int) or workers < 0):
        raise ValueError(f"workers must be an integer >= 0, got {workers!r}")
    keys = [t.key for t in trials]
    if len(set(keys)) != len(keys):
        raise ValueError("trial keys must be unique")
    if backend == "ray" and address:
        _check_ray_address(address)  # before any output: fails within seconds
    results: dict[str, dict] = {}
    cache = Path(cache_dir) if cache_dir is not None else None
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        clean_cache_dir(cache)
        for t in trials:
            r = load_cached(cache_path(cache, fn, t), t, fn)
            if r is not None:
                results[t.key] = r
    pending = [t for t in trials if t.key not in results]
    bar = _progress(len(trials), len(results), desc, progress and len(pending) > 0)

    def done(t: Trial, result: dict, wall: float) -> None:
        results[t.key] = _as_cached(result)
        if cache is not None:
            rec = {"key": t.key, "seed": t.seed, "params": t.params, "result": result,
                   "wall_time_s": round(wall, 6), "function": _fn_name(fn)}
            atomic_write_text(cache_path(cache, fn, t),
                              dumps_strict(rec, exact=True, indent=1))  # keeps the order
        if bar is not None:
            bar.update(1)

    try:
        if pending:
            if backend == "ray":
                _run_ray(fn, pending, done, address, workers, max_retries)
            elif workers == 0:
                for t in pending:
                    done(t, *call_trial(fn, t.params, t.seed))
            else:
                _run_local(fn, pending, done, workers, max_retries)
    finally:
        if bar is not None:
            bar.close()
    return [{"key": t.key, "seed": t.seed, **t.params, **results[t.key]} for t in trials]


def _start_method() -> str:
    import multiprocessing as mp

    want = os.environ.get("MJRESCUE_START_METHOD")
    methods = mp.get_all_start_methods()
    if want:
        if want not in methods:
            raise ValueError(f"MJRESCUE_START_METHOD={want!r}; valid here: {', '.join(methods)}")
        return want
    ray = sys.modules.get("ray")
    if ray is not None and getattr(ray, "is_initialized", lambda: False)():
        return "spawn"  # Ray's threads in this process make a fork unsafe
    return "fork" if "fork" in methods else "spawn"


def _die_with_parent(parent: int) -> None:
    """Pool worker initializer: the kernel kills this worker when its parent dies
    (``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux), also after a ``kill -9`` of the
    parent, so no worker outlives the sweep."""
    import signal

    if sys.platform.startswith("linux"):
        import ctypes

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the signal was set
        os._exit(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle


def _run_local(fn, pending: list[Trial], done, workers, max_retries: int) -> None:
    import multiprocessing as mp

    n = max(1, min(workers or os.cpu_count() or 1, len(pending)))
    attempts = {t.key: 0 for t in pending}
    todo = list(pending)
    while todo:
        pool = ProcessPoolExecutor(max_workers=min(n, len(todo)),
                                   mp_context=mp.get_context(_start_method()),
                                   initializer=_die_with_parent, initargs=(os.getpid(),))
        futs = {pool.submit(call_trial, fn, t.params, t.seed): t for t in todo}
        todo = []
        broken = False
        try:
            remaining = set(futs)
            while remaining:
                finished, remaining = wait(remaining, return_when=FIRST_COMPLETED)
                for f in finished:
                    t = futs[f]
                    try:
                        result, wall = f.result()
                    except BrokenProcessPool:
                        broken = True
                        attempts[t.key] += 1
                        if attempts[t.key] > max_retries:
                            raise TrialError(
                                f"trial {t.key!r}: its worker process died "
                                f"{attempts[t.key]} times; giving up") from None
                        todo.append(t)
                        continue
                    except Exception as err:
                        raise TrialError(f"trial {t.key!r} failed: {err!r}") from err
                    done(t, result, wall)
        finally:
            pool.shutdown(wait=not broken, cancel_futures=True)
        todo.sort(key=lambda t: pending.index(t))


def _run_ray(fn, pending: list[Trial], done, address, workers, max_retries: int) -> None:
    try:
        import ray
    except ImportError as err:
        raise MissingExtra(RAY_MISSING) from err
    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False,
                              "configure_logging": False}
        if address:
            kw["address"] = address
            _check_ray_address(address)
        else:
            kw.update(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False)
        try:
            ray.init(**kw)
        except Exception as err:  # noqa: BLE001 - Ray's many connection errors: one line
            raise TrialError(f"--address {address or 'local'}: Ray did not start or connect "
                             f"({type(err).__name__}: {' '.join(str(err).split())[:200]}); "
                             "check the address, or use --backend local") from err
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=max_retries)(call_trial)
        limit = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        queue = list(pending)
        inflight: dict[Any, Trial] = {}
        while queue or inflight:
            while queue and len(inflight) < limit:
                t = queue.pop(0)
                inflight[remote.remote(fn, t.params, t.seed)] = t
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                t = inflight.pop(ref)
                try:
                    result, wall = ray.get(ref)
                except Exception as err:
                    raise TrialError(f"trial {t.key!r} failed on ray: {err}") from err
                done(t, result, wall)
    finally:
        if started:
            ray.shutdown()


def _check_ray_address(address: str, timeout: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Fail within ``timeout`` seconds when nothing listens at ``HOST:PORT`` (Ray itself
    retries for minutes); ``auto`` and ``ray://`` addresses are left to Ray."""
    import socket

    if address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--address {address!r}: expected HOST:PORT or auto")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as err:
        raise TrialError(f"--address {address}: no Ray cluster answers there "
                         f"({err.strerror or err}, waited at most {timeout:.0f} s); start "
                         "one (ray start --head) or use --backend local") from None


# ------------------------------------------------------------------- output
def _plain(x):
    from .runio import _jsonable

    return _jsonable(x)


def write_results_csv(rows: Sequence[Mapping[str, Any]], path: str | Path,
                      columns: Sequence[str] | None = None) -> Path:
    """Write rows as CSV (columns: ``columns`` or the union in first-seen order)."""
    if columns is None:
        columns = []
        for r in rows:
            for k in r:
                if k not in columns:
                    columns.append(k)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore",
                       lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k, "")) for k in columns})
    return atomic_write_text(path, buf.getvalue())


def _fmt(v):
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, np.integer):
        return int(v)
    return v


# ------------------------------------------------------- a ready-made trial
def episode_trial(params: dict, seed: int) -> dict:
    """One greedy episode of a preset with a scripted controller.

    ``params``: ``preset`` (default ``formation-smoke``), ``controller``
    (default ``zero``), ``max_steps`` (optional), ``generic`` (use the generic
    evaluator even when the task has its own). Returns the episode's metrics
    (see :mod:`mjrescue.train.evaluation`).
    """
    from .evaluation import evaluate_policy
    from .factory import ControllerPolicy

    over = {"max_steps": params["max_steps"]} if "max_steps" in params else None
    res = evaluate_policy(params.get("preset", "formation-smoke"),
                          ControllerPolicy(params.get("controller", "zero")), episodes=1,
                          seed=seed, env_overrides=over, generic=bool(params.get("generic")))
    return {k: v for k, v in res.items() if isinstance(v, (int, float)) and k != "wall_time_s"}
