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
    """``formation_v1`` for ``pz:formation_v1`` and ``mjrescue/Formation-v1`` alike (the
    Gymnasium id's version is the module's)."""
    if preset.env_id.startswith("pz:"):
        return preset.env_id[3:]
    base, sep, version = preset.env_id.split("/")[-1].rpartition("-v")
    if not sep or not version.isdigit():
        base, version = preset.env_id.split("/")[-1], "0"
    snake = "".join("_" + c.lower() if c.isupper() else c for c in base).lstrip("_")
    return f"{snake.replace('-', '_')}_v{version}"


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
    """The training VecEnv: parameter sharing for PettingZoo presets, else DummyVecEnv.

    A PettingZoo preset's :attr:`~mjrescue.train.registry.Preset.vec` picks how its
    ``n_copies`` copies are stepped: ``"parallel"`` (``ParallelVecEnv``) or
    ``"batched"`` (``BatchedVecEnv``: one ``mujoco.rollout`` call per step for all
    copies; the tasks of :data:`~mjrescue.train.registry.BATCHED_TASKS` only; without
    the per-step infos of every robot, ``step_infos=False``)."""
    if preset.vec == "batched":
        task = task_name(preset)
        if not preset.env_id.startswith("pz:") or task not in registry.BATCHED_TASKS:
            raise ValueError(f"preset {preset.name!r}: vec 'batched' steps only the "
                             f"PettingZoo tasks {', '.join(sorted(registry.BATCHED_TASKS))}"
                             f" (pz:<task>), not {preset.env_id!r}; use vec 'parallel'")
        from mjrescue.envs.batched import BatchedVecEnv

        _pz_module(preset)
        # the per-step infos of every robot (reward terms, forces) are read by neither
        # SB3 nor the trainer's callback, which take only the episode-end keys
        return BatchedVecEnv(lambda: make_parallel(preset, overrides), n_copies,
                             step_infos=False)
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


def _n_copies(venv) -> int:
    """Env copies of a training VecEnv (through its wrappers); its slots without one."""
    while venv is not None:
        if hasattr(venv, "n_copies"):
            return int(venv.n_copies)
        if getattr(venv, "venv", None) is None:
            return int(venv.num_envs)
        venv = venv.venv
    return 1


def find_vecnormalize(venv):
    """The VecNormalize wrapper inside ``venv`` (None when it has none)."""
    from stable_baselines3.common.vec_env import VecNormalize

    while venv is not None:
        if isinstance(venv, VecNormalize):
            return venv
        venv = getattr(venv, "venv", None)
    return None


# ------------------------------------------------------- typed overrides
def env_config_class(preset: registry.Preset):
    """The config dataclass of ``preset``'s env (e.g. ``FormationConfig``)."""
    import mjrescue.envs as menvs

    mod = menvs.PARALLEL_ENVS.get(task_name(preset))
    for name in getattr(mod, "__all__", ()):
        if name.endswith("Config"):
            return getattr(mod, name)
    return None


#: Keyword arguments of a Gymnasium entry point beside its config (single-agent views).
_GYM_EXTRA = ("agent", "teammates", "render_mode")


def parse_env_overrides(preset: registry.Preset, raw: dict[str, str],
                        flag: str = "--set") -> dict:
    """``--set KEY=VALUE`` texts as typed values of the preset's env config: bools
    (``true/false/1/0/yes/no``, any case), ints, floats, tuples; an unknown key or a
    value that is not of the field's type is a ``ValueError`` naming both."""
    import json

    from mjrescue.envs.config import field_types, parse_value

    cls = env_config_class(preset)
    types_ = field_types(cls) if cls is not None else {}
    out = {}
    for k, v in raw.items():
        if k in types_:
            out[k] = parse_value(types_[k], v, f"{flag} {k}")
        elif not preset.env_id.startswith("pz:") and k in _GYM_EXTRA:
            try:
                out[k] = json.loads(v) if isinstance(v, str) else v
            except json.JSONDecodeError:
                out[k] = v
        else:
            raise ValueError(f"{flag} {k}: unknown key of {cls.__name__ if cls else 'the env'}"
                             f"; valid keys: {', '.join(types_)}")
    return out


