"""The bench's ``train`` section: ``mjrescue train`` end to end against the usual chain
(Stable-Baselines3 on SuperSuit's vectorized PettingZoo env, MPE2's ``simple_spread``)
with the same learner settings, timed in interleaved rounds in one process, and where a
short run of the README's training line spends its time.

The chain is what a user would write without mjrescue (SuperSuit 3.11's documented
recipe for SB3, ``pettingzoo_env_to_vec_env_v1`` then ``concat_vec_envs_v1(...,
base_class="stable_baselines3")``): ``simple_spread`` with 3 agents, 8 copies stepped in
the process (``num_cpus=0``), 24 parameter-sharing slots as our 8 formation copies of 3
robots. The learners take our presets' settings: PPO of ``formation-exp2`` (n_steps 256
per slot, 4 minibatches of 1536, 2 epochs, 2 x 64 tanh apart for policy and value, the
study's coefficients) and, against our Double DQN of ``formation-exp7``, SB3's DQN with
the study's DQN settings and one gradient step per 3 transitions (8 per VecEnv step).
Torch has one thread in both. SuperSuit's SB3 wrapper has no ``seed`` (SB3 2.x calls
it), so the chain's learner is built unseeded and torch and NumPy are seeded first.

Each round times one of ours (``mjrescue.train.trainer.train``: the env copies and the
learner built, the run, two greedy evaluations of one episode, a checkpoint, the
model, metrics and plot written) and one of the chain (the env and the learner built,
``learn``) on the same budget of agent-steps, in alternating order; the ratios are the
medians over rounds of each round's ratio, so both runs of a round see about the same
load. Both have run once before the clock starts (the compiled kernels loaded, torch's
lazy imports made). ``..._learning_...``: ours over its ``timings.json`` ``learning_s``
(SB3's ``learn`` less our evaluations and checkpoints), the chain over ``learn``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .timing import installed, mpe2_simple_spread, smoke

#: PPO and DQN budgets in agent-steps (quick, full): PPO 4 and 20 updates of 6144
BUDGETS = {"ppo": (24_576, 122_880), "ddqn": (6_000, 24_000)}
#: interleaved rounds (quick, full)
ROUNDS = (2, 3)
#: the README's training line (measured in a fresh process)
README_LINE = ["train", "formation-exp2", "--algo", "ppo", "--timesteps", "30000",
               "--seed", "1"]


def chain_venv(n_copies: int, continuous: bool):
    """MPE2 ``simple_spread`` (N = 3) as an SB3 VecEnv through SuperSuit."""
    import supersuit as ss

    env = mpe2_simple_spread().parallel_env(N=3, continuous_actions=continuous)
    env = ss.pettingzoo_env_to_vec_env_v1(env)
    return ss.concat_vec_envs_v1(env, n_copies, num_cpus=0, base_class="stable_baselines3")


def _chain_kwargs(algo: str, n_envs: int, tiny: bool) -> dict:
    from mjrescue.train.formation_study import (DQN_BATCH_KWARGS, PPO_N_STEPS, TRAIN_COPIES,
                                                dqn_kwargs, ppo_kwargs)

    if algo == "ppo":
        kw = ppo_kwargs()
        kw["n_steps"] = 8 if tiny else PPO_N_STEPS
        kw["batch_size"] = kw["n_steps"] * n_envs // 4
        return kw
    kw = dqn_kwargs()
    kw["gradient_steps"] = DQN_BATCH_KWARGS["gradient_steps_per_copy"] * TRAIN_COPIES
    if tiny:
        kw["learning_starts"] = 48
    return kw


def run_chain(algo: str, budget: int, seed: int, tiny: bool = False) -> dict:
    """One run of the chain: ``{"steps", "wall_s", "learn_s"}``."""
    import torch
    from stable_baselines3 import DQN, PPO

    from mjrescue.train.formation_study import TRAIN_COPIES

    t0 = time.perf_counter()
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    np.random.seed(seed)
    venv = chain_venv(TRAIN_COPIES, continuous=algo == "ppo")
    cls = PPO if algo == "ppo" else DQN
    model = cls("MlpPolicy", venv, device="cpu", verbose=0,
                **_chain_kwargs(algo, venv.num_envs, tiny))
    t1 = time.perf_counter()
    model.learn(total_timesteps=budget)
    t2 = time.perf_counter()
    venv.close()
    return {"steps": int(model.num_timesteps), "wall_s": t2 - t0, "learn_s": t2 - t1}


def run_ours(algo: str, budget: int, seed: int, tiny: bool = False) -> dict:
    """One ``mjrescue train`` run (in this process): ``{"steps", "wall_s", "learn_s"}``
    (``learn_s`` from ``timings.json``; None where the trainer writes none)."""
    from mjrescue.train import trainer

    preset = "formation-exp2" if algo == "ppo" else "formation-exp7"
    hp = ({"n_steps": 8} if algo == "ppo" else {"learning_starts": 48}) if tiny else {}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = trainer.resolve_config(
            preset, Path(tmp) / "run", algo=algo, timesteps=budget, seed=seed,
            eval_every=max(budget // 2, 1), eval_episodes=1, checkpoint_every=budget,
            progress=False, hp_overrides=hp, env_overrides={"max_steps": 30} if tiny else None)
        t0 = time.perf_counter()
        trainer.train(cfg)
        wall = time.perf_counter() - t0
        run = Path(tmp) / "run"
        steps = json.loads((run / "metrics.json").read_text())["timesteps"]
        tfile = run / "timings.json"
        learn = json.loads(tfile.read_text())["learning_s"] if tfile.exists() else None
    return {"steps": int(steps), "wall_s": wall, "learn_s": learn, "n_copies": cfg.n_copies}


def readme_line(tiny: bool = False) -> dict:
    """The README's training line in a fresh process: its wall time (interpreter start and
    imports included) and, from ``timings.json``, the learning and the rest."""
    extra = ["--timesteps", "192", "--hp", "n_steps=8", "--set", "max_steps=30"] if tiny \
        else []
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "mjrescue.train.cli", *README_LINE, *extra,
               "--out", str(Path(tmp) / "run"), "--no-progress"]
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, env=env)
        out["train_readme_wall_s"] = time.perf_counter() - t0
        tfile = Path(tmp) / "run" / "timings.json"
        if tfile.exists():
            t = json.loads(tfile.read_text())
            wall = out["train_readme_wall_s"]
            out["train_readme_learning_s"] = t["learning_s"]
            out["train_readme_outside_learning_share"] = 1.0 - t["learning_s"] / wall
            out["train_readme_start_s"] = wall - t["run_s"]  # interpreter and imports
            for k in ("setup_s", "evaluation_s", "checkpoints_s", "finish_s"):
                out[f"train_readme_{k}"] = t[k]
    return out


def env_rates(steps: int, seed: int) -> dict:
    """Agent-steps/s of the two VecEnvs alone under random actions, interleaved blocks
    (medians of 3): the chain's SuperSuit ``simple_spread`` and our 8 batched formation
    copies as the trainer steps them; what the learners' rates are made of beside SB3."""
    from mjrescue.train import registry
    from mjrescue.train.factory import make_train_vec
    from mjrescue.train.formation_study import TRAIN_COPIES

    out: dict = {}
    for algo, preset, disc in (("ppo", "formation-exp2", False),
                               ("ddqn", "formation-exp7", True)):
        venvs = {"ours": make_train_vec(registry.get_preset(preset), TRAIN_COPIES,
                                        {"discrete": disc})}
        if installed("supersuit") and installed("mpe2"):
            venvs["chain"] = chain_venv(TRAIN_COPIES, continuous=not disc)
        rng = np.random.default_rng(seed)
        acts = {}
        for name, v in venvs.items():
            v.seed(seed) if name == "ours" else None
            v.reset()
            sp = v.action_space
            acts[name] = [np.array([sp.sample() for _ in range(v.num_envs)])
                          for _ in range(8)] if disc else \
                [rng.uniform(sp.low, sp.high, (v.num_envs, *sp.shape)).astype(np.float32)
                 for _ in range(8)]
        times: dict = {n: [] for n in venvs}
        for _ in range(3):
            for name, v in venvs.items():
                t0 = time.perf_counter()
                for i in range(steps):
                    v.step(acts[name][i % 8])
                times[name].append((time.perf_counter() - t0) / steps)
        for name, v in venvs.items():
            out[f"train_{algo}_{name}_env_agent_steps_per_s"] = \
                v.num_envs / statistics.median(times[name])
            v.close()
    return out


