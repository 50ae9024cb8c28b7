"""An interrupted ``mjrescue reproduce`` resumes without redoing finished trials.

For every report whose trials go through the trial cache of
:mod:`mjrescue.train.sweep` (``DIR/.trials``, kept until the report is written):
run it once with the cache kept (the reference), delete some cached trials,
rerun with the trial function raising after one trial (an interruption), rerun
again, and check that each rerun ran only missing trials, that no trial ran
twice, and that the CSV files equal the reference (timing columns aside).
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from mjrescue.train import sweep
from mjrescue.train.runio import loads_strict, to_exact_json


class Killed(Exception):
    """Stands for a kill in the middle of a report."""


def _keep_cache(monkeypatch):
    """Reports delete DIR/.trials once written: keep it, so trials can be removed by hand."""
    real = shutil.rmtree

    def rmtree(path, *a, **k):
        if Path(path).name == ".trials":
            return None
        return real(path, *a, **k)

    monkeypatch.setattr(shutil, "rmtree", rmtree)


def _instrument(monkeypatch, module, name: str, log: Path, fail_after: list):
    """Wrap ``module.name`` (a trial function): log each call as a file, raise Killed after
    ``fail_after[0]`` calls (None: never). Keeps the name, so cache files stay the same."""
    real = getattr(module, name)
    log.mkdir(parents=True, exist_ok=True)

    def wrapped(params, seed):
        n = len(list(log.iterdir()))
        if fail_after[0] is not None and n >= fail_after[0]:
            raise Killed(f"killed after {n} trials")
        (log / f"{n:05d}").write_text(_ident(params, seed))
        return real(params, seed)

    wrapped.__module__, wrapped.__qualname__ = real.__module__, real.__qualname__
    monkeypatch.setattr(module, name, wrapped)


def _ident(params, seed) -> str:
    return json.dumps(to_exact_json([params, int(seed)]), sort_keys=True)


def _calls(log: Path) -> list[str]:
    out = [p.read_text() for p in sorted(log.iterdir())]
    for p in log.iterdir():
        p.unlink()
    return out


def _csv(path: Path, drop=()) -> list[dict]:
    with open(path) as fh:
        return [{k: v for k, v in r.items() if not any(d in k for d in drop)}
                for r in csv.DictReader(fh)]


def _check_resume(tmp_path, monkeypatch, run, module, fns: list, csvs: list[str],
                  delete: int = 3, drop=(), keep=lambda f: True):
    """The protocol of the module docstring; ``fns``: trial functions of the report, each
    a name in ``module`` or a ``(module, name)`` pair."""
    _keep_cache(monkeypatch)
    out = tmp_path / "run"
    where = dict((fn[1], fn[0]) if isinstance(fn, tuple) else (fn, module) for fn in fns)
    fns = list(where)
    logs = {fn: tmp_path / f"log-{fn}" for fn in fns}
    fail = [None]
    for fn in fns:
        _instrument(monkeypatch, where[fn], fn, logs[fn], fail)
    run(out)
    ref = {c: _csv(out / c, drop) for c in csvs}
    first = {fn: _calls(logs[fn]) for fn in fns}
    cache = out / ".trials"
    files = sorted(cache.glob("*.json"))
    n_trials = sum(len(v) for v in first.values())
    assert len(files) == n_trials > delete, "every trial leaves one cache file"
    removable = [f for f in files if keep(f)]
    gone = removable[:: max(1, len(removable) // delete)][:delete]
    missing = []
    for f in gone:
        rec = loads_strict(f.read_text())
        missing.append(json.dumps([rec["params"], rec["seed"]], sort_keys=True))
        f.unlink()
    fail[0] = 1  # the rerun is killed after one trial
    for c in csvs:
        (out / c).unlink()
    with pytest.raises((Killed, RuntimeError)):
        run(out)
    ran = [c for fn in fns for c in _calls(logs[fn])]
    assert len(ran) == 1
    assert len(list(cache.glob("*.json"))) == n_trials - delete + 1
    fail[0] = None
    run(out)
    ran += [c for fn in fns for c in _calls(logs[fn])]
    # what ran is exactly what was missing, each once
    assert sorted(ran) == sorted(missing), "finished trials ran again"
    for c in csvs:
        assert _csv(out / c, drop) == ref[c], f"{c} differs from the uninterrupted run's"
    return first


# ------------------------------------------------------------------ evacuation
def test_evacuation_study_2_resumes(tmp_path, monkeypatch):
    from mjrescue.train.reports import evacuation as ev
    from mjrescue.train.reports import evacuation_study2 as study2

    _check_resume(tmp_path, monkeypatch, lambda out: study2.run_study2(out, quick=True), ev,
                  ["convergence_trial"], ["results.csv", "convergence.csv"],
                  drop=("kernel_", "python_"))


def test_evacuation_airports_resumes(tmp_path, monkeypatch):
    from mjrescue.train.reports import evacuation as ev
    from mjrescue.train.reports import evacuation_airports as airports

    # in this process (the local pool would run the instrumented function in workers)
    real = airports.run_convergence
    monkeypatch.setattr(airports, "run_convergence",
                        lambda *a, **k: real(*a, **{**k, "workers": 0}))
    _check_resume(tmp_path, monkeypatch, lambda out: airports.run_airports(out, quick=True), ev,
                  ["convergence_trial"], ["results.csv", "curves.csv", "variants.csv"])


def test_evacuation_table_2_resumes(tmp_path, monkeypatch):
    from mjrescue.train.reports import evacuation as ev
    from mjrescue.train.reports import evacuation_grid as grid
    from mjrescue.train.reports import evacuation_table2 as t2

    real = t2.run_conditions

    def small(specs, trials, episodes, seed, **k):  # smaller than --quick: 3 x 60 per cell
        return real(specs, 3, 60, seed, **{**k, "workers": 0})

    real_grid = t2.run_grid

    def small_grid(points, trials, episodes, seed, **k):  # two points, 2 x 60 per cell
        return real_grid(points, 2, 60, seed, **{**k, "workers": 0})

    monkeypatch.setattr(t2, "run_conditions", small)
    monkeypatch.setattr(t2, "run_grid", small_grid)
    monkeypatch.setattr(t2, "QUICK_TABLE2_GRID", {**t2.QUICK_TABLE2_GRID, "threats": ("layout",)})
    _check_resume(tmp_path, monkeypatch, lambda out: t2.run_table2(out, quick=True), ev,
                  ["condition_trial", (grid, "grid_trial")],
                  ["results.csv", "per_trial.csv", "anova.csv", "grid.csv", "layout_seeds.csv"])


@pytest.mark.slow
def test_evacuation_physical_resumes_without_retraining_ppo(tmp_path, monkeypatch):
    from mjrescue.train.reports import evacuation_physical as physical

    first = _check_resume(
        tmp_path, monkeypatch, lambda out: physical.run_physical(out, quick=True), physical,
        ["physical_ppo_trial", "physical_eval_trial"], ["results.csv"], delete=2,
        keep=lambda f: not f.name.startswith("ppo."))  # delete evaluations only
    assert len(first["physical_ppo_trial"]) == 2  # unguided and guided, one seed each


# ------------------------------------------------------------------ rescue
def _small_budget(monkeypatch, rescue):
    monkeypatch.setattr(rescue, "budget", lambda quick: dict(
        n_eval=2, n_cycles=30, q_off=2, q_on=1, la=2, ppo_steps=80, suite_eval=2,
        suite_train=2, suite_val=1, screen_batch=5, max_candidates=5, suite_episodes=2,
        checkpoints=(2,), context_sizes=(2,), lookahead_every=15, lookahead_horizon=15,
        suite_ppo_steps=80, suite_dqn_steps=80, sb3_checkpoints=(40,), noise_replicates=1))


def test_rescue_qlearning_resumes(tmp_path, monkeypatch):
    from mjrescue.train.reports import rescue_trials as rescue
    from mjrescue.train.reports.rescue_qlearning import run_qlearning

    _small_budget(monkeypatch, rescue)
    _check_resume(tmp_path, monkeypatch, lambda out: run_qlearning(out, quick=True),
                  rescue, ["train_trial", "eval_trial"], ["results.csv", "training.csv"],
                  delete=2)


def test_rescue_behaviors_resumes(tmp_path, monkeypatch):
    from mjrescue.train.reports import rescue_trials as rescue
    from mjrescue.train.reports.rescue_behaviors import run_behaviors

    _small_budget(monkeypatch, rescue)
    first = _check_resume(
        tmp_path, monkeypatch, lambda out: run_behaviors(out, quick=True), rescue,
        ["train_trial", "eval_trial"],
        ["results.csv", "per_scenario.csv", "tests.csv", "behavior_use.csv", "scenarios.csv"],
        delete=4, keep=lambda f: not f.name.startswith("train_"))  # evaluations only
    assert len(first["train_trial"]) == 6


def test_a_cached_trial_keyed_by_its_parameters(tmp_path):
    """A trial whose parameters changed is not taken from the cache."""
    from mjrescue.train.reports import evacuation as ev

    base = dict(layout="simple", condition="collab", episodes=20, trial=0,
                q={"alpha": 0.1, "gamma": 0.9}, task_kwargs={})
    t1 = sweep.Trial("k", base, 1)
    t2 = sweep.Trial("k", {**base, "episodes": 21}, 1)
    assert sweep.cache_path(tmp_path, ev.condition_trial, t1) != \
        sweep.cache_path(tmp_path, ev.condition_trial, t2)


@pytest.mark.slow
def test_reproduce_killed_with_sigkill_resumes(tmp_path, monkeypatch):
    """A real kill: ``mjrescue reproduce`` in a subprocess, SIGKILL once some trials are
    cached; the rerun runs only the rest and writes the uninterrupted run's results."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from mjrescue.train.cli import main
    from mjrescue.train.reports import evacuation as ev

    out = tmp_path / "killed"
    cache = out / ".trials"
    code = "import sys; from mjrescue.train.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, "reproduce", "evacuation-study-2",
                             "--quick", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)

    def cached():
        return [p for p in cache.glob("*.json") if not p.name.startswith(".")]

    deadline = time.time() + 300
    while len(cached()) < 3 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the report finished before it was killed"
    done = len(cached())
    n_trials = 15  # --quick: 3 trials x (3 conditions with the study's state + 2 with offsets)
    assert 3 <= done < n_trials and not (out / "results.csv").exists()

    _keep_cache(monkeypatch)
    log, fail = tmp_path / "log", [None]
    _instrument(monkeypatch, ev, "convergence_trial", log, fail)
    assert main(["reproduce", "evacuation-study-2", "--quick", "--out", str(out)]) == 0
    assert len(_calls(log)) == n_trials - done, "trials finished before the kill ran again"
    assert main(["reproduce", "evacuation-study-2", "--quick", "--out",
                 str(tmp_path / "whole")]) == 0
    drop = ("kernel_", "python_")
    assert _csv(out / "results.csv", drop) == _csv(tmp_path / "whole" / "results.csv", drop)


