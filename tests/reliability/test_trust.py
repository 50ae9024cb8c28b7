"""Run folders as a trust boundary: nothing pickled is read, checksums cover what is loaded, damaged files get one line."""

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


def test_trained_run_loads_without_unpickling_anything(trained, monkeypatch):
    """The trainer's own folder loads with every pickled zip entry rebuilt from its
    config: cloudpickle is never called."""
    import cloudpickle

    from mjrescue.train.factory import load_policy

    def boom(*a, **k):
        raise AssertionError("cloudpickle.loads called")

    monkeypatch.setattr(cloudpickle, "loads", boom)
    monkeypatch.setattr(pickle, "load", boom)
    policy = load_policy(trained)
    assert policy.vecnormalize is not None and policy.vecnormalize.obs_rms.count > 0
    assert (trained / "manifest.json").exists() and not list(trained.rglob("*.pkl"))
    sums = json.loads((trained / "manifest.json").read_text())["sha256"]
    assert {"model.zip", "config.json", "vecnormalize.npz"} <= set(sums)
    latest = json.loads((trained / "checkpoints" / "latest.json").read_text())
    assert latest["model"] in latest["sha256"] and latest["vecnormalize"] in latest["sha256"]


@pytest.mark.parametrize("key", ["observation_space", "policy_class", "lr_schedule"])
def test_crafted_model_zip_with_matching_checksums_runs_no_code(trained, tmp_path, key):
    """Even with checksums recomputed by whoever crafted it, a pickled payload in a
    known entry of model.zip is replaced, never unpickled: no marker file."""
    from mjrescue.train.factory import load_policy
    from mjrescue.train.runio import update_manifest

    run = _copy(trained, tmp_path / "run")
    marker = tmp_path / "marker"
    _rewrite_zip(trained / "model.zip", run / "model.zip", lambda d: d.update({key: _payload(marker)}))
    update_manifest(run, ["model.zip"])
    load_policy(run)
    assert not marker.exists()


def test_crafted_model_zip_unknown_pickle_refused(trained, tmp_path):
    from mjrescue.train.factory import load_policy
    from mjrescue.train.runio import RunError, update_manifest

    run = _copy(trained, tmp_path / "run")
    marker = tmp_path / "marker"
    _rewrite_zip(trained / "model.zip", run / "model.zip",
                 lambda d: d.update({"extra_object": _payload(marker)}))
    update_manifest(run, ["model.zip"])
    with pytest.raises(RunError, match="extra_object.*--trust"):
        load_policy(run)
    assert not marker.exists()


def test_changed_model_zip_fails_its_checksum(trained, tmp_path):
    from mjrescue.train.factory import load_policy
    from mjrescue.train.runio import RunError

    run = _copy(trained, tmp_path / "run")
    marker = tmp_path / "marker"
    _rewrite_zip(trained / "model.zip", run / "model.zip",
                 lambda d: d.update({"policy_class": _payload(marker)}))
    with pytest.raises(RunError, match="does not match its checksum"):
        load_policy(run)
    assert not marker.exists()


def test_foreign_model_zip_needs_trust(trained, tmp_path, capsys):
    """A bare zip (no manifest) is refused with the reason and the flag; --trust loads."""
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    marker = tmp_path / "marker"
    _rewrite_zip(trained / "model.zip", foreign / "model.zip",
                 lambda d: d.update({"extra_object": _payload(marker)}))
    rc = main(["evaluate", "formation-smoke", "--policy", str(foreign / "model.zip"),
               "--episodes", "1", "--set", "max_steps=5", "--out", str(tmp_path / "ev")])
    err = capsys.readouterr().err
    assert rc == 1 and "--trust" in err and "cloudpickle" in err and len(err.splitlines()) == 1
    assert not marker.exists()
    benign = tmp_path / "benign"
    benign.mkdir()
    (benign / "model.zip").write_bytes((trained / "model.zip").read_bytes())
    rc = main(["evaluate", "formation-smoke", "--policy", str(benign), "--trust", "--episodes",
               "1", "--set", "max_steps=5", "--out", str(tmp_path / "ev")])
    assert rc == 0


def test_pickled_normalization_file_is_never_read(trained, tmp_path):
    from mjrescue.train.factory import load_policy
    from mjrescue.train.runio import RunError

    run = _copy(trained, tmp_path / "run")
    marker = tmp_path / "marker"
    (run / "vecnormalize.npz").unlink()
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(_Marker(marker)))
    with pytest.raises(RunError, match="pickle"):
        load_policy(run, trust=True)
    assert not marker.exists()


