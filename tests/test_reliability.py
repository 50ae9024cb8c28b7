"""Run folders as a trust boundary, run locks, exact resume, typed config parsing,
bounded configs, one-line CLI errors, the env lifecycle and orphan-free workers."""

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


# ------------------------------------------------------------------ exact resume
@pytest.mark.parametrize("algo,preset,normalize", [("ppo", "formation-smoke", True),
                                                   ("dqn", "formation-smoke-discrete", False)])
def test_resume_from_a_checkpoint_equals_the_uninterrupted_run(tmp_path, monkeypatch, algo,
                                                               preset, normalize):
    """Killed right after its first checkpoint and resumed, a run ends with exactly the
    parameters (and optimizer state) of the same run uninterrupted: max abs diff 0."""
    from mjrescue.train import trainer

    kw = dict(algo=algo, timesteps=768, seed=3, checkpoint_every=256, eval_every=384,
              eval_episodes=1, progress=False, normalize=normalize,
              env_overrides={"max_steps": 40},
              hp_overrides={"n_steps": 64} if algo == "ppo" else {"learning_starts": 50})
    trainer.train(trainer.resolve_config(preset, tmp_path / "whole", **kw))

    real = trainer.Run.checkpoint

    def dies_after_first(self, model):
        rec = real(self, model)
        raise KeyboardInterrupt  # the kill, right after the checkpoint landed

    monkeypatch.setattr(trainer.Run, "checkpoint", dies_after_first)
    with pytest.raises(KeyboardInterrupt, match="--resume --out"):
        trainer.train(trainer.resolve_config(preset, tmp_path / "cut", **kw))
    monkeypatch.setattr(trainer.Run, "checkpoint", real)
    latest = json.loads((tmp_path / "cut" / "checkpoints" / "latest.json").read_text())
    assert 0 < latest["timesteps"] < 768 and not (tmp_path / "cut" / "model.zip").exists()
    trainer.resume(tmp_path / "cut", progress=False)
    a, b = _params(tmp_path / "whole" / "model.zip"), _params(tmp_path / "cut" / "model.zip")
    assert _max_diff(a, b) == 0.0
    if normalize:
        with np.load(tmp_path / "whole" / "vecnormalize.npz") as x, \
                np.load(tmp_path / "cut" / "vecnormalize.npz") as y:
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k])
