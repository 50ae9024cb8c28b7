"""From a preset to envs and policies: the bottom layer of ``mjrescue.train``.

Everything above it (evaluation, sweeps, the trainer, the reports, the CLI) turns
a :class:`~mjrescue.train.registry.Preset` into objects through this module:

- the learners: :data:`ALGOS` and :func:`algo_class`;
- the envs: :func:`make_parallel` (one PettingZoo parallel env; a Gymnasium
  preset is seen through :class:`GymAsParallel`), :func:`make_train_vec` (the
  training VecEnv, parameter-shared), :func:`task_name`;
- the policies: :class:`ControllerPolicy` (a registered scripted controller),
  :class:`SB3Policy` (a trained model acting greedily), :func:`load_policy` (a
  model ``.zip`` or a run folder) and :func:`make_policy`.

A *policy* is an object with ``reset(env)`` (called after every ``env.reset``)
and ``__call__(obs) -> actions`` for the env's active agents.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path

import gymnasium
import numpy as np

from . import registry
from .runio import read_json

#: Learner name -> (module, class). ``ddqn`` is the formation study's Double DQN.
ALGOS: dict[str, tuple[str, str]] = {
    "ppo": ("stable_baselines3", "PPO"),
    "a2c": ("stable_baselines3", "A2C"),
    "dqn": ("stable_baselines3", "DQN"),
    "ddqn": ("mjrescue.agents.ddqn", "DoubleDQN"),
}
#: Learners with a replay buffer (saved with every checkpoint).
OFF_POLICY = frozenset({"dqn", "ddqn"})
#: Learners that need a Discrete action space.
DISCRETE_ONLY = frozenset({"dqn", "ddqn"})


def config_fields(venv) -> set[str]:
    envs = getattr(venv, "envs", None) or []
    cfg = getattr(envs[0], "config", None) if envs else None
    if cfg is None and envs:
        cfg = getattr(getattr(getattr(envs[0], "unwrapped", None), "par", None), "config", None)
    return {f.name for f in fields(cfg)} if cfg is not None else set()


def algo_class(name: str):
    """The SB3 class of learner ``name`` (a key of :data:`ALGOS`)."""
    if name not in ALGOS:
        raise ValueError(f"unknown algo {name!r}; valid algos: {', '.join(sorted(ALGOS))}")
    mod_name, cls_name = ALGOS[name]
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as err:
        raise ValueError(f"algo {name!r} needs {mod_name}, which is not available: {err}") from err
    for cand in (cls_name, "DDQN", "DoubleDQN"):
        if hasattr(mod, cand):
            return getattr(mod, cand)
    raise ValueError(f"algo {name!r}: {mod_name} has no class {cls_name}")


# ---------------------------------------------------------------- envs
class GymAsParallel:
    """A Gymnasium env seen as a one-agent parallel env (agent ``"agent_0"``)."""

    def __init__(self, env: gymnasium.Env):
        self.env = env
        self.possible_agents = ["agent_0"]
        self.agents: list[str] = []
        self.metadata = getattr(env, "metadata", {})
        self.render_mode = getattr(env, "render_mode", None)

    def observation_space(self, agent):
        return self.env.observation_space

    def action_space(self, agent):
        return self.env.action_space

    @property
    def np_random(self):
        return self.env.unwrapped.np_random

    def reset(self, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return {"agent_0": obs}, {"agent_0": info}

    def step(self, actions):
        obs, r, term, trunc, info = self.env.step(actions["agent_0"])
        if term or trunc:
            self.agents = []
        return ({"agent_0": obs}, {"agent_0": r}, {"agent_0": term}, {"agent_0": trunc},
                {"agent_0": info})

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()


class _EpisodeMetricsIntoMonitor(gymnasium.Wrapper):
    """Copies ``info["episode_metrics"]`` into Monitor's ``info["episode"]``."""

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        if "episode" in info and isinstance(info.get("episode_metrics"), dict):
            info["episode"] = {**info["episode"], **info["episode_metrics"]}
        return obs, r, term, trunc, info


def _pz_module(preset: registry.Preset):
    import mjrescue.envs as menvs

    name = preset.env_id[3:]
    if name not in menvs.PARALLEL_ENVS:
        raise ValueError(f"preset {preset.name!r}: unknown PettingZoo env {name!r}; valid: "
                         f"{', '.join(sorted(menvs.PARALLEL_ENVS))}")
    return menvs.PARALLEL_ENVS[name]


def task_name(preset: registry.Preset) -> str:
    """``formation_v0`` for ``pz:formation_v0`` and ``mjrescue/Formation-v0`` alike."""
    if preset.env_id.startswith("pz:"):
        return preset.env_id[3:]
    base = preset.env_id.split("/")[-1].split("-v")[0]
    snake = "".join("_" + c.lower() if c.isupper() else c for c in base).lstrip("_")
    return f"{snake}_v0"


def make_parallel(preset: registry.Preset, overrides: dict | None = None,
                  render_mode: str | None = None):
    """A fresh parallel env for ``preset`` (gym presets through :class:`GymAsParallel`)."""
    kwargs = {**preset.env_kwargs, **(overrides or {})}
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if preset.env_id.startswith("pz:"):
        return _pz_module(preset).parallel_env(**kwargs)
    import mjrescue.envs  # noqa: F401  (registers the ids)

    return GymAsParallel(gymnasium.make(preset.env_id, **kwargs))