def test_random_bytes_in_normalization_file_named(trained, tmp_path, capsys):
    from mjrescue.train.runio import update_manifest

    run = _copy(trained, tmp_path / "run")
    (run / "vecnormalize.npz").write_bytes(os.urandom(300))
    update_manifest(run, ["vecnormalize.npz"])
    rc = main(["evaluate", "formation-smoke", "--policy", str(run), "--episodes", "1",
               "--out", str(tmp_path / "ev")])
    err = capsys.readouterr().err
    assert rc == 1 and "vecnormalize.npz" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("entry", ["ABS", "../../evil.zip", "../config.json"])
def test_latest_json_paths_outside_the_folder_refused(trained, tmp_path, entry):
    """latest.json naming an absolute path or ../.. is refused before anything is read;
    the file it points at (a zip carrying a payload) is never opened."""
    from mjrescue.train import trainer
    from mjrescue.train.runio import RunError

    run = _copy(trained, tmp_path / "a" / "b" / "run")
    marker = tmp_path / "marker"
    evil = tmp_path / "a" / "evil.zip"
    _rewrite_zip(trained / "model.zip", evil, lambda d: d.update({"x": _payload(marker)}))
    latest_path = run / "checkpoints" / "latest.json"
    latest = json.loads(latest_path.read_text())
    latest["model"] = str(evil) if entry == "ABS" else entry
    latest["timesteps"] = 64
    latest_path.write_text(json.dumps(latest))
    with pytest.raises(RunError, match="outside the run folder"):
        trainer.resume(run, progress=False)
    assert not marker.exists()


def test_changed_algo_in_config_refused(trained, tmp_path, capsys):
    """config.json edited to another learner: its checksum fails; --algo differing from
    the run's is refused too."""
    run = _copy(trained, tmp_path / "run")
    cfg = json.loads((run / "config.json").read_text())
    cfg["train"]["algo"] = "a2c"
    (run / "config.json").write_text(json.dumps(cfg))
    rc = main(["train", "formation-smoke", "--resume", "--out", str(run), "--no-progress"])
    assert rc == 1 and "checksum" in capsys.readouterr().err
    run = _copy(trained, tmp_path / "run2")
    rc = main(["train", "formation-smoke", "--resume", "--algo", "a2c", "--out", str(run),
               "--no-progress"])
    assert rc == 2 and "never loaded into another learner" in capsys.readouterr().err
    rc = main(["train", "formation-smoke", "--resume", "--timesteps", "64", "--out", str(run),
               "--no-progress"])
    assert rc == 2 and "give at least" in capsys.readouterr().err


def test_resume_with_timesteps_extends_the_budget(trained, tmp_path):
    from mjrescue.train import trainer

    run = _copy(trained, tmp_path / "run")
    m = trainer.resume(run, progress=False, timesteps=256)
    assert m["timesteps"] >= 256
    assert json.loads((run / "config.json").read_text())["train"]["timesteps"] == 256


@pytest.mark.parametrize("content,match", [('"just a string"', "not a training run"),
                                           ("MISSING_SEED", "train.seed is missing"),
                                           ("RANDOM", "not valid JSON")])
def test_damaged_config_json_one_line(trained, tmp_path, capsys, content, match):
    run = _copy(trained, tmp_path / "run")
    (run / "manifest.json").unlink()  # a folder of an older trainer: no checksums to fail
    if content == "MISSING_SEED":
        cfg = json.loads((run / "config.json").read_text())
        del cfg["train"]["seed"]
        (run / "config.json").write_text(json.dumps(cfg))
    elif content == "RANDOM":
        (run / "config.json").write_bytes(os.urandom(200))
    else:
        (run / "config.json").write_text(content)
    rc = main(["train", "formation-smoke", "--resume", "--out", str(run), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and match in err and "config.json" in err and len(err.splitlines()) == 1


def test_sweep_cache_record_of_another_trial_is_ignored(tmp_path):
    """A cache file whose key, seed or parameters are not the trial's is not used, and
    temporary files of cut writes are removed at the next start."""
    from mjrescue.train.sweep import cache_path, episode_trial, make_trials, run_trials
    from mjrescue.train.runio import dumps_strict

    trials = make_trials([{"controller": "zero", "max_steps": 5}], seed=0)
    path = cache_path(tmp_path, episode_trial, trials[0])
    tmp_path.mkdir(exist_ok=True)
    path.write_text(dumps_strict({"key": "other", "seed": trials[0].seed,
                                  "params": trials[0].params, "result": {"planted": 1},
                                  "function": "x"}, exact=True))
    (tmp_path / ".trial.abc.tmp.json").write_text("{")
    rows = run_trials(episode_trial, trials, workers=0, cache_dir=tmp_path, progress=False)
    assert "planted" not in rows[0]
    assert not list(tmp_path.glob(".*.tmp*"))
