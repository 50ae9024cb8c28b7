"""Greedy evaluation side by side: every robot of every running episode in one policy
call per step gives the same actions, trajectories and metrics as the episodes one
after the other (continuous PPO and discrete DQN, fixed and random worlds)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from mjrescue.envs.formation.env import FormationParallelEnv
from mjrescue.train.evaluation import batches_rows, env_copies, run_episode, run_episodes
from mjrescue.train.factory import SB3Policy, make_train_vec, new_model
from mjrescue.train.formation_study import (
    env_kwargs_for,
    evaluate_formation,
    formation_episodes,
    run_formation_episode,
    summarize,
)


def _untrained(algo: str, exp: int, seed: int = 0):
    """A fresh learner of the study's settings: its random weights act in every direction,
    so equal results are not the zero action's."""
    from mjrescue.train import registry

    preset = registry.get_preset(f"formation-exp{exp}")
    from mjrescue.envs.formation.env import VERSIONS
    from mjrescue.train.formation_study import VERSION

    kw = {**VERSIONS[VERSION], **env_kwargs_for(exp, algo, max_steps=40)}  # the presets' env
    venv = make_train_vec(preset, 1, {k: v for k, v in kw.items()
                                      if k in ("discrete", "max_steps")})
    try:
        hp = dict(preset.algo_kwargs[algo])
        if algo == "ppo":
            hp["n_steps"] = 8
        return new_model(algo, hp, venv, seed), kw
    finally:
        venv.close()


def _same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        va, vb = a[k], b[k]
        if isinstance(va, float) and math.isnan(va):
            assert isinstance(vb, float) and math.isnan(vb), k
        else:
            assert va == vb, (k, va, vb)


@pytest.mark.parametrize("algo,exp", [("ppo", 2), ("ddqn", 7), ("ppo", 9), ("ddqn", 8)])
def test_side_by_side_equals_one_after_the_other(algo, exp):
    model, kw = _untrained(algo, exp, seed=exp)
    pol = SB3Policy(model)
    assert batches_rows(pol)
    seeds = list(range(100, 105))
    env = FormationParallelEnv(**kw)
    one = [run_formation_episode(env, pol, s) for s in seeds]
    env.close()
    both = formation_episodes(kw, pol, seeds)
    assert len(both) == len(one)
    for a, b in zip(one, both):
        _same(a, b)
    assert {e["episode_length"] for e in one} != {0.0}
    _same(summarize(one), evaluate_formation(kw, pol, 5, 100, compare_fc=False))


def test_side_by_side_steps_each_episode_as_alone():
    """The trajectories themselves, robot by robot, with more episodes than envs (an env
    whose episode ended starts the next seed while the others run on)."""
    model, kw = _untrained("ppo", 9, seed=1)
    pol = SB3Policy(model)
    seeds = [7, 8, 9, 10, 11, 12, 13]

    class Watch:
        def __init__(self):
            self.pos = []

        def begin(self, env):
            self.pos.append(env.positions())

        def before(self, env, acts):
            pass

        def after(self, env):
            self.pos.append(env.positions())

    alone = []
    env = FormationParallelEnv(**kw)
    for s in seeds:
        w = Watch()
        run_episode(env, pol, s, watch=w)
        alone.append(np.array(w.pos))
    envs = env_copies(FormationParallelEnv(**kw), 3)  # fewer envs than episodes
    got = run_episodes(envs, pol, seeds, watch=Watch,
                       finish=lambda e, ep, w, r: np.array(w.pos))
    for a, b in zip(alone, got):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("algo,exp", [("ppo", 2), ("ddqn", 7)])
def test_a_rows_action_does_not_depend_on_the_rows_beside_it(algo, exp):
    model, kw = _untrained(algo, exp)
    pol = SB3Policy(model)
    rng = np.random.default_rng(0)
    rows = rng.standard_normal((300, model.observation_space.shape[0])).astype(np.float32)
    big = pol.act_rows(rows)
    for n in (1, 2, 3, 4, 7):  # calls of n rows: the same actions as the call of 300
        parts = [pol.act_rows(rows[i:i + n]) for i in range(0, 84, n)]
        np.testing.assert_array_equal(np.concatenate(parts), big[:84])
    # what SB3's predict computes, for a call of as many rows
    want, _ = model.predict(rows, deterministic=True)
    np.testing.assert_array_equal(big, want)
    assert not model.policy.training  # left in eval mode, as predict leaves it


def test_evacuation_side_by_side_equals_one_after_the_other():
    """The physical evacuation's evaluator (robots leave one by one: fewer rows as they
    get out) gives what its episodes give one after the other."""
    from mjrescue.train import registry
    from mjrescue.train.presets.evacuation import evaluate_evacuation

    preset = registry.get_preset("evacuation-ppo")
    kw = {**preset.env_kwargs, "max_steps": 60}
    venv = make_train_vec(preset, 1, {"max_steps": 60})
    try:
        model = new_model("ppo", {"n_steps": 8, "batch_size": 16}, venv, 3)
    finally:
        venv.close()
    pol = SB3Policy(model)
    got = evaluate_evacuation(kw, pol, 4, 20)

    class Sequential:  # the same policy without act_rows: one episode after the other
        def reset(self, env):
            pol.reset(env)

        def __call__(self, obs):
            return pol(obs)

    assert not batches_rows(Sequential())
    want = evaluate_evacuation(kw, Sequential(), 4, 20)
    _same(got, want)
