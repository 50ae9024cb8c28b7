"""What a checkpoint must hold beside the learner so that a resume goes on exactly.

A checkpoint never touches the training: the run goes on from it as if nothing had
happened (the episodes in progress run on, no generator is reseeded), so the same seed
gives the same parameters whatever ``--checkpoint-every`` is. A resume then has to
rebuild, in a new process, everything the learner's zip does not hold:

* **the env copies** (MuJoCo state, the tasks' generators and episode counters, the
  Monitor's partial episode statistics, VecNormalize's running statistics): the
  training VecEnv is deterministic given its seed and the actions it is handed, so
  :class:`ActionLog` records every action array the learner passes to ``step`` and
  :func:`replay` rebuilds the VecEnv by seeding it as the learner did at creation
  (``VecEnv.seed(seed)``, SB3's ``set_random_seed``) and stepping it through the
  logged actions. This serializes no env object (nothing in a file is unpickled) and
  holds for every env the trainer serves, at the cost of re-stepping the envs once,
  without the learner (the env steps are a small part of a training step);
* **the generators the learner draws from**: Python's, NumPy's global one (DQN's
  exploration coin), torch's (PPO's action sampling) and the action space's (DQN's
  random actions), as JSON (:func:`rng_state`, :func:`set_rng_state`).

Hand-written because SB3 saves neither: its ``save`` keeps the learner's weights,
optimizer and counters, and its own examples resume with fresh episodes.
"""

from __future__ import annotations

import base64
import random
from pathlib import Path

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from .runio import RunError


class ActionLog(VecEnvWrapper):
    """The outermost wrapper of a training VecEnv: passes everything through and keeps
    each action array handed to ``step`` (see the module docstring)."""

    def __init__(self, venv):
        super().__init__(venv)
        self.actions: list[np.ndarray] = []

    def reset(self):
        return self.venv.reset()

    def step_async(self, actions) -> None:
        self.actions.append(np.array(actions, copy=True))
        self.venv.step_async(actions)

    def step_wait(self):
        return self.venv.step_wait()

    def save(self, f) -> None:
        """Every logged action as one ``.npy`` array ``(steps, n_envs, ...)``."""
        if self.actions:
            arr = np.stack(self.actions)
        else:
            shape = self.action_space.shape or ()
            arr = np.zeros((0, self.num_envs, *shape), dtype=self.action_space.dtype)
        np.save(f, arr, allow_pickle=False)


def load_actions(path: Path, n_envs: int, timesteps: int, agents_per_step: int) -> np.ndarray:
    """The logged actions of a checkpoint, checked against its step count."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise RunError(f"{path} is not an action log written by mjrescue "
                       f"({type(err).__name__}: {err}); delete the checkpoint or retrain") from err
    if arr.dtype.kind not in "iuf" or arr.ndim < 2 or arr.shape[1] != n_envs:
        raise RunError(f"{path}: an action log of shape {arr.shape} and dtype {arr.dtype}, "
                       f"not (steps, {n_envs}, ...) numbers; the checkpoint is damaged")
    if arr.shape[0] * agents_per_step != timesteps:
        raise RunError(f"{path}: {arr.shape[0]} logged steps of {agents_per_step} agent-steps "
                       f"do not make the checkpoint's {timesteps} timesteps; the checkpoint "
                       "is damaged")
    return arr


def replay(model, actions: np.ndarray, seed: int) -> None:
    """Rebuild ``model``'s training VecEnv from its seed and ``actions`` (the
    :class:`ActionLog` of the run so far), and hand the learner the last observation
    and episode starts, as the run had them when the checkpoint was taken."""
    env = model.get_env()
    env.seed(seed)
    obs = env.reset()
    starts = np.ones((env.num_envs,), dtype=bool)
    for a in actions:
        obs, _, starts, _ = env.step(a)
    model._last_obs = obs
    model._last_episode_starts = np.asarray(starts, dtype=bool)
    if hasattr(model, "_last_original_obs"):
        vn = model.get_vec_normalize_env()
        model._last_original_obs = vn.get_original_obs() if vn is not None else obs


def rng_state(model) -> dict:
    """The learner's generators as JSON-able data."""
    import torch

    py = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"python": {"version": int(py[0]), "state": [int(v) for v in py[1]]},
            "numpy": {"keys": [int(v) for v in keys], "pos": int(pos),
                      "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
            "torch": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode(),
            "action_space": model.action_space.np_random.bit_generator.state}


def set_rng_state(model, state, where: Path) -> None:
    """Restore :func:`rng_state`'s data, each part checked first (``where`` names the
    file in the error)."""
    import torch

    def bad(what: str):
        return RunError(f"{where}: {what}; the checkpoint is damaged: delete it or retrain")

    if not isinstance(state, dict):
        raise bad("not an object")
    try:
        py = state["python"]
        py_state = tuple(int(v) for v in py["state"])
        npy = state["numpy"]
        keys = np.array(npy["keys"], dtype=np.uint32)
        if keys.shape != (624,):
            raise ValueError("numpy keys are not 624 numbers")
        t = np.frombuffer(base64.b64decode(state["torch"], validate=True), dtype=np.uint8)
        space = state["action_space"]
        gen = model.action_space.np_random.bit_generator
        if not isinstance(space, dict) or space.get("bit_generator") != type(gen).__name__:
            raise ValueError("the action space's generator is of another kind")
    except (KeyError, TypeError, ValueError) as err:
        raise bad(f"the generators' state is malformed ({err})") from err
    random.setstate((int(py["version"]), py_state, None))
    np.random.set_state(("MT19937", keys, int(npy["pos"]), int(npy["has_gauss"]),
                         float(npy["cached_gaussian"])))
    torch.set_rng_state(torch.from_numpy(t.copy()))
    gen.state = space
