"""The formation report (``mjrescue reproduce formation``): FC and the study's PPO /
DDQN residuals on tables 4.2-4.5, beside the study's numbers.

The report evaluates FC on the table's experiments, trains (or reuses) the planned
learners (:mod:`~mjrescue.train.reports.formation_grid`), evaluates each final model
greedily with the study's metrics (:func:`mjrescue.train.formation_study.
evaluate_formation`), runs the calibration part
(:mod:`~mjrescue.train.reports.formation_sensitivity`), draws the figures
(:mod:`~mjrescue.train.reports.formation_figures`) and writes ``report.md``,
``results.csv``, ``summary.csv``, ``sensitivity.csv`` and ``runs.json`` with the
results beside the study's and its findings tested
(:mod:`~mjrescue.train.reports.formation_findings`). The presets are
:mod:`mjrescue.train.presets.formation`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .. import formation_study as study
from ..factory import load_policy
from ..formation_study import (DISCRETE_ALGOS, FAILURE_KINDS, METRICS, PPO_N_STEPS, TABLE,
                               TRAIN_COPIES, add_change, dqn_kwargs, episode_code_hash,
                               experiment_env_kwargs, ppo_kwargs)
from ..presets import formation as _presets  # noqa: F401  (the presets, registered)
from ..runio import provenance, read_json, write_json
from . import formation_figures as figures
from . import formation_grid as grid
from .formation_findings import (SUMMARY_METRICS, aggregate_md, action_md, alg_label,
                                 budget_check_md, checks_md, curve_md, finding_results,
                                 findings_md, fmt3, hp_label, ppo_rule_summary, ppo_table,
                                 runs_md, summarize_seeds, summary_md)
from .formation_sensitivity import calibration_md, differences, fd_readings, sensitivity
from .toolkit import ReportRun, study_report, write_csv

#: Columns of ``results.csv``: one row per experiment x algorithm x training seed.
RESULT_COLUMNS = ["experiment", "algorithm", *METRICS, "mean_reward_change",
                  "iterations_to_goal_change", "episodes", "mean_episode_len",
                  *[f"failures_{k}" for k in FAILURE_KINDS], "action_power",
                  "do_nothing_share", "budget", "timesteps", "train_wall_s", "run", "model",
                  "train_seed", "rule"]


class _Evaluations:
    """The report's greedy evaluations: cached in ``DIR/eval_cache.json`` under the
    episode code's hash (:func:`mjrescue.train.reports.formation_grid.cached_eval`),
    with their wall times in ``timings``."""

    def __init__(self, out: Path, n_eps: int, eval_seed: int, quick: bool):
        self.cache_path = out / "eval_cache.json"
        self.cache = read_json(self.cache_path, exact=True) if self.cache_path.exists() else {}
        self.n_eps, self.eval_seed, self.quick = n_eps, eval_seed, quick
        self.fig_dir = out / "figures"
        self.timings: dict[str, float] = {}

    def get(self, key: list, fn) -> dict:
        return grid.cached_eval(self.cache, self.cache_path, key, fn)

    def prune(self) -> None:
        """Keep what this report used: stale keys (other code, runs) are dropped."""
        used = self.cache.pop("__used__", set())
        write_json(self.cache_path, {k: v for k, v in self.cache.items() if k in used},
                   exact=True)


def _evaluate_fc(ev: _Evaluations, exps, rows: list[dict]) -> dict[int, dict]:
    """FC on each experiment in ``exps`` (a row each), with its trajectory map and video
    on experiments 2, 7, 8 and 9; returns experiment -> FC's results."""
    fc_res: dict[int, dict] = {}
    n_eps, eval_seed, quick = ev.n_eps, ev.eval_seed, ev.quick
    for exp in exps:
        t0 = time.time()
        kw = experiment_env_kwargs(exp)
        kw.pop("discrete", None)
        # FC in the fixed worlds of experiments 1-6 repeats one deterministic episode
        n = n_eps if (exp == 7 or quick) else min(n_eps, grid.FIXED_WORLD_FC_EPISODES)
        if exp in (8, 9, 11) and not quick:
            n = max(n_eps, grid.RANDOM_WORLD_FC_EPISODES)
        res = ev.get(["fc", exp, n, eval_seed, kw],
                     lambda: study.evaluate_formation(kw, "bb", n, eval_seed, compare_fc=False))
        fc_res[exp] = res
        ev.timings[f"eval_fc_exp{exp}_s"] = round(time.time() - t0, 1)
        rows.append({"experiment": exp, "algorithm": "fc", **res,
                     "timesteps": 0, "train_wall_s": 0.0})
        if exp in (2, 7, 8, 9):
            figures.record_once(kw, "bb", eval_seed, ev.fig_dir / f"traj_exp{exp}_fc.png",
                                ev.fig_dir / f"exp{exp}_fc.mp4", title=f"FC, experiment {exp}",
                                quick=quick)
    return fc_res