#: Bounds of common learner hyper-parameters: name -> (lowest, highest, kind).
HP_BOUNDS: dict[str, tuple[float, float, type]] = {
    "n_steps": (1, 1_000_000, int), "batch_size": (1, 10_000_000, int),
    "n_epochs": (1, 10_000, int), "buffer_size": (1, 50_000_000, int),
    "learning_starts": (0, 1 << 62, int), "gradient_steps": (-1, 10_000, int),
    "target_update_interval": (1, 1 << 62, int), "n_minibatches": (1, 1_000_000, int),
    "stats_window_size": (1, 1_000_000, int), "gradient_steps_per_copy": (1, 10_000, int),
    "learning_rate": (0.0, 10.0, float), "gamma": (0.0, 1.0, float),
    "gae_lambda": (0.0, 1.0, float), "ent_coef": (0.0, 1e6, float),
    "vf_coef": (0.0, 1e6, float), "max_grad_norm": (0.0, 1e12, float),
    "tau": (0.0, 1.0, float), "exploration_fraction": (0.0, 1.0, float),
    "exploration_initial_eps": (0.0, 1.0, float), "exploration_final_eps": (0.0, 1.0, float),
    "clip_range": (0.0, 1e6, float), "clip_range_vf": (0.0, 1e6, float),
    "target_kl": (0.0, 1e6, float), "rms_prop_eps": (0.0, 1.0, float),
    "sde_sample_freq": (-1, 1 << 62, int), "train_freq": (1, 1 << 62, int),
}
#: Hyper-parameters of :data:`HP_BOUNDS` that must be above their lowest value (SB3
#: divides by them, clips to them or stops on them: a clip range or target KL of 0
#: stops every update at once).
HP_POSITIVE = frozenset({"learning_rate", "n_steps", "batch_size", "clip_range",
                         "clip_range_vf", "target_kl", "rms_prop_eps"})


def hp_types(algo: str) -> dict:
    """Hyper-parameter name -> annotation of learner ``algo`` (its ``__init__``) and the
    project's own (:data:`EXTRA_HP`)."""
    import inspect

    sig = inspect.signature(algo_class(algo).__init__)
    skip = {"self", "env", "seed", "device", "verbose", "tensorboard_log", "_init_setup_model"}
    out = {k: (p.annotation if p.annotation is not inspect.Parameter.empty else str)
           for k, p in sig.parameters.items()
           if k not in skip and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)}
    out.update({"policy": str, "n_minibatches": int, "lr_schedule": str,
                "vec_normalize": str})
    if algo in ("ppo", "a2c"):
        out["shared_trunk"] = bool
    if algo in OFF_POLICY:
        out["gradient_steps_per_copy"] = int
    return out


