"""Presets, reports and task evaluators as data: one registry each, looked up by name.

Modules register into these dicts at import; :func:`load_all` imports every
module that registers (the list below), so the CLI and the tests see them all.
Unknown names raise a ``ValueError`` that lists the valid ones.

A *task evaluator* computes a study's own metrics from whole greedy episodes
(``fn(env_kwargs, policy, episodes, seed) -> dict``); the study's report module
registers it for its task (a PettingZoo module name such as ``formation_v0``), and
:mod:`mjrescue.train.evaluation` finds it here, so the evaluation layer never
imports a report.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


#: Training VecEnvs a preset may name (:attr:`Preset.vec`).
VEC_KINDS = ("parallel", "batched")
#: PettingZoo tasks that :class:`~mjrescue.envs.batched.BatchedVecEnv` steps.
BATCHED_TASKS = frozenset({"formation_v0", "evacuation_v0"})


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

# Modules that register presets or reports. Add yours here.
_MODULES: list[str] = ["mjrescue.train.smoke", "mjrescue.train.reports.formation",
                      "mjrescue.train.reports.rescue", "mjrescue.train.reports.evacuation"]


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
    """Decorator: ``@register_evaluator("formation_v0", takes_names=True)`` on the function."""

    def deco(fn):
        if task in EVALUATORS:
            raise ValueError(f"evaluator for task {task!r} registered twice")
        EVALUATORS[task] = Evaluator(task=task, fn=fn, takes_names=takes_names)
        return fn

    return deco


def get_evaluator(task: str) -> Evaluator | None:
    """The evaluator registered for ``task`` (None: the generic evaluator applies)."""
    load_all()
    return EVALUATORS.get(task)


def load_all() -> None:
    for mod in _MODULES:
        importlib.import_module(mod)


def _lookup(table: dict, kind: str, name: str):
    load_all()
    if name not in table:
        valid = ", ".join(sorted(table)) or "(none registered)"
        close = difflib.get_close_matches(name, table, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown {kind} {name!r}{hint}; valid {kind}s: {valid}")
    return table[name]


def get_preset(name: str) -> Preset:
    return _lookup(PRESETS, "preset", name)


def get_report(name: str) -> Report:
    return _lookup(REPORTS, "report", name)


def out_dir(path: str | Path) -> Path:
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p