def _evaluate_learners(ev: _Evaluations, entries, models_dir: Path, seed: int,
                       fc_res: dict, rows: list[dict]) -> list[dict]:
    """Train (or reuse) every plan entry and evaluate its final model (a row each, FC's
    change beside it); seed-0 runs get a trajectory map (and a video on
    :data:`~mjrescue.train.reports.formation_grid.VIDEO_EXPERIMENTS`). Returns each
    run's training summary."""
    n_eps, eval_seed, quick = ev.n_eps, ev.eval_seed, ev.quick
    trains = []
    for exp, algo, steps, hp, offset in entries:
        tseed = seed + offset
        tag = grid.run_tag(exp, algo, steps, tseed, hp)
        mdir = models_dir / tag
        info = grid.train_run(exp, algo, steps, tseed, mdir, hp=hp,
                              **grid.trainer_options(exp, quick))
        info["tag"] = tag
        info["curve"] = grid.curve(mdir)
        info["policy_std"] = grid.policy_std(mdir, algo)
        trains.append(info)
        kw = experiment_env_kwargs(exp)
        if algo in DISCRETE_ALGOS:
            kw["discrete"] = True
        # a greedy learner in a fixed world repeats one deterministic episode
        n = n_eps if (quick or not grid.fixed_world(kw)) else min(
            n_eps, grid.FIXED_WORLD_LEARNER_EPISODES)
        # the final model decides (the study reports "the final result ... using a
        # greedy policy", section 4.2.1); best_model.zip of a run is kept, not reported
        t0 = time.time()
        res = ev.get([tag, "final", n, eval_seed],
                     lambda: study.evaluate_formation(kw, load_policy(mdir, algo), n,
                                                      eval_seed, compare_fc=False))
        # FC is the zero residual: the same robots in the discrete and continuous env
        add_change(res, fc_res[exp])
        ev.timings[f"eval_{tag}_s"] = round(time.time() - t0, 1)
        rows.append({"experiment": exp, "algorithm": algo, **res, "run": tag, "hp": hp,
                     "model": "final", "budget": steps, "timesteps": info["timesteps"],
                     "train_seed": tseed, "train_wall_s": info["wall_time_s"]})
        if offset == 0:
            video = exp in grid.VIDEO_EXPERIMENTS and not hp
            figures.record_once(
                kw, mdir / "model.zip", eval_seed, ev.fig_dir / f"traj_{tag}.png",
                ev.fig_dir / f"{tag}.mp4" if (video or quick) else None, quick=quick,
                title=f"{alg_label(exp, algo).upper()}, experiment {exp} "
                      f"({info['timesteps']} agent-steps"
                      f"{', ' + hp_label(hp) if hp else ''}, seed {tseed})")
    return trains


@study_report("formation", "formation control: FC vs PPO / DDQN residuals, tables 4.2-4.5, "
                           "trajectory maps and videos")