def parse_hp(algo: str, raw: dict, flag: str = "--hp") -> dict:
    """``--hp KEY=VALUE`` (texts, or values already typed) for learner ``algo``: known
    keys only, each of its annotated type and inside :data:`HP_BOUNDS`."""
    from mjrescue.envs.config import parse_value

    types_ = hp_types(algo)
    out = {}
    for k, v in raw.items():
        if k not in types_:
            raise ValueError(f"{flag} {k}: not a hyper-parameter of {algo}; valid: "
                             f"{', '.join(sorted(types_))}")
        val = parse_value(types_[k], v, f"{flag} {k}") if isinstance(v, str) else v
        if k in HP_BOUNDS and isinstance(val, (int, float)) and not isinstance(val, bool):
            lo, hi, kind = HP_BOUNDS[k]
            if kind is int and not isinstance(val, int):
                raise ValueError(f"{flag} {k}={v!r}: must be an integer")
            ok = lo <= val <= hi and (k not in HP_POSITIVE or val > 0)
            if k == "n_steps" and algo == "ppo" and val < 2:
                ok = False
            if not ok:
                raise ValueError(f"{flag} {k}={v!r}: must be in [{lo}, {hi}]"
                                 + (f" and > {lo}" if k in HP_POSITIVE and lo == 0 else "")
                                 + (" (PPO needs n_steps >= 2)" if k == "n_steps" else ""))
        out[k] = val
    if algo == "ppo" and out.get("batch_size") == 1 and out.get("normalize_advantage", True):
        raise ValueError(f"{flag} batch_size=1: PPO normalizes the advantages over a "
                         "minibatch, which needs batch_size >= 2 (or normalize_advantage="
                         "false)")
    return out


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
    """A trained SB3 model acting greedily for every active agent (parameter sharing).

    ``act_rows(batch)`` gives the actions of a batch of observation rows (any number of
    agents of any number of episodes, :func:`mjrescue.train.evaluation.run_episodes`),
    ``__call__(obs)`` those of one env's active agents through the same code. It runs
    what SB3's ``predict`` runs (the policy's ``_predict`` under ``torch.no_grad``, the
    actions reshaped and clipped to a Box space's bounds) without its per-call
    switching of every module to eval mode: the policy is put in eval mode once, and
    left there as ``predict`` leaves it.

    **The same action whatever shares the call.** torch's CPU matrix product (MKL)
    takes another kernel for a product of 1 to 3 rows than for 4 or more, and the two
    differ in the last bit (measured on the formation policies, PPO and DQN: the rows
    of calls of 4 to 3000 rows agree to the bit, those of 1, 2 or 3 rows do not). Every
    call is therefore padded with zero rows to at least :attr:`MIN_ROWS` rows, so a
    row's action never depends on how many rows are evaluated with it: one env's three
    robots get the same actions alone as among all the robots of 100 episodes. (SB3's
    ``predict`` on three rows took the other kernel: a greedy evaluation now differs
    from one made before by those last-bit differences of the actions.)
    """

    #: the fewest rows of a forward pass (see the class docstring)
    MIN_ROWS = 8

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
        space = model.action_space
        self._box = isinstance(space, gymnasium.spaces.Box)
        self._discrete = isinstance(space, gymnasium.spaces.Discrete)

    def reset(self, env) -> None:
        self.env = env

    def act_rows(self, batch: np.ndarray) -> np.ndarray:
        """Actions ``(len(batch), *action_shape)`` for observation rows ``batch``."""
        import torch

        batch = np.asarray(batch)
        if self.vecnormalize is not None:
            batch = self.vecnormalize.normalize_obs(batch)
        n = len(batch)
        if n < self.MIN_ROWS:
            batch = np.concatenate([batch, np.zeros((self.MIN_ROWS - n, *batch.shape[1:]),
                                                    batch.dtype)])
        policy = self.model.policy
        if policy.training:
            policy.set_training_mode(False)
        space = self.model.action_space
        with torch.no_grad():
            obs = torch.as_tensor(batch, device=policy.device)
            if self.deterministic and _gaussian_mean(policy):
                # ActorCriticPolicy._predict's own steps up to the Gaussian's mode, which
                # is the mean itself: get_distribution without building the distribution
                from stable_baselines3.common.policies import BasePolicy

                feats = BasePolicy.extract_features(policy, obs, policy.pi_features_extractor)
                act = policy.action_net(policy.mlp_extractor.forward_actor(feats))
            else:
                act = policy._predict(obs, deterministic=self.deterministic)
        act = act.cpu().numpy().reshape((-1, *space.shape))[:n]
        if self._box:
            act = (policy.unscale_action(act) if policy.squash_output
                   else np.clip(act, space.low, space.high))
        return act

    def actions_for(self, agents: list, act: np.ndarray) -> dict:
        """The action dict of ``agents`` from their rows of :meth:`act_rows`."""
        if self._discrete:
            return {a: int(v) for a, v in zip(agents, act.tolist())}
        return {a: act[i] for i, a in enumerate(agents)}

    def __call__(self, obs: dict) -> dict:
        agents = [a for a in (self.env.agents if self.env is not None else obs) if a in obs]
        if not agents:
            return {}
        return self.actions_for(agents, self.act_rows(np.stack([np.asarray(obs[a])
                                                                for a in agents])))

    def __repr__(self) -> str:
        return f"SB3Policy({type(self.model).__name__})"


def _gaussian_mean(policy) -> bool:
    """Whether ``policy``'s greedy action is the mean of SB3's ``ActorCriticPolicy``
    with a diagonal Gaussian, through its own ``_predict``, ``get_distribution`` and
    ``_get_action_dist_from_latent`` (``stable_baselines3/common/policies.py``; the
    distribution's ``mode()`` returns the mean it was made from)."""
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy

    cls = type(policy)
    return (isinstance(policy, ActorCriticPolicy)
            and type(policy.action_dist) is DiagGaussianDistribution
            and all(getattr(cls, f) is getattr(ActorCriticPolicy, f)
                    for f in ("_predict", "get_distribution", "_get_action_dist_from_latent")))


