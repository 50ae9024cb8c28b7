"""Run-folder I/O on hand-built cases: strict and exact JSON, the manifest of
checksums, the run lock and the writable-folder check (``train/runio.py``); the
path and checksum checks themselves are in ``tests/platform/test_config_parsing.py``."""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from mjrescue.train import runio
from mjrescue.train.runio import (
    RunError,
    RunLock,
    dumps_strict,
    from_exact_json,
    loads_strict,
    read_json,
    read_manifest,
    sha256_file,
    to_exact_json,
    update_manifest,
    verify_checksums,
    write_json,
    writable_dir,
)


def test_plain_json_values():
    x = {1: (np.int64(3), np.float32(0.5), np.bool_(True), True),
         "a": np.array([[1.0, np.nan], [np.inf, -np.inf]]), "p": Path("/x/y"),
         "n": None, "s": "t", "f": float("nan"), "i": 7, "g": np.float64(2.5)}
    out = json.loads(dumps_strict(x))
    assert out == {"1": [3, 0.5, True, True], "a": [[1.0, None], [None, None]], "p": "/x/y",
                   "n": None, "s": "t", "f": None, "i": 7, "g": 2.5}
    assert type(out["1"][0]) is int and type(out["1"][2]) is bool
    assert dumps_strict([math.inf, -math.inf, 1.5]) == "[null, null, 1.5]"
    assert dumps_strict({"b": 1, "a": 2}, sort_keys=True) == '{"a": 2, "b": 1}'
    assert isinstance(runio._jsonable(np.bool_(False)), bool)
    assert runio._jsonable(np.int32(4)) == 4 and type(runio._jsonable(np.int32(4))) is int


def test_exact_json_keeps_nonfinite_floats():
    x = {"a": [1.0, math.nan, math.inf, -math.inf], "b": {"c": np.float64(-np.inf)},
         "t": (1, 2), "arr": np.array([np.nan, 2.0]), "k": np.float32(0.25), 3: "x"}
    tagged = to_exact_json(x)
    assert tagged["a"][1:] == [{"__float__": "nan"}, {"__float__": "inf"},
                               {"__float__": "-inf"}]
    assert tagged["b"] == {"c": {"__float__": "-inf"}}
    assert tagged["t"] == [1, 2] and tagged["k"] == 0.25 and tagged["3"] == "x"
    assert tagged["arr"][0] == {"__float__": "nan"} and tagged["arr"][1] == 2.0
    text = dumps_strict(x, exact=True)
    assert "NaN" not in text and "Infinity" not in text
    back = loads_strict(text, exact=True)
    assert math.isnan(back["a"][1]) and back["a"][2] == math.inf and back["a"][3] == -math.inf
    assert back["b"]["c"] == -math.inf and math.isnan(back["arr"][0])
    assert back["a"][0] == 1.0 and back["t"] == [1, 2]
    plain = loads_strict(text)
    assert plain["a"][1] == {"__float__": "nan"}


def test_only_a_lone_known_tag_is_a_float():
    assert from_exact_json({"__float__": "nan", "x": 1}) == {"__float__": "nan", "x": 1}
    assert from_exact_json({"__float__": "pi"}) == {"__float__": "pi"}
    assert from_exact_json([{"__float__": "inf"}, {"y": [{"__float__": "-inf"}]}]) == \
        [math.inf, {"y": [-math.inf]}]
    assert from_exact_json("nan") == "nan" and from_exact_json(3) == 3


def test_write_json_is_sorted_indented_and_strict(tmp_path):
    p = write_json(tmp_path / "a.json", {"b": math.nan, "a": [1, 2]})
    assert p == tmp_path / "a.json"
    assert p.read_text() == '{\n  "a": [\n    1,\n    2\n  ],\n  "b": null\n}\n'
    write_json(tmp_path / "e.json", {"v": math.inf}, exact=True)
    assert read_json(tmp_path / "e.json", exact=True) == {"v": math.inf}
    assert read_json(tmp_path / "e.json") == {"v": {"__float__": "inf"}}
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(RunError, match="bad.json is corrupt"):
        read_json(tmp_path / "bad.json")
    (tmp_path / "nan.json").write_text('{"x": 1, "y": [2]')
    with pytest.raises(RunError, match="not valid JSON"):
        read_json(str(tmp_path / "nan.json"))


def test_sha256_of_a_file_larger_than_a_block(tmp_path):
    data = os.urandom((1 << 20) + 12345)
    (tmp_path / "big").write_bytes(data)
    assert sha256_file(tmp_path / "big") == hashlib.sha256(data).hexdigest()
    (tmp_path / "empty").write_bytes(b"")
    assert sha256_file(str(tmp_path / "empty")) == hashlib.sha256(b"").hexdigest()


