"""The formation study's presets and task evaluator.

Presets ``formation-exp1`` ... ``formation-exp11``: the study's tables 3.1 and 3.2
(:data:`mjrescue.train.formation_study.TABLE`), with the study's PPO and DQN-family
hyper-parameters (section 3.6; PPO as :data:`~mjrescue.train.formation_study.
PPO_PROTOCOL`, from one env) and, for the DQN family, :data:`~mjrescue.train.
formation_study.TRAIN_COPIES` batched copies, on ``formation_v1`` (:data:`~mjrescue.train.
formation_study.ENV_ID`). The task evaluator of ``formation_v1`` and of
``formation_v0`` is :func:`mjrescue.train.formation_study.evaluate_formation` (the
study's metrics from whole greedy episodes, FC's change beside them) on that version.
"""

from __future__ import annotations

from ..formation_study import (DISCRETE_ALGOS, DQN_BATCH_KWARGS, ENV_ID, PPO_COPIES,
                               PPO_PROTOCOL, TABLE, TRAIN_COPIES, dqn_kwargs,
                               evaluate_formation, experiment_env_kwargs, ppo_kwargs)
from ..registry import LazyKwargs, Preset, register_evaluator, register_preset



@register_evaluator("formation_v1", takes_names=True)
def evaluate_formation_v1(env_kwargs: dict, policy, episodes: int = 50, seed: int = 0) -> dict:
    """:func:`~mjrescue.train.formation_study.evaluate_formation` on ``formation_v1``."""
    return evaluate_formation(env_kwargs, policy, episodes, seed, version=1)


@register_evaluator("formation_v0", takes_names=True)
def evaluate_formation_v0(env_kwargs: dict, policy, episodes: int = 50, seed: int = 0) -> dict:
    """:func:`~mjrescue.train.formation_study.evaluate_formation` on ``formation_v0``."""
    return evaluate_formation(env_kwargs, policy, episodes, seed, version=0)


for _exp in TABLE:
    _fo, _fs, _ka, _kg, _ko, _kf = TABLE[_exp]
    _world = ("fixed" if _fo else "random") + " obstacles, " + \
        ("fixed" if _fs else "random") + " start/goal"
    # the learners' settings hold torch classes: built when a run first reads them
    if _exp >= 10:
        _algos = LazyKwargs({"ddqn": lambda: {**dqn_kwargs(hidden=False), **DQN_BATCH_KWARGS}})
        _default = "ddqn"
        _what = "DDQN without hidden layer (table 3.2)"
    else:
        _algos = LazyKwargs({
            "ppo": lambda: {**ppo_kwargs(), **PPO_PROTOCOL},
            "ddqn": lambda: {**dqn_kwargs(), **DQN_BATCH_KWARGS},
            "dqn": lambda: {**dqn_kwargs(), **DQN_BATCH_KWARGS}})
        _default = "ppo"
        _what = "table 3.1"
    register_preset(Preset(
        name=f"formation-exp{_exp}",
        description=(f"formation study exp. {_exp} ({_what}): {_world}, k_ARG={_ka} "
                     f"k_GRG={_kg} k_OC={_ko} k_FD={_kf}"),
        env_id=ENV_ID,
        env_kwargs=experiment_env_kwargs(_exp),
        algo=_default,
        algo_kwargs=_algos,
        algo_env_kwargs={a: {"discrete": True} for a in _algos if a in DISCRETE_ALGOS},
        timesteps=300_000,
        n_copies=TRAIN_COPIES,
        algo_n_copies={"ppo": PPO_COPIES},
        vec="batched",
        tags=("formation", "formation-study"),
    ))
