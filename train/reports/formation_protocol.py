"""The formation-ppo-protocol report (``mjrescue reproduce formation-ppo-protocol``): PPO
on the study's experiment 2 (fixed obstacles, fixed start and goal) under the protocol
the study states, with learning curves, beside the scripted residuals that show what
the task allows.

The protocol (section 3.6.2 and Baselines' PPO2, which the study ran): one env (the
study's ``l = 2048`` steps of its one 3-robot env per update, so ``lambda = 1`` returns
over whole 2048-step segments), ``K = 2`` epochs of 4 minibatches, ``eps = 0.15`` for
the policy and, as PPO2 does (``cliprange`` for ``vpredclipped``), for the value;
``c1 = 0.5``, lr 5e-4, gamma 0.99; policy and value "only had different output layers"
(one 2x64 tanh trunk, :mod:`mjrescue.agents.shared_trunk`). The study's ``c2 = 0.1``
entropy coefficient is one candidate; Baselines' PPO2 default ``ent_coef = 0.0`` the
other: both run, with every seed, and both are reported.

Fixed before the runs: the candidates, seeds 0-4, the budget (:data:`BUDGET`: 200
updates, 1 228 800 agent-steps, a greedy evaluation every 8 updates; one episode, the
world and the greedy policy being deterministic) and the flatness rule
(:func:`flat`). The criteria read from the study's claims: a learner that reaches
the goal in every seed with median iterations at most 0.75x FC's, and a mean reward
at least 1.5x FC's (the study: PPO 277 iterations against FC's 549 in experiment 2).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..presets import formation as _presets  # noqa: F401  (the presets, registered)
from ..runio import atomic_write_text, read_json
from .. import trainer
from ..formation_study import evaluate_formation, experiment_env_kwargs
from .stats import iqm_ci, wilcoxon_p
from .toolkit import ReportRun, csv_text, fmt, md_table, pyplot, study_report

EXPERIMENT = 2
#: Entropy coefficients: the study's c2, Baselines' PPO2 default.
CANDIDATES = {"c2=0.1 (study)": 0.1, "c2=0 (PPO2 default)": 0.0}
SEEDS = (0, 1, 2, 3, 4)
ROLLOUT = 2048 * 3
BUDGET = {"full": dict(timesteps=200 * ROLLOUT, eval_every=8 * ROLLOUT, seeds=SEEDS),
          "quick": dict(timesteps=2 * ROLLOUT, eval_every=ROLLOUT, seeds=(0, 1))}
#: The scripted rows: (label, controller, discrete actions).
SCRIPTED = (("FC (no residual)", "bb", False), ("0.25 x unit vector to the goal", "goal-quarter",
                                                 False),
            ("unit(F_bb): FC's direction at full force", "bb-full", False),
            ("discrete: the move along F_bb", "bb-full", True),
            ("discrete: the same, do-nothing near obstacles", "bb-full-cautious", True))
FLAT_WINDOW, FLAT_TOL = 4, 0.02
PAPER = {"fc_iterations": 549, "ppo_iterations": 277}

HP = dict(n_steps=2048, n_minibatches=4, shared_trunk=True, clip_range_vf=0.15)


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


@study_report("formation-ppo-protocol", "formation study exp. 2: PPO under the study's "
              "protocol (one env, l=2048, shared trunk, clipped value), two entropy "
              "coefficients x 5 seeds, learning curves, beside scripted residuals")
def run_protocol(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                 address: str | None = None, run: ReportRun | None = None,
                 **_ignored) -> dict:
    from .toolkit import Trial

    B = BUDGET["quick" if quick else "full"]
    params = []
    for label, c in CANDIDATES.items():
        for s in B["seeds"]:
            tag = f"ent{c:g}_seed{s}"
            params.append(Trial(key=f"{label}/{s}", seed=s, params={
                "candidate": label, "ent_coef": c, "seed": s, "timesteps": B["timesteps"],
                "eval_every": B["eval_every"], "run_dir": str(run.path(f"models/{tag}"))}))
    results = run.trials(train_trial, params, desc="PPO runs", cached=False)
    scripted = _scripted()
    fc = scripted[0]
    rows, curves = [], []
    for t, r in zip(params, results):
        f = r["final"]
        rows.append({"candidate": t.params["candidate"], "seed": t.params["seed"],
                     "timesteps": r["timesteps"], "train_episodes": r["train_episodes"],
                     "wall_time_s": r["wall_time_s"], **f,
                     "iterations_vs_fc": (f["iterations_to_goal"] or np.nan)
                     / fc["iterations_to_goal"],
                     "reward_vs_fc": f["mean_reward"] / fc["mean_reward"],
                     "flat_at_cap": flat([c["iterations_to_goal"] for c in r["curve"]])})
        for c in r["curve"]:
            curves.append({"candidate": t.params["candidate"], "seed": t.params["seed"], **c})
    cols = ["candidate", "seed", "timesteps", "train_episodes", "wall_time_s",
            "iterations_to_goal", "mean_reward", "success_rate", "obstacle_collision_frequency",
            "iterations_vs_fc", "reward_vs_fc", "flat_at_cap"]
    atomic_write_text(run.path("runs.csv"), csv_text(rows, cols))
    atomic_write_text(run.path("curves.csv"), csv_text(curves, ["candidate", "seed", "timesteps",
                                                                "iterations_to_goal",
                                                                "mean_reward"]))
    atomic_write_text(run.path("scripted.csv"), csv_text(scripted, list(scripted[0])))
    fig = _curve_figure(curves, fc)
    figure = run.figure(fig, "curves.png")
    summary, metrics = _summary(rows, fc, seed)
    parts = [run.header("Formation exp. 2: PPO under the study's protocol",
                        budget=f"{B['timesteps']} agent-steps per run ({B['timesteps'] // ROLLOUT} "
                               f"updates of {ROLLOUT}), greedy evaluation every "
                               f"{B['eval_every']} agent-steps (1 episode: deterministic)",
                        seeds=", ".join(map(str, B["seeds"])) + " per candidate"),
             _text(scripted, summary, rows, figure)]
    run.write_report(parts)
    return metrics


def _summary(rows: list[dict], fc: dict, seed: int) -> tuple[list[dict], dict]:
    out, metrics = [], {"fc_iterations_to_goal": fc["iterations_to_goal"],
                        "fc_mean_reward": fc["mean_reward"]}
    for i, label in enumerate(CANDIDATES):
        mine = [r for r in rows if r["candidate"] == label]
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
        out.append(s)
        for k, v in s.items():
            if k != "candidate":
                metrics[f"cand{i}_{k}"] = float(v)
    a, b = (np.array([r["iterations_to_goal"] or np.inf for r in rows if r["candidate"] == c])
            for c in CANDIDATES)
    finite = np.isfinite(a) & np.isfinite(b)
    if finite.sum() >= 2 and np.any(a[finite] != b[finite]):
        p = wilcoxon_p(a[finite], b[finite])
    else:
        p = float("nan")
    metrics["candidates_wilcoxon_p"] = p
    return out, metrics


def _curve_figure(curves: list[dict], fc: dict):
    plt = pyplot()
    fig, axes = plt.subplots(1, len(CANDIDATES), figsize=(5 * len(CANDIDATES), 3.4),
                             squeeze=False, sharey=True)
    for ax, label in zip(axes[0], CANDIDATES):
        for s in sorted({c["seed"] for c in curves}):
            pts = [c for c in curves if c["candidate"] == label and c["seed"] == s]
            ax.plot([c["timesteps"] for c in pts],
                    [c["iterations_to_goal"] if c["iterations_to_goal"] is not None
                     else np.nan for c in pts], marker="o", ms=3, label=f"seed {s}")
        ax.axhline(fc["iterations_to_goal"], color="k", ls="--", lw=1, label="FC")
        ax.axhline(0.75 * fc["iterations_to_goal"], color="grey", ls=":", lw=1,
                   label="0.75 x FC")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("agent-steps")
    axes[0][0].set_ylabel("iterations to the goal (greedy)")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    return fig


def _it(v):
    """Iterations as an integer (n/a for a run that did not reach the goal)."""
    return int(v) if v is not None and np.isfinite(v) else None


def _text(scripted, summary, rows, figure) -> str:
    fc = scripted[0]
    n = max(s["seeds"] for s in summary)
    head = ["policy", "iterations", "vs FC", "mean reward", "vs FC", "success", "OCF"]
    srows = [[s["policy"], _it(s["iterations_to_goal"]), s["iterations_to_goal"] / fc[
        "iterations_to_goal"], s["mean_reward"], s["mean_reward"] / fc["mean_reward"],
        s["success_rate"], s["obstacle_collision_frequency"]] for s in scripted]
    lrows = [[s["candidate"], s["seeds"], s["all_reach_goal"], s["median_iterations"],
              s["median_vs_fc"],
              f"{fmt(s['reward_vs_fc_iqm'])} [{fmt(s['reward_vs_fc_lo'])}, "
              f"{fmt(s['reward_vs_fc_hi'])}]", s["flat"], s["meets_iterations"],
              s["meets_reward"]] for s in summary]
    prow = [[r["candidate"], r["seed"], _it(r["iterations_to_goal"]), r["mean_reward"],
             r["reward_vs_fc"], r["train_episodes"], r["flat_at_cap"]] for r in rows]
    met = [s["candidate"] for s in summary if s["meets_iterations"]]
    return "\n".join([
        "## What the task allows (scripted residuals, one deterministic episode each)", "",
        md_table(head, srows), "",
        f"The study's FC took {PAPER['fc_iterations']} iterations (ours "
        f"{_it(fc['iterations_to_goal'])})"
        f" and its PPO {PAPER['ppo_iterations']}.", "",
        "## PPO under the study's protocol", "",
        md_table(["candidate", "seeds", "goal in every seed", "median iterations",
                  "median vs FC", "mean reward vs FC: IQM [95 % CI]",
                  "curves flat at the cap", "median <= 0.75 x FC", "IQM >= 1.5 x FC"], lrows),
        "",
        ("Candidates meeting the iteration criterion: " + ", ".join(met) + ".") if met else
        "No candidate meets the iteration criterion (every seed at the goal, median at most "
        "0.75 x FC's).",
        f"Flat: the best of the last {FLAT_WINDOW} evaluations less than "
        f"{fmt(100 * FLAT_TOL, 0)} % below the best before them (fixed before the runs); a "
        "curve not flat at the cap means the budget, not the learner, ended the run.",
        "The two candidates are compared on the same seeds (Wilcoxon signed-rank on the final "
        f"iterations, in metrics.json); with {n} seeds its smallest two-sided p is "
        f"{fmt(2 / 2 ** n, 4)}, so it cannot reject at 5 % and is descriptive only.", "",
        f"![learning curves]({figure})", "",
        "## Every run", "",
        md_table(["candidate", "seed", "iterations", "mean reward", "vs FC", "training episodes",
                  "flat at the cap"], prow),
        "",
    ])