def test_manifest_keeps_other_entries_and_survives_damage(tmp_path):
    (tmp_path / "a").write_bytes(b"1")
    (tmp_path / "b").write_bytes(b"2")
    assert update_manifest(tmp_path, ["a"]) == tmp_path / "manifest.json"
    update_manifest(tmp_path, ["b"])
    assert read_manifest(tmp_path) == {"a": hashlib.sha256(b"1").hexdigest(),
                                       "b": hashlib.sha256(b"2").hexdigest()}
    (tmp_path / "a").write_bytes(b"3")
    update_manifest(tmp_path, ["a"])
    assert read_manifest(tmp_path)["a"] == hashlib.sha256(b"3").hexdigest()
    assert set(read_manifest(tmp_path)) == {"a", "b"}
    for damaged in ("{", '{"sha256": [1]}', "[]"):
        (tmp_path / "manifest.json").write_text(damaged)
        update_manifest(tmp_path, ["b"])  # starts a new one
        assert read_manifest(tmp_path) == {"b": hashlib.sha256(b"2").hexdigest()}
    for damaged in ('{"sha256": [1]}', "[1]", '{"x": {}}'):
        (tmp_path / "manifest.json").write_text(damaged)
        with pytest.raises(RunError, match="is not a manifest of checksums"):
            read_manifest(tmp_path)
    (tmp_path / "manifest.json").unlink()
    assert read_manifest(str(tmp_path)) is None


def test_verify_checksums_returns_the_paths(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "m").write_bytes(b"m")
    (tmp_path / "n").write_bytes(b"n")
    sums = {"d/m": hashlib.sha256(b"m").hexdigest(), "n": hashlib.sha256(b"n").hexdigest()}
    assert verify_checksums(tmp_path, sums, "src") == {"d/m": tmp_path / "d" / "m",
                                                        "n": tmp_path / "n"}
    assert verify_checksums(str(tmp_path), sums, "src", []) == {}
    with pytest.raises(RunError, match="has no checksums"):
        verify_checksums(tmp_path, [sums], "src")
    with pytest.raises(RunError, match="d' does not exist|names 'd'"):
        verify_checksums(tmp_path, {"d": "0"}, "src")  # a folder is not a file


def test_lock_writes_its_pid_over_old_text(tmp_path):
    root = tmp_path / "a" / "b"
    root.mkdir(parents=True)
    (root / ".lock").write_text("123456789 old holder\n")
    with RunLock(root) as lock:
        assert isinstance(lock, RunLock) and lock.path == root / ".lock"
        assert (root / ".lock").read_text() == f"{os.getpid()}\n"
    assert lock._fd is None
    with RunLock(tmp_path / "new" / "deep"):  # creates its folder
        assert (tmp_path / "new" / "deep" / ".lock").exists()
    lock = RunLock(root).acquire()  # released: it can be taken again
    lock.release()


def test_lock_held_by_a_holder_that_wrote_nothing(tmp_path):
    (tmp_path / ".lock").write_text("")
    fd = os.open(tmp_path / ".lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        with pytest.raises(RunError, match=r"in use by process unknown \(lock .*\.lock\)"):
            RunLock(tmp_path).acquire()
        os.pwrite(fd, b" 4242 \n", 0)
        with pytest.raises(RunError, match="in use by process 4242 "):
            RunLock(tmp_path).acquire()
    finally:
        os.close(fd)
    RunLock(tmp_path).acquire().release()


def test_writable_dir_refuses_a_folder_it_cannot_write(tmp_path, monkeypatch):
    (tmp_path / "ro").mkdir()
    assert writable_dir(tmp_path / "ro", "--cache") == tmp_path / "ro"
    calls = []

    def access(path, mode):
        calls.append(mode)
        return False

    monkeypatch.setattr(runio.os, "access", access)
    with pytest.raises(ValueError, match="--cache .*ro: the folder is not writable"):
        writable_dir(tmp_path / "ro", "--cache")
    assert calls == [os.W_OK | os.X_OK]
    monkeypatch.undo()
    assert writable_dir(str(tmp_path / "s"), "--x") == tmp_path / "s"


def test_lock_file_mode(tmp_path):
    old = os.umask(0)
    try:
        with RunLock(tmp_path / "r"):
            assert (tmp_path / "r" / ".lock").stat().st_mode & 0o777 == 0o644
    finally:
        os.umask(old)


def test_a_symlink_loop_is_outside(tmp_path):
    os.symlink("loop", tmp_path / "loop")
    with pytest.raises(RunError, match="'loop/x' resolves outside the run folder"):
        runio.inside(tmp_path, "loop/x", "src")


def test_any_other_digest_fails(tmp_path):
    (tmp_path / "n").write_bytes(b"n")
    for recorded in ("0" * 64, "f" * 64, hashlib.sha256(b"m").hexdigest()):
        with pytest.raises(RunError, match="does not match its checksum in src"):
            verify_checksums(tmp_path, {"n": recorded}, "src")


def test_writable_dir_names_the_os_reason(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match=r"cannot create the folder \(Not a directory\); "):
        writable_dir(tmp_path / "f" / "sub")


def test_lock_is_not_inherited_across_exec(tmp_path):
    with RunLock(tmp_path) as lock:
        assert fcntl.fcntl(lock._fd, fcntl.F_GETFD) & fcntl.FD_CLOEXEC
