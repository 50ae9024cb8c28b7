"""What the rescue city's reports share (fire-brigade study, BonabRescue 2010): their
budgets and seeds, the trials (training a learner, one evaluation episode of a
controller), the screened scenario suites and the paired tests.

Each training (Q-learning, L_RP automata, PPO, DQN: sequential simulations, one trial
each) and each evaluation episode (controller x seed or scenario) is a trial of
:meth:`~mjrescue.train.reports.toolkit.ReportRun.trials` (:func:`train_trial`,
:func:`eval_trial`), cached in ``DIR/.trials`` until the report is written: an
interrupted report rerun runs only the missing trials and writes the same files.

Definitions: a *fiery building* at the end is an ordinary building that caught fire
at some point (fieryness 1-3 or 5-8: on fire, extinguished with damage, or burnt
out); a *burnt civilian* was inside a building while it burned
(:mod:`mjrescue.envs.rescue.sim`).
"""

from __future__ import annotations

import dataclasses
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
from mjrescue.envs.rescue.scenarios import draw_scenario, episode_rng
from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

from ..presets.rescue import SB3_SETTINGS
from ..runio import save_model
from .stats import BOOTSTRAP, MULTITEST, SIGNIFICANCE, holm, paired  # noqa: F401  (the reports' rt.*)
from .toolkit import ReportRun, Trial, fmt, fmt_p, sha1_of

#: Exploration of the online Q-learning phase (the seed: epsilon-greedy, 0.1).
Q_ONLINE_EPSILON = 0.1
#: CSV style of every table of these reports: floats to 4 decimals, CRLF line ends.
CSV = dict(float_format="%.4f", lineterminator="\r\n")

# Seeds: training and evaluation never share one.
EVAL_SEED0 = 10_000
Q_OFFLINE_SEED0 = 20_000
Q_ONLINE_SEED0 = 30_000
LA_SEED0 = 40_000
PPO_SEED0 = 50_000


# ----------------------------------------------------------------- budgets
def budget(quick: bool) -> dict:
    """Every budget of rescue-behaviors and rescue-qlearning (fixed before any run;
    ``quick``: a smoke run)."""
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


def seed_range(base: int, seed: int, n: int) -> list[int]:
    """``n`` seeds from ``base`` for the report's ``--seed`` (1000 apart per seed)."""
    return [base + seed * 1000 + i for i in range(n)]


def training_text(B: dict, q: QLearningSelector, la: LRPAutomata | None = None) -> str:
    """The training budgets in words, the fires and brigades from :func:`configs`."""
    off, on = configs(B["n_cycles"])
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


def seeds_text(seed: int, with_others: bool) -> str:
    """The training seeds in words (first of each range)."""
    text = (f"Q-learning offline {seed_range(Q_OFFLINE_SEED0, seed, 1)[0]}.., online "
            f"{seed_range(Q_ONLINE_SEED0, seed, 1)[0]}..")
    if with_others:
        text += f", automata {seed_range(LA_SEED0, seed, 1)[0]}.., PPO {PPO_SEED0 + seed}"
    return text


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


# ----------------------------------------------------------------- trials
def configs(n_cycles: int) -> tuple[RescueConfig, RescueConfig]:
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
    cfg, online_cfg = configs(params["n_cycles"])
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


def q_selector(res: dict) -> QLearningSelector:
    q = np.array(res["q"], dtype=float)
    return QLearningSelector(n_states=q.shape[0], state_width=res["state_width"], lr=res["lr"],
                             actions=tuple(res["actions"]), q=q)


def automata_of(res: dict) -> LRPAutomata:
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
    cfg, _ = configs(params["n_cycles"])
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
        inner = q_selector(learnt)
    elif name in ("automata", "automata-suite"):
        inner = automata_of(learnt)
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
    selector = Counting(inner)
    m = run_episode(sim, selector, rng, scenario=scenario)
    return {**m, "counts": selector.counts.tolist(), "trace_fiery": list(sim.trace_fiery),
            "wall_s": time.time() - t}


def episode_metrics(r: dict) -> dict:
    skip = {"key", "seed", "controller", "n_cycles", "learnt", "counts", "wall_s",
            "trace_fiery", "scenario", "every", "horizon", "replicate"}
    return {k: v for k, v in r.items() if k not in skip}


class Counting:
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


def train_learners(run: ReportRun, B: dict, seed: int, which) -> dict:
    base = {"n_cycles": B["n_cycles"]}
    spec = {
        "qlearning": dict(base, learner="qlearning",
                          seeds_offline=seed_range(Q_OFFLINE_SEED0, seed, B["q_off"]),
                          seeds_online=seed_range(Q_ONLINE_SEED0, seed, B["q_on"])),
        "automata": dict(base, learner="automata", seeds=seed_range(LA_SEED0, seed, B["la"])),
        "ppo": dict(base, learner="ppo", timesteps=B["ppo_steps"],
                    model_path=str(run.cache_dir / "ppo" / "model.zip")),
    }
    trials = [Trial(f"train/{k}", spec[k], PPO_SEED0 + seed if k == "ppo" else 0)
              for k in which]
    run.forget_stale(train_trial, trials, "model_path")  # a PPO model counts while it is there
    rows = run.trials(train_trial, trials, local=True, progress=False)
    return {k: r for k, r in zip(which, rows)}


def evaluate_controllers(run: ReportRun, trained: dict, controllers, eval_seeds,
                         n_cycles: int) -> dict:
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


# ----------------------------------------------------------------- suites and tests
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
PER_SCENARIO_COLS = ["controller", "scenario", "fiery_buildings", "burning_buildings",
                     "burnt_out", "burned_civilians", "dead_civilians", "alive_civilians",
                     "civilian_hp_share", "score_rsl21", "score_legacy", "water_used"]


def by_key(trials: list[Trial], rows: list[dict], res: dict | None = None) -> dict:
    """Trial results as ``res[tag][controller]`` lists (scenario order), from trials keyed
    ``tag/controller/scenario=i`` (:func:`suite_trials`); added to ``res`` where given."""
    res = {} if res is None else res
    for t, r in zip(trials, rows):
        tag, name, _ = t.key.split("/")
        res.setdefault(tag, {}).setdefault(name, []).append(r)
    return res


def suite_trials(name, params, scenarios, tag):
    return [Trial(f"{tag}/{name}/scenario={sc['index']}", dict(params, controller=name,
                                                               scenario=sc), sc["index"])
            for sc in scenarios]


def build_suites(run: ReportRun, sim: RescueSim, B: dict, seed: int, parallel: bool,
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
        rows = run.trials(eval_trial, suite_trials("no-brigades", {"n_cycles": B["n_cycles"],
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


def test_row(t: dict) -> list:
    return [t["controller"], t["vs"], t["metric"].replace("_", " "), fmt(t["mean_difference"], 1),
            f"[{fmt(t['ci_low'], 1)}, {fmt(t['ci_high'], 1)}]", f"{t['wins']}/{t['losses']}",
            fmt_p(t["p"]), fmt_p(t["p_holm"]), "yes" if t["significant"] else "no"]


