"""The physical evacuation env's rules one by one: its config bounds and their messages,
the velocity it observes, the near-danger cost's formula, and where a random threat may
start."""

from __future__ import annotations

import numpy as np
import pytest

from mjrescue.envs.evacuation.physical import EvacuationConfig, EvacuationParallelEnv
from mjrescue.models.evacuation.grid import rect_fits


@pytest.mark.parametrize("kw, needle", [
    (dict(agent_radius=0.25), r"agent_radius must be in \(0, 0.2\]"),
    (dict(agent_radius=0.0), "agent_radius must be a finite number > 0"),
    (dict(n_agents=0), r"n_agents must be an integer in \[1, 64\]"),
    (dict(n_agents=65), r"n_agents must be an integer in \[1, 64\]"),
    (dict(max_speed=30.0), r"keep max_speed <= 7\.5"),     # 0.5 x 0.15 m / 0.01 s
    (dict(max_speed=30.0, agent_radius=0.1), r"keep max_speed <= 5"),
])
def test_config_bounds_name_the_limit(kw, needle):
    with pytest.raises(ValueError, match=needle):
        EvacuationConfig(**kw)


def test_limits_themselves_are_allowed():
    EvacuationConfig(agent_radius=0.2, max_speed=10.0, n_agents=1)
    EvacuationConfig(n_agents=64, layout="airport_pier")


def test_observed_velocity_is_over_max_speed():
    """Observation entries 3-4: the robot's velocity over ``max_speed`` (clipped to
    [-1, 1] with the rest)."""
    env = EvacuationParallelEnv(layout="simple", max_speed=2.0)
    env.reset(seed=0)
    env.data.qvel[env.index.agent_qvel[0]] = (1.5, -0.5)
    o = env._observe(0)
    np.testing.assert_allclose(o[3:5], [0.75, -0.25], rtol=1e-6)
    env.data.qvel[env.index.agent_qvel[0]] = (-5.0, 1.0)
    np.testing.assert_allclose(env._observe(0)[3:5], [-1.0, 0.5], rtol=1e-6)
    env.close()


def test_near_danger_cost_falls_linearly_over_the_band():
    """``reward_near = k_near * max(0, 1 - d / near_band)``, ``d`` the distance of the
    robot's centre to the nearest danger area (the env's manual)."""
    env = EvacuationParallelEnv(layout="simple", near_band=0.8, k_near=-0.5, start_jitter=0.0)
    env.reset(seed=0)
    r = env._danger_rects()[0]
    for gap in (0.1, 0.3, 0.6, 1.2):
        env.reset(seed=0)
        pos = env.positions().copy()
        pos[0] = (r[0] - gap, (r[1] + r[3]) / 2)  # left of the danger area, level with it
        env.set_positions(pos)
        _, _, _, _, info = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        d = float(np.linalg.norm(env.danger_offset[0]))
        assert d == pytest.approx(gap, abs=0.02)
        assert info["agent_0"]["reward_near"] == pytest.approx(-0.5 * max(0.0, 1 - d / 0.8))
    env.close()


class _Enumerate:
    """A generator stand-in whose ``integers(n)`` returns 0, 1, 2, ... in turn."""

    def __init__(self):
        self.k = -1

    def integers(self, n):
        self.k += 1
        return self.k


def test_a_random_threat_starts_a_cell_clear_of_starts_and_exits():
    """A random threat starts where it fits and where its danger area (the rectangle
    widened by its margin), grown by one more cell, holds no start cell and no exit
    cell; every such place is a candidate."""
    env = EvacuationParallelEnv(layout="airport_pier")
    env.reset(seed=0)
    g = env.grid
    moving = [m for m in env._moving if m.kind == "random"]
    assert moving
    keep = [tuple(int(v) for v in s) for s in g.starts] + \
        [(int(x), int(y)) for y, x in np.argwhere(g.exits)]
    for m in moving:
        want = set()
        for y in range(g.ny):
            for x in range(g.nx):
                lo_x, hi_x = x - m.margin - 1, x + m.w - 1 + m.margin + 1
                lo_y, hi_y = y - m.margin - 1, y + m.h - 1 + m.margin + 1
                if rect_fits(g.blocked, x, y, m.w, m.h) and not any(
                        lo_x <= kx <= hi_x and lo_y <= ky <= hi_y for kx, ky in keep):
                    want.add((x, y))
        rng = _Enumerate()
        got = set()
        while True:
            try:
                got.add(tuple(int(v) for v in env._random_threat_start(m, rng)))
            except IndexError:
                break
        assert got == want and len(want) > 10
    env.close()


def test_static_danger_is_the_core_and_a_one_cell_ring():
    """The study: a threat of 2 x 3 cells, "one cell around it is the danger area"."""
    env = EvacuationParallelEnv(layout="simple")
    env.reset(seed=0)
    (t,) = [t for t in env.scene.threats if t.motion.kind == "static"]
    assert (2 * t.half_x, 2 * t.half_y, t.danger_margin) == (2.0, 3.0, 1.0)
    np.testing.assert_allclose(env._danger_rects()[0],
                               [t.x - 2.0, t.y - 2.5, t.x + 2.0, t.y + 2.5])
    env.close()


def test_episode_metrics_come_on_the_last_step_only():
    env = EvacuationParallelEnv(layout="simple", max_steps=5)
    env.reset(seed=0)
    for k in range(1, 6):
        _, _, term, trunc, info = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        assert all(("episode_metrics" in i) == (k == 5) for i in info.values()), k
    assert all(trunc.values()) and not any(term.values())
    env.close()