def _zero_schedule(_progress: float) -> float:
    return 0.0


#: What a model loaded only to act does not need: its training schedules. SB3 stores
#: them as pickled callables naming the module that defined them; these stand-ins
#: are used instead, so a model keeps loading when that module moves.
ACTING_ONLY = {"learning_rate": 0.0, "lr_schedule": _zero_schedule}

#: Entries of an SB3 zip that are state of the rollout in progress, not of the model:
#: a load sets them to None (a resume rebuilds them by replaying the env copies,
#: :mod:`mjrescue.train.run_state`), so their pickles are never read.
ROLLOUT_STATE = ("_last_obs", "_last_episode_starts", "_last_original_obs",
                 "ep_info_buffer", "ep_success_buffer")

#: Why a model.zip is not loaded without ``--trust``.
PICKLE_RISK = ("an SB3 model.zip stores Python objects with cloudpickle, and loading "
               "them runs whatever code they carry")


# -------------------------------------------------------------- learners
#: Learning-rate schedules of the ``lr_schedule`` hyper-parameter: ``constant`` (SB3's
#: default) or ``linear`` (from ``learning_rate`` down to 0 over the budget; SB3
#: calls a schedule with the remaining progress, 1 -> 0).
LR_SCHEDULES = ("constant", "linear")

#: Hyper-parameters of the project on top of the learner's own arguments.
EXTRA_HP = ("policy", "n_minibatches", "lr_schedule", "vec_normalize",
            "gradient_steps_per_copy", "shared_trunk")


class LinearSchedule:
    """``lr0 * progress_remaining``: linear annealing to 0 (a class, so SB3 can save it)."""

    def __init__(self, lr0: float):
        self.lr0 = float(lr0)

    def __call__(self, progress_remaining: float) -> float:
        return self.lr0 * max(float(progress_remaining), 0.0)


def new_model(algo: str, algo_kwargs: dict, venv, seed: int, tensorboard_log=None):
    """A fresh learner ``algo`` on ``venv`` with the project's hyper-parameters
    (``policy``, ``n_minibatches``, ``lr_schedule``, ``gradient_steps_per_copy``: a
    replay learner's gradient steps per VecEnv step for each env copy, unless
    ``gradient_steps`` is given; ``shared_trunk``: the policy's hidden layers
    (``policy_kwargs``' ``net_arch`` ``pi`` and ``activation_fn``) become one trunk
    under both heads, :mod:`mjrescue.agents.shared_trunk`; see the trainer's
    ``TrainConfig``)."""
    kwargs = dict(algo_kwargs)
    kwargs.pop("vec_normalize", None)
    policy = kwargs.pop("policy", "MlpPolicy")
    if "gradient_steps_per_copy" in kwargs:
        per_copy = int(kwargs.pop("gradient_steps_per_copy"))
        if "gradient_steps" not in kwargs:  # an explicit gradient_steps wins
            kwargs["gradient_steps"] = per_copy * _n_copies(venv)
    if "n_minibatches" in kwargs:
        nmb = int(kwargs.pop("n_minibatches"))
        kwargs["batch_size"] = max(kwargs.get("n_steps", 2048) * venv.num_envs // nmb, 1)
    if kwargs.pop("shared_trunk", False):
        import torch as th

        from mjrescue.agents.shared_trunk import shared_trunk_kwargs

        pk = dict(kwargs.get("policy_kwargs") or {})
        arch = pk.pop("net_arch", [64, 64])
        hidden = arch.get("pi", [64, 64]) if isinstance(arch, dict) else arch
        pk.update(shared_trunk_kwargs(hidden, pk.pop("activation_fn", th.nn.Tanh)))
        kwargs["policy_kwargs"] = pk
    schedule = kwargs.pop("lr_schedule", "constant")
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, "
                         f"got {schedule!r}")
    if schedule == "linear":
        if "learning_rate" not in kwargs:
            raise ValueError("lr_schedule linear needs a learning_rate to start from "
                             "(add --hp learning_rate=...)")
        kwargs["learning_rate"] = LinearSchedule(kwargs["learning_rate"])
    Algo = algo_class(algo)
    try:
        return Algo(policy, venv, seed=seed, verbose=0, device="cpu",
                    tensorboard_log=tensorboard_log, **kwargs)
    except (AssertionError, TypeError, ValueError) as err:
        raise ValueError(f"--hp: {algo} rejects these hyper-parameters "
                         f"({', '.join(f'{k}={v!r}' for k, v in algo_kwargs.items())}): "
                         f"{str(err).strip() or type(err).__name__}") from err


