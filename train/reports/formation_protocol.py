"""The formation-ppo-protocol report (``mjrescue reproduce formation-ppo-protocol``): PPO
on the study's experiment 2 (fixed obstacles, fixed start and goal) under the protocol
the study states, the choices it leaves open settled by a grid fixed before the runs,
with learning curves, beside the scripted residuals that show what the task allows.

The protocol (section 3.6.2 and Baselines' PPO2, which the study ran): one env (the
study's ``l = 2048`` steps of its one 3-robot env per update, so ``lambda = 1`` returns
over whole 2048-step segments), ``K = 2`` epochs of 4 minibatches, ``eps = 0.15`` for
the policy and, as PPO2 does (``cliprange`` for ``vpredclipped``), for the value;
``c1 = 0.5``, lr 5e-4, gamma 0.99; policy and value "only had different output layers"
(one 2x64 tanh trunk, :mod:`mjrescue.agents.shared_trunk`).

Open choices (the study does not state them), as a 2 x 2 grid:

- the entropy coefficient: the study's ``c2 = 0.1`` or Baselines' PPO2 default
  ``ent_coef = 0.0`` (the study ran PPO2 and may have kept its default);
- the return scale: the raw rewards (the goal's 100, so value targets up to 100) or
  rewards scaled by the running standard deviation of the discounted return (SB3's
  ``VecNormalize(norm_reward=True, norm_obs=False)``; Baselines' ``run.py`` wraps its
  MuJoCo tasks in ``VecNormalize``, ``baselines/common/vec_env/vec_normalize.py``). With
  raw returns PPO2's value clip of 0.15 is in units of a return of up to 100, so the
  value function may move at most 0.15 per update; scaled, the clip is in units of the
  return's spread, the scale it was set for.

Fixed before the runs: the four candidates; the selection seeds :data:`SELECT_SEEDS`
(every candidate) and the report seeds :data:`SEEDS` (the picked candidate only, so
its figures are out of sample); the budget (:data:`BUDGET`: 200 updates, 1 228 800
agent-steps, a greedy evaluation every 8 updates; one episode, the world and the
greedy policy being deterministic); the selection rule (:func:`selection_key`: the
median final iterations to the goal over the selection seeds, a run that does not
reach it counting as infinite, ties broken by the median mean reward); the flatness
rule (:func:`flat`); and the criteria read from the study's claims: a learner that
reaches the goal in every seed with median iterations at most 0.75x FC's, and a mean
reward at least 1.5x FC's (the study: PPO 277 iterations against FC's 549 in
experiment 2).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..presets import formation as _presets  # noqa: F401  (the presets, registered)
from ..runio import atomic_write_text, read_json
from .. import trainer
from ..formation_study import evaluate_formation, experiment_env_kwargs
from .stats import iqm_ci, wilcoxon_p
from .stats import iqm_ci
from .toolkit import ReportRun, csv_text, fmt, md_table, pyplot, study_report

EXPERIMENT = 2
#: The open choices: label -> (entropy coefficient, VecNormalize mode).
CANDIDATES = {"c2=0.1 (study), raw returns": (0.1, "none"),
              "c2=0 (PPO2 default), raw returns": (0.0, "none"),
              "c2=0.1 (study), scaled returns": (0.1, "reward"),
              "c2=0 (PPO2 default), scaled returns": (0.0, "reward")}
#: Seeds on which every candidate runs and the pick is made.
SELECT_SEEDS = (100, 101, 102)
#: Seeds on which the picked candidate is reported (never seen by the selection).
SEEDS = (0, 1, 2, 3, 4)
ROLLOUT = 2048 * 3
BUDGET = {"full": dict(timesteps=200 * ROLLOUT, eval_every=8 * ROLLOUT, select=SELECT_SEEDS,
                       seeds=SEEDS),
          "quick": dict(timesteps=2 * ROLLOUT, eval_every=ROLLOUT, select=(100,), seeds=(0,))}
#: The scripted rows: (label, controller, discrete actions).
SCRIPTED = (("FC (no residual)", "bb", False), ("0.25 x unit vector to the goal", "goal-quarter",
                                                 False),
            ("unit(F_bb): FC's direction at full force", "bb-full", False),
            ("discrete: the move along F_bb", "bb-full", True),
            ("discrete: the same, do-nothing near obstacles", "bb-full-cautious", True))
FLAT_WINDOW, FLAT_TOL = 4, 0.02
PAPER = {"fc_iterations": 549, "ppo_iterations": 277}

HP = dict(n_steps=2048, n_minibatches=4, shared_trunk=True, clip_range_vf=0.15)


def selection_key(rows: list[dict]) -> tuple[float, float]:
    """The rule fixed before the runs, lower is better: the median over the selection
    seeds of the final greedy iterations to the goal (a run that does not reach it
    counts as infinite), then minus the median mean reward."""
    it = [r["iterations_to_goal"] if r["success_rate"] == 1 else np.inf for r in rows]
    return float(np.median(it)), -float(np.median([r["mean_reward"] for r in rows]))


def flat(curve: list[float]) -> bool:
    """The rule fixed before the runs: a curve of iterations to the goal (lower is
    better; a failed evaluation counts as infinite) is flat when the best of its last
    :data:`FLAT_WINDOW` evaluations is less than :data:`FLAT_TOL` below the best of
    all evaluations before them."""
    c = [float("inf") if v is None or not np.isfinite(v) else float(v) for v in curve]
    if len(c) <= FLAT_WINDOW:
        return False
    before, last = min(c[:-FLAT_WINDOW]), min(c[-FLAT_WINDOW:])
    return not (last < (1 - FLAT_TOL) * before)


def train_trial(params: dict, seed: int) -> dict:
    """One training run (resumed when its folder holds an unfinished one)."""
    run_dir = Path(params["run_dir"])
    done = (run_dir / "metrics.json").exists() and (run_dir / "model.zip").exists() and \
        read_json(run_dir / "metrics.json").get("timesteps", 0) >= params["timesteps"]
    if not done:
        if (run_dir / "config.json").exists():
            trainer.resume(run_dir, progress=False)
        else:
            trainer.train(trainer.resolve_config(
                f"formation-exp{EXPERIMENT}", run_dir, algo="ppo", timesteps=params["timesteps"],
                seed=params["seed"], n_copies=1, eval_every=params["eval_every"],
                checkpoint_every=params["eval_every"], eval_episodes=1, progress=False,
                normalize=params["normalize"],
                hp_overrides={**HP, "ent_coef": params["ent_coef"]}))
    m = read_json(run_dir / "metrics.json")
    rows = trainer.read_csv_rows(run_dir / "metrics.csv")
    return {"final": {k: m.get(f"eval_{k}") for k in ("iterations_to_goal", "mean_reward",
                                                        "success_rate",
                                                        "obstacle_collision_frequency")},
            "timesteps": int(m["timesteps"]), "wall_time_s": float(m["wall_time_s"]),
            "train_episodes": m.get("train_episodes"),
            "curve": [{"timesteps": r["timesteps"],
                       "iterations_to_goal": r.get("iterations_to_goal"),
                       "mean_reward": r.get("mean_reward")} for r in rows]}


def _scripted() -> list[dict]:
    from mjrescue.train.factory import ControllerPolicy

    out = []
    for label, name, discrete in SCRIPTED:
        kw = {**experiment_env_kwargs(EXPERIMENT), "discrete": discrete}
        res = evaluate_formation(kw, ControllerPolicy(name), episodes=1, seed=0)
        out.append({"policy": label, "controller": name, "discrete": discrete,
                    "iterations_to_goal": res["iterations_to_goal"],
                    "mean_reward": res["mean_reward"], "success_rate": res["success_rate"],
                    "obstacle_collision_frequency": res["obstacle_collision_frequency"]})
    return out


def _trials(run: ReportRun, B: dict, stage: str, labels, seeds) -> list:
    from .toolkit import Trial

    out = []
    for label in labels:
        c2, norm = CANDIDATES[label]
        for s in seeds:
            tag = f"ent{c2:g}_{norm}_seed{s}"
            out.append(Trial(key=f"{stage}/{label}/{s}", seed=s, params={
                "stage": stage, "candidate": label, "ent_coef": c2, "normalize": norm,
                "seed": s, "timesteps": B["timesteps"], "eval_every": B["eval_every"],
                "run_dir": str(run.path(f"models/{tag}"))}))
    return out


def _rows(trials, results, fc) -> tuple[list[dict], list[dict]]:
    rows, curves = [], []
    for t, r in zip(trials, results):
        f = r["final"]
        rows.append({"stage": t.params["stage"], "candidate": t.params["candidate"],
                     "seed": t.params["seed"], "timesteps": r["timesteps"],
                     "train_episodes": r["train_episodes"], "wall_time_s": r["wall_time_s"], **f,
                     "iterations_vs_fc": (f["iterations_to_goal"] or np.nan)
                     / fc["iterations_to_goal"],
                     "reward_vs_fc": f["mean_reward"] / fc["mean_reward"],
                     "flat_at_cap": flat([c["iterations_to_goal"] for c in r["curve"]])})
        for c in r["curve"]:
            curves.append({"stage": t.params["stage"], "candidate": t.params["candidate"],
                           "seed": t.params["seed"], **c})
    return rows, curves


@study_report("formation-ppo-protocol", "formation study exp. 2: PPO under the study's "
              "protocol (one env, l=2048, shared trunk, clipped value); the open choices "
              "(entropy coefficient x return scale) picked on selection seeds, the pick on 5 "
              "other seeds, learning curves, beside scripted residuals")
def run_protocol(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                 address: str | None = None, run: ReportRun | None = None,
                 **_ignored) -> dict:
    B = BUDGET["quick" if quick else "full"]
    scripted = _scripted()
    fc = scripted[0]
    sel_trials = _trials(run, B, "selection", list(CANDIDATES), B["select"])
    sel_results = run.trials(train_trial, sel_trials, desc="PPO selection runs", cached=False)
    sel_rows, sel_curves = _rows(sel_trials, sel_results, fc)
    keys = {c: selection_key([r for r in sel_rows if r["candidate"] == c]) for c in CANDIDATES}
    pick = min(CANDIDATES, key=lambda c: (keys[c], list(CANDIDATES).index(c)))
    rep_trials = _trials(run, B, "report", [pick], B["seeds"])
    rep_results = run.trials(train_trial, rep_trials, desc="PPO report runs", cached=False)
    rep_rows, rep_curves = _rows(rep_trials, rep_results, fc)
    rows, curves = sel_rows + rep_rows, sel_curves + rep_curves
    cols = ["stage", "candidate", "seed", "timesteps", "train_episodes", "wall_time_s",
            "iterations_to_goal", "mean_reward", "success_rate", "obstacle_collision_frequency",
            "iterations_vs_fc", "reward_vs_fc", "flat_at_cap"]
    atomic_write_text(run.path("runs.csv"), csv_text(rows, cols))
    atomic_write_text(run.path("curves.csv"), csv_text(curves, ["stage", "candidate", "seed",
                                                                "timesteps",
                                                                "iterations_to_goal",
                                                                "mean_reward"]))
    atomic_write_text(run.path("scripted.csv"), csv_text(scripted, list(scripted[0])))
    figure = run.figure(_curve_figure(curves, fc, pick), "curves.png")
    sel_summary = [_summary_of(c, [r for r in sel_rows if r["candidate"] == c], fc, seed)
                   for c in CANDIDATES]
    rep_summary = _summary_of(pick, rep_rows, fc, seed)
    metrics = {"fc_iterations_to_goal": fc["iterations_to_goal"],
               "fc_mean_reward": fc["mean_reward"], "picked": list(CANDIDATES).index(pick)}
    for i, s in enumerate(sel_summary):
        for k, v in s.items():
            if k != "candidate":
                metrics[f"select{i}_{k}"] = float(v)
    for k, v in rep_summary.items():
        if k != "candidate":
            metrics[f"report_{k}"] = float(v)
    parts = [run.header("Formation exp. 2: PPO under the study's protocol",
                        budget=f"{B['timesteps']} agent-steps per run ({B['timesteps'] // ROLLOUT} "
                               f"updates of {ROLLOUT}), greedy evaluation every "
                               f"{B['eval_every']} agent-steps (1 episode: deterministic)",
                        seeds=f"selection {', '.join(map(str, B['select']))} (every candidate); "
                              f"report {', '.join(map(str, B['seeds']))} (the pick)"),
             _text(scripted, sel_summary, rep_summary, keys, pick, rows, figure)]
    run.write_report(parts)
    return metrics


def _summary_of(label: str, mine: list[dict], fc: dict, seed: int) -> dict:
    it = np.array([r["iterations_to_goal"] if r["success_rate"] == 1 else np.inf
                   for r in mine], float)
    rew = np.array([r["reward_vs_fc"] for r in mine], float)
    iqm, lo, hi = iqm_ci(rew, seed)
    s = {"candidate": label, "seeds": len(mine),
         "all_reach_goal": bool(np.all(np.isfinite(it))),
         "median_iterations": float(np.median(it)),
         "median_vs_fc": float(np.median(it)) / fc["iterations_to_goal"],
         "reward_vs_fc_iqm": iqm, "reward_vs_fc_lo": lo, "reward_vs_fc_hi": hi,
         "reward_vs_fc_min": float(rew.min()), "reward_vs_fc_max": float(rew.max()),
         "flat": sum(bool(r["flat_at_cap"]) for r in mine)}
    s["meets_iterations"] = s["all_reach_goal"] and s["median_vs_fc"] <= 0.75
    s["meets_reward"] = iqm >= 1.5
    return s


def _curve_figure(curves: list[dict], fc: dict, pick: str):
    plt = pyplot()
    panels = [("selection", c) for c in CANDIDATES] + [("report", pick)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.4),
                             squeeze=False, sharey=True)
    for ax, (stage, label) in zip(axes[0], panels):
        mine = [c for c in curves if c["stage"] == stage and c["candidate"] == label]
        for s in sorted({c["seed"] for c in mine}):
            pts = [c for c in mine if c["seed"] == s]
            ax.plot([c["timesteps"] for c in pts],
                    [c["iterations_to_goal"] if c["iterations_to_goal"] is not None
                     else np.nan for c in pts], marker="o", ms=3, label=f"seed {s}")
        ax.axhline(fc["iterations_to_goal"], color="k", ls="--", lw=1, label="FC")
        ax.axhline(0.75 * fc["iterations_to_goal"], color="grey", ls=":", lw=1,
                   label="0.75 x FC")
        ax.set_title(("picked, report seeds:\n" if stage == "report" else "") + label,
                     fontsize=8)
        ax.set_xlabel("agent-steps")
        ax.legend(fontsize=6)
    axes[0][0].set_ylabel("iterations to the goal (greedy; gap: not reached)")
    fig.tight_layout()
    return fig


def _it(v):
    """Iterations as an integer (n/a for a run that did not reach the goal)."""
    return int(v) if v is not None and np.isfinite(v) else None


def _summary_rows(summary: list[dict]) -> list[list]:
    return [[s["candidate"], s["seeds"], s["all_reach_goal"], s["median_iterations"],
             s["median_vs_fc"],
             f"{fmt(s['reward_vs_fc_iqm'])} [{fmt(s['reward_vs_fc_lo'])}, "
             f"{fmt(s['reward_vs_fc_hi'])}]", s["flat"], s["meets_iterations"],
             s["meets_reward"]] for s in summary]


def _text(scripted, sel_summary, rep, keys, pick, rows, figure) -> str:
    fc = scripted[0]
    head = ["policy", "iterations", "vs FC", "mean reward", "vs FC", "success", "OCF"]
    srows = [[s["policy"], _it(s["iterations_to_goal"]), s["iterations_to_goal"] / fc[
        "iterations_to_goal"], s["mean_reward"], s["mean_reward"] / fc["mean_reward"],
        s["success_rate"], s["obstacle_collision_frequency"]] for s in scripted]
    shead = ["candidate", "seeds", "goal in every seed", "median iterations", "median vs FC",
             "mean reward vs FC: IQM [95 % CI]", "curves flat at the cap",
             "median <= 0.75 x FC", "IQM >= 1.5 x FC"]
    krows = [[c, keys[c][0], -keys[c][1]] for c in CANDIDATES]
    prow = [[r["stage"], r["candidate"], r["seed"], _it(r["iterations_to_goal"]),
             r["mean_reward"], r["reward_vs_fc"], r["train_episodes"], r["flat_at_cap"]]
            for r in rows]
    verdict = []
    verdict.append("The picked candidate meets the iteration criterion on the report seeds "
                   "(every seed at the goal, median at most 0.75 x FC's)." if
                   rep["meets_iterations"] else
                   "The picked candidate does not meet the iteration criterion on the report "
                   "seeds (every seed at the goal, median at most 0.75 x FC's).")
    verdict.append("Its mean reward's IQM is at least 1.5 x FC's." if rep["meets_reward"] else
                   "Its mean reward's IQM is below 1.5 x FC's.")
    return "\n".join([
        "## What the task allows (scripted residuals, one deterministic episode each)", "",
        md_table(head, srows), "",
        f"The study's FC took {PAPER['fc_iterations']} iterations (ours "
        f"{_it(fc['iterations_to_goal'])})"
        f" and its PPO {PAPER['ppo_iterations']}.", "",
        "## The open choices, on the selection seeds", "",
        md_table(["candidate", "median iterations (the rule)", "median mean reward (ties)"],
                 krows), "",
        md_table(shead, _summary_rows(sel_summary)), "",
        f"Picked by the rule fixed before the runs: **{pick}**.", "",
        "## The pick on the report seeds (out of sample)", "",
        md_table(shead, _summary_rows([rep])), "",
        " ".join(verdict),
        f"Flat: the best of the last {FLAT_WINDOW} evaluations less than "
        f"{fmt(100 * FLAT_TOL, 0)} % below the best before them (fixed before the runs); a "
        "curve not flat at the cap means the budget, not the learner, ended the run.", "",
        f"![learning curves]({figure})", "",
        "## Every run", "",
        md_table(["stage", "candidate", "seed", "iterations", "mean reward", "vs FC",
                  "training episodes", "flat at the cap"], prow),
        "",
    ])
