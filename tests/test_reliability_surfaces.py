"""Surfaces a user reaches with bad input: links and endless files in run folders,
video and trajectory writes, the PettingZoo AEC wrappers after a bad action, the
dm_env tasks' action checks, the README's promised ranges, misleading messages."""

from __future__ import annotations

import json
import os
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from mjrescue.train.cli import main


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small finished PPO run written by the trainer (two checkpoints)."""
    from mjrescue.train import trainer

    out = tmp_path_factory.mktemp("surfaces") / "ppo"
    trainer.train(trainer.resolve_config(
        "formation-smoke", out, timesteps=128, checkpoint_every=64, eval_every=128,
        eval_episodes=1, progress=False, env_overrides={"max_steps": 20},
        hp_overrides={"n_steps": 32}))
    return out


def _copy(run, dst):
    shutil.copytree(run, dst, ignore=shutil.ignore_patterns(".lock"), symlinks=True)
    return dst


def _bounded(fn, seconds: float = 60.0):
    """``fn()`` in a thread; its result or exception. The guard only keeps an endless
    read from hanging the suite (no timing is asserted)."""
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as err:  # noqa: BLE001 - handed to the test
            box["error"] = err

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), "the read did not end (an endless file was read)"
    return box


# ------------------------------------------------------------ links in run folders
@pytest.mark.parametrize("where", ["empty_out", "run_folder"])
def test_planted_lock_link_leaves_its_target_untouched(tmp_path, trained, capsys, where):
    victim = tmp_path / "precious.txt"
    victim.write_bytes(b"the user's own data\n" * 50)
    before = victim.read_bytes()
    out = tmp_path / "out"
    if where == "empty_out":
        out.mkdir()
        args = ["train", "formation-smoke", "--timesteps", "64", "--out", str(out),
                "--no-progress"]
    else:
        _copy(trained, out)
        args = ["train", "formation-smoke", "--resume", "--out", str(out), "--no-progress"]
    (out / ".lock").symlink_to(victim)
    rc = main(args)
    err = _one_line(capsys)
    assert rc == 1 and ".lock" in err and "symbolic link" in err
    assert victim.read_bytes() == before


def test_lock_that_is_a_hard_link_or_a_fifo_is_refused(tmp_path):
    from mjrescue.train.runio import RunError, RunLock

    victim = tmp_path / "precious.txt"
    victim.write_text("keep me\n")
    out = tmp_path / "out"
    out.mkdir()
    os.link(victim, out / ".lock")
    with pytest.raises(RunError, match="hard link"):
        RunLock(out).acquire()
    assert victim.read_text() == "keep me\n"
    (out / ".lock").unlink()
    os.mkfifo(out / ".lock")
    with pytest.raises(RunError, match="not a regular file"):
        RunLock(out).acquire()


def test_checkpoints_folder_linked_out_of_the_run_is_refused(tmp_path, trained, capsys):
    run = _copy(trained, tmp_path / "run")
    elsewhere = tmp_path / "elsewhere"
    shutil.move(str(run / "checkpoints"), elsewhere)
    (run / "checkpoints").symlink_to(elsewhere, target_is_directory=True)
    listing = sorted(p.name for p in elsewhere.iterdir())
    rc = main(["train", "formation-smoke", "--resume", "--timesteps", "256", "--out",
               str(run), "--no-progress"])
    err = _one_line(capsys)
    assert rc == 1 and "checkpoints" in err and "outside the run folder" in err
    assert sorted(p.name for p in elsewhere.iterdir()) == listing


# ------------------------------------------------------------ endless or huge files
def test_endless_latest_json_is_refused_promptly(tmp_path, trained, capsys):
    run = _copy(trained, tmp_path / "run")
    (run / "checkpoints" / "latest.json").unlink()
    (run / "checkpoints" / "latest.json").symlink_to("/dev/zero")
    box = _bounded(lambda: main(["train", "formation-smoke", "--resume", "--out", str(run),
                                 "--no-progress"]))
    assert box.get("value") == 1, box
    err = _one_line(capsys)
    assert "latest.json" in err and "symbolic link" in err


@pytest.mark.parametrize("name", ["manifest.json", "config.json",
                                  "checkpoints/latest.json"])
def test_run_folder_json_that_is_a_device_fifo_or_huge_is_refused(tmp_path, trained, name):
    from mjrescue.train.runio import READ_LIMIT, RunError
    from mjrescue.train.trainer import load_run_config, resume

    def load():
        return load_run_config(run) if name != "checkpoints/latest.json" else \
            resume(run, progress=False)

    run = _copy(trained, tmp_path / "run")
    (run / name).unlink()
    os.mkfifo(run / name)  # a FIFO: an open of it would wait for a writer
    box = _bounded(load)
    assert isinstance(box.get("error"), RunError) and "FIFO" in str(box["error"])
    assert name.rsplit("/", 1)[-1] in str(box["error"])
    (run / name).unlink()
    with open(run / name, "wb") as f:  # sparse: huge on paper, no disk used
        f.truncate(READ_LIMIT + 1)
    box = _bounded(load)
    assert isinstance(box.get("error"), RunError) and "limit" in str(box["error"])


def test_a_link_to_a_checkpoint_file_is_not_followed(tmp_path, trained):
    from mjrescue.train.runio import RunError
    from mjrescue.train.trainer import resume

    run = _copy(trained, tmp_path / "run")
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    model = run / "checkpoints" / latest["model"]
    moved = model.with_name("moved.zip")  # a link that stays inside the folder
    shutil.move(str(model), moved)
    model.symlink_to(moved.name)  # same bytes, same checksum, but through a link
    with pytest.raises(RunError, match="symbolic link"):
        resume(run, progress=False)


def test_latest_json_with_a_negative_step_count_is_refused(tmp_path, trained, capsys):
    run = _copy(trained, tmp_path / "run")
    path = run / "checkpoints" / "latest.json"
    data = json.loads(path.read_text())
    data["timesteps"] = -5
    path.write_text(json.dumps(data))
    rc = main(["train", "formation-smoke", "--resume", "--out", str(run), "--no-progress"])
    err = _one_line(capsys)
    assert rc == 1 and "latest.json" in err and "negative" in err
