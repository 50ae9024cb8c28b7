"""Reports of the rescue city (seed 000, BonabRescue 2010).

``rescue-behaviors``: fiery buildings and burnt civilians at the end of 300-cycle
episodes for each of the eight fixed behaviours, random targets, random
behaviours and the learned selectors (Q-learning, L_RP automata, PPO), on the same
evaluation seeds (common random numbers), mean ± SD, with paired one-sided Wilcoxon
signed-rank tests of each learned selector against random behaviours. The seed's
Figs. 1-4 and 9.

``rescue-qlearning``: the Q values per state of the seed's Q-learning after the
offline (50 simulations, 3 fires, 5 brigades) and online (60 simulations, 4 fires,
10 brigades) phases: Figs. 7-8.

Each training (Q-learning, L_RP automata, PPO: sequential simulations, one trial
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

import shutil
import time
from pathlib import Path

import numpy as np

from mjrescue.agents.rescue.learners import (
    FixedBehavior,
    LRPAutomata,
    QLearningSelector,
    RandomBehavior,
    run_episode,
    train_automata,
    train_qlearning,
)
from mjrescue.envs.rescue.behaviors import BEHAVIORS, RANDOM_TARGET
from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

from ..registry import Preset, register_preset, register_report
from ..runio import atomic_write_text, save_model, write_json
from .toolkit import ReportRun, Trial, csv_text, fmt, fmt_p, md_table, pyplot, sha1_of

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
    description="rescue city (seed 000): PPO behaviour selection, parameter-shared "
                "over the 5 brigades (rescue_city_v0), the study's map",
    env_id="pz:rescue_city_v0",
    algo="ppo",
    algo_kwargs={"ppo": dict(RESCUE_PPO)},
    timesteps=50_000,
    n_copies=1,
    tags=("rescue", "seed-000"),
))
register_preset(Preset(
    name="rescue-dqn",
    description="rescue city (seed 000): DQN behaviour selection, parameter-shared "
                "over the 5 brigades (rescue_city_v0), the study's map",
    env_id="pz:rescue_city_v0",
    algo="dqn",
    algo_kwargs={"dqn": {"learning_rate": 5e-4, "buffer_size": 50_000, "learning_starts": 1000,
                         "batch_size": 64, "gamma": 0.99, "train_freq": 4,
                         "target_update_interval": 1000, "exploration_fraction": 0.3}},
    timesteps=50_000,
    n_copies=1,
    tags=("rescue", "seed-000"),
))


# ----------------------------------------------------------------- helpers
class PolicySelector:
    """An SB3 policy as a behaviour selector (observations of ``RescueCity-v0``)."""

    def __init__(self, model, env):
        self.model, self.env = model, env

    def act(self, sim, k, rng):
        obs = self.env._observe(k)
        a, _ = self.model.predict(obs, deterministic=True)
        return int(a)


def train_ppo(config: RescueConfig, timesteps: int, seed: int):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from mjrescue.envs.rescue.env import RescueCityParallelEnv
    from mjrescue.envs.vec import ParallelVecEnv

    venv = ParallelVecEnv([lambda: RescueCityParallelEnv(config)])
    venv.seed(seed)
    # returns run to hundreds of buildings: scale rewards (not observations, already in [0, 1])
    venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=RESCUE_PPO["gamma"])
    kw = dict(RESCUE_PPO)
    if timesteps < 1200:
        kw.update(n_steps=max(8, timesteps // config.n_brigades), batch_size=40)
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kw)
    model.learn(total_timesteps=timesteps)
    venv.close()
    return model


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
    if quick:
        return dict(n_eval=2, n_cycles=60, q_off=2, q_on=2, la=2, ppo_steps=200)
    return dict(n_eval=30, n_cycles=300, q_off=50, q_on=60, la=50, ppo_steps=25_000)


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
    elif kind == "ppo":
        model = train_ppo(cfg, params["timesteps"], seed)
        save_model(model, params["model_path"])
        out = {"model_path": params["model_path"], "model_sha1": sha1_of(params["model_path"])}
    else:
        raise ValueError(f"learner must be qlearning, automata or ppo, got {kind!r}")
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
    learnt tables in ``params["learnt"]``) or ``ppo`` (``params["learnt"]["model_path"]``).
    Returns the episode's metrics, the behaviours chosen (``counts``) and ``wall_s``.
    """
    cfg, _ = _configs(params["n_cycles"])
    name, learnt = params["controller"], params.get("learnt")
    t = time.time()
    sim = None  # built once per process and config (about 0.6 s); reset by every episode
    if name in BEHAVIORS:
        inner = FixedBehavior(BEHAVIORS.index(name))
    elif name == "random-target":
        inner = FixedBehavior(RANDOM_TARGET)
    elif name == "random-behavior":
        inner = RandomBehavior()
    elif name == "random-1-3":
        inner = RandomBehavior((0, 1, 2))
    elif name == "qlearning":
        inner = _q_selector(learnt)
    elif name == "automata":
        inner = _automata(learnt)
    elif name == "ppo":
        from stable_baselines3 import PPO

        from mjrescue.envs.rescue.env import RescueCityEnv

        key = ("ppo", cfg, learnt["model_path"], learnt["model_sha1"])
        if key not in _MEMO:
            env = RescueCityEnv(cfg)
            _MEMO[key] = PolicySelector(PPO.load(learnt["model_path"], device="cpu"), env)
        inner = _MEMO[key]
        sim = inner.env.sim
    else:
        raise ValueError(f"unknown controller {name!r}")
    if sim is None:
        if ("sim", cfg) not in _MEMO:
            _MEMO[("sim", cfg)] = RescueSim(cfg)
        sim = _MEMO[("sim", cfg)]
    selector = _Counting(inner)
    m = run_episode(sim, selector, np.random.default_rng(seed))
    return {**m, "counts": selector.counts.tolist(), "wall_s": time.time() - t}