def test_dirty_check_leaves_out_the_reports_own_folder(tmp_path, monkeypatch):
    """A report rewriting its committed folder is not "with uncommitted changes" for
    that: the git status it asks for excludes its output folder."""
    import subprocess

    from mjrescue.train.reports import toolkit

    seen = {}

    class Done:
        returncode, stdout = 0, ""

    def fake_run(cmd, **kw):
        seen["cmd"] = cmd
        return Done()

    monkeypatch.setattr(subprocess, "run", fake_run)
    assert toolkit.git_dirty(exclude=tmp_path) is False
    assert f":(exclude){tmp_path.resolve()}" in seen["cmd"]
    Done.stdout = " M envs/base.py\n"
    assert toolkit.git_dirty() is True and not any("exclude" in c for c in seen["cmd"])


def _double(params, seed):
    return {"y": 2 * params["v"] + seed}


def test_uncached_report_trials_leave_no_trial_cache(tmp_path):
    """``ReportRun.trials(cached=False)`` (trials that keep their own results, as the
    formation grid's training runs) writes nothing to ``DIR/.trials``; cached, one file
    per trial."""
    from mjrescue.train.reports.toolkit import ReportRun, Trial

    run = ReportRun("x", tmp_path)
    trials = [Trial("a", {"v": 2}, 1), Trial("b", {"v": 5}, 0)]
    rows = run.trials(_double, trials, local=True, progress=False, cached=False)
    assert [r["y"] for r in rows] == [5, 10] and not run.cache_dir.exists()
    rows = run.trials(_double, trials, local=True, progress=False)
    assert [r["y"] for r in rows] == [5, 10]
    assert len(list(run.cache_dir.glob("*.json"))) == 2
