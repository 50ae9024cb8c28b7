"""One writer per run folder."""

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


def test_second_writer_of_a_run_folder_gets_the_holder_pid(tmp_path, capsys):
    from mjrescue.train.runio import RunLock

    out = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\n"
         "from mjrescue.train.runio import RunLock\n"
         f"RunLock({str(out)!r}).acquire()\nprint('held', flush=True)\ntime.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        rc = main(["train", "formation-smoke", "--timesteps", "64", "--out", str(out),
                   "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 1 and f"in use by process {holder.pid}" in err
        assert len(err.splitlines()) == 1 and not (out / "config.json").exists()
    finally:
        holder.kill()  # a kill -9: the kernel drops the lock
        holder.wait()
    with RunLock(out):
        pass