def recorded_env_id(config) -> str | None:
    """The env id a run's ``config.json`` (``config``, its object) records for its
    preset (``preset.env_id``), or None where it records none."""
    preset = config.get("preset") if isinstance(config, dict) else None
    env_id = preset.get("env_id") if isinstance(preset, dict) else None
    return env_id if isinstance(env_id, str) else None


#: The classes a run's config.json may name in its learner settings, by their dotted
#: names (``config_jsonable``'s form): read by name from this list, so nothing loaded
#: from a file imports or runs code.
NAMED_ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "Sigmoid", "GELU", "SiLU", "Identity")


def recorded_algo_kwargs(train: dict, source) -> dict | None:
    """The learner settings a run trained with (config.json's ``train.algo_kwargs``,
    written when it started), with activation classes read back by name; None for a
    run that did not record them. A run keeps its own settings when a preset changes
    later (e.g. the formation study's PPO moving to one trunk)."""
    from .runio import RunError

    kw = train.get("algo_kwargs")
    if not isinstance(kw, dict):
        return None
    names = {f"torch.nn.modules.activation.{n}": n for n in NAMED_ACTIVATIONS}
    names.update({f"torch.nn.modules.linear.{n}": n for n in ("Identity",)})

    def decode(v, key):
        if isinstance(v, dict):
            return {k: decode(x, k) for k, x in v.items()}
        if isinstance(v, list):
            return [decode(x, key) for x in v]
        if key == "activation_fn" and isinstance(v, str):
            if v not in names:
                raise RunError(f"{source}: train.algo_kwargs names activation_fn {v!r}, "
                               f"not one of torch.nn's {', '.join(NAMED_ACTIVATIONS)}; the "
                               "file is damaged or not written by mjrescue")
            import torch as th

            return getattr(th.nn, names[v])
        return v

    return decode(kw, None)


def run_settings(train: dict, source, env_id: str | None = None
                 ) -> tuple[registry.Preset, str, dict, dict]:
    """``(preset, algo, env_kwargs, algo_kwargs)`` of a run from config.json's ``train``
    section, re-resolved from the preset and the run's overrides (as the trainer does),
    on ``env_id``, the env the run recorded (:func:`~mjrescue.train.registry.run_preset`:
    a run keeps the env version it was trained on)."""
    import copy

    from .runio import RunError

    if not isinstance(train, dict):
        raise RunError(f"{source}: \"train\" is not an object; the file is damaged")
    for key, typ in (("preset", str), ("algo", str)):
        if not isinstance(train.get(key), typ):
            raise RunError(f"{source}: train.{key} is missing or not a {typ.__name__}; "
                           "the file is damaged")
    for key in ("env_overrides", "hp_overrides"):
        if not isinstance(train.get(key, {}), dict):
            raise RunError(f"{source}: train.{key} is not an object; the file is damaged")
    preset = registry.run_preset(train["preset"], env_id)
    algo = train["algo"]
    algo_class(algo)
    algo_kwargs = recorded_algo_kwargs(train, source)
    if algo_kwargs is None:  # a run folder from before the settings were recorded
        algo_kwargs = copy.deepcopy(preset.algo_kwargs.get(algo, {}))
        algo_kwargs.update(train.get("hp_overrides", {}))
    env_kwargs = {**preset.env_kwargs, **preset.algo_env_kwargs.get(algo, {}),
                  **train.get("env_overrides", {})}
    return preset, algo, env_kwargs, algo_kwargs