def bench_train(quick: bool, seed: int = 0) -> dict:
    from mjrescue.train import registry
    from mjrescue.train.factory import make_parallel, make_train_vec

    tiny = smoke()
    out: dict = {}
    for preset, disc in (("formation-exp2", False), ("formation-exp7", True)):
        # compile the task kernels first (one-off, cached by numba): rates of training
        p = registry.get_preset(preset)
        kw = {"max_steps": 5, "discrete": disc}
        venv = make_train_vec(p, 2, kw)
        venv.reset()
        for _ in range(3):
            venv.step(np.array([venv.action_space.sample() for _ in range(venv.num_envs)]))
        venv.close()
        env = make_parallel(p, kw)
        env.reset(seed=0)
        env.step({a: env.action_space(a).sample() for a in env.agents})
        env.close()
    chain = installed("supersuit") and installed("mpe2")
    out["train_chain_installed"] = int(chain)
    rounds = 1 if tiny else ROUNDS[not quick]
    for algo in ("ppo", "ddqn"):
        budget = 192 if tiny else BUDGETS[algo][not quick]
        run_ours(algo, 192, seed, tiny=True)  # torch's lazy imports, our first evaluation
        if chain:
            run_chain(algo, 96 if algo == "ppo" else 144, seed, tiny=True)
        mine, theirs = [], []
        for r in range(rounds):
            order = ("ours", "chain") if r % 2 == 0 else ("chain", "ours")
            for who in order:
                if who == "ours":
                    mine.append(run_ours(algo, budget, seed, tiny))
                elif chain:
                    theirs.append(run_chain(algo, budget, seed, tiny))
        key = f"train_{algo}"
        rate = [m["steps"] / m["wall_s"] for m in mine]
        out[f"{key}_agent_steps_per_s"] = statistics.median(rate)
        out[f"{key}_n_copies"] = mine[0]["n_copies"]
        out[f"{key}_batched"] = int(registry.get_preset(
            "formation-exp2" if algo == "ppo" else "formation-exp7").vec == "batched")
        out[f"{key}_budget"] = budget
        out[f"{key}_rounds"] = rounds
        learn = [m["steps"] / m["learn_s"] for m in mine if m["learn_s"]]
        if learn:
            out[f"{key}_learning_agent_steps_per_s"] = statistics.median(learn)
        if theirs:
            c_rate = [c["steps"] / c["wall_s"] for c in theirs]
            c_learn = [c["steps"] / c["learn_s"] for c in theirs]
            out[f"{key}_chain_agent_steps_per_s"] = statistics.median(c_rate)
            out[f"{key}_chain_learning_agent_steps_per_s"] = statistics.median(c_learn)
            out[f"{key}_vs_chain_ratio"] = statistics.median(
                a / b for a, b in zip(rate, c_rate))
            if learn:
                out[f"{key}_vs_chain_learning_ratio"] = statistics.median(
                    a / b for a, b in zip(learn, c_learn))
    out.update(env_rates(10 if tiny else (100 if quick else 300), seed))
    out.update(readme_line(tiny))
    return {"metrics": out, "profiles": _profiles(seed, tiny)}


def _profiles(seed: int, tiny: bool) -> dict[str, str]:
    """cProfile (own time) of a short ``mjrescue train`` run of each learner: where the
    learning loop's time goes, SB3's part and ours."""
    from .timing import profile_top

    out = {}
    for algo, budget in (("ppo", 12_288), ("ddqn", 3_000)):
        out[f"train_{algo}"] = profile_top(
            lambda a=algo, b=budget: run_ours(a, 192 if tiny else b, seed, tiny), 1, 25)
    return out
