"""Every study preset, built as ``mjrescue train`` builds it (the trainer's config, the
factory's VecEnv and learner), read back from the built objects: the network's layers,
sizes and activations, the learner's hyper-parameters and the env's settings, against
the values the studies state.

Sources of the expected values (typed here, never imported from the code under test):

- formation: seed ``002`` (the formation thesis), section 3.6.1 (DDQN: lr 5e-4, gamma
  0.99, replay 50 000, batch 32, one hidden layer of 64 tanh, 5 actions), 3.6.2 (PPO:
  l = 2048, K = 2, lambda = 1, eps = 0.15, c1 = 0.5, c2 = 0.1, lr 5e-4, gamma 0.99, two
  hidden layers of 64 tanh, the policy and value networks "only had different output
  layers": one trunk, 2 continuous outputs; PPO2 clips the value with the same eps),
  3.8 (DDQN with no hidden layer), tables 3.1 and 3.2; OpenAI Baselines'
  ``deepq.learn`` defaults for what the thesis leaves to them (``shared/reference/
  formation.md``: learning_starts 1000, target update 500, exploration 0.1 to 0.02,
  train_freq 1), counted in steps of the thesis' one 3-robot env, i.e. 3 transitions
  (agent-steps) per step and gradient step: 3000 and 1500 agent-steps;
- evacuation (physical layer): the study's simple room (10 x 10 m) and two
  collaborating agents (seed ``001``, ``shared/reference/evacuation.md``); the PPO
  settings are the preset's own, stated in its module (the study learns tabular);
- rescue city: the study's map (seed ``000``: 740 buildings, 72 civilians, 3 fire
  points, 5 brigades, 300 cycles, 8 behaviours); PPO and DQN settings are the preset's
  own, stated in :mod:`mjrescue.train.presets.rescue`.

The env id is read from the preset (a new version of a task keeps this test).
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import torch as th

from mjrescue.train import factory, registry
from mjrescue.train.run_config import resolve_config

#: Table 3.1 and 3.2: id -> (fixed obstacles, fixed start/goal, k_ARG, k_GRG, k_OC, k_FD)
THESIS_TABLE = {1: (True, True, 100, 0, 0, 0), 2: (True, True, 0, 100, 0, 0),
                3: (True, True, 0, 100, 0.5, 0), 4: (True, True, 0, 100, 1.5, 0),
                5: (True, True, 0, 100, 0, 0.25), 6: (True, True, 0, 100, 0, 1),
                7: (True, True, 0, 100, 0.5, 0.5), 8: (True, False, 0, 100, 0.5, 0.5),
                9: (False, False, 0, 100, 0.5, 0.5), 10: (True, True, 0, 100, 0.5, 0.5),
                11: (True, False, 0, 100, 0.5, 0.5)}

THESIS_PPO = {"n_epochs": 2, "gae_lambda": 1.0, "clip_range": 0.15, "vf_coef": 0.5,
              "ent_coef": 0.1, "learning_rate": 5e-4, "gamma": 0.99,
              "rollout_env_steps": 2048, "minibatches": 4}
THESIS_DQN = {"learning_rate": 5e-4, "gamma": 0.99, "buffer_size": 50_000, "batch_size": 32,
              "learning_starts": 3 * 1000, "target_update_interval": 3 * 500,
              "exploration_fraction": 0.1, "exploration_final_eps": 0.02, "train_freq": 1}
EVAC_PPO = {"n_steps": 256, "batch_size": 512, "n_epochs": 4, "learning_rate": 1e-4,
            "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.1, "ent_coef": 0.0,
            "log_std_init": -1.0, "rollout_agent_steps": 2048}
RESCUE_PPO = {"n_steps": 120, "batch_size": 300, "gamma": 0.99, "learning_rate": 3e-4,
              "ent_coef": 0.01, "n_epochs": 5}
RESCUE_DQN = {"learning_rate": 5e-4, "buffer_size": 50_000, "learning_starts": 1000,
              "batch_size": 64, "gamma": 0.99, "train_freq": 4,
              "target_update_interval": 1000, "exploration_fraction": 0.3}
RESCUE_MAP = {"n_buildings": 740, "n_civilians": 72, "n_ignitions": 3, "n_brigades": 5,
              "n_cycles": 300}


def _tanh_mlp(n_in, sizes, act=th.nn.Tanh):
    out, prev = [], n_in
    for s in sizes:
        out += [("Linear", prev, s), (act.__name__,)]
        prev = s
    return out


def _layers(seq) -> list[tuple]:
    out = []
    for m in seq:
        if isinstance(m, th.nn.Linear):
            out.append(("Linear", m.in_features, m.out_features))
        else:
            out.append((type(m).__name__,))
    return out


def _formation_cases():
    for exp, (fo, fs, ka, kg, ko, kf) in THESIS_TABLE.items():
        env = dict(n_agents=3, obstacle_coverage=0.11, random_obstacles=not fo,
                   random_start_goal=not fs, k_arg=ka, k_grg=kg, k_oc=ko, k_fd=kf)
        algos = ("ddqn",) if exp >= 10 else ("ppo", "ddqn", "dqn")
        for algo in algos:
            yield pytest.param(f"formation-exp{exp}", algo, dict(
                env=dict(env, discrete=algo != "ppo"), hidden=[] if exp >= 10 else [64],
                default=algo == ("ddqn" if exp >= 10 else "ppo")),
                id=f"formation-exp{exp}-{algo}")


CASES = [*_formation_cases(),
         pytest.param("evacuation-ppo", "ppo", dict(env=dict(layout="simple", n_agents=2,
                                                             k_death=-20.0, guidance=True),
                                                    default=True), id="evacuation-ppo"),
         pytest.param("evacuation-ppo-unguided", "ppo",
                      dict(env=dict(layout="simple", n_agents=2, k_death=-20.0,
                                    guidance=False), default=True),
                      id="evacuation-ppo-unguided"),
         pytest.param("rescue-ppo", "ppo", dict(env=RESCUE_MAP, default=True), id="rescue-ppo"),
         pytest.param("rescue-dqn", "dqn", dict(env=RESCUE_MAP, default=True), id="rescue-dqn")]


#: The presets' default budgets (agent-steps) and env copies, as their modules state them.
BUDGETS = {"formation": (300_000, 8, "batched"), "evacuation": (150_000, 4, "parallel"),
           "rescue": (50_000, 1, "parallel")}


def _built(name: str, algo: str):
    preset = registry.get_preset(name)
    cfg = resolve_config(name, "unused", algo=algo)
    venv = factory.make_train_vec(preset, cfg.n_copies, cfg.env_kwargs)
    model = factory.new_model(cfg.algo, cfg.algo_kwargs, venv, seed=0)
    return preset, cfg, venv, model


def test_every_study_preset_is_in_the_table():
    registry.load_presets()
    study = {n for n, p in registry.PRESETS.items() if "smoke" not in p.tags}
    assert study == {c.values[0] for c in CASES}
    for c in CASES:
        name, algo, exp = c.values
        assert (registry.get_preset(name).algo == algo) == exp["default"], c.id


@pytest.mark.parametrize("name, algo, expect", CASES)
def test_the_built_learner_and_env_are_the_studys(name, algo, expect):
    preset, cfg, venv, model = _built(name, algo)
    steps, copies, vec = BUDGETS[name.split("-")[0]]
    assert (preset.timesteps, cfg.timesteps, preset.n_copies, preset.vec) == (
        steps, steps, copies, vec)
    try:
        env = venv.envs[0]
        config = env.config
        for k, v in expect["env"].items():
            assert getattr(config, k) == v, (name, k)
        n_obs = venv.observation_space.shape[0]
        if name.startswith("formation"):
            _check_formation(preset, venv, model, algo, expect, n_obs)
        elif name.startswith("evacuation"):
            _check_evacuation(env, venv, model, n_obs)
        else:
            _check_rescue(env, venv, model, algo, n_obs)
    finally:
        venv.close()


def _check_formation(preset, venv, model, algo, expect, n_obs):
    assert preset.env_id.startswith("pz:formation_v")
    assert venv.n_agents == 3  # the study's three agents, one shared model
    if algo == "ppo":
        t = THESIS_PPO
        assert isinstance(venv.action_space, gymnasium.spaces.Box)
        assert venv.action_space.shape == (2,)
        # one trunk of two 64-unit tanh layers; policy and value differ in their outputs
        assert model.policy.share_features_extractor
        assert _layers(model.policy.features_extractor.net) == [("Flatten",)] + \
            _tanh_mlp(n_obs, [64, 64])
        ext = model.policy.mlp_extractor
        assert _layers(ext.policy_net) == [] and _layers(ext.value_net) == []
        assert _layers([model.policy.action_net]) == [("Linear", 64, 2)]
        assert _layers([model.policy.value_net]) == [("Linear", 64, 1)]
        assert model.clip_range_vf(1.0) == t["clip_range"]
        assert model.n_epochs == t["n_epochs"]
        assert model.gae_lambda == t["gae_lambda"]
        assert model.clip_range(1.0) == t["clip_range"]
        assert model.vf_coef == t["vf_coef"]
        assert model.ent_coef == t["ent_coef"]
        assert model.learning_rate == t["learning_rate"]
        assert model.lr_schedule(1.0) == t["learning_rate"]
        assert model.gamma == t["gamma"]
        # l = 2048 steps of the three-robot env per update, over the env copies
        assert model.n_steps * venv.n_copies == t["rollout_env_steps"]
        assert model.batch_size * t["minibatches"] == model.n_steps * venv.num_envs
        return
    t = THESIS_DQN
    assert venv.action_space == gymnasium.spaces.Discrete(5)
    assert type(model).__name__ == ("DoubleDQN" if algo == "ddqn" else "DQN")
    hidden = expect["hidden"]
    for net in (model.q_net.q_net, model.q_net_target.q_net):
        assert _layers(net) == _tanh_mlp(n_obs, hidden) + [("Linear", (hidden or [n_obs])[-1],
                                                            5)]
    for k in ("learning_rate", "gamma", "buffer_size", "batch_size", "learning_starts",
              "target_update_interval", "exploration_fraction", "exploration_final_eps"):
        assert getattr(model, k) == t[k], k
    assert model.train_freq.frequency == t["train_freq"]
    assert model.exploration_initial_eps == 1.0
    # one gradient step per step of each env copy (the thesis: one per env step)
    assert model.gradient_steps == venv.n_copies


def _check_evacuation(env, venv, model, n_obs):
    t = EVAC_PPO
    assert (env.scene.arena.width, env.scene.arena.height) == (10.0, 10.0)
    assert venv.n_agents == 2
    ext = model.policy.mlp_extractor
    assert _layers(ext.policy_net) == _tanh_mlp(n_obs, [64, 64])
    assert _layers(ext.value_net) == _tanh_mlp(n_obs, [64, 64])
    assert _layers([model.policy.action_net]) == [("Linear", 64, 2)]
    np.testing.assert_array_equal(model.policy.log_std.detach().numpy(),
                                  [t["log_std_init"]] * 2)
    for k in ("n_steps", "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda",
              "ent_coef"):
        assert getattr(model, k) == t[k], k
    assert model.clip_range(1.0) == t["clip_range"]
    assert model.n_steps * venv.num_envs == t["rollout_agent_steps"]


def _check_rescue(env, venv, model, algo, n_obs):
    sim = env.sim
    assert len(sim.ordinary) == RESCUE_MAP["n_buildings"]
    assert venv.action_space == gymnasium.spaces.Discrete(8)  # the eight behaviours
    assert venv.num_envs == RESCUE_MAP["n_brigades"]  # one slot per brigade, shared
    if algo == "ppo":
        t = RESCUE_PPO
        ext = model.policy.mlp_extractor
        assert _layers(ext.policy_net) == _tanh_mlp(n_obs, [64, 64])
        assert _layers(ext.value_net) == _tanh_mlp(n_obs, [64, 64])
        assert _layers([model.policy.action_net]) == [("Linear", 64, 8)]
        for k, v in t.items():
            assert getattr(model, k) == v, k
        return
    t = RESCUE_DQN
    assert _layers(model.q_net.q_net) == _tanh_mlp(n_obs, [64, 64], th.nn.ReLU) + [
        ("Linear", 64, 8)]
    for k, v in t.items():
        got = model.train_freq.frequency if k == "train_freq" else getattr(model, k)
        assert got == v, k
