"""Bounded configs, and physics that stays in its world."""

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


@pytest.mark.parametrize("module,kw,needle", [
    ("formation_v0", {"formation_spacing": 0.15, "agent_radius": 0.6}, "cannot start"),
    ("formation_v0", {"formation": "diamond", "n_agents": 16, "formation_spacing": 0.1},
     "cannot start"),
    ("formation_v0", {"agent_gear": 1000.0}, "pass through walls"),
    ("formation_v0", {"arena_size": 1e6}, "arena_size must be <="),
    ("formation_v0", {"arena_size": 200.0}, "arena_size must be <="),
    ("formation_v0", {"render_size": (100_000, 10)}, "render_size"),
    ("formation_v0", {"max_steps": 10**9}, "max_steps must be <="),
    ("evacuation_v0", {"max_speed": 30.0}, "pass through walls"),
    ("evacuation_grid_v0", {"n_agents": 10**6}, "n_agents must be <="),
    ("evacuation_grid_v0", {"render_cell_px": 100_000}, "render_cell_px must be <="),
    ("rescue_city_v0", {"n_refuges": 10_000}, "n_refuges must be <="),
    ("rescue_city_v0", {"n_buildings": 10**6}, "n_buildings must be <="),
    ("rescue_city_v0", {"n_brigades": 1000}, "n_brigades must be <="),
])
def test_configs_are_bounded_and_physically_valid(module, kw, needle):
    """Sizes that would spin, exhaust memory or crash MuJoCo, overlapping spawns and
    speeds that tunnel through walls: a ValueError naming the field, at once."""
    import time

    import mjrescue.envs as menvs

    t0 = time.time()
    with pytest.raises(ValueError, match=needle):
        menvs.PARALLEL_ENVS[module].parallel_env(**kw)
    assert time.time() - t0 < 5


def test_evacuation_starts_never_overlap():
    """Start jitter never makes two robots overlap (it shrinks for such a draw)."""
    from mjrescue.envs import evacuation_v0

    env = evacuation_v0.parallel_env(n_agents=4, agent_radius=0.18)
    for seed in range(40):
        env.reset(seed=seed)
        p = env.positions()
        d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
        assert d[~np.eye(4, dtype=bool)].min() > 2 * 0.18


def test_robot_leaving_the_world_is_a_physics_error():
    from mjrescue.envs import evacuation_v0

    env = evacuation_v0.parallel_env(n_agents=2)
    env.reset(seed=0)
    env.data.qpos[env.index.agent_qpos[1]] = (-5.0, 3.0)  # as if it tunnelled out
    with pytest.warns(RuntimeWarning, match="left the world"):
        _, _, _, trunc, info = env.step({a: np.zeros(2) for a in env.agents})
    assert all(trunc.values()) and "left the world" in info["agent_0"]["physics_error"]
