"""Presets, reports and task evaluators as data: one registry each, looked up by name.

Modules register into these dicts at import. Two packages hold them, and every module
in a package is found by :func:`pkgutil.iter_modules` (a new file registers by being
there, no list to keep):

- :mod:`mjrescue.train.presets` (one module per study, and the platform's smoke
  presets): presets and task evaluators, loaded by :func:`load_presets`; what
  ``mjrescue train``, ``evaluate``, ``video`` and ``sweep`` need, and all that
  :func:`get_preset` and :func:`get_evaluator` load;
- :mod:`mjrescue.train.reports`: the reproduction reports, loaded by
  :func:`load_reports`, which only ``mjrescue reproduce`` and ``mjrescue list`` call
  (a report imports its study's presets, never the other way round).

Unknown names raise a ``ValueError`` that lists the valid ones.

A *task evaluator* computes a study's own metrics from whole greedy episodes
(``fn(env_kwargs, policy, episodes, seed) -> dict``); the study's presets module
registers it for its task (a PettingZoo module name such as ``formation_v1``), and
:mod:`mjrescue.train.evaluation` finds it here, so the evaluation layer never
imports a report.
"""

from __future__ import annotations

import difflib
import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


#: Training VecEnvs a preset may name (:attr:`Preset.vec`).
VEC_KINDS = ("parallel", "batched")
#: PettingZoo tasks that :class:`~mjrescue.envs.batched.BatchedVecEnv` steps.
BATCHED_TASKS = frozenset({"formation_v0", "formation_v1", "evacuation_v0"})


@dataclass(frozen=True)
class Preset:
    """A named training/evaluation set-up (e.g. one experiment of a seed's table)."""

    name: str
    description: str
    env_id: str
    """A Gymnasium id or ``pz:<module>`` for a PettingZoo parallel env."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    algo: str = "ppo"
    """Default learner: a key of the trainer's algorithm table."""
    algo_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Hyper-parameters per algorithm name (the study's values)."""
    algo_env_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Env settings per algorithm name, over ``env_kwargs`` (e.g. the formation
    study's DQN family acts in its ``Discrete(5)`` residual: ``discrete=True``)."""
    timesteps: int = 100_000
    """Default training budget (agent-steps)."""
    n_copies: int = 1
    """Env copies in the parameter-sharing VecEnv."""
    algo_n_copies: dict[str, int] = field(default_factory=dict)
    """Env copies per algorithm name, over ``n_copies`` (e.g. the formation study's PPO
    collects its 2048-step segments from one env)."""
    vec: str = "parallel"
    """The training VecEnv of a PettingZoo preset (:data:`VEC_KINDS`): ``"parallel"``
    steps the copies one after the other (:class:`~mjrescue.envs.vec.ParallelVecEnv`),
    ``"batched"`` steps them all in one MuJoCo rollout call
    (:class:`~mjrescue.envs.batched.BatchedVecEnv`; formation and evacuation only)."""
    tags: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.vec not in VEC_KINDS:
            raise ValueError(f"preset {self.name!r}: vec must be one of "
                             f"{', '.join(VEC_KINDS)}, got {self.vec!r}")


@dataclass(frozen=True)
class Report:
    """A reproduction report: ``run(out_dir, quick=..., backend=..., seed=...) -> metrics``.

    ``run`` writes ``report.md``, ``results.csv`` and figures under ``out_dir`` and
    returns the flat metrics dict that the CLI writes to ``metrics.json``.
    """

    name: str
    description: str
    run: Callable[..., dict[str, float]]


@dataclass(frozen=True)
class Evaluator:
    """A task's own evaluator: ``fn(env_kwargs, policy, episodes, seed) -> dict``."""

    task: str
    fn: Callable[..., dict]
    takes_names: bool = False
    """``fn`` also takes a controller's name (and knows its baseline by name)."""


PRESETS: dict[str, Preset] = {}
REPORTS: dict[str, Report] = {}
EVALUATORS: dict[str, Evaluator] = {}

#: The package of presets and task evaluators (:func:`load_presets`).
PRESETS_PACKAGE = "mjrescue.train.presets"
#: The package of reports (:func:`load_reports`).
REPORTS_PACKAGE = "mjrescue.train.reports"


def register_preset(preset: Preset) -> Preset:
    if preset.name in PRESETS:
        raise ValueError(f"preset {preset.name!r} registered twice")
    PRESETS[preset.name] = preset
    return preset


def register_report(name: str, description: str):
    """Decorator: ``@register_report("evacuation-table-2", "...")`` on the run function."""

    def deco(fn):
        if name in REPORTS:
            raise ValueError(f"report {name!r} registered twice")
        REPORTS[name] = Report(name=name, description=description, run=fn)
        return fn

    return deco


def register_evaluator(task: str, takes_names: bool = False):
    """Decorator: ``@register_evaluator("formation_v1", takes_names=True)`` on the function."""

    def deco(fn):
        if task in EVALUATORS:
            raise ValueError(f"evaluator for task {task!r} registered twice")
        EVALUATORS[task] = Evaluator(task=task, fn=fn, takes_names=takes_names)
        return fn

    return deco


def get_evaluator(task: str) -> Evaluator | None:
    """The evaluator registered for ``task`` (None: the generic evaluator applies)."""
    load_presets()
    return EVALUATORS.get(task)


def package_modules(package: str) -> list[str]:
    """``package`` and every module of it and of its subpackages, found by
    :func:`pkgutil.iter_modules` in the package's folder(s), in name order."""
    pkg = importlib.import_module(package)
    out = [package]
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        name = f"{package}.{info.name}"
        out += package_modules(name) if info.ispkg else [name]
    return out


def _import_all(package: str) -> list[str]:
    mods = package_modules(package)
    for mod in mods:
        importlib.import_module(mod)
    return mods


def load_presets() -> list[str]:
    """Import every module of :data:`PRESETS_PACKAGE` (their presets and evaluators
    register); returns the modules' names. Imports no report."""
    return _import_all(PRESETS_PACKAGE)


def load_reports() -> list[str]:
    """Import every module of :data:`REPORTS_PACKAGE` (their reports register), after the
    presets; returns the report package's modules."""
    load_presets()
    return _import_all(REPORTS_PACKAGE)


def load_all() -> None:
    """Presets, evaluators and reports: everything that registers (:func:`load_reports`,
    which loads the presets first)."""
    load_reports()


def _lookup(table: dict, kind: str, name: str, load=None):
    (load or load_presets)()
    if name not in table:
        valid = ", ".join(sorted(table)) or "(none registered)"
        close = difflib.get_close_matches(name, table, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown {kind} {name!r}{hint}; valid {kind}s: {valid}")
    return table[name]


def get_preset(name: str) -> Preset:
    return _lookup(PRESETS, "preset", name)


def run_preset(name: str, env_id: str | None = None) -> Preset:
    """Preset ``name`` as a run trained on it used it: on ``env_id`` (the env its
    ``config.json`` records) where that is not the preset's own, e.g. a run of
    ``pz:formation_v0`` made before the preset moved to ``pz:formation_v1``; the rest
    is the preset's."""
    import dataclasses

    preset = get_preset(name)
    if env_id is None or env_id == preset.env_id:
        return preset
    return dataclasses.replace(preset, env_id=env_id)


def get_report(name: str) -> Report:
    return _lookup(REPORTS, "report", name, load=load_reports)


def out_dir(path: str | Path) -> Path:
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p