def run_report(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
               plan: tuple | None = None, fc_experiments: tuple[int, ...] | None = None,
               episodes: int | None = None, models_dir: Path | None = None,
               run: ReportRun | None = None, **_: Any) -> dict:
    """Evaluate FC on the table's experiments, train (or reuse) the planned learners
    through the project trainer, evaluate them greedily, write report.md,
    results.csv, figures and videos.

    A run already trained into ``models_dir/exp{N}-{algo}-s{seed}-t{steps}/`` (same
    budget and seed) is reused, and an interrupted one resumes from its checkpoint,
    so the long trainings can run apart (``mjrescue train formation-expN`` into that
    folder trains the same run).
    """
    episode_code_hash.cache_clear()  # the sources as they are now
    out = run.out
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    plan = plan or (grid.QUICK_PLAN if quick else grid.FULL_PLAN)
    fc_exps = fc_experiments or ((2, 7) if quick else tuple(TABLE))
    n_eps = episodes or (3 if quick else grid.RANDOM_WORLD_LEARNER_EPISODES)
    models_dir = Path(models_dir) if models_dir else out / "models"
    eval_seed = 1000 + seed
    ev = _Evaluations(out, n_eps, eval_seed, quick)
    rows: list[dict] = []
    entries = [grid.plan_entry(e) for e in plan]
    fc_res = _evaluate_fc(ev, sorted(set(fc_exps) | {e[0] for e in entries}), rows)
    ev.timings.update(grid.train_missing(run, entries, models_dir, seed, quick))
    trains = _evaluate_learners(ev, entries, models_dir, seed, fc_res, rows)
    t0 = time.time()
    calib = sensitivity(ev.cache, ev.cache_path, quick, eval_seed)
    ev.timings["sensitivity_s"] = round(time.time() - t0, 1)
    t0 = time.time()
    readings = fd_readings(ev.cache, ev.cache_path)
    ev.timings["fd_readings_s"] = round(time.time() - t0, 1)
    figures.plot_failures(fc_res, fig_dir / "fc_failures.png")
    ev.prune()
    rule_steps, rule_hp = grid.PPO_RULE["quick" if quick else "full"]
    for r in rows:
        r["rule"] = bool(r["algorithm"] == "ppo" and r["experiment"] == 2
                         and r.get("model") == "final" and r.get("budget") == rule_steps
                         and (r.get("hp") or {}) == rule_hp)
    figures.plot_curves([t for t in trains if t.get("algo") == "ppo"
                         and t.get("experiment") == 2 and t.get("curve")],
                        fc_res.get(2), fig_dir / "ppo_exp2_curves.png")
    write_csv(out / "results.csv", [{k: r.get(k, "") for k in RESULT_COLUMNS} for r in rows],
              RESULT_COLUMNS)
    summary = summarize_seeds(rows)
    write_csv(out / "summary.csv", summary, list(summary[0]) if summary else [])
    write_csv(out / "sensitivity.csv", calib, list(calib[0]) if calib else [])
    md = _report_md(run, rows, trains, n_eps, eval_seed, ev.timings, calib, readings,
                    summary=summary, fig_dir=fig_dir)
    run.write_report([md])
    write_json(out / "runs.json", {"trains": trains, "timings": ev.timings, **provenance()})
    return _metrics(run, rows, summary, calib)


def _metrics(run: ReportRun, rows: list[dict], summary: list[dict],
             calib: list[dict]) -> dict[str, float]:
    """The flat metrics of ``metrics.json``: every row's metrics under its run's name,
    the seed means under a short name, the findings, the PPO rule and the sensitivity."""
    metrics: dict[str, float] = {"wall_time_s": round(run.wall(), 1)}
    for r in rows:
        for m in (*METRICS, "mean_reward_change", "iterations_to_goal_change"):
            v = r.get(m)
            if v is not None:
                name = r.get("run") or f"exp{r['experiment']}-{r['algorithm']}"
                metrics[f"{name}_{m}"] = float(v)
    # the seed means under a short name (exp7_ddqn_success_rate): the grid's budget
    # where the report has it, else the one budget there is (the quick report)
    budget = grid.GRID_BUDGET
    in_grid = {(r["experiment"], r["algorithm"]) for r in summary if not r["overrides"]
               and r["budget"] == budget.get(r["algorithm"].split(" ")[0])}
    for r in summary:
        if r["overrides"] or (r["algorithm"] != "fc" and r["budget"] != budget.get(
                r["algorithm"].split(" ")[0]) and (r["experiment"], r["algorithm"]) in in_grid):
            continue
        for m in SUMMARY_METRICS:
            metrics[f"exp{r['experiment']}_{r['algorithm'].split(' ')[0]}_{m}"] = \
                float(r[f"{m}_mean"])
    for fid, (_, ok) in finding_results(rows, summary).items():
        if ok is not None:
            metrics[f"finding_{fid}_holds"] = float(ok)
    metrics.update(ppo_rule_summary(rows))
    for r in calib:
        for m in ("success_rate", "path_ratio", "obstacle_collision_frequency",
                  "avg_formation_displacement", "iterations_to_goal"):
            metrics[f"sensitivity_{r['world']}_{r['constant']}_{r['factor']}_{m}"] = \
                float(r[m])
    return metrics


