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

``mjrescue list`` must answer at once, so what it shows is found without importing the
heavy modules: preset modules stay cheap to import (a learner's settings that hold
torch classes are built on first read, :class:`LazyKwargs`), and the reports are read
off their modules' source (:func:`declared_reports`: the literal name and description
of each ``@study_report`` decorator), which ``tests/platform/test_cli_list.py`` holds
to what importing them registers.

A *task evaluator* computes a study's own metrics from whole greedy episodes
(``fn(env_kwargs, policy, episodes, seed) -> dict``); the study's presets module
registers it for its task (a PettingZoo module name such as ``formation_v1``), and
:mod:`mjrescue.train.evaluation` finds it here, so the evaluation layer never
imports a report.
"""

from __future__ import annotations

import ast
import difflib
import importlib
import importlib.util
import pkgutil
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


#: Training VecEnvs a preset may name (:attr:`Preset.vec`).
VEC_KINDS = ("parallel", "batched")
#: PettingZoo tasks that :class:`~mjrescue.envs.batched.BatchedVecEnv` steps.
BATCHED_TASKS = frozenset({"formation_v0", "formation_v1", "evacuation_v0"})


class LazyKwargs(Mapping):
    """A preset's learner settings, ``algo -> kwargs``, each built on first read.

    ``LazyKwargs({"ppo": ppo_kwargs})`` holds the function and calls it once, when
    ``["ppo"]`` (or ``.get``) first asks: settings that name torch classes (an
    ``activation_fn``) then cost nothing until a run needs them, and listing the
    presets imports no torch. The keys are known at once."""

    def __init__(self, makers: Mapping[str, Callable[[], dict]]):
        self._makers = dict(makers)
        self._made: dict[str, dict] = {}

    def __getitem__(self, algo: str) -> dict:
        if algo not in self._made:
            self._made[algo] = dict(self._makers[algo]())
        return self._made[algo]

    def __iter__(self) -> Iterator[str]:
        return iter(self._makers)

    def __len__(self) -> int:
        return len(self._makers)

    def __repr__(self) -> str:
        return f"LazyKwargs({', '.join(self._makers)})"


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
    algo_kwargs: Mapping[str, dict[str, Any]] = field(default_factory=dict)
    """Hyper-parameters per algorithm name (the study's values): a dict, or a
    :class:`LazyKwargs` whose settings are built on first read."""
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


def _decorator_args(path: Path, decorator: str) -> list[tuple[list, dict] | None]:
    """The literal arguments of every ``@decorator(...)`` in the source file ``path``:
    ``(positional, keyword)`` per use, or None for a use whose arguments are not all
    literals (an f-string, a name)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[tuple[list, dict] | None] = []
    for node in ast.walk(tree):
        for dec in getattr(node, "decorator_list", ()):
            if isinstance(dec, ast.Call) and isinstance(dec.func, ast.Name) \
                    and dec.func.id == decorator:
                try:
                    out.append(([ast.literal_eval(a) for a in dec.args],
                                {k.arg: ast.literal_eval(k.value) for k in dec.keywords
                                 if k.arg}))
                except ValueError:
                    out.append(None)
    return out


def declared(package: str, decorator: str) -> tuple[list[tuple[list, dict]], list[str]]:
    """:func:`_decorator_args` over every module of ``package``, read from the source
    files without importing them: the literal uses, and the modules (dotted names) with
    a use that is not literal, which only importing them tells."""
    spec = importlib.util.find_spec(package)
    uses, opaque = [], []
    for folder in spec.submodule_search_locations or ():
        for path in sorted(Path(folder).rglob("*.py")):
            found = _decorator_args(path, decorator)
            uses += [u for u in found if u is not None]
            if None in found:
                rel = path.relative_to(folder).with_suffix("")
                opaque.append(".".join((package, *rel.parts)))
    return uses, opaque


def declared_reports() -> dict[str, str]:
    """Report name -> description, read off the ``@study_report("name", "description")``
    decorators of :data:`REPORTS_PACKAGE`'s modules; a module whose decorator is not
    literal is imported (after the presets) and its reports read from :data:`REPORTS`."""
    uses, opaque = declared(REPORTS_PACKAGE, "study_report")
    out = {args[0]: args[1] for args, _ in uses if len(args) >= 2}
    if opaque:
        load_presets()
        for mod in opaque:
            importlib.import_module(mod)
        out.update({n: r.description for n, r in REPORTS.items() if n not in out})
    return out


#: The package whose modules register the scripted controllers
#: (:func:`mjrescue.agents.controllers.register_controller`).
CONTROLLERS_PACKAGE = "mjrescue.agents"


def declared_controllers() -> dict[str, tuple[str, ...] | None]:
    """Controller name -> the tasks it drives (None: every task), read off the
    ``@register_controller("name", tasks=(...))`` decorators of
    :data:`CONTROLLERS_PACKAGE` without importing it; a decorator that is not literal
    imports the registry instead (:func:`mjrescue.agents.controllers.load_all`)."""
    uses, opaque = declared(CONTROLLERS_PACKAGE, "register_controller")
    if opaque:
        from mjrescue.agents.controllers import CONTROLLER_TASKS, load_all

        load_all()
        return dict(CONTROLLER_TASKS)
    return {args[0]: (tuple(kw["tasks"]) if kw.get("tasks") is not None else None)
            for args, kw in uses if args}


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