def _episode_metrics(r: dict) -> dict:
    skip = {"key", "seed", "controller", "n_cycles", "learnt", "counts", "wall_s"}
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
@register_report("rescue-behaviors", "rescue city (seed 000): fiery buildings and burnt "
                 "civilians per behaviour, random baselines and learned selectors (Figs. 1-4, 9)")
def run_behaviors(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                  address: str | None = None, **_ignored) -> dict:
    run = ReportRun("rescue-behaviors", out_dir, quick=quick, seed=seed, backend=backend,
                    address=address)
    B = _budget(quick)
    cfg = RescueConfig(n_cycles=B["n_cycles"])
    eval_seeds = _seeds(EVAL_SEED0, seed, B["n_eval"])
    # every training and every evaluation episode is a sweep trial cached in DIR/.trials
    # until the report is written: a rerun after an interruption runs only the missing ones
    trained = _train_learners(run, B, seed, LEARNED)
    timings = {f"train_{k}_s": trained[k]["wall_s"] for k in LEARNED}
    runs = _evaluate(run, trained, CONTROLLERS, eval_seeds, B["n_cycles"])
    timings["evaluate_s"] = sum(r["wall_s"] for rs in runs.values() for r in rs)
    per_seed = {n: [_episode_metrics(r) for r in runs[n]] for n in CONTROLLERS}
    q = _q_selector(trained["qlearning"])
    la = _automata(trained["automata"])
    counts = {n: np.sum([r["counts"] for r in runs[n]], axis=0) for n in CONTROLLERS}
    table = [{"controller": n, **_stats(per_seed[n])} for n in CONTROLLERS]
    atomic_write_text(run.path("results.csv"), csv_text(table, COLUMNS, **CSV))
    rows = [{"controller": n, "seed": es, **m} for n in CONTROLLERS
            for es, m in zip(eval_seeds, per_seed[n])]
    per_seed_cols = ["controller", "seed", "fiery_buildings", "burning_buildings", "burnt_out",
                     "burned_civilians", "dead_civilians", "score_rsl21", "score_legacy",
                     "water_used"]
    atomic_write_text(run.path("per_seed.csv"), csv_text(rows, per_seed_cols, **CSV))

    # tests: each learned selector vs random behaviours, paired over the seeds
    tests = []
    rb = [m["fiery_buildings"] for m in per_seed["random-behavior"]]
    for name in (*LEARNED, *BEHAVIORS):
        x = [m["fiery_buildings"] for m in per_seed[name]]
        stat, p = _wilcoxon_less(x, rb) if len(x) > 1 else (0.0, 1.0)
        tests.append({"controller": name, "vs": "random-behavior", "metric": "fiery_buildings",
                      "mean_difference": float(np.mean(np.subtract(x, rb))),
                      "wilcoxon_W": stat, "p_one_sided": p})
    test_cols = ["controller", "vs", "metric", "mean_difference", "wilcoxon_W", "p_one_sided"]
    atomic_write_text(run.path("tests.csv"), csv_text(tests, test_cols, **CSV))

    _bar_figure(run, "fiery_buildings.png", table, "fiery_buildings",
                f"Fiery buildings at cycle {cfg.n_cycles} (mean ± SD, {len(eval_seeds)} seeds)")
    _bar_figure(run, "burned_civilians.png", table, "burned_civilians",
                f"Burnt civilians at cycle {cfg.n_cycles} (mean ± SD, {len(eval_seeds)} seeds)")

    by = {r["controller"]: r for r in table}
    order = sorted(BEHAVIORS, key=lambda n: by[n]["fiery_buildings_mean"])
    metrics = {"wall_time_s": run.wall(), "n_eval_seeds": len(eval_seeds),
               "n_cycles": cfg.n_cycles, **{f"{k}": v for k, v in timings.items()}}
    for r in table:
        n = r["controller"].replace("-", "_")
        metrics[f"fiery_buildings_mean_{n}"] = r["fiery_buildings_mean"]
        metrics[f"burned_civilians_mean_{n}"] = r["burned_civilians_mean"]
    for tst in tests[:len(LEARNED)]:
        metrics[f"p_{tst['controller']}_vs_random_behavior"] = tst["p_one_sided"]
    metrics = {k: float(v) for k, v in metrics.items()}
    write_json(run.path("q_table.json"), {"q": q.q.tolist(), "actions": list(q.actions)})
    write_json(run.path("automata.json"), {"p": la.p.tolist(), "a": la.a, "b": la.b})
    usage = {n: counts[n][:len(BEHAVIORS)] / max(1, counts[n].sum()) for n in LEARNED}
    use_rows = [{"controller": n, **{b: float(u[i]) for i, b in enumerate(BEHAVIORS)}}
                for n, u in usage.items()]
    atomic_write_text(run.path("behavior_use.csv"),
                      csv_text(use_rows, ["controller", *BEHAVIORS], **CSV))
    run.write_report(_behaviors_md(run, table, tests, order, cfg, eval_seeds, B, timings, q,
                                   la, usage))
    shutil.rmtree(run.cache_dir, ignore_errors=True)  # kept until the report is written
    return metrics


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

    def act(self, sim, k, rng):
        b = int(self.inner.act(sim, k, rng))
        self.counts[b] += 1
        return b