def zip_pickled_keys(zip_path: str | Path) -> list[str]:
    """The entries of an SB3 model zip's ``data`` stored as cloudpickle (read as JSON only)."""
    import json
    import zipfile

    from .runio import RunError

    try:
        with zipfile.ZipFile(zip_path) as z:
            data = json.loads(z.read("data").decode())
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise RunError(f"{zip_path} is not an SB3 model zip ({type(err).__name__}: {err}); "
                       "delete it or retrain") from err
    if not isinstance(data, dict):
        raise RunError(f"{zip_path}: its data entry is not an object; delete it or retrain")
    return [k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v]


def load_model(algo: str, zip_path: str | Path, *, reference=None, trust: bool = False,
               custom: dict | None = None, **kwargs):
    """Load an SB3 zip without unpickling anything from it.

    Every cloudpickled entry of the zip is given to SB3 as a ``custom_objects``
    replacement (SB3 then never deserializes it): ``custom``, the rollout state
    (:data:`ROLLOUT_STATE`, None), or the same attribute of ``reference``, a fresh
    model built from the run's own config (its spaces, policy class and kwargs,
    schedules). An entry none of these covers is refused (:data:`PICKLE_RISK`)
    unless ``trust`` is set, which lets SB3 unpickle it. The weights are read with
    ``torch.load(weights_only=True)``.
    """
    from .runio import RunError

    objs = dict(custom or {})
    missing = []
    for key in zip_pickled_keys(zip_path):
        if key in objs:
            continue
        if key in ROLLOUT_STATE:
            objs[key] = None
        elif reference is not None and hasattr(reference, key):
            objs[key] = getattr(reference, key)
        elif not trust:
            missing.append(key)
    if missing:
        raise RunError(f"{zip_path} holds pickled Python objects ({', '.join(missing)}) that "
                       f"mjrescue cannot rebuild, and {PICKLE_RISK}; pass --trust to load it "
                       "if you trust where it came from")
    try:
        return algo_class(algo).load(str(zip_path), device="cpu", custom_objects=objs, **kwargs)
    except RunError:
        raise
    except Exception as err:  # noqa: BLE001 - any failure of a damaged zip: one line
        raise RunError(f"{zip_path} could not be loaded as {algo} "
                       f"({type(err).__name__}: {str(err)[:200]})") from err


# ------------------------------------------------- normalization statistics
VECNORMALIZE_FILE = "vecnormalize.npz"
"""VecNormalize's statistics as arrays (``np.load(allow_pickle=False)`` reads them)."""


def save_vecnormalize(vn, f) -> None:
    """VecNormalize's statistics and settings into ``f`` as npz (no pickle)."""
    rms = getattr(vn, "obs_rms", None) if vn.norm_obs else None  # SB3 keeps none without
    np.savez(f, obs_mean=np.asarray(rms.mean if rms else np.zeros(0), np.float64),
             obs_var=np.asarray(rms.var if rms else np.zeros(0), np.float64),
             obs_count=np.float64(rms.count if rms else 0.0),
             ret_mean=np.asarray(vn.ret_rms.mean, np.float64),
             ret_var=np.asarray(vn.ret_rms.var, np.float64),
             ret_count=np.float64(vn.ret_rms.count),
             returns=np.asarray(vn.returns, np.float64),
             clip_obs=np.float64(vn.clip_obs), clip_reward=np.float64(vn.clip_reward),
             gamma=np.float64(vn.gamma), epsilon=np.float64(vn.epsilon),
             norm_obs=np.bool_(vn.norm_obs), norm_reward=np.bool_(vn.norm_reward))


