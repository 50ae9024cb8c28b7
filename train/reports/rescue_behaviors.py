"""The rescue-behaviors report (``mjrescue reproduce rescue-behaviors``).

On >= 100 discriminating scenarios (screened by their no-brigade baselines; the
trivial ones reported apart), the eight fixed behaviours, random targets, random
behaviours, the learned selectors (the study's Q-learning and L_RP automata, both
also trained on a training suite, a contextual selector, SB3 PPO and DQN), a
per-decision lookahead and the hindsight oracle, every controller on the same
scenarios (common random numbers): paired differences with bootstrap CIs, Wilcoxon p
and Holm correction over the report's whole test family; ECDF, violin and
fire-over-time figures; learning curves on a validation suite; the best fixed
behaviour under other noise (the share of the oracle's headroom that a hindsight pick
of lucky noise explains); and, from these numbers, why no learned selector beats the
best fixed behaviour when none does (:mod:`~mjrescue.train.reports.
rescue_behaviors_md`). The seed's Figs. 1-4 and 9.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from mjrescue.agents.rescue.learners import ContextSelector
from mjrescue.envs.rescue.behaviors import BEHAVIORS, RANDOM_TARGET
from mjrescue.envs.rescue.scenarios import scenario_features
from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

from ..presets import rescue as _presets  # noqa: F401  (the presets, registered)
from ..runio import atomic_write_text
from . import rescue_trials as rt
from .rescue_behaviors_md import behaviors_md
from .rescue_trials import (CSV, HIGHER_BETTER, LA_SEED0, PER_SCENARIO_COLS, PPO_SEED0,
                            Q_OFFLINE_SEED0, Q_ONLINE_SEED0, SUITE_CONTROLLERS, SUITE_LEARNED,
                            SUITE_SB3)
from .stats import mean_quartiles
from .toolkit import ReportRun, Trial, csv_text, pyplot, study_report


def _train(run: ReportRun, B: dict, S: dict, seed: int, parallel: bool) -> dict:
    """The training trials (paper protocols, suite learners, PPO and DQN on the training
    suite), one trial each; learner -> its trial's result."""
    base = {"n_cycles": B["n_cycles"]}
    spec = {
        "qlearning": dict(base, learner="qlearning",
                          seeds_offline=rt.seed_range(Q_OFFLINE_SEED0, seed, B["q_off"]),
                          seeds_online=rt.seed_range(Q_ONLINE_SEED0, seed, B["q_on"])),
        "automata": dict(base, learner="automata", seeds=rt.seed_range(LA_SEED0, seed, B["la"])),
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
    run.forget_stale(rt.train_trial, t_trials, "model_path")
    tr_rows = run.trials(rt.train_trial, t_trials, local=not parallel, desc="training")
    trained = dict(zip(spec, tr_rows))
    return trained


@study_report("rescue-behaviors", "rescue city (fire-brigade study): fixed behaviours, random "
              "baselines, learned selectors, lookahead and hindsight oracle on >= 100 "
              "discriminating scenarios with their no-brigade baselines (Figs. 1-4, 9)")
def run_behaviors(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                  address: str | None = None, run: ReportRun | None = None,
                  **_ignored) -> dict:
    """Screen the suites, train the learners, play every controller on the evaluation
    suite (and the learners' checkpoints on the validation suite), then write the
    report (:func:`_behaviors_outputs`)."""
    B = rt.budget(quick)
    cfg = RescueConfig(n_cycles=B["n_cycles"])
    parallel = not quick  # smoke runs stay in this process (their trials are counted)
    sim = RescueSim(cfg)
    S = rt.build_suites(run, sim, B, seed, parallel)
    base = {"n_cycles": B["n_cycles"]}
    fixed = (*BEHAVIORS, "random-target", "random-behavior")

    trained = _train(run, B, S, seed, parallel)

    # -- fixed behaviours and random baselines: evaluation, validation, training suites
    trials = []
    for name in fixed:
        trials += rt.suite_trials(name, base, S["eval"], "eval")
    for name in BEHAVIORS:
        trials += rt.suite_trials(name, base, S["val"], "val")
        trials += rt.suite_trials(name, base, S["train"], "train")
    rows = run.trials(rt.eval_trial, trials, local=not parallel, desc="fixed behaviours")
    res = rt.by_key(trials, rows)

    # -- the best fixed behaviour under other noise: how much a hindsight pick among
    #    runs that differ only in their random numbers gains (the headroom's noise share)
    best_fixed = min(BEHAVIORS, key=lambda b: np.mean([r["fiery_buildings"]
                                                      for r in res["eval"][b]]))
    trials = []
    for k in range(1, B["noise_replicates"] + 1):
        trials += rt.suite_trials(best_fixed, dict(base, replicate=k), S["eval"], f"noise{k}")
    rows = run.trials(rt.eval_trial, trials, local=not parallel, desc="noise replicates")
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
        trials += rt.suite_trials(name, dict(base, learnt=learnt_of(name)), S["eval"], "eval")
    trials += rt.suite_trials("lookahead", dict(base, every=B["lookahead_every"],
                                              horizon=B["lookahead_horizon"]),
                            S["eval"], "eval")
    for name in ("qlearning-suite", "automata-suite"):
        for c in B["checkpoints"]:
            trials += rt.suite_trials(name, dict(base, learnt=_suite_learnt(trained[name], str(c))),
                                    S["val"], f"curve{c}")
    for name in SUITE_SB3:
        for c, learnt in sb3_ckpts(name).items():
            trials += rt.suite_trials(name, dict(base, learnt=learnt), S["val"], f"steps{c}")
    rows = run.trials(rt.eval_trial, trials, local=not parallel, desc="learned selectors")
    rt.by_key(trials, rows, res)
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
        m, q1, med, q3 = mean_quartiles([r[k] for r in rows])
        out.update({f"{k}_mean": m, f"{k}_median": med, f"{k}_q1": q1, f"{k}_q3": q3})
    return out


#: Columns of rescue-behaviors' ``results.csv``.
RESULT_COLS = ("controller", "fiery_buildings_mean", "fiery_buildings_median",
               "fiery_buildings_q1", "fiery_buildings_q3", "burned_civilians_mean",
               "alive_civilians_mean", "alive_civilians_median", "score_rsl21_mean")


def _behaviors_outputs(run, B, cfg, S, ev, trained, curves, best_idx, Fva, ctx,
                       noise_runs) -> dict:
    names = [n for n in SUITE_CONTROLLERS if n in ev]
    table = [{"controller": n, **_controller_stats(ev[n])} for n in names]
    by = {r["controller"]: r for r in table}
    atomic_write_text(run.path("results.csv"), csv_text(table, RESULT_COLS, **CSV))
    rows = [{"controller": n, "scenario": sc["index"], **rt.episode_metrics(r)}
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
                          **rt.paired(x, y, run.seed + 7 * i + (metric == "alive_civilians"),
                                     higher_better=metric in HIGHER_BETTER)})
    for i, n in enumerate(SUITE_LEARNED):
        x = [r["fiery_buildings"] for r in ev[n]]
        y = [r["fiery_buildings"] for r in ev["random-behavior"]]
        tests.append({"controller": n, "vs": "random-behavior", "metric": "fiery_buildings",
                      **rt.paired(x, y, run.seed + 1000 + i)})
    rt.holm(tests)
    test_cols = ["controller", "vs", "metric", "n", "mean_difference", "ci_low", "ci_high",
                 "wins", "losses", "p", "p_holm", "significant"]
    atomic_write_text(run.path("tests.csv"), csv_text(tests, test_cols, **CSV))
    use = {n: np.sum([r["counts"] for r in ev[n]], axis=0) for n in (*SUITE_LEARNED, "lookahead")}
    use["oracle"] = np.bincount(best_idx, minlength=RANDOM_TARGET + 1)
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
    noise_stats = {"runs": runs, "gain": rt.paired(runs.min(axis=1), runs[:, 0], run.seed + 2000)}

    _figures(run, B, cfg, ev, names, best, order[-1], trained, curves, by, Fva)
    run.write_report(behaviors_md(run, B, cfg, S, table, by, tests, order, usage, curves,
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