def _report_md(run: ReportRun, rows, trains, n_eps, eval_seed, timings, calib=(),
               readings=(), summary=None, fig_dir: Path | None = None) -> str:
    summary = summary if summary is not None else summarize_seeds(rows)
    learners = sorted({(t["algo"], t["timesteps"]) for t in trains})
    budget = ", ".join(f"{a.upper()} {n}" for a, n in learners) or "FC only"
    fc_random = next((r["episodes"] for r in rows if r["algorithm"] == "fc"
                      and r["experiment"] in (8, 9)), n_eps)
    seeds = sorted({t["seed"] for t in trains})
    lines = [
        run.header("Formation control: reproduction",
                   budget=f"agent-steps per learner run: {budget} (the study gives no "
                          "training length; `GRID_BUDGET`); "
                          f"{len(trains)} runs, "
                          f"{sum(float(t['wall_time_s']) for t in trains) / 60:.0f} min "
                          "of training wall time in all (two at a time; the wall time "
                          "below is the report's own, reusing the trained runs)",
                   seeds=f"training seeds {', '.join(map(str, seeds)) or '–'} (every "
                         f"cell); evaluation env seeds {eval_seed}, {eval_seed}+1, ..."),
        f"Greedy evaluation of each run's final model: {fc_random} episodes for FC on "
        f"experiments 8, 9 and 11 (env seeds no world rule was chosen on), {n_eps} per "
        "learner run in the random worlds; in the fixed worlds, where a deterministic "
        f"policy repeats one episode exactly, each training seed is one episode "
        f"(evaluated {grid.FIXED_WORLD_LEARNER_EPISODES} times; FC "
        f"{grid.FIXED_WORLD_FC_EPISODES}), so the spread there is over seeds only. Learners "
        "act deterministically (PPO: the mean action, DQN: argmax). Evaluations are "
        "cached in `eval_cache.json` under the hash of the episode code "
        f"(`{episode_code_hash()}`, env, sensing, scene and controller sources), so a "
        "changed env is evaluated afresh. `results.csv`: one row per experiment x "
        "algorithm x training seed; `summary.csv`: mean and SD over seeds beside the "
        "study's value.",
        "",
        *summary_md(summary),
        *findings_md(rows, summary),
        *action_md(summary),
        *aggregate_md(rows, (fig_dir or run.out / "figures") / "seeds.png"),
        *curve_md(trains, fig_dir or run.out / "figures"),
        *budget_check_md(rows),
    ]
    fails = [r for r in rows if r["algorithm"] == "fc" and r["experiment"] in (8, 9)]
    if fails:
        lines += ["", "FC's failures in the random worlds, by where the formation got stuck "
                  "(`failure_kind`: a robot within the avoid-obstacle sphere of two "
                  "obstacles, of a wall, of one obstacle, or of nothing):", "",
                  "| exp | episodes | success | " + " | ".join(
                      k.replace("_", " ") for k in FAILURE_KINDS) + " |",
                  "|---|---|---|" + "---|" * len(FAILURE_KINDS)]
        for r in fails:
            lines.append(f"| {r['experiment']} | {r['episodes']} | "
                         f"{fmt3(r['success_rate'], True)} | " + " | ".join(
                             f"{r.get('failures_' + k, 0):.0f}" for k in FAILURE_KINDS) + " |")
        lines += ["", "![](figures/fc_failures.png)"]
    lines += ["", *calibration_md(list(calib), list(readings))]
    lines += ["## Checks fixed before the runs", ""]
    lines += checks_md(rows)
    lines += _training_md(trains)
    lines += ["## Figures", "", *_figures_md(rows, fig_dir)]
    lines += _every_run_md(rows)
    lines += ["", "## Where we differ from the study, and why", "", *differences(), ""]
    lines += ["## Notes on the runs", "", *runs_md(), ""]
    lines += ["", "Timings (s): " + ", ".join(f"{k} {v}" for k, v in timings.items()), ""]
    return "\n".join(lines) + "\n"