def load_vecnormalize(path: str | Path, venv=None, training: bool = False):
    """A VecNormalize with the statistics of ``path`` (around ``venv``; without one,
    an object that normalizes observations only, for acting)."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    from .runio import RunError

    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        need = ("obs_mean", "obs_var", "obs_count", "ret_mean", "ret_var", "ret_count",
                "clip_obs", "clip_reward", "gamma", "epsilon", "norm_obs", "norm_reward")
        if lost := [k for k in need if k not in d]:
            raise ValueError(f"missing {lost}")
        for k, v in d.items():
            if v.dtype.kind not in "fb" or (v.dtype.kind == "f" and not np.isfinite(v).all()):
                raise ValueError(f"{k} is not finite numbers")
        if d["obs_mean"].shape != d["obs_var"].shape or (d["obs_var"] < 0).any():
            raise ValueError("obs_mean/obs_var do not match")
    except (OSError, ValueError, EOFError) as err:
        raise RunError(f"{path} is not normalization statistics written by mjrescue "
                       f"({type(err).__name__}: {err}); delete it or retrain") from err
    if venv is None:
        vn = VecNormalize.__new__(VecNormalize)
    else:
        vn = VecNormalize(venv, training=training, norm_obs=bool(d["norm_obs"]),
                          norm_reward=bool(d["norm_reward"]), clip_obs=float(d["clip_obs"]),
                          clip_reward=float(d["clip_reward"]), gamma=float(d["gamma"]),
                          epsilon=float(d["epsilon"]))
        if vn.norm_obs and vn.obs_rms.mean.shape != d["obs_mean"].shape:
            raise RunError(f"{path}: statistics of shape {d['obs_mean'].shape}, but the env's "
                           f"observations have shape {vn.obs_rms.mean.shape}")
    if bool(d["norm_obs"]):
        vn.obs_rms = RunningMeanStd(shape=d["obs_mean"].shape)
        vn.obs_rms.mean, vn.obs_rms.var = d["obs_mean"], d["obs_var"]
        vn.obs_rms.count = float(d["obs_count"])
    vn.ret_rms = RunningMeanStd(shape=())
    vn.ret_rms.mean, vn.ret_rms.var = d["ret_mean"], d["ret_var"]
    vn.ret_rms.count = float(d["ret_count"])
    vn.clip_obs, vn.clip_reward = float(d["clip_obs"]), float(d["clip_reward"])
    vn.gamma, vn.epsilon = float(d["gamma"]), float(d["epsilon"])
    vn.norm_obs, vn.norm_reward = bool(d["norm_obs"]), bool(d["norm_reward"])
    vn.training = training
    if venv is not None and d["returns"].shape == vn.returns.shape:
        vn.returns = d["returns"]
    return vn


# ---------------------------------------------------------- replay buffers
_BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones",
                  "timeouts")


def save_replay_buffer(buffer, f) -> None:
    """A (non-dict) SB3 replay buffer's arrays and position into ``f`` as npz."""
    arrays = {k: getattr(buffer, k) for k in _BUFFER_ARRAYS
              if isinstance(getattr(buffer, k, None), np.ndarray)}
    np.savez(f, pos=np.int64(buffer.pos), full=np.bool_(buffer.full), **arrays)


def load_replay_buffer(model, path: str | Path) -> None:
    """Fill ``model.replay_buffer`` from :func:`save_replay_buffer`'s npz (shapes checked)."""
    from .runio import RunError

    buf = model.replay_buffer
    try:
        with np.load(path, allow_pickle=False) as z:
            for k in _BUFFER_ARRAYS:
                have = getattr(buf, k, None)
                if not isinstance(have, np.ndarray):
                    continue
                arr = z[k]
                if arr.shape != have.shape or arr.dtype != have.dtype:
                    raise ValueError(f"{k}: {arr.shape} {arr.dtype}, the learner's "
                                     f"{have.shape} {have.dtype}")
                setattr(buf, k, arr.copy())
            pos, full = int(z["pos"]), bool(z["full"])
    except (OSError, ValueError, KeyError, EOFError) as err:
        raise RunError(f"{path} is not a replay buffer written by mjrescue "
                       f"({type(err).__name__}: {err}); delete it or retrain") from err
    if not 0 <= pos < buf.buffer_size:
        raise RunError(f"{path}: position {pos} outside the buffer")
    buf.pos, buf.full = pos, full


# --------------------------------------------------------------- loading
def reference_model(preset: registry.Preset, algo: str, env_kwargs: dict, algo_kwargs: dict,
                    seed: int = 0):
    """A fresh model of the run's config: the source of the objects a zip pickles."""
    venv = make_train_vec(preset, 1, env_kwargs)
    try:
        return new_model(algo, algo_kwargs, venv, seed)
    finally:
        venv.close()


