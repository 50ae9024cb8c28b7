"""The reliability tests' shared run: a small finished PPO run."""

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


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small finished PPO run (normalized observations) written by the trainer."""
    from mjrescue.train import trainer

    out = tmp_path_factory.mktemp("run") / "ppo"
    trainer.train(trainer.resolve_config(
        "formation-smoke", out, timesteps=128, checkpoint_every=64, eval_every=128,
        eval_episodes=1, progress=False, normalize=True, env_overrides={"max_steps": 20},
        hp_overrides={"n_steps": 32}))
    return out
