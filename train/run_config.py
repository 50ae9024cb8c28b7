"""The settings of one training run (``config.json``'s ``train`` section) and how a
preset and the command line's overrides resolve into them (:func:`resolve_config`)."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

from . import registry
from .factory import ALGOS, parse_env_overrides, parse_hp


# -------------------------------------------------------------- config
#: The rules that choose ``best_model.zip`` (:attr:`TrainConfig.best_rule`).
BEST_RULES = ("eval", "baselines")
#: Baselines ``deepq.learn``'s ``checkpoint_freq`` default, in transitions.
BASELINES_CHECK_EVERY = 10_000
#: The metric name of the ``"baselines"`` rule in ``metrics.json`` (``best_<name>``).
BASELINES_METRIC = "train_return_mean100"


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (written to ``config.json``)."""

    preset: str
    """Preset name (``mjrescue list``)."""
    out: str
    """Run folder."""
    algo: str = "ppo"
    """Learner: a key of :data:`ALGOS`."""
    timesteps: int = 100_000
    """Total training budget in agent-steps."""
    seed: int = 0
    """Seed of the learner, the env copies and the evaluation episodes."""
    n_copies: int = 1
    """Env copies in the training VecEnv."""
    checkpoint_every: int | None = None
    """Agent-steps between checkpoints; None: a tenth of the budget, rounded to whole
    rollouts (:func:`~mjrescue.train.trainer.default_schedule`, fixed when the learner is
    built, before ``config.json`` is written)."""
    keep_checkpoints: int = 3
    """Newest checkpoints kept on disk (older ones are deleted)."""
    eval_every: int | None = None
    """Agent-steps between greedy evaluations (each one a row of metrics.csv); None: a
    fifth of the budget, rounded to whole rollouts (as ``checkpoint_every``)."""
    eval_episodes: int = 5
    """Greedy episodes per evaluation."""
    normalize: bool | str = False
    """Wrap the VecEnv in SB3's VecNormalize (statistics saved with checkpoints): one of
    :data:`NORMALIZE_MODES` (``True`` is ``"both"``, ``False`` ``"none"``).
    ``"reward"`` scales the rewards by the running standard deviation of the
    discounted return and leaves the observations as they are; ``"both"`` also
    normalizes the observations, as OpenAI Baselines' ``run.py`` does for its MuJoCo
    tasks (``VecNormalize(env)`` with ``ob=True, ret=True``)."""
    best_metric: str | None = None
    """Keep ``best_model.zip``: the model of the evaluation with the highest value of
    this evaluator metric (e.g. ``mean_reward``); None keeps none (``best_rule``
    ``"eval"``)."""
    best_rule: str = "eval"
    """How ``best_model.zip`` is chosen: ``"eval"`` by ``best_metric`` over the greedy
    evaluations, or ``"baselines"``, the rule of OpenAI Baselines' ``deepq.learn``
    (the function the formation study's DDQN ran with its defaults): every
    :data:`BASELINES_CHECK_EVERY` agent-steps after ``learning_starts``, once more than
    100 training episodes have finished, the mean return of the last 100, rounded to
    0.1, is compared with the best so far and the model is kept when it is higher
    (``baselines/deepq/deepq.py``: ``mean_100ep_reward = round(np.mean(
    episode_rewards[-101:-1]), 1)``, ``checkpoint_freq=10000``; ``learn`` then
    restores that model). ``model.zip`` stays the final model, so both can be
    reported. Baselines' ``t`` counts transitions, one per agent-step here; the check
    runs at the first rollout start at or after each multiple, after that step's
    gradient update, as in Baselines."""
    progress: bool = True
    """Show SB3's progress bar."""
    video: bool = False
    """Render one greedy episode of the final policy to ``videos/final.mp4``."""
    torch_threads: int = 1
    """Threads torch may use. One is fastest for these small networks: on 2 shared
    cores, 2 threads made a small PPO run ten times slower (2.2 s vs 26 s)."""
    env_kwargs: dict = field(default_factory=dict)
    """Env config: the preset's, updated by ``--set``."""
    algo_kwargs: dict = field(default_factory=dict)
    """Learner hyper-parameters: the preset's for this algo, updated by ``--hp``
    (``policy`` picks the SB3 policy class, default ``MlpPolicy``; for PPO
    ``n_minibatches`` sets ``batch_size = n_steps * n_envs // n_minibatches``;
    ``lr_schedule``: ``constant`` or ``linear``, see :data:`LR_SCHEDULES`)."""
    env_overrides: dict = field(default_factory=dict)
    """The ``--set`` values alone (``--resume`` re-resolves from preset + these)."""
    hp_overrides: dict = field(default_factory=dict)
    """The ``--hp`` values alone."""
    env_id: str | None = None
    """The env the run trains on where it is not the preset's own (None: the preset's):
    a run recorded on an older env version (its ``config.json``'s ``preset.env_id``)
    resumes on that env (:func:`~mjrescue.train.registry.run_preset`)."""

    def __post_init__(self) -> None:
        normalize_flags(self.normalize)  # refuses an unknown mode in one line
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {', '.join(sorted(ALGOS))}, got {self.algo!r}")
        for key in ("timesteps", "n_copies", "checkpoint_every", "eval_every",
                    "eval_episodes", "keep_checkpoints", "torch_threads"):
            v = getattr(self, key)
            if v is None and key in ("checkpoint_every", "eval_every"):
                continue  # (the default, rounded to rollouts at train time)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{key} must be an integer >= 1, got {v!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.best_rule not in BEST_RULES:
            raise ValueError(f"best_rule must be one of {', '.join(BEST_RULES)}, got "
                             f"{self.best_rule!r}")
        if self.best_rule == "baselines" and self.best_metric is not None:
            raise ValueError("best_metric chooses among evaluations (best_rule 'eval'); "
                             "best_rule 'baselines' uses the training episodes' returns: "
                             "give one of the two")