def make_train_vec(preset: registry.Preset, n_copies: int, overrides: dict | None = None):
    """The training VecEnv: parameter sharing for PettingZoo presets, else DummyVecEnv."""
    if preset.env_id.startswith("pz:"):
        from mjrescue.envs.vec import make_vec_env

        return make_vec_env(lambda: make_parallel(preset, overrides), n_copies=n_copies)
    import mjrescue.envs  # noqa: F401
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    kwargs = {**preset.env_kwargs, **(overrides or {})}

    def fn():
        return _EpisodeMetricsIntoMonitor(Monitor(gymnasium.make(preset.env_id, **kwargs)))

    return DummyVecEnv([fn for _ in range(n_copies)])


def find_vecnormalize(venv):
    """The VecNormalize wrapper inside ``venv`` (None when it has none)."""
    from stable_baselines3.common.vec_env import VecNormalize

    while venv is not None:
        if isinstance(venv, VecNormalize):
            return venv
        venv = getattr(venv, "venv", None)
    return None


# ------------------------------------------------------------- policies
class ControllerPolicy:
    """A registered scripted controller, rebuilt for every episode."""

    def __init__(self, name: str):
        from mjrescue.agents.controllers import load_all

        controllers = load_all()
        if name not in controllers:
            raise ValueError(f"unknown controller {name!r}; valid controllers: "
                             f"{', '.join(sorted(controllers))}")
        self.name = name
        self._act: Callable | None = None

    def reset(self, env) -> None:
        from mjrescue.agents.controllers import get_controller

        self._act = get_controller(self.name, env)

    def __call__(self, obs: dict) -> dict:
        return self._act(obs)

    def __repr__(self) -> str:
        return f"ControllerPolicy({self.name!r})"


class SB3Policy:
    """A trained SB3 model acting greedily for every active agent (parameter sharing)."""

    def __init__(self, model, vecnormalize=None, deterministic: bool = True):
        import torch

        # one torch thread: a small MLP on a few rows per step only loses to OpenMP's
        # barriers (badly so on a loaded machine), and one thread makes the actions the
        # same on every machine
        torch.set_num_threads(1)
        self.model = model
        self.vecnormalize = vecnormalize
        self.deterministic = deterministic
        self.env = None

    def reset(self, env) -> None:
        self.env = env

    def __call__(self, obs: dict) -> dict:
        agents = [a for a in (self.env.agents if self.env is not None else obs) if a in obs]
        if not agents:
            return {}
        batch = np.stack([np.asarray(obs[a]) for a in agents])
        if self.vecnormalize is not None:
            batch = self.vecnormalize.normalize_obs(batch)
        act, _ = self.model.predict(batch, deterministic=self.deterministic)
        return {a: (int(act[i]) if np.ndim(act[i]) == 0 else act[i])
                for i, a in enumerate(agents)}

    def __repr__(self) -> str:
        return f"SB3Policy({type(self.model).__name__})"


def _zero_schedule(_progress: float) -> float:
    return 0.0


#: What a model loaded only to act does not need: its training schedules. SB3 stores
#: them as pickled callables naming the module that defined them; these stand-ins
#: are used instead, so a model keeps loading when that module moves.
ACTING_ONLY = {"learning_rate": 0.0, "lr_schedule": _zero_schedule}


def load_policy(path: str | Path, algo: str | None = None,
                file: str = "model.zip") -> SB3Policy:
    """An :class:`SB3Policy` from a model ``.zip`` or a run folder of ``mjrescue train``
    (``file``: which model of the folder, e.g. ``best_model.zip``).

    The model is loaded to act, not to train on (:data:`ACTING_ONLY`)."""
    path = Path(path)
    run_dir = path if path.is_dir() else path.parent
    zip_path = path / file if path.is_dir() else path
    if not zip_path.exists():
        raise ValueError(f"--policy {path}: no model found (expected a .zip or a run folder "
                         "with model.zip)")
    if algo is None and (run_dir / "config.json").exists():
        algo = read_json(run_dir / "config.json").get("train", {}).get("algo")
    candidates = [algo] if algo else list(ALGOS)
    errors = []
    for name in candidates:
        try:
            model = algo_class(name).load(str(zip_path), device="cpu",
                                          custom_objects=ACTING_ONLY)
            break
        except Exception as err:  # wrong class for this zip: try the next
            errors.append(f"{name}: {err}")
    else:
        raise ValueError(f"--policy {zip_path}: could not load it as {', '.join(candidates)} "
                         f"({'; '.join(errors)[:300]})")
    vn = None
    if (run_dir / "vecnormalize.pkl").exists():
        import pickle

        with open(run_dir / "vecnormalize.pkl", "rb") as f:
            vn = pickle.load(f)
        vn.training = False
    return SB3Policy(model, vn)


def make_policy(policy_path: str | None, controller: str | None, algo: str | None = None):
    if (policy_path is None) == (controller is None):
        raise ValueError("give exactly one of --policy PATH and --controller NAME")
    return load_policy(policy_path, algo) if policy_path else ControllerPolicy(controller)
