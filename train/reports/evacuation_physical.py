"""``mjrescue reproduce evacuation-physical``: the multi-agent evacuation study's layouts
in MuJoCo (``evacuation_v0``): PPO with parameter sharing, unguided (the main result)
and guided (the ablation), beside the grid layer's Q-table routes driven as waypoints,
the BFS route (``evac_guide``) and random commands; a crowd of robots in an airport
terminal and the cost of an env step.

The presets and the task's evaluator are :mod:`mjrescue.train.presets.evacuation`. Every
PPO training and every evaluation is a trial cached in ``DIR/.trials`` until the report
is written; the scene frames run through :func:`mjrescue.train.evaluation.run_episode`,
the episode runner of the evaluator.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from mjrescue.agents.evacuation.tabular import QConfig, train
from mjrescue.envs.evacuation.grid import EvacuationGridConfig, make_task

from ..evaluation import run_episode
from ..presets.evacuation import EVAC_PPO_TIMESTEPS, evaluate_evacuation
from ..runio import save_image
from .evacuation import CSV, PAPER_EPISODES, STUDY2_Q, _num
from .toolkit import ReportRun, Trial, fmt, md_table, pyplot, sha1_of, study_report

#: Share of episodes with every robot out that the physical PPO policy should reach.
PPO_TARGET = 0.9
#: The physical report's PPO variants: (name, preset). ``unguided`` is the main result
#: (the robots find the route themselves), ``guided`` the ablation that is given it.
PPO_VARIANTS = (("unguided", "evacuation-ppo-unguided"), ("guided", "evacuation-ppo"))
#: Training seeds of each PPO variant (offsets to the report's ``--seed``): three for the
#: main result and three for the ablation, so the two rows compare over seeds (each
#: 150k-step run takes about 3 min of a free core; the report trains every model afresh,
#: and an interrupted report reuses the runs its trial cache finished).
PPO_SEEDS = {"unguided": (0, 1, 2), "guided": (0, 1, 2)}


class _QWaypoints:
    """Adapter: a fresh :class:`QTableWaypointPolicy` for every episode."""

    def __init__(self, task, learner, safe_corners: bool):
        self.task, self.learner, self.safe = task, learner, safe_corners
        self._pol = None

    def reset(self, env) -> None:
        from mjrescue.agents.evacuation.controllers import QTableWaypointPolicy

        self._pol = QTableWaypointPolicy(env, self.task, self.learner, safe_corners=self.safe)

    def __call__(self, obs):
        return self._pol(obs)


def physical_ppo_trial(params: dict, seed: int) -> dict:
    """Sweep trial of ``evacuation-physical``: PPO (preset ``params["preset"]``) trained
    from scratch into ``params["run_dir"]``; keeps the final model (its path and SHA-1 in
    the result), metrics and TensorBoard log."""
    from .. import trainer

    run_dir = Path(params["run_dir"])
    shutil.rmtree(run_dir, ignore_errors=True)
    cfg = trainer.resolve_config(params["preset"], run_dir, timesteps=params["timesteps"],
                                 seed=seed, eval_episodes=params["eval_episodes"],
                                 progress=False)
    t = time.perf_counter()
    trainer.train(cfg)
    wall = time.perf_counter() - t
    shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
    model = run_dir / "model.zip"
    return {"ppo_wall_s": wall, "model_path": str(model), "model_sha1": sha1_of(model)}


def physical_eval_trial(params: dict, seed: int) -> dict:
    """Sweep trial of ``evacuation-physical``: ``params["episodes"]`` episodes of one
    controller in one layout (:func:`evaluate_evacuation`, seeds ``seed``, ``seed + 1``..).

    ``controller``: ``ppo`` (the model in ``run_dir``), ``q-table`` (a grid Q-table learnt
    with ``q``, ``q_episodes``, ``q_seed``; ``safe`` corners or not) or a controller name.
    """
    from ..factory import ControllerPolicy, load_policy

    ctl = params["controller"]
    if ctl == "ppo":
        policy = load_policy(params["run_dir"])
    elif ctl == "q-table":
        task = make_task(EvacuationGridConfig(layout=params["layout"]))
        res = train(task, params["q_episodes"], sharing="shared", config=QConfig(**params["q"]),
                    seed=params["q_seed"])
        policy = _QWaypoints(task, res.learner, params["safe"])
    else:
        policy = ControllerPolicy(ctl)
    return evaluate_evacuation(params["env_kwargs"], policy, params["episodes"], seed)


#: The physical report's crowd: robots, terminal, episodes, step cap (0.1 s steps).
CROWD_ROBOTS, CROWD_LAYOUT, CROWD_EPISODES, CROWD_MAX_STEPS = 16, "airport_pier", 10, 1200
#: Robot counts of the step-cost measurement.
STEP_COST_ROBOTS = (1, 2, 4, 8, 16, 32)


def physical_step_cost(layout: str, counts, steps: int) -> list[dict]:
    """Wall time of ``EvacuationParallelEnv.step`` (zero commands) per step and per robot
    for each robot count, after 10 warm-up steps; and the smallest start gap."""
    from mjrescue.envs.evacuation.physical import EvacuationParallelEnv

    out = []
    for n in counts:
        env = EvacuationParallelEnv(layout=layout, n_agents=n, max_steps=steps + 20)
        env.reset(seed=0)
        p = env.positions()
        gap = float(np.min(np.linalg.norm(p[:, None] - p[None], axis=-1) + 1e9 * np.eye(n)))
        zero = np.zeros(2, np.float32)
        for _ in range(10):
            env.step({a: zero for a in env.agents})
        t0 = time.perf_counter()
        k = 0
        while k < steps and env.agents:
            env.step({a: zero for a in env.agents})
            k += 1
        dt = (time.perf_counter() - t0) / max(k, 1)
        env.close()
        out.append(dict(robots=n, us_per_step=1e6 * dt, us_per_robot=1e6 * dt / n,
                        min_start_gap_m=gap if n > 1 else float("nan"), steps=k))
    return out


@study_report("evacuation-physical",
              "multi-agent evacuation study's layouts in MuJoCo: PPO (parameter sharing) and "
              "Q-table waypoints in the physical simple room; evacuated fraction, evacuation "
              "time, deaths")
def run_physical(out_dir: Path, quick: bool = False, backend: str = "local", seed: int = 0,
                 address: str | None = None, run: ReportRun | None = None,
                 **_ignored) -> dict:
    """PPO unguided (main) and guided (ablation), seeds ``PPO_SEEDS``, beside the grid
    layer's Q-table routes, the BFS route (``evac_guide``) and random commands.

    What the robots sense (``evacuation_v0`` observation): unguided, their 8 range rays
    (neighbours and obstacles), the danger sensor (offset to the nearest danger area
    within ``sensor_range``), their own velocity and position, and the exit's bearing and
    straight-line distance; guided, the same with the bearing and distance replaced by
    the BFS guidance vector and the geodesic distance. Reward per robot: progress (the
    decrease of the straight-line distance to the exit unguided, of the geodesic distance
    guided) + ``k_exit`` on reaching the exit + ``k_death`` on entering a danger area
    (the robot's episode ends) + ``k_step`` per step + the near-danger cost ``k_near``.
    """
    timesteps = 6_000 if quick else EVAC_PPO_TIMESTEPS
    episodes = 5 if quick else 50
    layouts = ("simple",) if quick else ("simple", "complex")
    eval_episodes = 3 if quick else 5
    seeds = {v: [seed + k for k in (ks[:1] if quick else ks)] for v, ks in PPO_SEEDS.items()}
    models, cfgs = _train_ppo(run, seeds, timesteps, eval_episodes, quick)
    # 2. evaluations, one trial per layout x controller; grid Q-tables (shared table)
    # drive the robots cell to cell
    eval_seed = 100_000 + seed
    qcfg = STUDY2_Q
    q_eps = 500 if quick else PAPER_EPISODES
    base_kw = dict(cfgs["guided"].env_kwargs)
    trials, names, crowd_kw, crowd_eps = _evaluation_trials(
        models, cfgs, layouts, episodes, timesteps, seed, eval_seed, qcfg, q_eps, base_kw, quick)
    done = run.trials(physical_eval_trial, trials, local=quick, desc="evaluations")
    cost = physical_step_cost(CROWD_LAYOUT, (1, CROWD_ROBOTS) if quick else STEP_COST_ROBOTS,
                              20 if quick else 200)
    run.write_csv("step_cost.csv", cost, tuple(cost[0]), **CSV)
    skip = {"key", "seed", "env_kwargs", "run_dir", "safe", "q_episodes", "q", "q_seed",
            "controller", "wall_s"}
    rows = [dict(layout=r["layout"], controller=name,
                 **{k: v for k, v in r.items() if k not in skip and k != "layout"})
            for r, name in zip(done, names)]
    for m, r in zip(models, rows):  # the PPO rows come first, in the order of models
        m["row"] = r
    cols = ("layout", "controller", "episodes", "evacuated_fraction", "all_evacuated_share",
            "evacuation_time_s", "deaths", "time_in_danger_s", "episode_time_s", "mean_return")
    run.write_csv("results.csv", rows, cols, **CSV)
    summary = _ppo_summary(run, models)
    dt, n_rays, n_robots = _scene_ppo(run, models[0], cfgs, eval_seed)
    _learning_figure(run, models)
    s = SimpleNamespace(timesteps=timesteps, episodes=episodes, eval_episodes=eval_episodes,
                        seeds=seeds, models=models, cfgs=cfgs, eval_seed=eval_seed, qcfg=qcfg,
                        base_kw=base_kw, crowd_eps=crowd_eps, dt=dt, n_rays=n_rays,
                        n_robots=n_robots, quick=quick)
    head = _physical_header(run, s)
    text = _ppo_text(s, rows, summary) + _crowd_text(s, rows, cost)
    _scene_crowd(run, crowd_kw, eval_seed)
    run.write_report([head, text])
    shutil.rmtree(run.cache_dir, ignore_errors=True)  # kept until the report is written
    return _physical_metrics(run, s, rows, summary, cost)


def _train_ppo(run: ReportRun, seeds: dict, timesteps: int, eval_episodes: int,
               quick: bool) -> tuple[list[dict], dict]:
    """1. PPO, every variant and seed, as cached trials; returns the models (variant,
    preset, seed, run folder, wall time) and each variant's trainer config."""
    from .. import trainer

    # every step is a sweep trial cached in DIR/.trials until the report is written, so a
    # rerun after an interruption redoes only what did not finish. 1. PPO with parameter
    # sharing, through the project trainer, into DIR/ppo/<variant>_<seed> (fresh runs: a
    # report reproduces from scratch; a cached PPO trial counts only while its model.zip
    # is still there); on the report's backend (one process each), in this one if quick
    models, cfgs = [], {}
    for variant, preset in PPO_VARIANTS:
        for s in seeds[variant]:
            d = run.out / "ppo" / f"{variant}_{s}"
            cfgs[variant] = trainer.resolve_config(preset, d, timesteps=timesteps, seed=s,
                                                   eval_episodes=eval_episodes,
                                                   progress=False)
            models.append(dict(variant=variant, preset=preset, seed=s, run_dir=d))
    ppo_trials = [Trial(f"ppo/{m['variant']}/{m['seed']}", dict(
        preset=m["preset"], run_dir=str(m["run_dir"]), timesteps=timesteps,
        eval_episodes=eval_episodes), m["seed"]) for m in models]
    run.forget_stale(physical_ppo_trial, ppo_trials, "model_path")
    ppo_done = run.trials(physical_ppo_trial, ppo_trials, local=quick, desc="PPO")
    for m, r in zip(models, ppo_done):
        m["wall_s"] = r["ppo_wall_s"]
    return models, cfgs


def _evaluation_trials(models, cfgs, layouts, episodes, timesteps, seed, eval_seed, qcfg,
                       q_eps, base_kw, quick) -> tuple[list, list, dict, int]:
    """The evaluation trials (layout x controller, then the crowd) and their rows' names;
    also the crowd's env settings and episodes."""
    trials, names = [], []
    for layout in layouts:
        kw = {**base_kw, "layout": layout}
        common = dict(layout=layout, env_kwargs=kw, episodes=episodes)
        if layout == "simple":
            for m in models:
                trials.append(Trial(f"{layout}/ppo/{m['variant']}/{m['seed']}", dict(
                    common, env_kwargs=dict(cfgs[m["variant"]].env_kwargs),
                    controller="ppo", run_dir=str(m["run_dir"])), eval_seed))
                names.append(f"ppo {m['variant']}, seed {m['seed']} ({timesteps} agent-steps)")
        for safe in (True, False):
            trials.append(Trial(f"{layout}/q-table/safe={safe}", dict(
                common, controller="q-table", safe=safe, q_episodes=q_eps, q=asdict(qcfg),
                q_seed=seed), eval_seed))
            names.append(f"q-table waypoints ({q_eps} grid episodes"
                         f"{', safe corners' if safe else ''})")
        for ctl in ("evac_guide", "random"):
            trials.append(Trial(f"{layout}/{ctl}", dict(common, controller=ctl), eval_seed))
            names.append(ctl)
    # 3. a crowd: CROWD_ROBOTS robots in an airport terminal, guided, in the same sweep
    crowd_eps = 1 if quick else CROWD_EPISODES
    crowd_kw = {**base_kw, "layout": CROWD_LAYOUT, "n_agents": CROWD_ROBOTS,
                "max_steps": CROWD_MAX_STEPS}
    trials.append(Trial(f"crowd/{CROWD_LAYOUT}/evac_guide/{CROWD_ROBOTS}", dict(
        layout=CROWD_LAYOUT, env_kwargs=crowd_kw, episodes=crowd_eps, controller="evac_guide"),
        eval_seed))
    names.append(f"evac_guide, {CROWD_ROBOTS} robots")
    return trials, names, crowd_kw, crowd_eps


def _ppo_summary(run: ReportRun, models: list[dict]) -> list[dict]:
    """``ppo_summary.csv``: the PPO variants over their seeds (mean and SD per model)."""
    summary_keys = _SUMMARY_KEYS
    summary = []
    for variant, preset in PPO_VARIANTS:
        ms = [m for m in models if m["variant"] == variant]
        row = dict(variant=variant, preset=preset, seeds=len(ms),
                   models_meeting_target=sum(m["row"]["all_evacuated_share"] >= PPO_TARGET
                                             for m in ms),
                   wall_s_mean=float(np.mean([m["wall_s"] for m in ms])))
        for k in summary_keys:
            vals = np.array([m["row"][k] for m in ms], dtype=float)
            fin = vals[np.isfinite(vals)]
            row[f"{k}_mean"] = float(fin.mean()) if len(fin) else float("nan")
            row[f"{k}_sd"] = float(fin.std(ddof=1)) if len(fin) > 1 else float("nan")
            row[f"{k}_n"] = len(fin)
        summary.append(row)
    run.write_csv("ppo_summary.csv", summary, tuple(summary[0]), **CSV)
    return summary


def _scene_ppo(run: ReportRun, main: dict, cfgs: dict, eval_seed: int) -> tuple[float, int, int]:
    """``scene_ppo.png``: the first unguided PPO model's robots 60 steps into the first
    evaluation episode; returns the env's dt, rays and robots."""
    from mjrescue.envs.evacuation.physical import EvacuationParallelEnv

    from ..factory import load_policy

    policy = load_policy(main["run_dir"])
    env = EvacuationParallelEnv(**{**cfgs[main["variant"]].env_kwargs,
                                   "render_mode": "rgb_array"})
    run_episode(env, policy, eval_seed, max_steps=60)
    frame = env.render()
    dt, n_rays, n_robots = env.dt, env.agent_spec.n_rays, env.n
    env.close()
    save_image(run.path("scene_ppo.png"), frame)
    return dt, n_rays, n_robots


def _scene_crowd(run: ReportRun, crowd_kw: dict, eval_seed: int) -> None:
    """``scene_crowd.png``: the crowd 150 steps into its first episode, with ``evac_guide``."""
    from mjrescue.envs.evacuation.physical import EvacuationParallelEnv

    from ..factory import ControllerPolicy

    env = EvacuationParallelEnv(**{**crowd_kw, "render_mode": "rgb_array"})
    run_episode(env, ControllerPolicy("evac_guide"), eval_seed, max_steps=150)
    save_image(run.path("scene_crowd.png"), env.render())
    env.close()


def _learning_figure(run: ReportRun, models: list[dict]) -> None:
    """``ppo_learning.png`` from the trainer's periodic evaluations (also kept as each
    model's ``evals``: (agent-steps, share of robots out))."""
    import csv as _csv

    plt = pyplot()
    # the trainer's periodic evaluations: share of robots out
    for m in models:
        with open(m["run_dir"] / "metrics.csv") as fh:
            curve = list(_csv.DictReader(fh))
        m["evals"] = [(int(float(r["timesteps"])), float(r["evacuated_fraction"]))
                      for r in curve]
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    colours = {"unguided": "tab:blue", "guided": "tab:orange"}
    for m in models:
        ax.plot([t for t, _ in m["evals"]], [v for _, v in m["evals"]], "o-", ms=3,
                color=colours[m["variant"]], alpha=0.8,
                label=f"{m['variant']}, seed {m['seed']}")
    ax.set_ylabel("evacuated share of robots (eval)")
    ax.set_xlabel("agent-steps")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("PPO, physical simple room")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    run.figure(fig, "ppo_learning.png", dpi=120)


def _physical_header(run: ReportRun, s: SimpleNamespace) -> str:
    """The report's header: provenance, budget, seeds, PPO settings, the task."""
    from mjrescue.envs.evacuation.physical import EvacuationConfig

    cfgs, models, seeds, base_kw = s.cfgs, s.models, s.seeds, s.base_kw
    timesteps, episodes, eval_seed, quick = s.timesteps, s.episodes, s.eval_seed, s.quick
    dt, n_rays, n_robots = s.dt, s.n_rays, s.n_robots
    hp = ", ".join(f"{k}={v}" for k, v in cfgs["guided"].algo_kwargs.items())
    ec = EvacuationConfig(**base_kw)
    walls = ", ".join(f"{m['variant']} {m['seed']}: {fmt(m['wall_s'], 1)}" for m in models)
    head = run.header(
        "Evacuation in physics (the multi-agent evacuation study's layouts in MuJoCo)",
        budget=f"PPO {timesteps} agent-steps per model, "
               f"{', '.join(f'{v} {len(seeds[v])} seeds' for v, _ in PPO_VARIANTS)} (presets "
               f"{', '.join(f'`{p}`' for _, p in PPO_VARIANTS)}: "
               f"{cfgs['guided'].n_copies} env copies x {n_robots} robots, parameter "
               f"sharing); evaluation {episodes} episodes per controller"
               f"{' (QUICK run)' if quick else ''}",
        seeds=f"PPO {'; '.join(f'{v} ' + ', '.join(map(str, seeds[v])) for v, _ in PPO_VARIANTS)}; evaluation "
              f"{eval_seed}..{eval_seed + episodes - 1}",
        extra=[(f"PPO: {hp}; env {cfgs['guided'].env_kwargs} (unguided: "
                f"{cfgs['unguided'].env_kwargs}); PPO wall time per model (s): {walls}"),
               (f"task: `evacuation_v0` (`mjrescue/Evacuation-v0`): the grid layouts compiled "
                f"to MJCF, {n_robots} point-mass robots (radius {_num(ec.agent_radius)} m, up "
                f"to {_num(ec.max_speed)} m/s per axis, dt {_num(dt)} s), {n_rays} range rays, "
                "static threats with their danger ring as zones: a robot whose centre enters "
                "one dies (study-1 rule); exit = the upper-right cell; at most "
                f"{_num(ec.max_steps * dt)} s. Metrics per episode: `evacuated_fraction` "
                "(robots out), `evacuation_time_s` (last robot out; mean over the episodes in "
                "which all got out), `deaths`, `time_in_danger_s`")])
    return head


def _ppo_text(s: SimpleNamespace, rows: list[dict], summary: list[dict]) -> str:
    """The PPO section and every controller's row."""
    from mjrescue.envs.evacuation.physical import EvacuationConfig

    cfgs, models, qcfg, episodes = s.cfgs, s.models, s.qcfg, s.episodes
    eval_episodes, n_rays = s.eval_episodes, s.n_rays
    ec = EvacuationConfig(**s.base_kw)
    table = md_table(
        ["layout", "controller", "robots out", "episodes all out", "evacuation time (s)",
         "deaths / episode", "time in danger (s)", "return / robot"],
        [[r["layout"], r["controller"], r["evacuated_fraction"], r["all_evacuated_share"],
          r["evacuation_time_s"], r["deaths"], r["time_in_danger_s"], r["mean_return"]]
         for r in rows])

    def _ms(row, k):
        if row[f"{k}_n"] == 0:
            return "n/a"
        sd = row[f"{k}_sd"]
        return fmt(row[f"{k}_mean"], 3) + ("" if not np.isfinite(sd) else f" ± {fmt(sd, 3)}")

    sum_table = md_table(
        ["PPO variant", "seeds", "robots out", "episodes all out", "evacuation time (s)",
         "deaths / episode", "return / robot",
         f"models with >= {fmt(PPO_TARGET, pct=True)} all out"],
        [[r["variant"], r["seeds"], _ms(r, "evacuated_fraction"),
          _ms(r, "all_evacuated_share"),
          _ms(r, "evacuation_time_s") + ("" if r["evacuation_time_s_n"] == r["seeds"]
                                         else f" ({r['evacuation_time_s_n']} models)"),
          _ms(r, "deaths"), _ms(r, "mean_return"), r["models_meeting_target"]]
         for r in summary])
    target = f"{fmt(PPO_TARGET, 1)} of the robots out"

    def _learning(m) -> str:
        evals = m["evals"]
        hist = ", ".join(f"{t}: {fmt(v, 1)}" for t, v in evals)
        first = next((i for i, (_, v) in enumerate(evals) if v >= PPO_TARGET), None)
        if not evals:
            verdict = "no periodic evaluation"
        elif first is None:
            verdict = f"never {target}"
        else:
            dips = [t for t, v in evals[first:] if v < PPO_TARGET]
            verdict = (f"{target} from {evals[first][0]} agent-steps on" if not dips else
                       f"{target} at {evals[first][0]} agent-steps, then {len(dips)} later "
                       f"evaluations below it")
        return f"- {m['variant']}, seed {m['seed']}: {hist} ({verdict})"

    by = {r["variant"]: r for r in summary}
    guide = next(r for r in rows if r["layout"] == "simple" and r["controller"] == "evac_guide")
    q_rows = {("safe" if "safe corners" in r["controller"] else "plain"): r for r in rows
              if r["layout"] == "simple" and r["controller"].startswith("q-table")}
    clipped = q_rows["plain"]["deaths"] > q_rows["safe"]["deaths"]
    u, g = by["unguided"], by["guided"]
    text = f"""## PPO: unguided (main) and guided (ablation)

{sum_table}

Mean ± SD over the models (one per seed), each model evaluated greedily on the same
{episodes} episodes (`ppo_summary.csv`; evacuation time over the models whose robots all
got out in at least one episode). **Unguided** robots sense what a robot can: their
{n_rays} range rays (neighbour and obstacle power), the danger sensor (offset to the
nearest danger area within {_num(ec.sensor_range)} m), their own velocity and position,
and the exit's bearing and straight-line distance; they are rewarded {_num(ec.k_progress)}
per metre of straight-line progress towards the exit, {_num(ec.k_exit)} on reaching it,
{_num(cfgs['unguided'].env_kwargs['k_death'])} on entering a danger area (their episode
ends), {_num(ec.k_step)} per step and the near-danger cost ({_num(ec.k_near)} per step at
the danger edge, falling to 0 at {_num(ec.near_band)} m). In this room the straight line
from the start to the exit crosses the danger area, so the route around it has to be
learnt. **Guided** robots observe the BFS guidance vector and geodesic distance instead
of the bearing and straight-line distance, and are rewarded for geodesic progress: the
route is given. Unguided PPO got all robots out in
{fmt(u['all_evacuated_share_mean'], pct=True)} of episodes on average
({u['models_meeting_target']} of {u['seeds']} models at the
{fmt(PPO_TARGET, pct=True)} target), guided PPO in
{fmt(g['all_evacuated_share_mean'], pct=True)} ({g['models_meeting_target']} of
{g['seeds']}); the BFS route (`evac_guide`) takes {fmt(guide['evacuation_time_s'], 2)} s,
unguided PPO {_seconds(u['evacuation_time_s_mean'])} and guided PPO
{_seconds(g['evacuation_time_s_mean'])} (means of the models with episodes all out).

The trainer's periodic evaluations ({eval_episodes} greedy episodes each; share of robots
out at agent-steps):

{chr(10).join(_learning(m) for m in models)}

Each model is the final one of its run (no pick by evaluation).

## Every controller

{table}

"robots out" is the mean share of robots that reached the exit; "episodes all out" the share
of episodes in which all did.

The Q-table rows take a table learnt on the grid layer (shared table, alpha {qcfg.alpha},
gamma {qcfg.gamma}) and let it choose each robot's next cell; a proportional controller
steers the robot to that cell's centre. On the grid a diagonal move may pass the corner of a
danger cell; a robot of finite size tracking that diagonal clips the danger area. "safe
corners" replaces such a diagonal by the safe orthogonal step first. In the simple room the
plain waypoint follower has {fmt(q_rows['plain']['deaths'], 2)} deaths per episode, with safe
corners {fmt(q_rows['safe']['deaths'], 2)}{': the clipped corners kill robots that the grid '
'policy would not lose' if clipped else ''}. `evac_guide` follows the env's guidance vector
(the BFS path with danger treated as walls); `random` is uniform random commands.

The study has no physical layer; there is nothing to set beside these numbers.

![unguided PPO robots mid-way, MuJoCo render](scene_ppo.png)

![PPO learning](ppo_learning.png)"""
    return text


def _crowd_text(s: SimpleNamespace, rows: list[dict], cost: list[dict]) -> str:
    """The crowd section and the step cost."""
    from mjrescue.envs.evacuation.physical import EvacuationConfig

    crowd_eps, dt = s.crowd_eps, s.dt
    ec = EvacuationConfig(**s.base_kw)
    crowd = rows[-1]
    cost_md = md_table(["robots", "us per env step", "us per robot and step", "start gap (m)"],
                       [[c["robots"], c["us_per_step"], c["us_per_robot"], c["min_start_gap_m"]]
                        for c in cost])
    per = [c["us_per_robot"] for c in cost]
    fit = np.polyfit([c["robots"] for c in cost], [c["us_per_step"] for c in cost], 1)
    return f"""

## A crowd in an airport terminal

{CROWD_ROBOTS} robots (4 to a cell, 0.5 m apart, in the start cell and the free safe cells
nearest it; the env checks that they fit) evacuate `{CROWD_LAYOUT}` with its random threat,
following `evac_guide`, {crowd_eps} episodes of at most {_num(CROWD_MAX_STEPS * dt)} s:
{fmt(crowd['evacuated_fraction'], pct=True)} of the robots out on average, all out in
{fmt(crowd['all_evacuated_share'], pct=True)} of episodes, last robot out after
{fmt(crowd['evacuation_time_s'], 1)} s (mean over the episodes in which all got out),
{fmt(crowd['deaths'], 2)} deaths per episode.

Cost of one env step (zero commands, `{CROWD_LAYOUT}`, mean of the steps timed on this
shared machine; "start gap": the smallest distance between two robots' centres at reset,
radius {_num(ec.agent_radius)} m):

{cost_md}

The cost per robot goes from {fmt(per[0], 0)} us (1 robot) to {fmt(per[-1], 0)} us
({cost[-1]['robots']} robots); a least-squares line through the per-step times gives
{fmt(fit[1], 0)} us per step plus {fmt(fit[0], 0)} us per robot.

![crowd of {CROWD_ROBOTS} robots in {CROWD_LAYOUT}](scene_crowd.png)"""


#: The PPO summary's measures (``ppo_summary.csv``, metrics).
_SUMMARY_KEYS = ("evacuated_fraction", "all_evacuated_share", "evacuation_time_s", "deaths",
                 "mean_return")


def _physical_metrics(run: ReportRun, s: SimpleNamespace, rows, summary, cost) -> dict:
    """``metrics.json``'s values."""
    timesteps, seeds, models, summary_keys = s.timesteps, s.seeds, s.models, _SUMMARY_KEYS
    metrics = {"wall_time_s": round(run.wall(), 3), "ppo_timesteps": timesteps,
               **{f"ppo_{v}_seeds": len(ks) for v, ks in seeds.items()}}
    for c in cost:
        metrics[f"step_us_per_robot_{c['robots']}"] = c["us_per_robot"]
    for r in summary:
        for k in summary_keys:
            metrics[f"ppo_{r['variant']}_{k}_mean"] = r[f"{k}_mean"]
            metrics[f"ppo_{r['variant']}_{k}_sd"] = r[f"{k}_sd"]
        metrics[f"ppo_{r['variant']}_models_meeting_target"] = r["models_meeting_target"]
    for r in rows[len(models):]:
        tag = f"{r['layout']}_{r['controller'].split(' (')[0].replace(' ', '_').replace('-', '_')}"
        if "safe corners" in r["controller"]:
            tag += "_safe"
        for k in ("evacuated_fraction", "all_evacuated_share", "evacuation_time_s", "deaths",
                  "time_in_danger_s"):
            metrics[f"{tag}_{k}"] = float(r[k])
    return metrics


def _seconds(v) -> str:
    """A mean evacuation time in seconds, or why there is none (no model had an episode
    with every robot out)."""
    if v is None or not np.isfinite(float(v)):
        return "not measured (no model had every robot out)"
    return f"{fmt(v, 2)} s"
