"""Helpers of the reliability tests: an SB3 zip's tensors, a planted pickle, run-folder copies."""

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


def _params(zip_path):
    """Every tensor of an SB3 zip's parameter files (policy and optimizer)."""
    import io

    import torch

    out = {}
    with zipfile.ZipFile(zip_path) as z:
        for name in z.namelist():
            if name.endswith(".pth") and name != "pytorch_variables.pth":
                state = torch.load(io.BytesIO(z.read(name)), weights_only=True)
                flat = state.get("state", state) if name.endswith("optimizer.pth") else state
                if name.endswith("optimizer.pth"):
                    for k, d in state["state"].items():
                        for kk, v in d.items():
                            out[f"{name}/{k}/{kk}"] = v
                else:
                    for k, v in flat.items():
                        out[f"{name}/{k}"] = v
    return out


def _max_diff(a, b) -> float:
    import torch

    assert a.keys() == b.keys()
    return max(float(torch.max(torch.abs(a[k].double() - b[k].double())))
               if a[k].numel() else 0.0 for k in a)


class _Marker:
    """Unpickled, this creates the file ``path`` (stands in for any code a pickle runs)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _payload(marker) -> dict:
    return {":type:": "<class 'x'>",
            ":serialized:": base64.b64encode(pickle.dumps(_Marker(marker))).decode()}


def _rewrite_zip(src, dst, edit) -> None:
    """Copy an SB3 zip, passing its ``data`` JSON through ``edit``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == "data":
                d = json.loads(raw)
                edit(d)
                raw = json.dumps(d).encode()
            zout.writestr(item, raw)


def _copy(run, dst):
    import shutil

    shutil.copytree(run, dst, ignore=shutil.ignore_patterns(".lock"))
    return dst