def load_policy(path: str | Path, algo: str | None = None,
                file: str = "model.zip", trust: bool = False) -> SB3Policy:
    """An :class:`SB3Policy` from a run folder of ``mjrescue train`` or a model ``.zip``
    (``file``: which model of the folder, e.g. ``best_model.zip``).

    A run folder counts as the trainer's only when its ``manifest.json`` checksums
    match the model, ``config.json`` and the normalization statistics; then nothing
    pickled is read (:func:`load_model` with a reference model built from
    ``config.json``). Anything else (a bare zip, a folder without checksums or with a
    changed file) is refused unless ``trust`` (:data:`PICKLE_RISK`). The model is
    loaded to act, not to train on (:data:`ACTING_ONLY`)."""
    from .runio import MANIFEST, RunError, read_manifest, verify_checksums

    path = Path(path)
    run_dir = path if path.is_dir() else path.parent
    zip_path = path / file if path.is_dir() else path
    if not zip_path.is_file():
        raise ValueError(f"--policy {path}: no model found (expected a .zip or a run folder "
                         f"with {file})")
    sums = read_manifest(run_dir)
    vn_path = run_dir / VECNORMALIZE_FILE
    if (run_dir / "vecnormalize.pkl").exists() and not vn_path.exists():
        raise RunError(f"{run_dir / 'vecnormalize.pkl'} is a pickle, which mjrescue does not "
                       f"read; retrain the run (statistics are now kept in {VECNORMALIZE_FILE})")
    model = None
    if sums is not None and zip_path.name in sums and zip_path.parent == run_dir:
        names = [zip_path.name, "config.json"] + ([VECNORMALIZE_FILE] if vn_path.exists()
                                                   else [])
        verify_checksums(run_dir, sums, run_dir / MANIFEST, names)
        cfg = read_json(run_dir / "config.json")
        if not isinstance(cfg, dict):
            raise RunError(f"{run_dir / 'config.json'} is not an object; the file is damaged")
        preset, run_algo, env_kwargs, algo_kwargs = run_settings(
            cfg.get("train"), run_dir / "config.json", recorded_env_id(cfg))
        if algo is not None and algo != run_algo:
            raise ValueError(f"--algo {algo}: {run_dir} is a run of {run_algo}")
        algo = run_algo
        ref = reference_model(preset, algo, env_kwargs, algo_kwargs)
        model = load_model(algo, zip_path, reference=ref, trust=trust, custom=ACTING_ONLY)
    elif not trust:
        why = ("it has no manifest.json of checksums" if sums is None else
               f"its manifest.json has no checksum of {zip_path.name}")
        raise RunError(f"--policy {zip_path}: not a run folder written by mjrescue's trainer "
                       f"({why}), and {PICKLE_RISK}; pass --trust to load it if you trust "
                       "where it came from")
    else:
        if algo is None and (run_dir / "config.json").exists():
            cfg = read_json(run_dir / "config.json")
            algo = (cfg.get("train") or {}).get("algo") if isinstance(cfg, dict) else None
        candidates = [algo] if algo else list(ALGOS)
        errors = []
        for name in candidates:
            try:
                model = load_model(name, zip_path, trust=True, custom=ACTING_ONLY)
                break
            except Exception as err:  # wrong class for this zip: try the next
                errors.append(f"{name}: {err}")
        else:
            raise RunError(f"--policy {zip_path}: could not load it as "
                           f"{', '.join(candidates)} ({'; '.join(errors)[:300]})")
    vn = load_vecnormalize(vn_path) if vn_path.exists() else None
    policy = SB3Policy(model, vn)
    policy.source = str(path)
    policy.run_preset = None  # the preset it was trained on, where its config.json says
    policy.run_env_id = None  # and the env it was trained on
    if (run_dir / "config.json").exists() and zip_path.parent == run_dir:
        try:
            cfg = read_json(run_dir / "config.json")
            train = cfg.get("train") or {}
            policy.run_preset = train.get("preset") if isinstance(train, dict) else None
            policy.run_env_id = recorded_env_id(cfg)
        except (OSError, ValueError, AttributeError):
            pass
    return policy


def make_policy(policy_path: str | None, controller: str | None, algo: str | None = None,
                trust: bool = False):
    if (policy_path is None) == (controller is None):
        raise ValueError("give exactly one of --policy PATH and --controller NAME")
    return load_policy(policy_path, algo, trust=trust) if policy_path else \
        ControllerPolicy(controller)
