"""Typed config values (``mjrescue.envs.config``) and the run-folder checks of
``mjrescue.train.runio`` (paths, checksums, lock) on hand-built cases.

Fast (no env is built): the mutation-testing target (``make mutation``) runs this file.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Literal

import numpy as np
import pytest

from mjrescue.envs.config import coerce, field_types, make_config, parse_overrides, parse_value


@dataclasses.dataclass(frozen=True)
class Inner:
    gain: float = 1.0


@dataclasses.dataclass(frozen=True)
class Cfg:
    flag: bool = False
    count: int = 1
    rate: float = 0.5
    name: str = "a"
    size: tuple[int, int] = (1, 2)
    many: tuple[float, ...] = ()
    maybe: int | None = None
    either: int | tuple[int, str] = 1
    mode: Literal["x", "y"] = "x"
    inner: Inner = dataclasses.field(default_factory=Inner)
    extra: dict | None = None
    items: list | None = None


@pytest.mark.parametrize("text,want", [("true", True), ("True", True), ("TRUE", True),
                                       ("1", True), ("yes", True), ("YES", True), ("on", True),
                                       ("false", False), ("False", False), ("0", False),
                                       ("no", False), ("No", False), ("off", False),
                                       (" true ", True)])
def test_bools_from_text(text, want):
    assert parse_value(bool, text, "flag") is want


@pytest.mark.parametrize("text", ["", "maybe", "2", "-1", "truee", "none", "t", "y"])
def test_bool_rejects_other_text(text):
    with pytest.raises(ValueError, match=r"flag=.*must be true or false"):
        parse_value(bool, text, "flag")


def test_ints_floats_strings():
    assert parse_value(int, "42", "n") == 42 and type(parse_value(int, "42", "n")) is int
    assert parse_value(int, " -3 ", "n") == -3
    assert parse_value(int, "1e3", "n") == 1000
    assert parse_value(int, "1_000", "n") == 1000
    for bad in ("1.5", "abc", "", "inf", "nan", "1e400"):
        with pytest.raises(ValueError, match=r"n='?.*'?: must be an integer"):
            parse_value(int, bad, "n")
    assert parse_value(float, "2.5", "x") == 2.5 and parse_value(float, "3", "x") == 3.0
    assert type(parse_value(float, "3", "x")) is float
    assert parse_value(float, "-1e-3", "x") == -1e-3
    with pytest.raises(ValueError, match=r"x='abc': must be a number"):
        parse_value(float, "abc", "x")
    assert parse_value(str, " keep spaces ", "s") == " keep spaces "


def test_tuples():
    for text in ("3,4", "(3, 4)", "[3,4]", " ( 3 , 4 ) "):
        assert parse_value(tuple[int, int], text, "size") == (3, 4)
    with pytest.raises(ValueError, match="size='1,2,3': must be 2 values"):
        parse_value(tuple[int, int], "1,2,3", "size")
    with pytest.raises(ValueError, match="size="):
        parse_value(tuple[int, int], "1", "size")
    with pytest.raises(ValueError, match=r"size\[1\]='x'"):
        parse_value(tuple[int, int], "1,x", "size")
    assert parse_value(tuple[float, ...], "1,2.5,3", "many") == (1.0, 2.5, 3.0)
    assert parse_value(tuple[float, ...], "()", "many") == ()


def test_unions_literals_objects():
    assert parse_value(int | None, "none", "m") is None
    assert parse_value(int | None, "NULL", "m") is None
    assert parse_value(int | None, "7", "m") == 7
    with pytest.raises(ValueError, match="m='x': must be an integer or none"):
        parse_value(int | None, "x", "m")
    with pytest.raises(ValueError):
        parse_value(int, "none", "m")  # none only where the field is optional
    assert parse_value(int | tuple[int, str], "4", "e") == 4
    assert parse_value(int | tuple[int, str], "4,step", "e") == (4, "step")
    assert parse_value(Literal["x", "y"], "y", "mode") == "y"
    with pytest.raises(ValueError, match="mode='z'"):
        parse_value(Literal["x", "y"], "z", "mode")
    assert parse_value(Inner, '{"gain": 2}', "inner") == Inner(2.0)
    with pytest.raises(ValueError, match="must be a JSON object"):
        parse_value(Inner, "[1]", "inner")
    with pytest.raises(ValueError, match="must be a JSON object"):
        parse_value(dict, "{bad", "extra")
    assert parse_value(dict | None, '{"a": 1}', "extra") == {"a": 1}
    assert parse_value(list | None, "[1, 2]", "items") == [1, 2]
    with pytest.raises(ValueError):
        parse_value(list, '{"a": 1}', "items")
    with pytest.raises(ValueError, match="cannot be set from text"):
        parse_value(type, "x", "cls")
    assert parse_value(int, 5, "n") == 5  # an already typed value is checked, not parsed


def test_coerce():
    assert coerce(bool, np.bool_(True), "f") is True
    assert coerce(int, np.int64(3), "n") == 3 and type(coerce(int, np.int64(3), "n")) is int
    assert coerce(float, 2, "x") == 2.0 and type(coerce(float, 2, "x")) is float
    assert coerce(float, np.float32(0.5), "x") == 0.5
    assert coerce(tuple[int, int], [3, 4], "s") == (3, 4)
    assert coerce(tuple[int, int], np.array([3, 4]), "s") == (3, 4)
    assert coerce(tuple[float, ...], [1, 2], "m") == (1.0, 2.0)
    assert coerce(int | None, None, "m") is None
    assert coerce(Inner, {"gain": 3}, "i") == Inner(3.0)
    inner = Inner(4.0)
    assert coerce(Inner, inner, "i") is inner
    assert coerce(Literal["x", "y"], "x", "mode") == "x"
    for hint, bad in ((bool, "False"), (bool, 1), (bool, 0), (int, True), (int, 1.0),
                      (int, "3"), (float, True), (float, "1.0"), (str, 3),
                      (tuple[int, int], (1, 2, 3)), (tuple[int, int], "12"),
                      (tuple[int, int], (1, "a")), (int | None, "x"), (Inner, 3),
                      (Literal["x", "y"], "z")):
        with pytest.raises(ValueError, match=r"^field(\[1\])? must be"):
            coerce(hint, bad, "field")
    with pytest.raises(ValueError, match=r"field must be true or false, got 'False' \(str\)"):
        coerce(bool, "False", "field")
    assert coerce(object, "anything", "f") == "anything"


def test_make_config_and_overrides():
    cfg = make_config(Cfg, flag=np.bool_(True), count=np.int64(2), rate=1, size=[5, 6])
    assert cfg.flag is True and cfg.count == 2 and cfg.rate == 1.0 and cfg.size == (5, 6)
    assert type(cfg.rate) is float
    cfg2 = make_config(Cfg, cfg, count=9)
    assert cfg2.count == 9 and cfg2.flag is True
    with pytest.raises(ValueError, match=r"unknown Cfg key\(s\) \['nope'\]; valid keys: flag,"):
        make_config(Cfg, nope=1)
    with pytest.raises(ValueError, match="flag must be true or false"):
        make_config(Cfg, flag="False")
    with pytest.raises(TypeError, match="config must be a Cfg"):
        make_config(Cfg, Inner(), count=1)
    with pytest.raises(TypeError, match="is not a dataclass"):
        make_config(int, count=1)
    got = parse_overrides(Cfg, {"flag": "no", "count": "3", "size": "7,8", "maybe": "none"})
    assert got == {"flag": False, "count": 3, "size": (7, 8), "maybe": None}
    assert got["flag"] is False
    with pytest.raises(ValueError, match=r"unknown Cfg key\(s\) \['zz'\]"):
        parse_overrides(Cfg, {"zz": "1"})
    assert list(field_types(Cfg))[:3] == ["flag", "count", "rate"]
    assert field_types(Cfg)["size"] == tuple[int, int]


# ------------------------------------------------------------- run folder checks
def test_inside(tmp_path):
    from mjrescue.train.runio import RunError, inside

    (tmp_path / "a").mkdir()
    assert inside(tmp_path, "a/b.zip", "src") == tmp_path / "a" / "b.zip"
    assert inside(tmp_path, "x.zip", "src") == tmp_path / "x.zip"
    for bad, why in (("/etc/passwd", "points outside"), ("../x", "points outside"),
                     ("a/../../x", "points outside"), ("", "not a file name"),
                     (3, "not a file name"), (None, "not a file name"),
                     ("a\x00b", "not a file name")):
        with pytest.raises(RunError, match=f"src: file entry .*{why}"):
            inside(tmp_path, bad, "src")
    os.symlink("/tmp", tmp_path / "link")
    with pytest.raises(RunError, match="resolves outside"):
        inside(tmp_path, "link/x", "src")


def test_checksums_and_manifest(tmp_path):
    import hashlib

    from mjrescue.train.runio import (RunError, read_manifest, sha256_file, update_manifest,
                                      verify_checksums)

    (tmp_path / "m.zip").write_bytes(b"model")
    (tmp_path / "c.json").write_text("{}")
    assert sha256_file(tmp_path / "m.zip") == hashlib.sha256(b"model").hexdigest()
    assert read_manifest(tmp_path) is None
    update_manifest(tmp_path, ["m.zip", "c.json", "missing.npz"])
    sums = read_manifest(tmp_path)
    assert set(sums) == {"m.zip", "c.json"}
    assert verify_checksums(tmp_path, sums, "man", ["m.zip"]) == {"m.zip": tmp_path / "m.zip"}
    assert set(verify_checksums(tmp_path, sums, "man")) == {"m.zip", "c.json"}
    (tmp_path / "m.zip").write_bytes(b"other")
    with pytest.raises(RunError, match="m.zip does not match its checksum in man"):
        verify_checksums(tmp_path, sums, "man", ["m.zip"])
    verify_checksums(tmp_path, sums, "man", ["c.json"])  # only what is asked for
    update_manifest(tmp_path, ["m.zip"])
    verify_checksums(tmp_path, read_manifest(tmp_path), "man")
    with pytest.raises(RunError, match="no checksum for 'x.npz'"):
        verify_checksums(tmp_path, sums, "man", ["x.npz"])
    with pytest.raises(RunError, match="has no checksums"):
        verify_checksums(tmp_path, None, "man", ["m.zip"])
    (tmp_path / "c.json").unlink()
    with pytest.raises(RunError, match="does not exist"):
        verify_checksums(tmp_path, read_manifest(tmp_path), "man", ["c.json"])
    (tmp_path / "m.zip").unlink()
    update_manifest(tmp_path, ["m.zip"])  # a file that is gone leaves the manifest
    assert "m.zip" not in read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text('"x"')
    with pytest.raises(RunError, match="not a manifest"):
        read_manifest(tmp_path)
    with pytest.raises(RunError, match="outside"):
        verify_checksums(tmp_path, {"../m": "0"}, "man")


def test_lock_is_exclusive_and_released(tmp_path):
    import subprocess
    import sys

    from mjrescue.train.runio import RunError, RunLock

    lock = RunLock(tmp_path / "run").acquire()
    assert (tmp_path / "run" / ".lock").read_text().strip() == str(os.getpid())
    code = ("import sys\nfrom mjrescue.train.runio import RunLock, RunError\n"
            f"try:\n    RunLock({str(tmp_path / 'run')!r}).acquire()\nexcept RunError as e:\n"
            "    print(e); sys.exit(3)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 3 and f"in use by process {os.getpid()}" in r.stdout
    lock.release()
    lock.release()  # twice is harmless
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0
    with RunLock(tmp_path / "run"):
        with pytest.raises(RunError, match="in use"):
            with RunLock(tmp_path / "run"):  # another open file description: refused too
                pass


def test_writable_dir(tmp_path):
    from mjrescue.train.runio import writable_dir

    assert writable_dir(tmp_path / "new" / "deep") == tmp_path / "new" / "deep"
    assert (tmp_path / "new" / "deep").is_dir()
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="--out .* is a file, not a folder"):
        writable_dir(tmp_path / "f")
    with pytest.raises(ValueError, match="--x .*cannot create the folder"):
        writable_dir(tmp_path / "f" / "sub", "--x")


def test_read_json_damaged(tmp_path):
    from mjrescue.train.runio import RunError, read_json

    (tmp_path / "a.json").write_bytes(os.urandom(64) + b"\xff")
    with pytest.raises(RunError, match="a.json is corrupt"):
        read_json(tmp_path / "a.json")


def test_edge_cases_of_the_types():
    assert coerce(tuple[int], [3], "t") == (3,)
    assert parse_value(tuple[int], "3", "t") == (3,)
    got = coerce(tuple[float, ...], [1, 2, 3], "m")
    assert got == (1.0, 2.0, 3.0) and all(type(x) is float for x in got)
    assert parse_value(None | int, "5", "m") == 5
    assert parse_value(Literal["alpha", "beta"], " beta ", "mode") == "beta"
    with pytest.raises(ValueError, match=r"its type is type\)"):
        parse_value(type, "x", "cls")
    with pytest.raises(ValueError, match=r"must be a tuple tuple\[int, int\], got"):
        coerce(tuple[int, int], 5, "size")


@dataclasses.dataclass(frozen=True)
class Unresolved:
    x: "NotDefinedAnywhere" = 1  # noqa: F821 - an annotation that does not resolve


def test_unresolvable_annotations_are_not_checked():
    assert make_config(Unresolved, x="anything").x == "anything"
    assert field_types(Unresolved) == {"x": __import__("typing").Any}


def test_list_text_that_is_not_json():
    with pytest.raises(ValueError, match=r"items='\[1,': must be"):
        parse_value(list, "[1,", "items")


def test_literal_text_matches_one_value_exactly():
    # the first value is "larger" than the text: only equality may pick
    assert parse_value(Literal["zeta", "alpha"], "alpha", "mode") == "alpha"
    assert parse_value(Literal[3, 1], "1", "k") == 1
    with pytest.raises(ValueError, match="mode='b'"):
        parse_value(Literal["c", "a"], "b", "mode")


def test_coerce_a_value_of_a_union():
    assert coerce(int | None, 5, "m") == 5
    assert coerce(int | None, None, "m") is None
    assert coerce(tuple[int, int] | None, [1, 2], "size") == (1, 2)
    with pytest.raises(ValueError, match="m"):
        coerce(int | None, "x", "m")
