"""The trainer learns what it learned before it was made faster: for a fixed seed, short
runs of ``mjrescue train`` (PPO and DDQN on the batched formation copies, a random-world
preset, the one-env-per-copy VecEnv of the smoke preset; evaluations and checkpoints in
between) end with the parameters of ``tests/data/trainer_reference_params.npz``, bit for
bit on the machine that recorded them.

The file was recorded from the trainer before its speed work (commit 5664227) with
``python tests/platform/test_same_learning.py record``; it names that machine (CPU,
torch, numpy). On another machine torch's CPU kernels may round differently, so there
the parameters are held to a tolerance instead of to the bit (and the test says so).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "data" / "trainer_reference_params.npz"

#: name -> (preset, algo, timesteps, hp overrides, env overrides, eval/checkpoint every)
CASES = {
    "ppo_exp2": ("formation-exp2", "ppo", 1152, {"n_steps": 16}, {"max_steps": 40}, 384),
    "ddqn_exp7": ("formation-exp7", "ddqn", 720,
                  {"learning_starts": 96, "target_update_interval": 100}, {"max_steps": 30},
                  240),
    "ppo_exp9": ("formation-exp9", "ppo", 768, {"n_steps": 16}, {"max_steps": 40}, 384),
    "ppo_smoke": ("formation-smoke", "ppo", 576, {"n_steps": 32}, {"max_steps": 40}, 288),
}


def machine() -> str:
    import platform

    import torch
    from mjrescue.train.runio import cpu_model

    return f"{cpu_model()} | {platform.machine()} | torch {torch.__version__} | " \
        f"numpy {np.__version__}"


def train_case(name: str, out: Path) -> dict[str, np.ndarray]:
    from mjrescue.train import trainer
    from mjrescue.train.factory import load_model

    preset, algo, steps, hp, env, every = CASES[name]
    extra = {}
    if preset.startswith("formation-exp"):
        # the study presets as they were when the reference was recorded: formation_v0,
        # PPO on the 8 batched copies with two separate networks, unscaled returns
        extra = dict(env_id="pz:formation_v0", n_copies=8)
        if algo == "ppo":
            hp = {**hp, "shared_trunk": False, "clip_range_vf": None, "vec_normalize": False}
    cfg = trainer.resolve_config(preset, out, algo=algo, timesteps=steps, seed=3,
                                 eval_every=every, eval_episodes=3, checkpoint_every=every,
                                 progress=False, hp_overrides=hp, env_overrides=env, **extra)
    trainer.train(cfg)
    model = load_model(algo, out / "model.zip", trust=True)
    return {f"{name}/{k}": v.detach().cpu().numpy().copy()
            for k, v in model.policy.state_dict().items()}


@pytest.mark.parametrize("name", sorted(CASES))
def test_same_parameters_as_before(name, tmp_path):
    with np.load(DATA, allow_pickle=False) as z:
        ref = {k: z[k] for k in z.files if k.startswith(f"{name}/")}
        recorded_on = str(z["machine"])
    got = train_case(name, tmp_path / name)
    assert ref.keys() == got.keys()
    exact = recorded_on == machine()
    for k in ref:
        if exact:
            assert np.array_equal(ref[k], got[k]), \
                f"{k}: not the parameters the trainer learned before (recorded on this machine)"
        else:  # pragma: no cover - another CPU or torch: rounding may differ
            np.testing.assert_allclose(got[k], ref[k], rtol=1e-3, atol=1e-5,
                                       err_msg=f"{k} (recorded on {recorded_on})")


def record() -> None:  # pragma: no cover - run by hand, with the code to be matched
    import tempfile

    arrays: dict[str, np.ndarray] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in CASES:
            arrays.update(train_case(name, Path(tmp) / name))
    np.savez_compressed(DATA, machine=np.array(machine()), **arrays)
    print(json.dumps({"file": str(DATA), "arrays": len(arrays), "machine": machine()}))


if __name__ == "__main__":  # pragma: no cover
    if sys.argv[1:] == ["record"]:
        record()
