"""Checksums cover what is loaded: every file of a run folder that a load path opens for
reading is under a checksum, and a changed copy of any of them is refused.

The list of files is not written here: it is what the load path opens, traced with
Python's audit hook (``sys.addaudithook``, event ``open``: ``builtins.open``,
``io.open`` and ``os.open`` alike, with the open flags). The checksums are the run
folder's ``manifest.json`` and, inside ``checkpoints/``, ``latest.json`` (the two
files that hold them, read first by every load)."""

from __future__ import annotations

import json
import os
import shutil
import sys

import pytest

from mjrescue.train import trainer
from mjrescue.train.factory import load_policy
from mjrescue.train.runio import RunError

_TRACE: list[list[str]] = []


def _hook(event, args):
    if not _TRACE:
        return
    if event == "open":
        path, flags = args[0], args[2]
        if isinstance(path, (str, bytes, os.PathLike)):
            kind = "read" if (flags & os.O_ACCMODE) == os.O_RDONLY else "write"
            _TRACE[-1].append((kind, os.fsdecode(path)))
    elif event in ("os.rename", "os.replace") and isinstance(args[1], (str, bytes, os.PathLike)):
        _TRACE[-1].append(("write", os.fsdecode(args[1])))


sys.addaudithook(_hook)

#: The files that hold the checksums (what a load reads first, to check the rest).
CHECKSUM_FILES = {"manifest.json", "checkpoints/latest.json"}


def _reads(run, fn) -> set[str]:
    """The files inside ``run`` that ``fn()`` opens for reading before it writes them
    itself (relative, posix): what it loads, not what it reads back of its own output
    (a file written to a temporary name and renamed counts as written)."""
    root = os.path.realpath(run)
    _TRACE.append([])
    try:
        fn()
    finally:
        events = _TRACE.pop()
    out, written = set(), set()
    for kind, p in events:
        real = os.path.realpath(p)
        if not real.startswith(root + os.sep):
            continue
        name = os.path.relpath(real, root).replace(os.sep, "/")
        if kind == "write":
            written.add(name)
        elif name not in written:
            out.add(name)
    return out


def _covered(run) -> set[str]:
    sums = json.loads((run / "manifest.json").read_text())["sha256"]
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())["sha256"]
    return set(sums) | {f"checkpoints/{n}" for n in latest}


@pytest.fixture(scope="module")
def dqn_run(tmp_path_factory):
    """A small finished DDQN run with a replay buffer, normalized observations and a best
    model: every kind of file a checkpoint can hold."""
    out = tmp_path_factory.mktemp("run") / "ddqn"
    trainer.train(trainer.resolve_config(
        "formation-smoke-discrete", out, algo="ddqn", timesteps=120, checkpoint_every=60,
        eval_every=60, eval_episodes=1, progress=False, normalize=True,
        best_metric="mean_reward", env_overrides={"max_steps": 20},
        hp_overrides={"learning_starts": 30, "buffer_size": 500}))
    return out


LOADS = {
    "evaluate --policy DIR": lambda run: load_policy(run),
    "evaluate --policy DIR/best_model.zip": lambda run: load_policy(run / "best_model.zip"),
    "train --resume": lambda run: trainer.resume(run, progress=False),
}


def _cases():
    for run in ("trained", "dqn_run"):
        for load in LOADS:
            if run == "trained" and "best_model" in load:
                continue  # that run keeps no best model
            yield pytest.param(run, load, id=f"{run}: {load}")


@pytest.mark.parametrize("run_name, load", list(_cases()))
def test_every_file_a_load_opens_is_under_a_checksum(run_name, load, request, tmp_path):
    src = request.getfixturevalue(run_name)
    run = shutil.copytree(src, tmp_path / "run", ignore=shutil.ignore_patterns(".lock"))
    read = _reads(run, lambda: LOADS[load](run))
    assert {"config.json", "manifest.json"} <= read  # the trace sees the load at all
    loaded = read - CHECKSUM_FILES
    assert loaded, load
    unchecked = sorted(loaded - _covered(run))
    assert not unchecked, f"{load} opens {unchecked}, which no checksum covers"


@pytest.mark.parametrize("run_name, load", list(_cases()))
def test_a_changed_file_of_a_load_is_refused(run_name, load, request, tmp_path):
    """Each file the load opens (as traced), changed by one appended byte in a fresh
    copy of the run, stops the load at its checksum."""
    src = request.getfixturevalue(run_name)
    probe = shutil.copytree(src, tmp_path / "probe", ignore=shutil.ignore_patterns(".lock"))
    names = sorted(_reads(probe, lambda: LOADS[load](probe)) - CHECKSUM_FILES)
    assert names
    for k, name in enumerate(names):
        run = shutil.copytree(src, tmp_path / f"run{k}", ignore=shutil.ignore_patterns(".lock"))
        with open(run / name, "ab") as f:
            f.write(b" ")
        with pytest.raises(RunError, match="does not match its checksum"):
            LOADS[load](run)