#: VecNormalize modes: name -> (normalize observations, scale rewards).
NORMALIZE_MODES = {"none": (False, False), "obs": (True, False), "reward": (False, True),
                   "both": (True, True)}


def normalize_flags(value: bool | str) -> tuple[bool, bool]:
    """``(norm_obs, norm_reward)`` of a ``normalize`` setting (a bool or a name of
    :data:`NORMALIZE_MODES`)."""
    if isinstance(value, bool):
        return (value, value)
    if isinstance(value, str) and value in NORMALIZE_MODES:
        return NORMALIZE_MODES[value]
    raise ValueError(f"normalize must be true, false or one of {', '.join(NORMALIZE_MODES)}, "
                     f"got {value!r}")


def resolve_config(preset_name: str, out: str | Path, *, algo: str | None = None,
                   timesteps: int | None = None, seed: int = 0, n_copies: int | None = None,
                   checkpoint_every: int | None = None, eval_every: int | None = None,
                   eval_episodes: int = 5, keep_checkpoints: int = 3,
                   normalize: bool | str | None = None, progress: bool = True,
                   video: bool = False, best_metric: str | None = None,
                   best_rule: str = "eval", env_overrides: dict | None = None,
                   hp_overrides: dict | None = None, env_id: str | None = None) -> TrainConfig:
    """Fill every field of :class:`TrainConfig` from the preset and the overrides
    (``env_id``: the env a run recorded, where it is not the preset's)."""
    preset = registry.run_preset(preset_name, env_id)
    algo = algo or preset.algo
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; valid algos: {', '.join(sorted(ALGOS))}")
    timesteps = int(timesteps if timesteps is not None else preset.timesteps)
    env_overrides = parse_env_overrides(preset, dict(env_overrides or {}))
    hp_overrides = parse_hp(algo, dict(hp_overrides or {}))
    algo_kwargs = copy.deepcopy(preset.algo_kwargs.get(algo, {}))
    algo_kwargs.update(hp_overrides)
    norm = algo_kwargs.pop("vec_normalize", False)
    if isinstance(norm, str) and norm.lower() in ("true", "false"):
        norm = norm.lower() == "true"  # --hp vec_normalize=true: both, as before
    return TrainConfig(
        preset=preset_name, out=str(out), algo=algo, timesteps=timesteps, seed=int(seed),
        # a given 0 stays 0 (and is refused by TrainConfig), never the default
        n_copies=_count(n_copies, preset.algo_n_copies.get(algo, preset.n_copies), "n_copies"),
        # None: the defaults, a tenth and a fifth of the budget in whole rollouts, which
        # only the built learner knows (trainer.default_schedule)
        checkpoint_every=_count(checkpoint_every, None, "checkpoint_every"),
        keep_checkpoints=_count(keep_checkpoints, 3, "keep_checkpoints"),
        eval_every=_count(eval_every, None, "eval_every"),
        eval_episodes=_count(eval_episodes, 5, "eval_episodes"),
        normalize=norm if normalize is None else normalize, progress=progress,
        video=bool(video), best_metric=best_metric, best_rule=best_rule,
        env_kwargs={**preset.env_kwargs, **preset.algo_env_kwargs.get(algo, {}),
                    **(env_overrides or {})},
        algo_kwargs=algo_kwargs,
        env_overrides=dict(env_overrides or {}), hp_overrides=dict(hp_overrides or {}),
        env_id=None if preset.env_id == registry.get_preset(preset_name).env_id
        else preset.env_id,
    )


def _count(value, default: int | None, name: str) -> int | None:
    """``value`` (``default`` when None) as an int, kept as given: a count that is not
    an integer is refused here, one below 1 by :class:`TrainConfig`."""
    if value is None:
        return None if default is None else int(default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            (isinstance(value, float) and not value.is_integer()):
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def config_jsonable(x):
    """``x`` with classes and functions (e.g. ``activation_fn``) as dotted names."""
    if isinstance(x, dict):
        return {str(k): config_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [config_jsonable(v) for v in x]
    if isinstance(x, type) or callable(x):
        return f"{getattr(x, '__module__', '?')}.{getattr(x, '__qualname__', repr(x))}"
    return x