def _seeds(base: int, seed: int, n: int) -> list[int]:
    return [base + seed * 1000 + i for i in range(n)]


def _mean_sd(r: dict, key: str) -> str:
    return f"{fmt(r[key + '_mean'], 1)} ± {fmt(r[key + '_sd'], 1)}"


def _behaviors_md(run, table, tests, order, cfg, eval_seeds, B, timings, q, la,
                  usage) -> list[str]:
    by = {r["controller"]: r for r in table}
    n_b = len(BEHAVIORS)
    head = run.header(
        "rescue-behaviors: behaviour selection in the rescue city (seed 000)",
        budget=f"{len(eval_seeds)} evaluation episodes of {cfg.n_cycles} cycles per "
               f"controller; training: {_training_note(B, q, la)}"
               f"{' (QUICK run)' if run.quick else ''}",
        seeds=f"evaluation {eval_seeds[0]}..{eval_seeds[-1]}, the same for every controller; "
              f"training {_seed_note(run.seed, True)}",
        extra=[f"time per part: training Q-learning {fmt(timings['train_qlearning_s'], 1)} s, "
               f"automata {fmt(timings['train_automata_s'], 1)} s, PPO "
               f"{fmt(timings['train_ppo_s'], 1)} s; evaluation {fmt(timings['evaluate_s'], 1)} s",
               f"map: the study's ({cfg.n_buildings} buildings, {cfg.n_civilians} civilians, "
               f"{cfg.n_ignitions} ignition points, {cfg.n_brigades} fire brigades, "
               f"{cfg.n_cycles} cycles), generated with map seed {cfg.map_seed}; ignitions and "
               f"civilians drawn per episode; brigades decide every {cfg.decision_period} "
               "cycles"])
    results = md_table(["controller", "fiery buildings", "burnt civilians", "RSL21 score"],
                       [[r["controller"], _mean_sd(r, "fiery_buildings"),
                         _mean_sd(r, "burned_civilians"), fmt(r["score_rsl21_mean"], 2)]
                        for r in table])
    test_md = md_table(["controller", "mean difference", "W", "p"],
                       [[t["controller"], fmt(t["mean_difference"], 1), fmt(t["wilcoxon_W"], 1),
                         fmt_p(t["p_one_sided"])] for t in tests])
    usage_md = md_table(["controller", *BEHAVIORS], [[n, *u] for n, u in usage.items()],
                        cell=lambda v: fmt(v, 2))
    gap = by[order[-1]]["fiery_buildings_mean"] - by[order[0]]["fiery_buildings_mean"]
    sds = [by[n]["fiery_buildings_sd"] for n in BEHAVIORS]
    best_learned = min(LEARNED, key=lambda n: by[n]["fiery_buildings_mean"])
    p_best = {t["controller"]: t["p_one_sided"] for t in tests}[best_learned]
    holds = by[best_learned]["fiery_buildings_mean"] < by["random-behavior"][
        "fiery_buildings_mean"] and p_best < SIGNIFICANCE
    return [
        head,
        results,
        "Fiery buildings: ordinary buildings that caught fire at some point (fieryness 1-3 "
        "or 5-8) at the last cycle; burnt civilians: civilians inside a building while it "
        "burned. Mean ± SD over the seeds. Figures: `fiery_buildings.png`, "
        "`burned_civilians.png`; every episode: `per_seed.csv`.",
        "## Learned vs random behaviours",
        "Paired one-sided Wilcoxon signed-rank tests (the same seeds), H1: fewer fiery "
        "buildings than `random-behavior`:",
        test_md,
        f"Best learned selector: `{best_learned}` "
        f"({fmt(by[best_learned]['fiery_buildings_mean'], 1)} fiery buildings vs "
        f"{fmt(by['random-behavior']['fiery_buildings_mean'], 1)} for random behaviours, "
        f"p = {fmt_p(p_best)}): the study's claim that learned selection beats random "
        f"behaviours {'holds' if holds else 'does NOT hold'} at the "
        f"{fmt(SIGNIFICANCE, pct=True)} level here.",
        "Share of decisions per behaviour in the evaluation episodes (`behavior_use.csv`):",
        usage_md,
        f"## Our ordering of the {n_b} behaviours vs the seed's",
        "Ours, best (fewest fiery buildings) to worst: "
        + ", ".join(f"`{n}` ({fmt(by[n]['fiery_buildings_mean'], 1)})" for n in order) + ".",
        f"The seed reports `{SEED_BEST}` best and `{SEED_WORST}` worst (its figures carry "
        "no numbers, so only this can be compared). Here the best is "
        f"`{order[0]}` and the worst `{order[-1]}`; `{SEED_BEST}` ranks "
        f"{order.index(SEED_BEST) + 1} of {n_b} and `{SEED_WORST}` ranks "
        f"{order.index(SEED_WORST) + 1} of {n_b}. " + _match_sentence(order) + "\n"
        f"The behaviours' means lie within {fmt(gap, 1)} fiery buildings of each other, "
        f"against SDs between episodes of {fmt(min(sds), 1)}-{fmt(max(sds), 1)}"
        + (" (whether the first fires are caught decides most of an episode)" if gap < min(sds)
           else "") + "; see `tests.csv` for each behaviour against random behaviours.",
        "## Where we differ from the paper",
        "\n".join([
            f"- The map is generated (a grid of blocks with {cfg.n_buildings} buildings), not "
            "the study's map; the fire model is the ResQ simulator of today's RCRS "
            "re-implemented (`mjrescue.envs.rescue.fire`), with 2010-era brigade constants.",
            "- 'Difficulty' and 'danger' are our definitions (`mjrescue.envs.rescue.behaviors`): "
            "the study names the inputs but not the formulas (danger: Persia 2006).",
            "- Q-learning state, rewards R[i] and Res_a are our reading of eq. 1 (documented in "
            "`mjrescue.agents.rescue.learners`); the L_RP penalty update is the standard one "
            "(the seed prints the cases swapped).",
            f"- Brigades decide every {cfg.decision_period} cycles and keep their behaviour "
            "in between, rather than every cycle; civilians stay in their buildings (no "
            "ambulances, `teams=False`).",
            "- PPO is not in the study.",
        ]),
    ]


# ----------------------------------------------------------------- rescue-qlearning
@register_report("rescue-qlearning", "rescue city (seed 000): Q values per state after the "
                 f"offline ({_budget(False)['q_off']}) and online ({_budget(False)['q_on']}) "
                 "Q-learning phases (Figs. 7-8)")
def run_qlearning(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                  address: str | None = None, **_ignored) -> dict:
    run = ReportRun("rescue-qlearning", out_dir, quick=quick, seed=seed, backend=backend,
                    address=address)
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
        "rescue-qlearning: Q values per state (seed 000, Figs. 7-8)",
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
