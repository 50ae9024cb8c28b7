"""Reward terms reach the return: in every env, each reward term switched on alone (its
weight as the env's default, every other weight 0) makes the episode return exactly the
sum of what ``info`` reports for that term, and that sum is not zero (the episode
triggers it). A term reported in ``info`` but left out of the reward, or paid without
being reported, fails here."""

from __future__ import annotations

import numpy as np
import pytest

from mjrescue.agents.controllers import get_controller
from mjrescue.envs import evacuation_grid_v0, evacuation_v0, formation_v0, rescue_city_v0


def _episode(env, act, seed, terms):
    """Per agent: the summed step rewards and the summed ``info`` of each term."""
    obs, _ = env.reset(seed=seed)
    ret = {a: 0.0 for a in env.possible_agents}
    got = {a: dict.fromkeys(terms, 0.0) for a in env.possible_agents}
    while env.agents:
        obs, rew, _, _, info = env.step(act(env, obs))
        for a, r in rew.items():
            ret[a] += r
            for k in terms:
                got[a][k] += info[a][k]
    return ret, got


def _check_alone(make, weights, term_of, act, seeds=(0,)):
    """Each weight on alone: the return is the sum of its term's info, the other terms
    report 0, and some seed of ``seeds`` triggers it."""
    terms = sorted(set(term_of.values()))
    for w, value in weights.items():
        env = make(**{k: (value if k == w else 0.0) for k in weights})
        fired = False
        for seed in seeds:
            ret, got = _episode(env, act, seed, terms)
            for a in env.possible_agents:
                assert ret[a] == pytest.approx(got[a][term_of[w]], rel=1e-9, abs=1e-9), (w, a)
                for k in terms:
                    if k != term_of[w]:
                        assert got[a][k] == 0.0, (w, k)
            if any(got[a][term_of[w]] != 0.0 for a in env.possible_agents):
                fired = True
                break
        env.close()
        assert fired, f"{w}: no episode of seeds {seeds} triggered {term_of[w]}"


def test_formation_terms():
    weights = {"k_arg": 100.0, "k_grg": 100.0, "k_oc": 0.5, "k_fd": 0.5}
    term_of = {"k_arg": "reward_arg", "k_grg": "reward_grg", "k_oc": "reward_oc",
               "k_fd": "reward_fd"}
    ctl = {}

    def act(env, obs):
        if env.steps == 0:
            ctl["bb"] = get_controller("bb", env)
        return ctl["bb"](obs)

    _check_alone(lambda **w: formation_v0.parallel_env(**w), weights, term_of, act)


def _grid_policy(kind):
    from mjrescue.agents.evacuation.oracle import optimal_actions

    def act(env, obs):
        sim = env._sim
        if kind == "random":
            return {a: int(env.np_random.integers(8)) for a in env.agents}
        table = optimal_actions(env.task.grid)  # (ny, nx, 8): moves on a shortest path
        out = {}
        for a in env.agents:
            x, y = sim.pos[env.possible_agents.index(a)]
            out[a] = int(np.argmax(table[y, x]))
        return out

    return act


def test_evacuation_grid_terms():
    weights = {"step_reward": -1.0, "exit_reward": 100.0}
    term_of = {"step_reward": "reward_step", "death_reward": "reward_death",
               "exit_reward": "reward_exit"}
    make = lambda **w: evacuation_grid_v0.parallel_env(layout="simple", death_reward=0.0,  # noqa: E731
                                                       **w)
    _check_alone(make, weights, term_of, _grid_policy("oracle"))
    # a death needs a walk into the danger: random moves, with the exit paying nothing
    make = lambda **w: evacuation_grid_v0.parallel_env(layout="complex", max_steps=400,  # noqa: E731
                                                       step_reward=0.0, exit_reward=0.0, **w)
    _check_alone(make, {"death_reward": -100.0}, term_of, _grid_policy("random"),
                 seeds=range(20))


def _toward_danger(env, obs):
    """Each robot heads for the centre of the nearest danger area."""
    rects = env._danger_rects()
    out = {}
    for a in env.agents:
        p = env.positions()[env.agent_id[a]]
        c = np.stack([(rects[:, 0] + rects[:, 2]) / 2, (rects[:, 1] + rects[:, 3]) / 2], 1)
        d = c[np.argmin(np.linalg.norm(c - p, axis=1))] - p
        out[a] = (d / max(np.linalg.norm(d), 1e-9)).astype(np.float32)
    return out


def test_physical_evacuation_terms():
    """Progress, the exit's reward and the step cost on the guide's way out; the near-danger
    cost, a death and the danger penalty on a walk into the threat."""
    weights = {"k_progress": 1.0, "k_exit": 10.0, "k_step": -0.01}
    term_of = {"k_progress": "reward_progress", "k_exit": "reward_exit",
               "k_death": "reward_death", "k_danger": "reward_death",
               "k_step": "reward_step", "k_near": "reward_near"}
    zero = {"k_death": 0.0, "k_danger": 0.0, "k_near": 0.0}
    ctl = {}

    def guide(env, obs):
        if env.steps == 0:
            ctl["g"] = get_controller("evac_guide", env)
        return ctl["g"](obs)

    _check_alone(lambda **w: evacuation_v0.parallel_env(layout="simple", **zero, **w),
                 weights, term_of, guide)
    base = {"k_progress": 0.0, "k_exit": 0.0, "k_step": 0.0}
    _check_alone(lambda **w: evacuation_v0.parallel_env(layout="simple", k_danger=0.0,
                                                        max_steps=200, **base, **w),
                 {"k_death": -10.0, "k_near": -0.05}, term_of, _toward_danger)
    _check_alone(lambda **w: evacuation_v0.parallel_env(layout="simple", danger_rule="penalty",
                                                        k_death=0.0, k_near=0.0,
                                                        max_steps=200, **base, **w),
                 {"k_danger": -5.0}, term_of, _toward_danger)


def test_rescue_city_terms():
    weights = {"building_penalty": 1.0, "civilian_penalty": 10.0}
    term_of = {"building_penalty": "reward_buildings", "civilian_penalty": "reward_civilians"}

    def act(env, obs):
        return {a: int(env.np_random.integers(8)) for a in env.agents}

    _check_alone(lambda **w: rescue_city_v0.parallel_env(**w), weights, term_of, act)
