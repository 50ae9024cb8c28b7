"""Reports of the rescue city (fire-brigade study, BonabRescue 2010).

``rescue-behaviors``: on >= 100 discriminating scenarios (screened by their
no-brigade baselines; the trivial ones reported apart), the eight fixed behaviours,
random targets, random behaviours, the learned selectors (the study's Q-learning and
L_RP automata, both also trained on a training suite, a contextual selector, SB3 PPO
and DQN), a per-decision lookahead and the hindsight oracle, every controller on the
same scenarios (common random numbers): paired differences with bootstrap CIs,
Wilcoxon p and Holm correction over the report's whole test family; ECDF, violin and
fire-over-time figures; learning curves on a validation suite; the best fixed
behaviour under other noise (the share of the oracle's headroom that a hindsight pick
of lucky noise explains); and, from these numbers, why no learner beats the best
fixed behaviour when none does. The seed's Figs. 1-4 and 9.

``rescue-qlearning``: the Q values per state of the seed's Q-learning after the
offline (50 simulations, 3 fires, 5 brigades) and online (60 simulations, 4 fires,
10 brigades) phases: Figs. 7-8.

Each training (Q-learning, L_RP automata, PPO, DQN: sequential simulations, one trial
each) and each evaluation episode (controller x seed) is a trial of
:meth:`~mjrescue.train.reports.toolkit.ReportRun.trials`, cached in ``DIR/.trials``
until the report is written: an interrupted report rerun runs only the missing
trials and writes the same files. Each ``report.md`` is headed by the run's
provenance (command, budget, seeds, wall time, machine, load, git commit); every
number in its prose is computed from the run, read from the configuration, or one
of the seed's statements held below (:data:`SEED_BEST`, :data:`SEED_Q_READING`).

Definitions (also in report.md): a *fiery building* at the end is an ordinary
building that caught fire at some point (fieryness 1-3 or 5-8: on fire,
extinguished with damage, or burnt out); a *burnt civilian* was inside a building
while it burned (:mod:`mjrescue.envs.rescue.sim`).
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from pathlib import Path

import numpy as np

from mjrescue.agents.rescue.learners import (
    ContextSelector,
    FixedBehavior,
    LRPAutomata,
    QLearningSelector,
    RandomBehavior,
    run_episode,
    run_lookahead,
    train_automata,
    train_on_scenarios,
    train_qlearning,
)
from mjrescue.envs.rescue.behaviors import BEHAVIORS, RANDOM_TARGET
from mjrescue.envs.rescue.scenarios import FEATURES, draw_scenario, episode_rng, scenario_features
from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

from ..registry import Preset, register_preset
from ..runio import atomic_write_text, save_model
from .toolkit import ReportRun, study_report, Trial, csv_text, fmt, fmt_p, md_table, pyplot, sha1_of

CONTROLLERS = (*BEHAVIORS, "random-target", "random-behavior", "qlearning", "automata", "ppo")
LEARNED = ("qlearning", "automata", "ppo")
COLUMNS = ("controller", "fiery_buildings_mean", "fiery_buildings_sd", "burned_civilians_mean",
           "burned_civilians_sd", "score_rsl21_mean")
# The seed's reading of its Figs. 1-2 (it prints no numbers): best and worst behaviour.
SEED_BEST, SEED_WORST = "most-dangerous", "smallest"
#: The seed's reading of its Figs. 7-8 (it prints no Q values), states numbered from 1:
#: easiest first in the early states (before ``early_easiest_before``), never
#: most-difficult in the ``never_most_difficult`` range, nearest after ``nearest_after``,
#: nothing helps after ``nothing_helps_after``.
SEED_Q_READING = {"early_easiest_before": 6, "never_most_difficult": (6, 35),
                  "nearest_after": 35, "nothing_helps_after": 51}
#: Exploration of the online Q-learning phase (the seed: epsilon-greedy, 0.1).
Q_ONLINE_EPSILON = 0.1
#: Significance level of the Wilcoxon tests.
SIGNIFICANCE = 0.05
#: CSV style of every table of these reports: floats to 4 decimals, CRLF line ends.
CSV = dict(float_format="%.4f", lineterminator="\r\n")

# Seeds: training and evaluation never share one.
EVAL_SEED0 = 10_000
Q_OFFLINE_SEED0 = 20_000
Q_ONLINE_SEED0 = 30_000
LA_SEED0 = 40_000
PPO_SEED0 = 50_000

#: PPO behaviour selection (the preset and the report's own training).
RESCUE_PPO = {"n_steps": 120, "batch_size": 300, "gamma": 0.99, "learning_rate": 3e-4,
              "ent_coef": 0.01, "n_epochs": 5}

register_preset(Preset(
    name="rescue-ppo",
    description="rescue city (fire-brigade study): PPO behaviour selection, parameter-shared "
                "over the 5 brigades (rescue_city_v0), the study's map",
    env_id="pz:rescue_city_v0",
    algo="ppo",
    algo_kwargs={"ppo": dict(RESCUE_PPO)},
    timesteps=50_000,
    n_copies=1,
    tags=("rescue", "fire-brigades"),
))
#: DQN behaviour selection (the preset and the report's own training).
RESCUE_DQN = {"learning_rate": 5e-4, "buffer_size": 50_000, "learning_starts": 1000,
              "batch_size": 64, "gamma": 0.99, "train_freq": 4,
              "target_update_interval": 1000, "exploration_fraction": 0.3}
#: The report's SB3 learners: algorithm -> settings.
SB3_SETTINGS = {"ppo": RESCUE_PPO, "dqn": RESCUE_DQN}

register_preset(Preset(
    name="rescue-dqn",
    description="rescue city (fire-brigade study): DQN behaviour selection, parameter-shared "
                "over the 5 brigades (rescue_city_v0), the study's map",
    env_id="pz:rescue_city_v0",
    algo="dqn",
    algo_kwargs={"dqn": dict(RESCUE_DQN)},
    timesteps=50_000,
    n_copies=1,
    tags=("rescue", "fire-brigades"),
))


# ----------------------------------------------------------------- helpers
def load_report_ppo(learnt: dict, env):
    """:func:`load_report_model` of a PPO model."""
    return load_report_model("ppo", learnt, env)


def load_report_model(algo: str, learnt: dict, env):
    """The SB3 model (``ppo`` or ``dqn``) a training trial of this report wrote, named by
    the trial cache.

    The file must still have the SHA-1 its trial recorded, and it is loaded without
    unpickling anything (:func:`mjrescue.train.factory.load_model`: the zip's pickled
    entries are rebuilt from a fresh model on ``env`` with this report's settings), so a
    cache entry pointing elsewhere can neither swap the model nor run code."""
    from ..factory import algo_class, load_model

    path = learnt.get("model_path")
    if not isinstance(path, str) or sha1_of(path) != learnt.get("model_sha1"):
        raise ValueError(f"the trial cache names the {algo.upper()} model {path!r}, whose "
                         "checksum is not the one its training recorded; delete DIR/.trials "
                         "and rerun")
    import gymnasium

    if isinstance(env, gymnasium.Env):
        obs_space, act_space = env.observation_space, env.action_space
    else:  # a PettingZoo parallel env: one brigade's spaces (parameter sharing)
        agent = env.possible_agents[0]
        obs_space, act_space = env.observation_space(agent), env.action_space(agent)

    class _Spaces(gymnasium.Env):  # what the reference model needs of an env: its spaces
        observation_space, action_space = obs_space, act_space

    kw = dict(SB3_SETTINGS[algo])
    if algo == "dqn":
        kw["buffer_size"] = 1  # the reference lends its schedules and spaces, not a buffer
    reference = algo_class(algo)("MlpPolicy", _Spaces(), device="cpu", **kw)
    return load_model(algo, path, reference=reference)


class PolicySelector:
    """An SB3 policy as a behaviour selector (observations of ``RescueCity-v0``)."""

    def __init__(self, model, env):
        self.model, self.env = model, env

    def act(self, sim, k, rng):
        obs = self.env._observe(k)
        a, _ = self.model.predict(obs, deterministic=True)
        return int(a)


def suite_env(config: RescueConfig, scenarios=()):
    """``rescue_city_v0`` on a scenario suite: each reset draws one of ``scenarios``
    (none: the env's own draws), and each brigade's observation gains the scenario's
    :data:`~mjrescue.envs.rescue.scenarios.FEATURES` (so a policy can tell scenarios
    apart). ``episode_log`` collects each finished episode's metrics."""
    import gymnasium

    from mjrescue.envs.rescue.env import OBS_DIM, RescueCityParallelEnv
    from mjrescue.envs.rescue.scenarios import FEATURES, reset_kwargs, scenario_features

    class SuiteEnv(RescueCityParallelEnv):
        def __init__(self):
            super().__init__(config)
            self.scenarios = list(scenarios)
            self._obs_space = gymnasium.spaces.Box(0.0, 1.0, (OBS_DIM + len(FEATURES),),
                                                   np.float32)
            self.episode_log = []

        def _start(self, rng):
            sc = self.scenarios[int(rng.integers(len(self.scenarios)))] if self.scenarios \
                else None
            self.sim.reset(rng, **reset_kwargs(sc))
            m = self.sim.metrics()
            self._fiery_prev, self._burnt_prev = m["fiery_buildings"], m["burned_civilians"]

        def _observe(self, k):
            f = scenario_features(self.sim.city, self.sim.ignited)
            return np.concatenate([super()._observe(k),
                                   np.clip(f, 0.0, 1.0).astype(np.float32)])

        def step(self, actions):
            out = super().step(actions)
            if not self.agents:
                self.episode_log.append(self.sim.metrics())
            return out

    return SuiteEnv()


def train_ppo(config: RescueConfig, timesteps: int, seed: int, scenarios=None):
    """PPO over behaviours (:func:`train_sb3`); returns the model and the training
    episodes' final metrics."""
    model, log, _ = train_sb3("ppo", config, timesteps, seed, scenarios)
    return model, log


def train_sb3(algo: str, config: RescueConfig, timesteps: int, seed: int, scenarios=None,
              checkpoints=(), checkpoint_path=None):
    """PPO or DQN over behaviours, parameter-shared over the brigades
    (:class:`~mjrescue.envs.vec.ParallelVecEnv`, one slot per brigade), rewards scaled
    by ``VecNormalize``; on ``scenarios`` (a training suite, observations with the
    scenario's features) when given. At each agent-step count of ``checkpoints`` the
    model is saved to ``checkpoint_path(count)`` (saving draws no random number: the
    training is the one without checkpoints). Returns the model, the training
    episodes' final metrics and ``{count: path}``."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from mjrescue.envs.rescue.env import RescueCityParallelEnv
    from mjrescue.envs.vec import ParallelVecEnv

    from ..factory import algo_class

    make = (lambda: suite_env(config, scenarios)) if scenarios is not None else \
        (lambda: RescueCityParallelEnv(config))
    venv = ParallelVecEnv([make])
    inner = venv
    venv.seed(seed)
    # returns run to hundreds of buildings: scale rewards (not observations, already in [0, 1])
    venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=SB3_SETTINGS[algo]["gamma"])
    kw = dict(SB3_SETTINGS[algo])
    if algo == "ppo" and timesteps < 1200:
        kw.update(n_steps=max(8, timesteps // config.n_brigades), batch_size=40)
    if algo == "dqn" and timesteps < 5 * kw["learning_starts"]:
        kw.update(learning_starts=max(1, timesteps // 5), target_update_interval=max(
            1, timesteps // 10))
    model = algo_class(algo)("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kw)
    saved: dict[int, str] = {}
    todo = sorted(int(c) for c in checkpoints)

    class _Checkpoints(BaseCallback):
        def _on_step(self) -> bool:
            while todo and self.num_timesteps >= todo[0]:
                c = todo.pop(0)
                path = str(checkpoint_path(c))
                save_model(self.model, path)
                saved[c] = path
            return True

    model.learn(total_timesteps=timesteps, callback=_Checkpoints() if todo else None)
    log = list(getattr(inner.envs[0], "episode_log", []))
    venv.close()
    return model, log, saved


def _stats(rows: list[dict]) -> dict:
    f = np.array([r["fiery_buildings"] for r in rows], float)
    c = np.array([r["burned_civilians"] for r in rows], float)
    s = np.array([r["score_rsl21"] for r in rows], float)
    return {"fiery_buildings_mean": f.mean(), "fiery_buildings_sd": f.std(ddof=1) if len(f) > 1
            else 0.0, "burned_civilians_mean": c.mean(),
            "burned_civilians_sd": c.std(ddof=1) if len(c) > 1 else 0.0,
            "score_rsl21_mean": s.mean()}


def _wilcoxon_less(x, y) -> tuple[float, float]:
    """One-sided paired Wilcoxon signed-rank test that ``x < y``: (statistic, p)."""
    from scipy.stats import wilcoxon

    d = np.asarray(x, float) - np.asarray(y, float)
    if np.all(d == 0):
        return 0.0, 1.0
    res = wilcoxon(x, y, alternative="less", zero_method="wilcox")
    return float(res.statistic), float(res.pvalue)


def _bar_figure(run: ReportRun, name: str, table: list[dict], key: str, title: str) -> str:
    """Mean ± SD of ``key`` per controller: behaviours, random baselines, learned."""
    names = [r["controller"] for r in table]
    mean = [r[f"{key}_mean"] for r in table]
    sd = [r[f"{key}_sd"] for r in table]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.8))
    n_fixed = len(BEHAVIORS)
    n_random = CONTROLLERS.index(LEARNED[0]) - n_fixed
    colors = (["#4c72b0"] * n_fixed + ["#8c8c8c"] * n_random
              + ["#55a868"] * (len(names) - n_fixed - n_random))
    ax.bar(range(len(names)), mean, yerr=sd, color=colors[:len(names)], capsize=3)
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=40, ha="right", fontsize=8)
    ax.set_ylabel(key.replace("_", " "))
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return run.figure(fig, name, dpi=120)


def _budget(quick: bool) -> dict:
    """Every budget of both reports (fixed before any run; ``quick``: a smoke run)."""
    if quick:
        return dict(n_eval=2, n_cycles=60, q_off=2, q_on=2, la=2, ppo_steps=200,
                    suite_eval=3, suite_train=3, suite_val=2, screen_batch=8, max_candidates=16,
                    suite_episodes=4, checkpoints=(2, 4), context_sizes=(2, 3),
                    lookahead_every=20, lookahead_horizon=20, suite_ppo_steps=200,
                    suite_dqn_steps=200, sb3_checkpoints=(100, 200), noise_replicates=1)
    return dict(n_eval=30, n_cycles=300, q_off=50, q_on=60, la=50, ppo_steps=25_000,
                suite_eval=100, suite_train=100, suite_val=20, screen_batch=100,
                max_candidates=800, suite_episodes=400, checkpoints=(25, 50, 100, 200, 400),
                context_sizes=(10, 25, 50, 100), lookahead_every=25, lookahead_horizon=50,
                suite_ppo_steps=50_000, suite_dqn_steps=50_000,
                sb3_checkpoints=(6250, 12_500, 25_000, 50_000), noise_replicates=7)


# ----------------------------------------------------------------- trials
def _configs(n_cycles: int) -> tuple[RescueConfig, RescueConfig]:
    """The offline/evaluation config (3 fires, 5 brigades) and the online one (4, 10)."""
    return (RescueConfig(n_cycles=n_cycles),
            RescueConfig(n_cycles=n_cycles, n_ignitions=4, n_brigades=10))


def train_trial(params: dict, seed: int) -> dict:
    """A sweep trial (:mod:`mjrescue.train.sweep`): train one learner of the reports.

    ``params["learner"]``: ``qlearning`` (offline ``seeds_offline``, online
    ``seeds_online``; returns the tables after each phase and every training
    episode), ``automata`` (``seeds``; returns ``p``, ``a``, ``b``) or ``ppo``
    (``timesteps`` with seed ``seed``; the model is saved to ``model_path``).
    Also returns ``wall_s``. Simulations within one training are sequential, so the
    whole training is one trial.
    """
    cfg, online_cfg = _configs(params["n_cycles"])
    t = time.time()
    kind = params["learner"]
    if kind == "qlearning":
        log_rows = []
        q, q_off, q_on = train_qlearning(
            lambda: RescueSim(cfg), params["seeds_offline"], params["seeds_online"],
            make_online_sim=lambda: RescueSim(online_cfg), epsilon=Q_ONLINE_EPSILON,
            log=lambda phase, s, m: log_rows.append({"phase": phase, "seed": s, **m}))
        out = {"q": q.q.tolist(), "q_off": q_off.tolist(), "q_on": q_on.tolist(),
               "actions": list(q.actions), "lr": q.lr, "state_width": q.state_width,
               "log": log_rows}
    elif kind == "automata":
        la = train_automata(lambda: RescueSim(cfg), params["seeds"])
        out = {"p": la.p.tolist(), "a": la.a, "b": la.b}
    elif kind in ("ppo", "dqn"):
        path = Path(params["model_path"])
        ckpts = params.get("checkpoints", ())
        model, log, saved = train_sb3(
            kind, cfg, params["timesteps"], seed, params.get("scenarios"), checkpoints=ckpts,
            checkpoint_path=lambda c: path.with_name(f"{path.stem}_{c}{path.suffix}"))
        save_model(model, params["model_path"])
        out = {"model_path": params["model_path"], "model_sha1": sha1_of(params["model_path"]),
               "checkpoints": {str(c): {"model_path": p, "model_sha1": sha1_of(p)}
                               for c, p in saved.items()},
               "log": [{k: m[k] for k in ("fiery_buildings", "burned_civilians")} for m in log]}
    elif kind in ("qlearning-suite", "automata-suite"):
        sel = QLearningSelector(epsilon=Q_ONLINE_EPSILON) if kind == "qlearning-suite" \
            else LRPAutomata()
        log_rows = []
        tables = train_on_scenarios(
            RescueSim(cfg), sel, params["scenarios"], params["episodes"],
            checkpoints=tuple(params["checkpoints"]),
            log=lambda e, i, m: log_rows.append({"episode": e + 1, "scenario": i,
                                                 "fiery_buildings": m["fiery_buildings"],
                                                 "burned_civilians": m["burned_civilians"]}))
        key = "q" if kind == "qlearning-suite" else "p"
        out = {"tables": {str(k): v.tolist() for k, v in tables.items()}, "log": log_rows,
               "table": key}
        if key == "q":
            out.update(actions=list(sel.actions), lr=sel.lr, state_width=sel.state_width)
        else:
            out.update(a=sel.a, b=sel.b)
    else:
        raise ValueError(f"learner must be qlearning, automata, ppo or dqn (or a -suite "
                         f"variant), got {kind!r}")
    out["wall_s"] = time.time() - t
    return out


def _q_selector(res: dict) -> QLearningSelector:
    q = np.array(res["q"], dtype=float)
    return QLearningSelector(n_states=q.shape[0], state_width=res["state_width"], lr=res["lr"],
                             actions=tuple(res["actions"]), q=q)


def _automata(res: dict) -> LRPAutomata:
    return LRPAutomata(a=res["a"], b=res["b"], greedy=True, p=np.array(res["p"], dtype=float))


_MEMO: dict = {}  # simulators and loaded PPO policies, per process


def eval_trial(params: dict, seed: int) -> dict:
    """A sweep trial: one evaluation episode (seed ``seed``) of ``params["controller"]``.

    Controllers: a behaviour name, ``random-target``, ``random-behavior``,
    ``random-1-3`` (behaviours 1-3 at random), ``qlearning`` / ``automata`` (the
    learnt tables in ``params["learnt"]``) or ``ppo`` / ``ppo-suite`` / ``dqn-suite``
    (``params["learnt"]["model_path"]``). ``params["replicate"]`` (k > 0) plays the
    scenario with the generator ``default_rng([suite_seed, index, 3, k])`` instead of
    its own (the same scenario under other noise).
    Returns the episode's metrics, the behaviours chosen (``counts``) and ``wall_s``.
    """
    cfg, _ = _configs(params["n_cycles"])
    if params.get("teams"):
        cfg = dataclasses.replace(cfg, teams=True)
    name, learnt = params["controller"], params.get("learnt")
    scenario = params.get("scenario")
    rng = episode_rng(scenario) if scenario is not None else np.random.default_rng(seed)
    if scenario is not None and params.get("replicate"):
        # the same scenario under other noise (burn rates, civilians' damage, random picks)
        rng = np.random.default_rng([scenario["suite_seed"], scenario["index"], 3,
                                     int(params["replicate"])])
    t = time.time()
    sim = None  # built once per process and config (about 0.6 s); reset by every episode
    if name in ("no-brigades", "lookahead"):
        if ("sim", cfg) not in _MEMO:
            _MEMO[("sim", cfg)] = RescueSim(cfg)
        sim = _MEMO[("sim", cfg)]
        if name == "no-brigades":
            m = run_episode(sim, None, rng, scenario=scenario)
            counts = [0] * (RANDOM_TARGET + 1)
        else:
            m, chosen = run_lookahead(sim, rng, scenario, every=params["every"],
                                      horizon=params["horizon"])
            counts = np.bincount(chosen, minlength=RANDOM_TARGET + 1).tolist()
        return {**m, "counts": counts, "trace_fiery": list(sim.trace_fiery),
                "wall_s": time.time() - t}
    if name in BEHAVIORS:
        inner = FixedBehavior(BEHAVIORS.index(name))
    elif name == "random-target":
        inner = FixedBehavior(RANDOM_TARGET)
    elif name == "random-behavior":
        inner = RandomBehavior()
    elif name == "random-1-3":
        inner = RandomBehavior((0, 1, 2))
    elif name in ("qlearning", "qlearning-suite"):
        inner = _q_selector(learnt)
    elif name in ("automata", "automata-suite"):
        inner = _automata(learnt)
    elif name == "context":
        inner = ContextSelector(mean=np.array(learnt["mean"]), scale=np.array(learnt["scale"]),
                                coef=np.array(learnt["coef"]))
    elif name in ("ppo", "ppo-suite", "dqn-suite"):
        from mjrescue.envs.rescue.env import RescueCityEnv

        key = (name, cfg, learnt["model_path"], learnt["model_sha1"])
        if key not in _MEMO:
            env = suite_env(cfg) if name.endswith("-suite") else RescueCityEnv(cfg)
            _MEMO[key] = PolicySelector(load_report_model(name.split("-")[0], learnt, env), env)
        inner = _MEMO[key]
        sim = inner.env.sim
    else:
        raise ValueError(f"unknown controller {name!r}")
    if sim is None:
        if ("sim", cfg) not in _MEMO:
            _MEMO[("sim", cfg)] = RescueSim(cfg)
        sim = _MEMO[("sim", cfg)]
    selector = _Counting(inner)
    m = run_episode(sim, selector, rng, scenario=scenario)
    return {**m, "counts": selector.counts.tolist(), "trace_fiery": list(sim.trace_fiery),
            "wall_s": time.time() - t}


def _episode_metrics(r: dict) -> dict:
    skip = {"key", "seed", "controller", "n_cycles", "learnt", "counts", "wall_s",
            "trace_fiery", "scenario", "every", "horizon", "replicate"}
    return {k: v for k, v in r.items() if k not in skip}


def _train_learners(run: ReportRun, B: dict, seed: int, which) -> dict:
    base = {"n_cycles": B["n_cycles"]}
    spec = {
        "qlearning": dict(base, learner="qlearning",
                          seeds_offline=_seeds(Q_OFFLINE_SEED0, seed, B["q_off"]),
                          seeds_online=_seeds(Q_ONLINE_SEED0, seed, B["q_on"])),
        "automata": dict(base, learner="automata", seeds=_seeds(LA_SEED0, seed, B["la"])),
        "ppo": dict(base, learner="ppo", timesteps=B["ppo_steps"],
                    model_path=str(run.cache_dir / "ppo" / "model.zip")),
    }
    trials = [Trial(f"train/{k}", spec[k], PPO_SEED0 + seed if k == "ppo" else 0)
              for k in which]
    run.forget_stale(train_trial, trials, "model_path")  # a PPO model counts while it is there
    rows = run.trials(train_trial, trials, local=True, progress=False)
    return {k: r for k, r in zip(which, rows)}


def _evaluate(run: ReportRun, trained: dict, controllers, eval_seeds, n_cycles: int) -> dict:
    """controller -> one result per evaluation seed (common random numbers)."""
    learnt = {"qlearning": lambda r: {k: r[k] for k in ("q", "actions", "lr", "state_width")},
              "automata": lambda r: {k: r[k] for k in ("p", "a", "b")},
              "ppo": lambda r: {k: r[k] for k in ("model_path", "model_sha1")}}
    trials = []
    for name in controllers:
        params = {"controller": name, "n_cycles": n_cycles}
        if name in learnt:
            params["learnt"] = learnt[name](trained[name])
        trials += [Trial(f"eval/{name}/seed={es}", params, es) for es in eval_seeds]
    rows = run.trials(eval_trial, trials, local=True, desc="evaluation")
    n = len(eval_seeds)
    return {name: rows[i * n:(i + 1) * n] for i, name in enumerate(controllers)}


def _training_note(B: dict, q: QLearningSelector, la: LRPAutomata | None = None) -> str:
    """The training budgets in words, the fires and brigades from :func:`_configs`."""
    off, on = _configs(B["n_cycles"])
    names = ", ".join(BEHAVIORS[a] for a in q.actions)
    text = (f"Q-learning offline {B['q_off']} simulations ({off.n_ignitions} fires, "
            f"{off.n_brigades} brigades, behaviours {q.actions[0] + 1}-{q.actions[-1] + 1} "
            f"({names}) uniformly at random), online {B['q_on']} ({on.n_ignitions} fires, "
            f"{on.n_brigades} brigades, epsilon {Q_ONLINE_EPSILON})")
    if la is not None:
        text += (f"; L_RP automata {B['la']} simulations (a = {la.a}, b = {la.b}); PPO "
                 f"{B['ppo_steps']} agent-steps (SB3, parameter-shared over the brigades, "
                 "rewards scaled by VecNormalize)")
    return text


def _seed_note(seed: int, with_others: bool) -> str:
    text = (f"Q-learning offline {_seeds(Q_OFFLINE_SEED0, seed, 1)[0]}.., online "
            f"{_seeds(Q_ONLINE_SEED0, seed, 1)[0]}..")
    if with_others:
        text += f", automata {_seeds(LA_SEED0, seed, 1)[0]}.., PPO {PPO_SEED0 + seed}"
    return text


# ----------------------------------------------------------------- rescue-behaviors
#: Suite of candidate scenarios (map seed 0): ``default_rng([SUITE_SEED0 + seed, i])``.
SUITE_SEED0 = 70_000
#: A scenario discriminates when, with no brigade, at least this share of the ordinary
#: buildings is fire-damaged at the last cycle.
DISCRIMINATING_SHARE = 0.25
#: Controllers of rescue-behaviors, in table order (``oracle`` is derived: per scenario
#: the best of the eight behaviours run to the end).
SUITE_LEARNED = ("qlearning", "automata", "qlearning-suite", "automata-suite", "context",
                 "ppo-suite", "dqn-suite")
#: The SB3 learners of rescue-behaviors (checkpoints evaluated on the validation suite).
SUITE_SB3 = ("ppo-suite", "dqn-suite")
SUITE_CONTROLLERS = ("no-brigades", *BEHAVIORS, "random-target", "random-behavior",
                     *SUITE_LEARNED, "lookahead", "oracle")
#: Bootstrap of the paired mean differences (scipy.stats.bootstrap, percentile method).
BOOTSTRAP = dict(n_resamples=9999, confidence_level=0.95, method="percentile")
#: Family-wise error control over every test of the report (statsmodels multipletests).
MULTITEST = "holm"
PER_SCENARIO_COLS = ["controller", "scenario", "fiery_buildings", "burning_buildings",
                     "burnt_out", "burned_civilians", "dead_civilians", "alive_civilians",
                     "civilian_hp_share", "score_rsl21", "score_legacy", "water_used"]


def _suite_trials(name, params, scenarios, tag):
    return [Trial(f"{tag}/{name}/scenario={sc['index']}", dict(params, controller=name,
                                                               scenario=sc), sc["index"])
            for sc in scenarios]


def _build_suites(run: ReportRun, sim: RescueSim, B: dict, seed: int, parallel: bool,
                  extra: dict | None = None, suite_seed0: int = SUITE_SEED0):
    """Screen candidates in index order (no-brigade baselines) until the evaluation,
    validation and training suites are full of discriminating scenarios."""
    need = B["suite_eval"] + B["suite_val"] + B["suite_train"]
    threshold = DISCRIMINATING_SHARE * len(sim.ordinary)
    screened, base = [], []
    while len(screened) < B["max_candidates"]:
        start = len(screened)
        cands = [draw_scenario(sim, i, suite_seed0 + seed)
                 for i in range(start, min(start + B["screen_batch"], B["max_candidates"]))]
        rows = run.trials(eval_trial, _suite_trials("no-brigades", {"n_cycles": B["n_cycles"],
                                                                    **(extra or {})},
                                                    cands, "screen"),
                          local=not parallel, desc="no-brigade screening")
        screened += cands
        base += rows
        if sum(r["fiery_buildings"] >= threshold for r in base) >= need:
            break
    disc = [i for i, r in enumerate(base) if r["fiery_buildings"] >= threshold]
    padded = 0
    if len(disc) < need:  # only a smoke run can get here: fill with the fiercest trivial
        rest = sorted(set(range(len(base))) - set(disc), key=lambda i: -base[i]["fiery_buildings"])
        padded = need - len(disc)
        disc = disc + rest[:padded]
    ev = disc[:B["suite_eval"]]
    va = disc[B["suite_eval"]:B["suite_eval"] + B["suite_val"]]
    tr = disc[B["suite_eval"] + B["suite_val"]:need]
    trivial = [i for i in range(len(base)) if base[i]["fiery_buildings"] < threshold]
    return dict(screened=screened, base=base, eval=[screened[i] for i in ev],
                val=[screened[i] for i in va], train=[screened[i] for i in tr],
                eval_base=[base[i] for i in ev], trivial=trivial, padded=padded,
                threshold=threshold)


#: Measures where more is better (wins count ``x > y``); elsewhere fewer is better.
HIGHER_BETTER = ("alive_civilians", "score_legacy", "score_rsl21", "civilian_hp_share")


def _paired(x, y, seed: int, higher_better: bool = False) -> dict:
    """Paired comparison of ``x`` and ``y`` over the same scenarios: mean difference
    ``x - y``, its bootstrap CI, a two-sided Wilcoxon signed-rank p, and the scenarios
    where ``x`` is better (wins) or worse (losses)."""
    from scipy.stats import bootstrap, wilcoxon

    d = np.asarray(x, float) - np.asarray(y, float)
    if np.all(d == d[0]):
        lo = hi = float(d[0])
        p = 1.0 if d[0] == 0 else 0.0
    else:
        ci = bootstrap((d,), np.mean, random_state=np.random.default_rng(seed), **BOOTSTRAP)
        lo, hi = float(ci.confidence_interval.low), float(ci.confidence_interval.high)
        p = float(wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue) \
            if np.any(d != 0) else 1.0
    better = d > 0 if higher_better else d < 0
    worse = d < 0 if higher_better else d > 0
    return {"mean_difference": float(d.mean()), "ci_low": lo, "ci_high": hi, "p": p,
            "wins": int(better.sum()), "losses": int(worse.sum()), "n": len(d)}


def _holm(tests: list[dict]) -> None:
    from statsmodels.stats.multitest import multipletests

    if not tests:
        return
    rej, p_adj, _, _ = multipletests([t["p"] for t in tests], alpha=SIGNIFICANCE,
                                     method=MULTITEST)
    for t, r, pa in zip(tests, rej, p_adj):
        t["p_holm"] = float(pa)
        t["significant"] = bool(r)


@study_report("rescue-behaviors", "rescue city (fire-brigade study): fixed behaviours, random "
              "baselines, learned selectors, lookahead and hindsight oracle on >= 100 "
              "discriminating scenarios with their no-brigade baselines (Figs. 1-4, 9)")
def run_behaviors(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                  address: str | None = None, run: ReportRun | None = None,
                  **_ignored) -> dict:
    B = _budget(quick)
    cfg = RescueConfig(n_cycles=B["n_cycles"])
    parallel = not quick  # smoke runs stay in this process (their trials are counted)
    sim = RescueSim(cfg)
    S = _build_suites(run, sim, B, seed, parallel)
    base = {"n_cycles": B["n_cycles"]}
    fixed = (*BEHAVIORS, "random-target", "random-behavior")

    # -- training (paper protocols, suite learners, PPO): one trial each
    spec = {
        "qlearning": dict(base, learner="qlearning",
                          seeds_offline=_seeds(Q_OFFLINE_SEED0, seed, B["q_off"]),
                          seeds_online=_seeds(Q_ONLINE_SEED0, seed, B["q_on"])),
        "automata": dict(base, learner="automata", seeds=_seeds(LA_SEED0, seed, B["la"])),
        "qlearning-suite": dict(base, learner="qlearning-suite", scenarios=S["train"],
                                episodes=B["suite_episodes"], checkpoints=B["checkpoints"]),
        "automata-suite": dict(base, learner="automata-suite", scenarios=S["train"],
                               episodes=B["suite_episodes"], checkpoints=B["checkpoints"]),
        "ppo-suite": dict(base, learner="ppo", timesteps=B["suite_ppo_steps"],
                          scenarios=S["train"], checkpoints=B["sb3_checkpoints"],
                          model_path=str(run.cache_dir / "ppo-suite" / "model.zip")),
        "dqn-suite": dict(base, learner="dqn", timesteps=B["suite_dqn_steps"],
                          scenarios=S["train"], checkpoints=B["sb3_checkpoints"],
                          model_path=str(run.cache_dir / "dqn-suite" / "model.zip")),
    }
    t_trials = [Trial(f"train/{k}", v, PPO_SEED0 + seed if k in SUITE_SB3 else 0)
                for k, v in spec.items()]
    run.forget_stale(train_trial, t_trials, "model_path")
    tr_rows = run.trials(train_trial, t_trials, local=not parallel, desc="training")
    trained = dict(zip(spec, tr_rows))

    # -- fixed behaviours and random baselines: evaluation, validation, training suites
    trials = []
    for name in fixed:
        trials += _suite_trials(name, base, S["eval"], "eval")
    for name in BEHAVIORS:
        trials += _suite_trials(name, base, S["val"], "val")
        trials += _suite_trials(name, base, S["train"], "train")
    rows = run.trials(eval_trial, trials, local=not parallel, desc="fixed behaviours")
    res = {}
    for t, r in zip(trials, rows):
        tag, name, _ = t.key.split("/")
        res.setdefault(tag, {}).setdefault(name, []).append(r)

    # -- the best fixed behaviour under other noise: how much a hindsight pick among
    #    runs that differ only in their random numbers gains (the headroom's noise share)
    best_fixed = min(BEHAVIORS, key=lambda b: np.mean([r["fiery_buildings"]
                                                      for r in res["eval"][b]]))
    trials = []
    for k in range(1, B["noise_replicates"] + 1):
        trials += _suite_trials(best_fixed, dict(base, replicate=k), S["eval"], f"noise{k}")
    rows = run.trials(eval_trial, trials, local=not parallel, desc="noise replicates")
    noise = [rows[i::len(S["eval"])] for i in range(len(S["eval"]))]  # per scenario

    # -- the scenario-level selector, fitted on the training suite's outcomes
    def cost(r):
        return r["fiery_buildings"] + cfg.civilian_penalty * r["burned_civilians"]

    Xtr = np.array([scenario_features(sim.city, sc["ignitions"]) for sc in S["train"]])
    Ctr = np.array([[cost(res["train"][b][i]) for b in BEHAVIORS]
                    for i in range(len(S["train"]))])
    Xva = np.array([scenario_features(sim.city, sc["ignitions"]) for sc in S["val"]])
    Fva = np.array([[res["val"][b][i]["fiery_buildings"] for b in BEHAVIORS]
                    for i in range(len(S["val"]))])
    ctx_curve = []
    for n in B["context_sizes"]:
        n = min(n, len(Xtr))
        sel = ContextSelector().fit(Xtr[:n], Ctr[:n])
        pick = [sel.choose(x) for x in Xva]
        ctx_curve.append({"learner": "context", "budget": n, "unit": "training scenarios",
                          "val_fiery_mean": float(np.mean(Fva[np.arange(len(pick)), pick]))})
    ctx = ContextSelector().fit(Xtr, Ctr)

    # -- learned selectors, lookahead; suite learners' checkpoints on the validation suite
    def learnt_of(name):
        r = trained[name]
        if name == "qlearning":
            return {k: r[k] for k in ("q", "actions", "lr", "state_width")}
        if name == "automata":
            return {k: r[k] for k in ("p", "a", "b")}
        if name in ("qlearning-suite", "automata-suite"):
            last = str(max(int(k) for k in r["tables"]))
            return _suite_learnt(r, last)
        if name == "context":
            return {"mean": ctx.mean.tolist(), "scale": ctx.scale.tolist(),
                    "coef": ctx.coef.tolist()}
        return {k: r[k] for k in ("model_path", "model_sha1")}

    def sb3_ckpts(name):  # agent-steps -> the checkpoint's model (a short run may save fewer)
        return {int(c): v for c, v in trained[name].get("checkpoints", {}).items()}

    trained["context"] = {}
    trials = []
    for name in SUITE_LEARNED:
        trials += _suite_trials(name, dict(base, learnt=learnt_of(name)), S["eval"], "eval")
    trials += _suite_trials("lookahead", dict(base, every=B["lookahead_every"],
                                              horizon=B["lookahead_horizon"]),
                            S["eval"], "eval")
    for name in ("qlearning-suite", "automata-suite"):
        for c in B["checkpoints"]:
            trials += _suite_trials(name, dict(base, learnt=_suite_learnt(trained[name], str(c))),
                                    S["val"], f"curve{c}")
    for name in SUITE_SB3:
        for c, learnt in sb3_ckpts(name).items():
            trials += _suite_trials(name, dict(base, learnt=learnt), S["val"], f"steps{c}")
    rows = run.trials(eval_trial, trials, local=not parallel, desc="learned selectors")
    for t, r in zip(trials, rows):
        tag, name, _ = t.key.split("/")
        res.setdefault(tag, {}).setdefault(name, []).append(r)
    curves = list(ctx_curve)
    for name in ("qlearning-suite", "automata-suite"):
        for c in B["checkpoints"]:
            curves.append({"learner": name, "budget": c, "unit": "training episodes",
                           "val_fiery_mean": float(np.mean(
                               [r["fiery_buildings"] for r in res[f"curve{c}"][name]]))})
    for name in SUITE_SB3:
        for c in sb3_ckpts(name):
            curves.append({"learner": name, "budget": c, "unit": "agent-steps",
                           "val_fiery_mean": float(np.mean(
                               [r["fiery_buildings"] for r in res[f"steps{c}"][name]]))})
    ev = res["eval"]
    ev["no-brigades"] = S["eval_base"]
    n_ev = len(S["eval"])
    best_idx = [int(np.argmin([ev[b][i]["fiery_buildings"] for b in BEHAVIORS]))
                for i in range(n_ev)]
    ev["oracle"] = [dict(ev[BEHAVIORS[j]][i], counts=[0] * (RANDOM_TARGET + 1))
                    for i, j in enumerate(best_idx)]
    return _behaviors_outputs(run, B, cfg, S, ev, trained, curves, best_idx, Fva, ctx,
                              (best_fixed, noise))


def _suite_learnt(r: dict, ckpt: str) -> dict:
    table = r["tables"][ckpt]
    if r["table"] == "q":
        return {"q": table, "actions": r["actions"], "lr": r["lr"],
                "state_width": r["state_width"]}
    return {"p": table, "a": r["a"], "b": r["b"]}


def _controller_stats(rows: list[dict]) -> dict:
    out = {}
    for k in ("fiery_buildings", "burned_civilians", "alive_civilians", "score_rsl21"):
        v = np.array([r[k] for r in rows], float)
        q1, med, q3 = np.percentile(v, [25, 50, 75])
        out.update({f"{k}_mean": v.mean(), f"{k}_median": med, f"{k}_q1": q1, f"{k}_q3": q3})
    return out


RESULT_COLS = ("controller", "fiery_buildings_mean", "fiery_buildings_median", "fiery_buildings_q1",
               "fiery_buildings_q3", "burned_civilians_mean", "alive_civilians_mean",
               "alive_civilians_median", "score_rsl21_mean")


def _behaviors_outputs(run, B, cfg, S, ev, trained, curves, best_idx, Fva, ctx,
                       noise_runs) -> dict:
    names = [n for n in SUITE_CONTROLLERS if n in ev]
    table = [{"controller": n, **_controller_stats(ev[n])} for n in names]
    by = {r["controller"]: r for r in table}
    atomic_write_text(run.path("results.csv"), csv_text(table, RESULT_COLS, **CSV))
    rows = [{"controller": n, "scenario": sc["index"], **_episode_metrics(r)}
            for n in names for sc, r in zip(S["eval"], ev[n])]
    atomic_write_text(run.path("per_scenario.csv"), csv_text(rows, PER_SCENARIO_COLS, **CSV))
    scen_rows = [{"scenario": sc["index"], "suite": suite,
                  "ignitions": " ".join(map(str, sc["ignitions"])),
                  "no_brigade_fiery": int(S["base"][sc["index"]]["fiery_buildings"]),
                  "discriminating": int(S["base"][sc["index"]]["fiery_buildings"]
                                        >= S["threshold"])}
                 for suite, lst in (("eval", S["eval"]), ("val", S["val"]), ("train", S["train"]))
                 for sc in lst]
    in_suite = {r["scenario"] for r in scen_rows}
    scen_rows += [{"scenario": sc["index"], "suite": "trivial" if i in S["trivial"] else "spare",
                   "ignitions": " ".join(map(str, sc["ignitions"])),
                   "no_brigade_fiery": int(S["base"][i]["fiery_buildings"]),
                   "discriminating": int(i not in S["trivial"])}
                  for i, sc in enumerate(S["screened"]) if sc["index"] not in in_suite]
    atomic_write_text(run.path("scenarios.csv"), csv_text(
        scen_rows, ["scenario", "suite", "ignitions", "no_brigade_fiery", "discriminating"],
        **CSV))
    atomic_write_text(run.path("learning_curves.csv"), csv_text(
        curves, ["learner", "budget", "unit", "val_fiery_mean"], **CSV))

    # -- paired tests, one Holm family
    order = sorted(BEHAVIORS, key=lambda n: by[n]["fiery_buildings_mean"])
    best = order[0]
    tests = []
    for i, n in enumerate(names):
        if n == best:
            continue
        for metric in ("fiery_buildings", "alive_civilians"):
            x = [r[metric] for r in ev[n]]
            y = [r[metric] for r in ev[best]]
            tests.append({"controller": n, "vs": best, "metric": metric,
                          **_paired(x, y, run.seed + 7 * i + (metric == "alive_civilians"),
                                    higher_better=metric in HIGHER_BETTER)})
    for i, n in enumerate(SUITE_LEARNED):
        x = [r["fiery_buildings"] for r in ev[n]]
        y = [r["fiery_buildings"] for r in ev["random-behavior"]]
        tests.append({"controller": n, "vs": "random-behavior", "metric": "fiery_buildings",
                      **_paired(x, y, run.seed + 1000 + i)})
    _holm(tests)
    test_cols = ["controller", "vs", "metric", "n", "mean_difference", "ci_low", "ci_high",
                 "wins", "losses", "p", "p_holm", "significant"]
    atomic_write_text(run.path("tests.csv"), csv_text(tests, test_cols, **CSV))
    use = {n: np.sum([r["counts"] for r in ev[n]], axis=0) for n in (*SUITE_LEARNED, "lookahead")}
    use[ "oracle"] = np.bincount(best_idx, minlength=RANDOM_TARGET + 1)
    usage = {n: u[:len(BEHAVIORS)] / max(1, u[:len(BEHAVIORS)].sum()) for n, u in use.items()}
    atomic_write_text(run.path("behavior_use.csv"), csv_text(
        [{"controller": n, **{b: float(u[i]) for i, b in enumerate(BEHAVIORS)}}
         for n, u in usage.items()], ["controller", *BEHAVIORS], **CSV))

    noise_best, noise = noise_runs
    if noise_best != best:
        raise RuntimeError(f"noise replicates ran {noise_best!r}, the best fixed is {best!r}")
    # per scenario: the evaluation run of `best` and its replicates under other noise
    runs = np.array([[ev[best][i]["fiery_buildings"]] + [r["fiery_buildings"] for r in noise[i]]
                     for i in range(len(S["eval"]))], float)
    atomic_write_text(run.path("noise_replicates.csv"), csv_text(
        [{"scenario": sc["index"], "controller": best, "replicate": k,
          "fiery_buildings": runs[i, k]} for i, sc in enumerate(S["eval"])
         for k in range(runs.shape[1])],
        ["scenario", "controller", "replicate", "fiery_buildings"], **CSV))
    noise_stats = {"runs": runs, "gain": _paired(runs.min(axis=1), runs[:, 0], run.seed + 2000)}

    _figures(run, B, cfg, ev, names, best, order[-1], trained, curves, by, Fva)
    run.write_report(_behaviors_md(run, B, cfg, S, table, by, tests, order, usage, curves,
                                   trained, Fva, ev, noise_stats))
    shutil.rmtree(run.cache_dir, ignore_errors=True)  # kept until the report is written
    metrics = {"wall_time_s": run.wall(), "n_eval_scenarios": len(S["eval"]),
               "n_screened": len(S["screened"]), "n_trivial": len(S["trivial"]),
               "n_cycles": cfg.n_cycles}
    for r in table:
        n = r["controller"].replace("-", "_")
        metrics[f"fiery_buildings_mean_{n}"] = r["fiery_buildings_mean"]
        metrics[f"alive_civilians_mean_{n}"] = r["alive_civilians_mean"]
    return {k: float(v) for k, v in metrics.items()}


FIG_SET = ("no-brigades", "random-behavior", "qlearning", "automata", "context",
           "ppo-suite", "dqn-suite", "lookahead", "oracle")


def _figures(run, B, cfg, ev, names, best, worst, trained, curves, by, Fva) -> None:
    plt = pyplot()
    show = [n for n in ("no-brigades", best, worst, *FIG_SET[1:]) if n in ev]
    show = list(dict.fromkeys(show))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    # ECDF of fiery buildings
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for i, n in enumerate(show):
        v = np.sort([r["fiery_buildings"] for r in ev[n]])
        ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=n,
                color=colors[i % len(colors)], lw=1.4)
    ax.set_xlabel(f"fiery buildings at cycle {cfg.n_cycles}")
    ax.set_ylabel("share of scenarios")
    ax.set_title(f"ECDF over the {len(ev[best])} evaluation scenarios", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    run.figure(fig, "ecdf_fiery.png", dpi=120)
    # fire over time: median and quartile band
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    t = np.arange(1, cfg.n_cycles + 1)
    for i, n in enumerate(show):
        tr = np.array([r["trace_fiery"] for r in ev[n]], float)
        q1, med, q3 = np.percentile(tr, [25, 50, 75], axis=0)
        c = colors[i % len(colors)]
        ax.plot(t, med, color=c, label=n, lw=1.4)
        ax.fill_between(t, q1, q3, color=c, alpha=0.12)
    ax.set_xlabel("cycle")
    ax.set_ylabel("fiery buildings (median, quartile band)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    run.figure(fig, "fire_over_time.png", dpi=120)
    # distributions of every controller: fiery buildings and civilians alive (violins)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for ax, key in zip(axes, ("fiery_buildings", "alive_civilians")):
        data = [[r[key] for r in ev[n]] for n in names]
        ax.violinplot(data, showmedians=True)
        ax.set_ylabel(key.replace("_", " "))
    axes[1].set_xticks(range(1, len(names) + 1))
    axes[1].set_xticklabels(names, rotation=40, ha="right", fontsize=8)
    fig.tight_layout()
    run.figure(fig, "distributions.png", dpi=120)
    # learning curves on the validation suite
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    best_val = Fva.mean(axis=0).min() if len(Fva) else np.nan
    oracle_val = Fva.min(axis=1).mean() if len(Fva) else np.nan
    for ax, learner in zip(axes[:2], ("qlearning-suite", "automata-suite")):
        c = [r for r in curves if r["learner"] == learner]
        ax.plot([r["budget"] for r in c], [r["val_fiery_mean"] for r in c], marker="o",
                label=learner)
        ax.set_xscale("log")
        ax.set_xlabel("training episodes")
    c = [r for r in curves if r["learner"] == "context"]
    axes[2].plot([r["budget"] for r in c], [r["val_fiery_mean"] for r in c], marker="o",
                 label="context")
    axes[2].set_xlabel("training scenarios (x 8 behaviours)")
    for learner in SUITE_SB3:
        c = [r for r in curves if r["learner"] == learner]
        if c:
            axes[3].plot([r["budget"] for r in c], [r["val_fiery_mean"] for r in c], marker="o",
                         label=learner)
    axes[3].set_xscale("log")
    axes[3].set_xlabel("training agent-steps")
    for ax in axes:
        ax.axhline(best_val, color="k", ls="--", lw=1, label="best fixed (validation)")
        ax.axhline(oracle_val, color="g", ls=":", lw=1, label="oracle (validation)")
        ax.set_ylabel("validation fiery buildings (mean)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    run.figure(fig, "learning_curves.png", dpi=120)
    # PPO training episodes and the suite learners' training episodes (running mean)
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    for name in ("qlearning-suite", "automata-suite", *SUITE_SB3):
        log = trained[name].get("log", [])
        v = np.array([r["fiery_buildings"] for r in log], float)
        if len(v):
            w = max(1, len(v) // 20)
            ax.plot(np.arange(1, len(v) + 1), np.convolve(v, np.ones(w) / w, mode="same"),
                    label=f"{name} (running mean of {w})")
    ax.set_xlabel("training episode")
    ax.set_ylabel("fiery buildings in the training episode")
    ax.legend(fontsize=7)
    fig.tight_layout()
    run.figure(fig, "training_episodes.png", dpi=120)


def _test_row(t: dict) -> list:
    return [t["controller"], t["vs"], t["metric"].replace("_", " "), fmt(t["mean_difference"], 1),
            f"[{fmt(t['ci_low'], 1)}, {fmt(t['ci_high'], 1)}]", f"{t['wins']}/{t['losses']}",
            fmt_p(t["p"]), fmt_p(t["p_holm"]), "yes" if t["significant"] else "no"]


def _behaviors_md(run, B, cfg, S, table, by, tests, order, usage, curves, trained, Fva,
                  ev, noise_stats) -> list[str]:
    n_b = len(BEHAVIORS)
    best = order[0]
    n_ev = len(S["eval"])
    head = run.header(
        "rescue-behaviors: behaviour selection in the rescue city (fire-brigade study)",
        budget=(f"{n_ev} evaluation scenarios x {len(table)} controllers, {cfg.n_cycles} "
                f"cycles; {len(S['screened'])} candidate scenarios screened; training: "
                f"Q-learning (paper) {B['q_off']} + {B['q_on']} simulations, automata (paper) "
                f"{B['la']}; suite learners {B['suite_episodes']} episodes on "
                f"{len(S['train'])} training scenarios; context selector "
                f"{len(S['train'])} x {n_b} episodes; PPO {B['suite_ppo_steps']} agent-steps"
                f"{' (QUICK run)' if run.quick else ''}"),
        seeds=(f"scenario suite {SUITE_SEED0 + run.seed} (candidate i: "
               f"default_rng([{SUITE_SEED0 + run.seed}, i])); paper-protocol training "
               f"{_seed_note(run.seed, False)}, automata {_seeds(LA_SEED0, run.seed, 1)[0]}..; "
               f"PPO {PPO_SEED0 + run.seed}"),
        extra=[f"map: the study's ({cfg.n_buildings} buildings, {cfg.n_civilians} civilians, "
               f"{cfg.n_ignitions} ignition points, {cfg.n_brigades} fire brigades, "
               f"{cfg.n_cycles} cycles), map seed {cfg.map_seed}; brigades decide every "
               f"{cfg.decision_period} cycles; RCRS rules: 3-of-4 radiating walls, refuges "
               f"only (2010 refill rules), the misc simulator's civilian damage"])
    n_triv = len(S["trivial"])
    scen = (f"## Scenarios\n\nCandidates are drawn in index order (ignitions: "
            f"{cfg.n_ignitions} distinct ordinary buildings; civilians: {cfg.n_civilians} "
            f"buildings, both uniform) and each is first run with no brigade for "
            f"{cfg.n_cycles} cycles. A scenario **discriminates** when, left alone, at "
            f"least {fmt(DISCRIMINATING_SHARE, pct=True)} of the ordinary buildings "
            f"({fmt(S['threshold'], 0)}) are fire-damaged at cycle {cfg.n_cycles}. Of "
            f"{len(S['screened'])} candidates, {len(S['screened']) - n_triv} discriminate "
            f"and {n_triv} are **trivial** (reported apart: no-brigade fiery buildings "
            + (f"median {fmt(np.median([S['base'][i]['fiery_buildings'] for i in S['trivial']]), 0)}, "
               f"max {fmt(max(S['base'][i]['fiery_buildings'] for i in S['trivial']), 0)}"
               if n_triv else "none") +
            f"). The first {n_ev} discriminating candidates form the evaluation suite, the next "
            f"{len(S['val'])} the validation suite (learning curves) and the next "
            f"{len(S['train'])} the training suite. Every controller plays every evaluation "
            f"scenario with the same random generator (paired). `scenarios.csv` lists them all."
            + (f" QUICK run: {S['padded']} suite places filled with the fiercest trivial "
               f"candidates." if S["padded"] else ""))
    res = md_table(["controller", "fiery buildings mean", "median [IQR]", "burnt civilians",
                    "civilians alive mean", "median", "RSL21 score"],
                   [[r["controller"], fmt(r["fiery_buildings_mean"], 1),
                     f"{fmt(r['fiery_buildings_median'], 0)} [{fmt(r['fiery_buildings_q1'], 0)}-"
                     f"{fmt(r['fiery_buildings_q3'], 0)}]", fmt(r["burned_civilians_mean"], 1),
                     fmt(r["alive_civilians_mean"], 1), fmt(r["alive_civilians_median"], 0),
                     fmt(r["score_rsl21_mean"], 2)] for r in table])
    nb = by["no-brigades"]["fiery_buildings_mean"]
    orc = by["oracle"]["fiery_buildings_mean"]
    bf = by[best]["fiery_buildings_mean"]
    la = by["lookahead"]["fiery_buildings_mean"]
    spread = [max(ev[b][i]["fiery_buildings"] for b in BEHAVIORS)
              - min(ev[b][i]["fiery_buildings"] for b in BEHAVIORS) for i in range(n_ev)]
    head_room = (
        f"## Headroom\n\nWith no brigade the evaluation scenarios end with {fmt(nb, 1)} fiery "
        f"buildings on average; the best fixed behaviour (`{best}`, chosen on these very "
        f"scenarios: a baseline favoured by hindsight) {fmt(bf, 1)}. The **hindsight oracle** "
        f"(per scenario the best of the {n_b} behaviours, each run to the end) reaches "
        f"{fmt(orc, 1)}: a selector that picks one behaviour per scenario could gain at most "
        f"{fmt(bf - orc, 1)} fiery buildings ({fmt((bf - orc) / max(bf, 1e-9), pct=True)}) over "
        f"`{best}`. The **per-decision greedy lookahead** (every {B['lookahead_every']} cycles "
        f"all brigades take the behaviour that does best over the next "
        f"{B['lookahead_horizon']} cycles, seen from a snapshot with the same future noise) "
        f"reaches {fmt(la, 1)}. Per scenario, the {n_b} behaviours end between "
        f"{fmt(np.min(spread), 0)} and {fmt(np.max(spread), 0)} fiery buildings apart (median "
        f"{fmt(np.median(spread), 0)}), against {fmt(nb - bf, 1)} between no brigade and "
        f"`{best}` on average. "
        f"The oracle picks (`behavior_use.csv`): "
        + ", ".join(f"{b} {fmt(usage['oracle'][i], 2)}" for i, b in enumerate(BEHAVIORS)) + ".")
    fam = [t for t in tests]
    t_md = md_table(["controller", "vs", "measure", "mean diff", "95% CI", "wins/losses", "p",
                     "p (Holm)", "Holm < 0.05"], [_test_row(t) for t in fam])
    learned_vs_best = [t for t in tests if t["controller"] in SUITE_LEARNED and t["vs"] == best
                       and t["metric"] == "fiery_buildings"]
    winners = [t for t in learned_vs_best if t["significant"] and t["mean_difference"] < 0]
    top = min(learned_vs_best, key=lambda t: t["mean_difference"])
    if winners:
        w = min(winners, key=lambda t: t["mean_difference"])
        verdict = (f"A learned selector beats the best fixed behaviour: `{w['controller']}` "
                   f"ends with {fmt(-w['mean_difference'], 1)} fewer fiery buildings than "
                   f"`{best}` (95% CI [{fmt(-w['ci_high'], 1)}, {fmt(-w['ci_low'], 1)}], "
                   f"better on {w['wins']} and worse on {w['losses']} of {w['n']} scenarios, "
                   f"Holm-corrected p = {fmt_p(w['p_holm'])}).")
    else:
        verdict = (f"**No learned selector beats the best fixed behaviour** at the "
                   f"{fmt(SIGNIFICANCE, pct=True)} level after Holm correction. The closest, "
                   f"`{top['controller']}`, differs by {fmt(top['mean_difference'], 1)} fiery "
                   f"buildings (95% CI [{fmt(top['ci_low'], 1)}, {fmt(top['ci_high'], 1)}], "
                   f"Holm p = {fmt_p(top['p_holm'])}), against a hindsight headroom of "
                   f"{fmt(bf - orc, 1)} (oracle) and {fmt(bf - la, 1)} (lookahead).")
    best_val = Fva.mean(axis=0).min() if len(Fva) else float("nan")
    oracle_val = Fva.min(axis=1).mean() if len(Fva) else float("nan")
    curve_names = ("qlearning-suite", "automata-suite", "context", *SUITE_SB3)
    curve_txt = "; ".join(
        f"`{ln}` ({next(r['unit'] for r in curves if r['learner'] == ln)}) "
        + ", ".join(f"{r['budget']}: {fmt(r['val_fiery_mean'], 1)}"
                    for r in curves if r["learner"] == ln)
        for ln in curve_names if any(r["learner"] == ln for r in curves))
    learning = (
        "## Learning\n\nWhat was tried (all settings fixed in `mjrescue.train.reports.rescue` "
        "before the run; every candidate is in the tables):\n\n"
        f"- `qlearning`, `automata`: the study's Q-learning (eq. 1; offline {B['q_off']}, "
        f"online {B['q_on']} simulations) and L_RP automata ({B['la']} simulations) as "
        "written, trained on drawn (unscreened) scenarios as the study did;\n"
        f"- `qlearning-suite`, `automata-suite`: the same learners trained for "
        f"{B['suite_episodes']} episodes on the training suite (epsilon {Q_ONLINE_EPSILON} for "
        "Q-learning, sampling for the automata), evaluated greedy;\n"
        f"- `context`: one behaviour per scenario from its features at cycle 0 "
        f"({', '.join(FEATURES)}), a ridge regression per behaviour of the episode's cost "
        f"(fiery buildings + {fmt(cfg.civilian_penalty, 0)} x burnt civilians) fitted on "
        f"{len(S['train'])} training scenarios x {n_b} behaviours (a contextual bandit with "
        "full feedback);\n"
        f"- `ppo-suite`: SB3 PPO ({B['suite_ppo_steps']} agent-steps, parameter-shared over "
        "the brigades) on the training suite, the env's observation plus the scenario's "
        "features;\n"
        f"- `dqn-suite`: SB3 DQN ({B['suite_dqn_steps']} agent-steps, the `rescue-dqn` "
        f"preset's settings: replay buffer {RESCUE_DQN['buffer_size']}, epsilon-greedy over "
        f"the first {fmt(RESCUE_DQN['exploration_fraction'], pct=True)} of the steps, target "
        f"network every {RESCUE_DQN['target_update_interval']} steps), the same observation, "
        "parameter sharing and reward scaling as PPO.\n\n"
        f"Learning curves on the validation suite ({len(S['val'])} scenarios, "
        f"`learning_curves.png`, `learning_curves.csv`; mean fiery buildings; best fixed "
        f"behaviour there {fmt(best_val, 1)}, oracle {fmt(oracle_val, 1)}): {curve_txt}. "
        "Training episodes (running means of the episodes each learner trained on): "
        "`training_episodes.png`.")
    why = _why_md(B, S, by, tests, best, curves, best_val, oracle_val, usage, noise_stats,
                  ev, winners)
    civ = [t for t in tests if t["metric"] == "alive_civilians" and t["controller"] in
           (*SUITE_LEARNED, "lookahead", "oracle", "no-brigades", "random-behavior")]
    civ_txt = ("## Civilians\n\nCivilians alive at the end are measured on their own (the "
               "server's damage model: random fire injuries each cycle inside a burning "
               "building, noisy growth; a burnt civilian need not die). Alive on average: "
               + ", ".join(f"`{n}` {fmt(by[n]['alive_civilians_mean'], 1)}"
                           for n in ("no-brigades", best, "random-behavior", "oracle",
                                     "lookahead")) + ". Against "
               f"`{best}` (paired, Holm, in the table above): "
               + "; ".join(f"`{t['controller']}` {fmt(t['mean_difference'], 1)} "
                           f"[{fmt(t['ci_low'], 1)}, {fmt(t['ci_high'], 1)}], Holm p "
                           f"{fmt_p(t['p_holm'])}" for t in civ) + ".")
    rb = [t for t in tests if t["vs"] == "random-behavior"]
    paper_claim = any(t["significant"] and t["mean_difference"] < 0 for t in rb)
    order_md = md_table(["rank", "ours (fewest fiery buildings first)", "mean", "the study"],
                        [[i + 1, f"`{n}`", fmt(by[n]["fiery_buildings_mean"], 1),
                          "best" if n == SEED_BEST else ("worst" if n == SEED_WORST else "")]
                         for i, n in enumerate(order)])
    return [
        head, scen,
        "## Results\n\nMeans, medians and quartiles over the evaluation scenarios "
        "(`results.csv`; every episode `per_scenario.csv`). Fiery buildings: ordinary "
        "buildings fire-damaged at the last cycle (fieryness 1-3, 5-8); burnt civilians: "
        "inside a burning building at some cycle; `oracle`: per scenario the best fixed "
        "behaviour. Figures: `ecdf_fiery.png` (ECDF), `distributions.png` (violins of every "
        "controller, fiery buildings and civilians alive), `fire_over_time.png` (fiery "
        "buildings per cycle, median and quartile band).",
        res, head_room,
        f"## Paired tests\n\nEvery controller against the best fixed behaviour `{best}` "
        "(fiery buildings and civilians alive), and every learned selector against random "
        "behaviours (the study's claim), over the same scenarios: mean difference (negative: "
        "fewer; for civilians alive positive: more), its 95% bootstrap CI (scipy.stats.bootstrap, percentile, "
        f"{BOOTSTRAP['n_resamples']} resamples), wins/losses (scenarios better / worse), "
        "two-sided Wilcoxon signed-rank p and Holm-corrected p over all "
        f"{len(tests)} tests (statsmodels multipletests), `tests.csv`.",
        t_md, verdict,
        "The study's claim that learned selection beats random behaviours "
        + ("holds for " + ", ".join(f"`{t['controller']}`" for t in rb
                                    if t["significant"] and t["mean_difference"] < 0)
           if paper_claim else "does NOT hold for any learned selector")
        + " here (Holm-corrected).",
        learning, why, civ_txt,
        "Share of decisions per behaviour (`behavior_use.csv`):",
        md_table(["controller", *BEHAVIORS], [[n, *u] for n, u in usage.items()],
                 cell=lambda v: fmt(v, 2)),
        f"## Our ordering of the {n_b} behaviours beside the study's\n\n"
        f"The study reports `{SEED_BEST}` best and `{SEED_WORST}` worst (its figures carry "
        "no numbers). " + _match_sentence(order),
        order_md,
        "## Where we differ from the paper",
        "\n".join([
            f"- The map is generated (a grid of blocks with {cfg.n_buildings} buildings), not "
            "the study's map; the fire model is the ResQ simulator of today's RCRS "
            "re-implemented (`mjrescue.envs.rescue.fire`), with 2010-era brigade constants.",
            "- Scenarios are screened for spread with no brigade (the study used one scenario, "
            "not described); the study's averages cannot be compared number for number.",
            "- 'Difficulty' and 'danger' are our definitions (`mjrescue.envs.rescue.behaviors`).",
            "- Q-learning state, rewards R[i] and Res_a are our reading of eq. 1 (documented in "
            "`mjrescue.agents.rescue.learners`); the L_RP penalty update is the standard one "
            "(the study prints the cases swapped).",
            f"- Brigades decide every {cfg.decision_period} cycles; civilians stay in their "
            "buildings (`teams=False`).",
            "- PPO, DQN, the context selector, the lookahead, the oracle and the noise "
            "replicates are not in the study.",
        ]),
    ]


#: A learning curve counts as flat when its last two checkpoints differ by at most this
#: share of the validation headroom (best fixed behaviour minus oracle).
FLAT_SHARE = 0.25
#: A learner "settled on" a behaviour when it picks it in at least this share of decisions.
SETTLED_SHARE = 0.95


def _why_md(B, S, by, tests, best, curves, best_val, oracle_val, usage, noise_stats, ev,
            winners) -> str:
    """Why no learned selector beats the best fixed behaviour (or, when one does, what the
    learners made of the headroom), in numbers of this run."""
    n_b = len(BEHAVIORS)
    bf, orc = by[best]["fiery_buildings_mean"], by["oracle"]["fiery_buildings_mean"]
    la = by["lookahead"]["fiery_buildings_mean"]
    head = bf - orc
    runs = noise_stats["runs"]
    g = noise_stats["gain"]
    k = runs.shape[1]
    n_gain, n_lo, n_hi = -g["mean_difference"], -g["ci_high"], -g["ci_low"]
    share = n_gain / head if head > 0 else float("nan")
    n_range = float(np.median(runs.max(axis=1) - runs.min(axis=1)))
    b_range = float(np.median([max(ev[b][i]["fiery_buildings"] for b in BEHAVIORS)
                               - min(ev[b][i]["fiery_buildings"] for b in BEHAVIORS)
                               for i in range(len(runs))]))
    title = (f"## Why no learned selector beats `{best}`" if not winners else
             "## Headroom and what the learners made of it")
    how = "mostly" if share >= 0.5 else ("partly" if share > 0 else "not")
    parts = [title, (
        f"**1. The headroom, and how much of it is noise.** The hindsight oracle ends "
        f"{fmt(head, 1)} fiery buildings below `{best}` "
        f"({fmt(head / max(bf, 1e-9), pct=True)} of its mean) and the lookahead "
        f"{fmt(bf - la, 1)}; both choose with the episode's own future random numbers in "
        f"view. The same hindsight choice among {k} runs of `{best}` alone, runs that differ "
        f"only in their random numbers (burn rates, civilians' damage; "
        f"`noise_replicates.csv`), gains {fmt(n_gain, 1)} fiery buildings (95% bootstrap CI "
        f"[{fmt(n_lo, 1)}, {fmt(n_hi, 1)}], descriptive, not in the test family): "
        f"{fmt(share, pct=True)} of the oracle's headroom ({how} noise, then). Per scenario "
        f"the {k} noise runs "
        f"of `{best}` end a median {fmt(n_range, 0)} fiery buildings apart, the {n_b} "
        f"behaviours {fmt(b_range, 0)}. A selector sees the scenario, not its future noise: "
        f"what the oracle gains beyond a pick of lucky noise, about "
        f"{fmt(head - n_gain, 1)} fiery buildings here (a rough measure, the two gains do "
        f"not add), is what knowing the right behaviour could be worth.")]
    hv = best_val - oracle_val

    def cap(v):
        return fmt((best_val - v) / hv, pct=True) if hv > 0 else "n/a"

    ctx = [r for r in curves if r["learner"] == "context"]
    if ctx:
        v = ctx[-1]["val_fiery_mean"]
        little = not (hv > 0 and (best_val - v) / hv >= 0.5)
        parts.append(
            ("**2. A scenario's features say little about which behaviour wins.** "
             if little else "**2. What a scenario's features tell.** ") + f"`context` "
            f"sees every training scenario's features at cycle 0 and the outcome of every "
            f"behaviour there (full feedback, {ctx[-1]['budget']} scenarios x {n_b} "
            f"behaviours); on the validation suite it ends with {fmt(v, 1)} fiery buildings "
            f"against {fmt(best_val, 1)} for the best fixed behaviour and {fmt(oracle_val, 1)} "
            f"for the oracle: {cap(v)} of the validation headroom (negative: worse than the "
            f"best fixed behaviour). Its curve over training scenarios: "
            + ", ".join(f"{r['budget']}: {fmt(r['val_fiery_mean'], 1)}" for r in ctx) + ".")
    rows, deltas = [], []
    for ln in ("qlearning-suite", "automata-suite", "context", *SUITE_SB3):
        c = [r for r in curves if r["learner"] == ln]
        if not c:
            continue
        last = c[-1]["val_fiery_mean"]
        d = abs(last - c[-2]["val_fiery_mean"]) if len(c) > 1 else float("nan")
        deltas.append(d)
        rows.append(f"`{ln}` {fmt(last, 1)} after {c[-1]['budget']} {c[-1]['unit']} ({cap(last)} "
                    f"of the headroom; last two checkpoints {fmt(d, 1)} apart)")
    finite = [d for d in deltas if np.isfinite(d)]
    flat = bool(finite) and hv > 0 and max(finite) <= FLAT_SHARE * hv
    below = [r for r in curves if r["val_fiery_mean"] < best_val]
    parts.append(
        ("**3. The learners end at or above the best fixed behaviour.** " if not below else
         "**3. The learning curves.** ") + "On the validation suite: " + "; ".join(rows) + ". "
        + (f"Every curve is flat at its budget: the last two checkpoints differ by at most "
           f"{fmt(max(finite), 1)}, within {fmt(FLAT_SHARE, pct=True)} of the validation "
           f"headroom ({fmt(hv, 1)})." if flat else
           f"Not every curve is flat at its budget (the last two checkpoints differ by up to "
           f"{fmt(max(finite) if finite else float('nan'), 1)} against a validation headroom of "
           f"{fmt(hv, 1)}): a larger budget might still move them.")
        + (" No checkpoint of any learner is below the best fixed behaviour on the validation "
           "suite." if not below else
           f" {len(below)} of {len(curves)} checkpoints are below it (best: "
           f"`{min(below, key=lambda r: r['val_fiery_mean'])['learner']}` "
           f"{fmt(min(r['val_fiery_mean'] for r in below), 1)}), none by a margin the "
           "evaluation suite confirms (section Paired tests)." if not winners else "."))
    bi = BEHAVIORS.index(best)
    sb3 = [(n, float(usage[n][bi])) for n in SUITE_SB3 if n in usage]
    if sb3:
        settled = [n for n, u in sb3 if u >= SETTLED_SHARE]
        parts.append(
            (f"**4. The deep learners settle on `{best}`.** " if len(settled) == len(sb3) else
             "**4. What the deep learners pick.** ") + f"Share of their decisions that pick "
            f"`{best}` on the evaluation suite: "
            + ", ".join(f"`{n}` {fmt(u, pct=True)}" for n, u in sb3) + ". "
            + (f"{' and '.join(f'`{n}`' for n in settled)} learned the best fixed behaviour "
               "itself: with no signal in the observation that tells when another behaviour "
               "does better, that is the best a learner without the future noise can do."
               if settled else "None of them settled on one behaviour."))
    learned = [t for t in tests if t["controller"] in SUITE_LEARNED and t["vs"] == best
               and t["metric"] == "fiery_buildings"]
    parts.append(
        f"**5. On the evaluation suite** ({len(runs)} scenarios), each learned selector minus "
        f"`{best}` (fiery buildings, mean and 95% CI, Holm p): "
        + "; ".join(f"`{t['controller']}` {fmt(t['mean_difference'], 1)} "
                    f"[{fmt(t['ci_low'], 1)}, {fmt(t['ci_high'], 1)}], {fmt_p(t['p_holm'])}"
                    for t in learned) + ".")
    return "\n\n".join(parts)


def _match_sentence(order: list[str]) -> str:
    best, worst = order[0] == SEED_BEST, order[-1] == SEED_WORST
    if best and worst:
        return "The ordering matches the seed's at both ends."
    if worst:
        return (f"The ordering matches the seed's at the worst end (`{SEED_WORST}` last) but "
                f"not at the best end (`{SEED_BEST}` is not first).")
    if best:
        return (f"The ordering matches the seed's at the best end (`{SEED_BEST}` first) but "
                f"not at the worst end (`{SEED_WORST}` is not last).")
    return "The ordering does not match the seed's at either end."


class _Counting:
    """Counts the behaviours a selector picks (evaluation only)."""

    def __init__(self, inner):
        self.inner = inner
        self.counts = np.zeros(RANDOM_TARGET + 1, dtype=np.int64)
        if hasattr(inner, "state"):
            self.state = inner.state
        if hasattr(inner, "begin"):
            self.begin = inner.begin

    def act(self, sim, k, rng):
        b = int(self.inner.act(sim, k, rng))
        self.counts[b] += 1
        return b


def _seeds(base: int, seed: int, n: int) -> list[int]:
    return [base + seed * 1000 + i for i in range(n)]


def _mean_sd(r: dict, key: str) -> str:
    return f"{fmt(r[key + '_mean'], 1)} ± {fmt(r[key + '_sd'], 1)}"


# ----------------------------------------------------------------- rescue-teams
#: Suite of the teams report (its own candidates, screened with police and ambulances on).
TEAMS_SUITE_SEED0 = 80_000
TEAMS_CONTROLLERS = ("no-brigades", *BEHAVIORS, "random-behavior", "context", "oracle")


def _teams_budget(quick: bool) -> dict:
    if quick:
        return dict(n_cycles=40, suite_eval=2, suite_val=0, suite_train=2, screen_batch=5,
                    max_candidates=5)
    return dict(n_cycles=300, suite_eval=30, suite_val=0, suite_train=30, screen_batch=40,
                max_candidates=240)


@study_report("rescue-teams", "rescue city (fire-brigade study) with police, ambulances and the "
              "earthquake's collapses: RoboCup's score per fire-brigade behaviour, a "
              "learned scenario-level selector and the hindsight oracle")
def run_teams(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
              address: str | None = None, run: ReportRun | None = None,
              **_ignored) -> dict:
    B = _teams_budget(quick)
    cfg = RescueConfig(n_cycles=B["n_cycles"], teams=True)
    parallel = not quick
    sim = RescueSim(cfg)
    base = {"n_cycles": B["n_cycles"], "teams": True}
    S = _build_suites(run, sim, B, seed, parallel, extra={"teams": True},
                      suite_seed0=TEAMS_SUITE_SEED0)
    trials = []
    for name in (*BEHAVIORS, "random-behavior"):
        trials += _suite_trials(name, base, S["eval"], "eval")
    for name in BEHAVIORS:
        trials += _suite_trials(name, base, S["train"], "train")
    rows = run.trials(eval_trial, trials, local=not parallel, desc="teams: fixed behaviours")
    res = {}
    for t, r in zip(trials, rows):
        tag, name, _ = t.key.split("/")
        res.setdefault(tag, {}).setdefault(name, []).append(r)
    # the context selector, cost = minus RoboCup's (legacy) score
    Xtr = np.array([scenario_features(sim.city, sc["ignitions"]) for sc in S["train"]])
    Ctr = np.array([[-res["train"][b][i]["score_legacy"] for b in BEHAVIORS]
                    for i in range(len(S["train"]))])
    ctx = ContextSelector().fit(Xtr, Ctr)
    learnt = {"mean": ctx.mean.tolist(), "scale": ctx.scale.tolist(), "coef": ctx.coef.tolist()}
    trials = _suite_trials("context", dict(base, learnt=learnt), S["eval"], "eval")
    for t, r in zip(trials, run.trials(eval_trial, trials, local=not parallel,
                                       desc="teams: context")):
        res["eval"].setdefault("context", []).append(r)
    ev = res["eval"]
    ev["no-brigades"] = S["eval_base"]
    n_ev = len(S["eval"])
    best_idx = [int(np.argmax([ev[b][i]["score_legacy"] for b in BEHAVIORS])) for i in range(n_ev)]
    ev["oracle"] = [ev[BEHAVIORS[j]][i] for i, j in enumerate(best_idx)]
    names = [n for n in TEAMS_CONTROLLERS if n in ev]

    def stat(n, k):
        v = np.array([r[k] for r in ev[n]], float)
        return v.mean(), *np.percentile(v, [25, 50, 75])

    table = []
    for n in names:
        row = {"controller": n}
        for k in ("score_legacy", "score_rsl21", "alive_civilians", "civilian_hp_share",
                  "rescued_civilians", "fiery_buildings"):
            m, q1, med, q3 = stat(n, k)
            row.update({f"{k}_mean": m, f"{k}_median": med, f"{k}_q1": q1, f"{k}_q3": q3})
        table.append(row)
    by = {r["controller"]: r for r in table}
    cols = ["controller", *[f"{k}_{s}" for k in ("score_legacy", "score_rsl21",
                                                 "alive_civilians", "civilian_hp_share",
                                                 "rescued_civilians", "fiery_buildings")
                            for s in ("mean", "median")]]
    atomic_write_text(run.path("results.csv"), csv_text(table, cols, **CSV))
    per = [{"controller": n, "scenario": sc["index"], **_episode_metrics(r)}
           for n in names for sc, r in zip(S["eval"], ev[n])]
    atomic_write_text(run.path("per_scenario.csv"), csv_text(
        per, [*PER_SCENARIO_COLS, "rescued_civilians"], **CSV))
    order = sorted(BEHAVIORS, key=lambda n: -by[n]["score_legacy_mean"])
    best = order[0]
    tests = []
    for i, n in enumerate(names):
        if n == best:
            continue
        for metric in ("score_legacy", "alive_civilians"):
            tests.append({"controller": n, "vs": best, "metric": metric,
                          **_paired([r[metric] for r in ev[n]], [r[metric] for r in ev[best]],
                                    run.seed + 11 * i + (metric == "alive_civilians"),
                                    higher_better=True)})
    _holm(tests)
    atomic_write_text(run.path("tests.csv"), csv_text(tests, [
        "controller", "vs", "metric", "n", "mean_difference", "ci_low", "ci_high", "wins",
        "losses", "p", "p_holm", "significant"], **CSV))
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.violinplot([[r["score_legacy"] for r in ev[n]] for n in names], showmedians=True)
    ax.set_xticks(range(1, len(names) + 1))
    ax.set_xticklabels(names, rotation=40, ha="right", fontsize=8)
    ax.set_ylabel("RoboCup score (legacy)")
    fig.tight_layout()
    run.figure(fig, "score_distributions.png", dpi=120)
    ctx_t = next(t for t in tests if t["controller"] == "context" and t["metric"] == "score_legacy")
    orc = by["oracle"]["score_legacy_mean"]
    bf = by[best]["score_legacy_mean"]
    verdict = (f"`context` vs `{best}`: {fmt(ctx_t['mean_difference'], 2)} score (95% CI "
               f"[{fmt(ctx_t['ci_low'], 2)}, {fmt(ctx_t['ci_high'], 2)}], wins/losses "
               f"{ctx_t['wins']}/{ctx_t['losses']}, Holm p = {fmt_p(ctx_t['p_holm'])}): the "
               "learned selector " + ("beats" if ctx_t["significant"] and
                                      ctx_t["mean_difference"] > 0 else
                                      ("is worse than" if ctx_t["significant"] else
                                       "is not distinguishable from"))
               + f" the best fixed behaviour; the hindsight oracle's headroom is "
               f"{fmt(orc - bf, 2)} score.")
    head = run.header(
        "rescue-teams: fire brigades, police and ambulances (fire-brigade study)",
        budget=(f"{len(S['eval'])} evaluation scenarios x {len(names)} controllers, "
                f"{cfg.n_cycles} cycles; context selector fitted on {len(S['train'])} training "
                f"scenarios x {len(BEHAVIORS)} behaviours; {len(S['screened'])} candidates "
                f"screened{' (QUICK run)' if quick else ''}"),
        seeds=f"scenario suite {TEAMS_SUITE_SEED0 + seed} (candidate i: default_rng([{TEAMS_SUITE_SEED0 + seed}, i]))",
        extra=[f"teams: {cfg.n_brigades} fire brigades, {cfg.n_police} police forces, "
               f"{cfg.n_ambulances} ambulances; road blockades on {fmt(cfg.blockade_prob, pct=True)} "
               "of the road nodes; the earthquake's collapses and buriedness of the server's "
               "collapse.cfg / misc.cfg (`mjrescue.envs.rescue.sim`)"])
    md = md_table(["controller", "RoboCup score mean", "median [IQR]", "RSL21", "alive",
                   "HP share", "rescued", "fiery buildings"],
                  [[r["controller"], fmt(r["score_legacy_mean"], 2),
                    f"{fmt(r['score_legacy_median'], 2)} [{fmt(r['score_legacy_q1'], 2)}-"
                    f"{fmt(r['score_legacy_q3'], 2)}]", fmt(r["score_rsl21_mean"], 2),
                    fmt(r["alive_civilians_mean"], 1), fmt(r["civilian_hp_share_mean"], 3),
                    fmt(r["rescued_civilians_mean"], 1), fmt(r["fiery_buildings_mean"], 1)]
                   for r in table])
    n_triv = len(S["trivial"])
    run.write_report([
        head,
        f"Scenarios: candidates screened as in `rescue-behaviors` (no fire brigade, police "
        f"and ambulances on); {len(S['screened']) - n_triv} of {len(S['screened'])} "
        f"discriminate (at least {fmt(DISCRIMINATING_SHARE, pct=True)} of the buildings "
        f"fire-damaged at cycle {cfg.n_cycles}), {n_triv} are trivial and left out."
        + (f" QUICK run: {S['padded']} places filled with trivial candidates." if S["padded"]
           else ""),
        "RoboCup's score (the legacy one of the server's kernel): (civilians alive + their HP "
        "share) x sqrt(building factor by fieryness, weighted by floor area); RSL21: alive x "
        "exp(-5 (1 - HP share)). Police clear the blockade nearest to their brigade; "
        "ambulances dig buried civilians out (1 buriedness per cycle) and carry them to "
        "refuges; the fire brigades choose as in `rescue-behaviors`.",
        md,
        f"Best fixed behaviour by RoboCup's score: `{best}` ({fmt(bf, 2)}); hindsight oracle "
        f"(per scenario the best of the {len(BEHAVIORS)}) {fmt(orc, 2)}; no fire brigade "
        f"{fmt(by['no-brigades']['score_legacy_mean'], 2)}. Ordering: "
        + ", ".join(f"`{n}` ({fmt(by[n]['score_legacy_mean'], 2)})" for n in order) + ".",
        "Paired tests against the best fixed behaviour (score and civilians alive; bootstrap "
        "95% CI, two-sided Wilcoxon, Holm over all tests; `tests.csv`):",
        md_table(["controller", "vs", "measure", "mean diff", "95% CI", "wins/losses", "p",
                  "p (Holm)", "Holm < 0.05"],
                 [[*_test_row(t)[:4], f"[{fmt(t['ci_low'], 2)}, {fmt(t['ci_high'], 2)}]",
                   *_test_row(t)[5:]] for t in tests]),
        verdict,
        "Figure: `score_distributions.png` (violins of RoboCup's score).",
    ])
    shutil.rmtree(run.cache_dir, ignore_errors=True)
    return {"wall_time_s": run.wall(), "n_eval_scenarios": float(n_ev),
            **{f"score_legacy_mean_{r['controller'].replace('-', '_')}": float(r["score_legacy_mean"])
               for r in table}}


# ----------------------------------------------------------------- rescue-qlearning
@study_report("rescue-qlearning", "rescue city (fire-brigade study): Q values per state after the "
              f"offline ({_budget(False)['q_off']}) and online ({_budget(False)['q_on']}) "
              "Q-learning phases (Figs. 7-8)")
def run_qlearning(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                  address: str | None = None, run: ReportRun | None = None,
                  **_ignored) -> dict:
    B = _budget(quick)
    cfg = RescueConfig(n_cycles=B["n_cycles"])
    # the training (sequential simulations) and each evaluation episode are sweep trials
    # cached in DIR/.trials until the report is written (an interrupted run resumes)
    trained = _train_learners(run, B, seed, ("qlearning",))["qlearning"]
    q = _q_selector(trained)
    q_off, q_on = np.array(trained["q_off"]), np.array(trained["q_on"])
    log_rows = trained["log"]
    names = [BEHAVIORS[a] for a in q.actions]
    rows = []
    for phase, table in (("offline", q_off), ("online", q_on)):
        for s in range(q.n_states):
            row = {"phase": phase, "state": s + 1}
            for a, n in enumerate(names):
                row[f"q_{n.replace('-', '_')}"] = float(table[s, a])
            row["greedy"] = names[int(np.argmax(table[s]))] if np.any(table[s]) else ""
            rows.append(row)
    cols = ["phase", "state", *[f"q_{n.replace('-', '_')}" for n in names], "greedy"]
    atomic_write_text(run.path("results.csv"), csv_text(rows, cols, **CSV))
    log_cols = ["phase", "seed", "fiery_buildings", "burning_buildings", "burned_civilians",
                "dead_civilians", "score_rsl21"]
    atomic_write_text(run.path("training.csv"), csv_text(log_rows, log_cols, **CSV))
    _q_figure(run, q_off, q_on, names, B)
    # greedy evaluation of the final table (3 fires, 5 brigades) vs random behaviours 1-3
    ev = _seeds(EVAL_SEED0, seed, B["n_eval"])
    runs = _evaluate(run, {"qlearning": trained}, ("qlearning", "random-1-3"), ev,
                     B["n_cycles"])
    greedy = [r["fiery_buildings"] for r in runs["qlearning"]]
    rand3 = [r["fiery_buildings"] for r in runs["random-1-3"]]
    visited = [int(np.any(q_on[s])) for s in range(q.n_states)]
    online = {r["state"]: r["greedy"] for r in rows if r["phase"] == "online" and r["greedy"]}

    def sd(x):
        return np.std(x, ddof=1) if len(x) > 1 else 0.0

    head = run.header(
        "rescue-qlearning: Q values per state (fire-brigade study, Figs. 7-8)",
        budget=f"{_training_note(B, q)}; {cfg.n_cycles} cycles; greedy evaluation on {len(ev)} "
               f"episodes{' (QUICK run)' if quick else ''}",
        seeds=f"training {_seed_note(seed, False)}; evaluation {ev[0]}..{ev[-1]}")
    lines = [
        head,
        f"Offline: {B['q_off']} simulations with behaviours chosen uniformly at random, Q "
        f"updated by eq. 1 (lr {q.lr}, no discount). Online: {B['q_on']} simulations from the "
        f"offline table, epsilon-greedy ({Q_ONLINE_EPSILON}). State = min({q.n_states - 1}, "
        f"burning buildings // {q.state_width}) + 1 (states 1-{q.n_states} in the figure); "
        f"{sum(visited)} of {q.n_states} states were visited.",
        "Figure `q_values.png`: Q per state after each phase; `results.csv`: the tables; "
        "`training.csv`: every training episode.",
        "Greedy behaviour per state after the online phase (visited states): "
        + ", ".join(f"{s}: {g}" for s, g in online.items()) + ".",
        f"Greedy final table on {len(ev)} evaluation seeds ({cfg.n_ignitions} fires, "
        f"{cfg.n_brigades} brigades): {fmt(np.mean(greedy), 1)} ± {fmt(sd(greedy), 1)} fiery "
        f"buildings vs {fmt(np.mean(rand3), 1)} ± {fmt(sd(rand3), 1)} for behaviours "
        f"{q.actions[0] + 1}-{q.actions[-1] + 1} at random.",
        _q_reading(online) + " The seed's Q values are shown as probabilities; ours are the "
        "raw undiscounted returns of eq. 1 (sums of +-1 rewards), so only their order "
        "compares.",
    ]
    run.write_report(lines)
    shutil.rmtree(run.cache_dir, ignore_errors=True)  # kept until the report is written
    return {"wall_time_s": run.wall(), "states_visited": sum(visited),
            "greedy_fiery_buildings_mean": float(np.mean(greedy)),
            "random3_fiery_buildings_mean": float(np.mean(rand3))}


def _q_reading(online: dict[int, str]) -> str:
    """The seed's reading of Figs. 7-8 (:data:`SEED_Q_READING`) beside ours: ``online``
    maps each visited state (from 1) to its greedy behaviour after the online phase."""
    r = SEED_Q_READING
    lo, hi = r["never_most_difficult"]
    early = [g for s, g in online.items() if s < r["early_easiest_before"]]
    middle = [g for s, g in online.items() if lo <= s <= hi]
    late = [g for s, g in online.items() if s > r["nearest_after"]]
    hopeless = [s for s in online if s > r["nothing_helps_after"]]
    return (f"The seed reads its figures as: easiest first in early states, never "
            f"most-difficult in states {lo}-{hi}, nearest after {r['nearest_after']}, nothing "
            f"helps after {r['nothing_helps_after']}. Ours: easiest in "
            f"{early.count('easiest')} of the {len(early)} visited states before "
            f"{r['early_easiest_before']}; most-difficult in {middle.count('most-difficult')} "
            f"of the {len(middle)} visited states {lo}-{hi}; nearest in "
            f"{late.count('nearest')} of the {len(late)} visited states after "
            f"{r['nearest_after']}; {len(hopeless)} visited states after "
            f"{r['nothing_helps_after']}.")


def _q_figure(run: ReportRun, q_off, q_on, names, B) -> str:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    states = np.arange(1, q_off.shape[0] + 1)
    for ax, table, title in ((axes[0], q_off, f"after {B['q_off']} offline simulations"),
                             (axes[1], q_on, f"after {B['q_on']} online simulations")):
        for a, n in enumerate(names):
            ax.plot(states, table[:, a], marker=".", label=n)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("state")
    axes[0].set_ylabel("Q")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return run.figure(fig, "q_values.png", dpi=120)


# ----------------------------------------------------------------- video
def write_episode_video(path: Path, behavior: str = "nearest", seed: int = EVAL_SEED0,
                        every: int = 2, fps: int = 10, **config) -> Path:
    """An MP4 of one episode through the MuJoCo scene (buildings coloured by fieryness)."""
    from mjrescue.envs.rendering import write_mp4
    from mjrescue.envs.rescue.env import RescueCityEnv

    env = RescueCityEnv(render_mode="rgb_array", **config)
    env.reset(seed=seed)
    b = BEHAVIORS.index(behavior)
    sim = env.sim
    for k in range(sim.n_brigades):
        sim.set_behavior(k, b)
    frames = [env.render()]
    while not sim.done:
        sim.run(every)
        frames.append(env.render())
    env.close()
    return write_mp4(frames, path, fps=fps)
