"""The command line: bad input in one line."""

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


@pytest.mark.parametrize("argv,code,needle", [
    (["train", "formation-smoke", "--set", "obstacle_coverage=abc"], 2, "obstacle_coverage"),
    (["train", "formation-smoke", "--set", "discrete=perhaps"], 2, "true or false"),
    (["train", "evacuation-ppo", "--set", "layout=[1]"], 2, "layout"),
    (["train", "formation-smoke", "--hp", "nonsense=1"], 2, "not a hyper-parameter"),
    (["train", "formation-smoke", "--hp", "n_steps=0"], 2, "n_steps"),
    (["train", "formation-smoke", "--set", "render_size=1,2,3"], 2, "render_size"),
    (["video", "formation-smoke", "--controller", "zero", "--out", "OUT/v.txt"], 2, ".mp4"),
    (["video", "formation-smoke", "--controller", "zero", "--out", "OUT"], 2, "a folder"),
    (["train", "formation-smoke", "--out", "FILE"], 2, "is a file"),
    (["train", "formation-smoke", "--out", "FILE/sub"], 2, "cannot create"),
    (["sweep", "formation-smoke", "--backend", "ray", "--address", "127.0.0.1:1",
      "--seeds", "1", "--timesteps", "64"], 1, "no Ray cluster"),
])
def test_cli_errors_are_one_line(tmp_path, capsys, argv, code, needle):
    (tmp_path / "FILE").write_text("x")
    argv = [a.replace("OUT", str(tmp_path)).replace("FILE", str(tmp_path / "FILE"))
            for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "run")]
    import time

    t0 = time.time()
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == code and len(err) == 1 and needle in err[0], err
    assert "Traceback" not in err[0] and time.time() - t0 < 30


def test_set_discrete_false_is_a_bool(tmp_path):
    from mjrescue.train import trainer

    for text, want in (("False", False), ("no", False), ("0", False), ("TRUE", True),
                       ("yes", True), ("1", True)):
        cfg = trainer.resolve_config("formation-smoke", tmp_path, env_overrides={"discrete": text})
        assert cfg.env_kwargs["discrete"] is want
    cfg = trainer.resolve_config("formation-smoke", tmp_path,
                                 env_overrides={"render_size": "(64, 48)", "max_steps": "1e2",
                                                "arena_size": "8"},
                                 hp_overrides={"n_steps": "64", "gamma": "0.9",
                                               "normalize_advantage": "false"})
    assert cfg.env_kwargs["render_size"] == (64, 48) and cfg.env_kwargs["max_steps"] == 100
    assert cfg.env_kwargs["arena_size"] == 8.0 and cfg.algo_kwargs["n_steps"] == 64
    assert cfg.algo_kwargs["normalize_advantage"] is False


def test_make_config_refuses_wrong_types():
    from mjrescue.envs.formation_v0 import parallel_env

    with pytest.raises(ValueError, match="discrete must be true or false, got 'False'"):
        parallel_env(discrete="False")
    with pytest.raises(ValueError, match="n_agents must be an integer"):
        parallel_env(n_agents=3.5)
    assert parallel_env(render_size=[64, 48]).config.render_size == (64, 48)


def test_debug_shows_the_traceback(tmp_path):
    with pytest.raises(ValueError, match="obstacle_coverage"):
        main(["--debug", "train", "formation-smoke", "--set", "obstacle_coverage=abc",
              "--out", str(tmp_path)])
