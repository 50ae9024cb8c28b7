"""Ctrl-C and killed parents: a resumable state and no orphan workers."""

from __future__ import annotations
import base64
import json
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path
import numpy as np
import pytest
from mjrescue.train.cli import main

from run_helpers import _copy, _Marker, _max_diff, _params, _payload, _rewrite_zip  # noqa: F401,E402


def test_ctrl_c_in_train_says_where_it_stands(tmp_path, monkeypatch, capsys):
    from mjrescue.train import trainer

    real = trainer.Run.checkpoint

    def interrupted(self, model):
        real(self, model)
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer.Run, "checkpoint", interrupted)
    out = tmp_path / "run"
    rc = main(["train", "formation-smoke", "--timesteps", "256", "--checkpoint-every", "64",
               "--hp", "n_steps=32", "--set", "max_steps=20", "--no-progress", "--out",
               str(out)])
    lines = capsys.readouterr().err.strip().splitlines()
    # the start's note on how the given checkpoint frequency falls on rollouts (the
    # default evaluation frequency is whole rollouts), then the Ctrl-C line
    notes = [s for s in lines if " is not a multiple of the rollout " in s]
    err = [s for s in lines if s not in notes]
    assert len(notes) == 1 and notes[0].startswith("train: --checkpoint-every 64")
    assert rc == 130 and len(err) == 1
    assert "newest checkpoint is at 96 of 256" in err[0] and f"--resume --out {out}" in err[0]
    monkeypatch.setattr(trainer.Run, "checkpoint", real)
    assert main(["train", "formation-smoke", "--resume", "--no-progress", "--out",
                 str(out)]) == 0


@pytest.mark.parametrize("argv", [["sweep", "formation-smoke", "--seeds", "1"],
                                  ["reproduce", "rescue-qlearning", "--quick"]])
def test_ctrl_c_in_sweep_and_reproduce_one_line(tmp_path, monkeypatch, capsys, argv):
    from mjrescue.train import registry, sweep

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "_run_local", interrupted)
    monkeypatch.setattr(sweep, "call_trial", interrupted)
    registry.load_all()
    if argv[0] == "reproduce" and argv[1] not in registry.REPORTS:
        argv[1] = sorted(registry.REPORTS)[0]
    rc = main(argv + ["--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 130 and len(err) == 1 and "interrupted" in err[0], err
    assert "same command" in err[0]


_ORPHAN_SCRIPT = r"""
import os, sys, time
from mjrescue.train.sweep import make_trials, run_trials
D = sys.argv[1]
def slow(params, seed):
    open(os.path.join(D, f"worker_{os.getpid()}"), "w").close()
    time.sleep(120)
    return {}
run_trials(slow, make_trials([{"i": i} for i in range(2)], 0), workers=2, progress=False)
"""


def test_pool_workers_die_with_their_parent(tmp_path):
    """kill -9 of the sweep's process: its pool workers end too (PR_SET_PDEATHSIG)."""
    import signal
    import time

    parent = subprocess.Popen([sys.executable, "-c", _ORPHAN_SCRIPT, str(tmp_path)])
    try:
        deadline = time.time() + 60
        while len(list(tmp_path.glob("worker_*"))) < 2 and time.time() < deadline:
            time.sleep(0.1)
        pids = [int(p.name.split("_")[1]) for p in tmp_path.glob("worker_*")]
        assert len(pids) == 2
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()

    def alive(pid):
        try:
            state = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            return False
        return "\nState:\tZ" not in state

    deadline = time.time() + 10
    while any(alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in pids)


def test_random_bytes_in_metrics_csv_are_rewritten_from_the_checkpoint(trained, tmp_path):
    """A resume reads the evaluations of its checkpoint, never metrics.csv, and writes
    metrics.csv anew from them."""
    from mjrescue.train.runio import read_csv_rows

    run = _copy(trained, tmp_path / "run")
    before = read_csv_rows(run / "metrics.csv")
    (run / "metrics.csv").write_bytes(b"\xff\xfe" + os.urandom(200))
    rc = main(["train", "formation-smoke", "--resume", "--out", str(run), "--no-progress"])
    assert rc == 0
    assert json.dumps(read_csv_rows(run / "metrics.csv")) == json.dumps(before)  # NaN alike


def test_random_bytes_in_metrics_csv_named_for_an_older_checkpoint(trained, tmp_path, capsys):
    """A checkpoint of an older trainer (no evaluations file) reads metrics.csv: a
    damaged one gets one line."""
    run = _copy(trained, tmp_path / "run")
    path = run / "checkpoints" / "latest.json"
    latest = json.loads(path.read_text())
    latest["sha256"].pop(latest.pop("evaluations"))
    path.write_text(json.dumps(latest))
    (run / "metrics.csv").write_bytes(b"\xff\xfe" + os.urandom(200))
    rc = main(["train", "formation-smoke", "--resume", "--out", str(run), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "metrics.csv is corrupt" in err[0]


def test_sweep_grid_value_checked_before_any_trial(tmp_path, capsys):
    rc = main(["sweep", "formation-smoke", "--seeds", "1", "--grid", "env.discrete=maybe",
               "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "discrete" in err[0]
    assert not (tmp_path / "s" / "runs").exists()