def _training_md(trains: list[dict]) -> list[str]:
    """The training table: every run's budget, seed, wall time and throughput, and the
    learners' settings."""
    lines: list[str] = []
    lines += ["", "## Training", "",
              "Every learner trains through the project trainer (`mjrescue train "
              "formation-expN`, run folders under `models/`: config.json, metrics.json, "
              "metrics.csv with the greedy evaluations during training, model.zip, "
              "best_model.zip, checkpoints).", "",
              "| run | agent-steps | seed | overrides | wall time (s) | agent-steps/s "
              "| training episodes | continued from |",
              "|---|---|---|---|---|---|---|---|"]
    for t in trains:
        lines.append(f"| `{t.get('tag', '')}` | {t['timesteps']} | {t['seed']} | "
                     f"{t.get('hp_overrides') or '–'} | {t['wall_time_s']} | "
                     f"{t['agent_steps_per_s']} | {t['train_episodes']} | "
                     f"{t.get('continued_from') or '–'} |")
    ev = [t for t in trains if t.get("curve")]
    if ev:
        lines += ["", "Runs with evaluations during training were evaluated greedily every "
                  + ", ".join(sorted({f"{t['eval_every']}" for t in ev}))
                  + " agent-steps (the model with the highest mean reward kept as "
                  "`best_model.zip`). Learning curves: ![](figures/ppo_exp2_curves.png)"]
    lines += ppo_table(trains)
    lines += ["", "One parameter-shared SB3 model for all three robots (one VecEnv slot "
              f"per robot; the presets train {TRAIN_COPIES} copies in "
              "`mjrescue.envs.batched.BatchedVecEnv`, PPO with n_steps "
              f"{PPO_N_STEPS} per copy = 2048 env steps per update, DQNs with one "
              "gradient step per copy and VecEnv step; the quick report one copy). PPO: "
              + hp_label({k: v for k, v in ppo_kwargs().items() if k != "policy_kwargs"})
              + ", 2x64 tanh (batch = a quarter of the rollout, Baselines' 4 minibatches). "
              "DDQN: `mjrescue.agents.ddqn.DoubleDQN`, 1x64 tanh, "
              + hp_label({k: v for k, v in dqn_kwargs().items() if k != "policy_kwargs"})
              + " (Baselines' deepq defaults otherwise).", ""]
    return lines


def _figures_md(rows: list[dict], fig_dir: Path | None) -> list[str]:
    """The figure list: FC's trajectory maps and videos, and every learner run's."""
    lines: list[str] = []
    for r in rows:
        e, a = r["experiment"], r["algorithm"]
        if a == "fc" and e in (2, 7, 8, 9):
            lines.append(f"- experiment {e}, fc: ![](figures/traj_exp{e}_fc.png) "
                         f"video `figures/exp{e}_fc.mp4`")
        elif a != "fc" and fig_dir is not None and (fig_dir / f"traj_{r['run']}.png").exists():
            name = r["run"]
            video = (f" video `figures/{name}.mp4`" if (fig_dir / f"{name}.mp4").exists()
                     else "")
            lines.append(f"- experiment {e}, {alg_label(e, a)} (`{name}`, final model): "
                         f"![](figures/traj_{name}.png){video}")
    return lines


def _every_run_md(rows: list[dict]) -> list[str]:
    """One table row per learner run (final model)."""
    lines: list[str] = []
    lines += ["", "## Every run", "",
              "| Exp | Alg. | run | PR | OCF | AFD | Success | Iter. | MR (dMR) | action "
              "power | do-nothing |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["algorithm"] == "fc":
            continue
        dmr = r.get("mean_reward_change")
        lines.append(
            f"| {r['experiment']} | {alg_label(r['experiment'], r['algorithm'])} | "
            f"`{r['run']}` | {fmt3(r['path_ratio'])} | "
            f"{fmt3(r['obstacle_collision_frequency'], True)} | "
            f"{fmt3(r['avg_formation_displacement'])} | {fmt3(r['success_rate'], True)} | "
            f"{fmt3(r['iterations_to_goal'])} | {fmt3(r['mean_reward'])} "
            f"({dmr:+.3f}) | {fmt3(r.get('action_power'), True)} | "
            f"{fmt3(r.get('do_nothing_share'), True)} |")
    return lines
