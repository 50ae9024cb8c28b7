"""The formation report's calibration part: every constant chosen to match the study's
FC figures, FC's metrics with each at 80 % and 120 % of its value (the sensitivity
table), FC's mean reward under each reading of R_FD (eq. 3.5), and where the env
differs from the study, every figure read from the code's own settings."""

from __future__ import annotations

from pathlib import Path

from .. import formation_study as study
from ..formation_study import experiment_env_kwargs
from .formation_findings import fmt3
from .formation_grid import cached_eval


def calibrated_constants() -> list[tuple[str, float, str]]:
    """Every constant chosen to match the study's FC figures: (name, value, what)."""
    from mjrescue.envs.formation.env import FormationConfig

    c = FormationConfig()
    b = c.bb
    return [
        ("agent_gear", c.agent_gear,
         f"N per unit control: terminal speed {c.agent_gear / c.agent_damping:.3f} m/s, so "
         "that FC needs about the study's 549 iterations in the fixed world (Table 4.2)"),
        ("layout_seed", c.layout_seed,
         "the fixed layout: FC reaches the goal, succeeds on 85-95 % of random start/goal "
         "episodes (Table 4.3: 91 %) and comes closest to 549 iterations, among seeds 0-31 "
         "(docs/formation_worlds.md)"),
        ("obstacle_gap", c.obstacle_gap,
         "m between obstacles: FC's success in random worlds about the study's 91 % "
         "(Tables 4.3-4.4; the rules tried are in docs/formation_worlds.md)"),
        ("wall_gap", c.wall_gap, "m between obstacles and the borders: as obstacle_gap"),
        ("bb.goal_gain", b.goal_gain,
         "move-to-goal magnitude: head-room under Algorithm 2's unit norm, FC's pace"),
        ("bb.formation_gain", b.formation_gain,
         "maintain-formation magnitude: with the obstacle gains, FC's fixed-world "
         "obstacle contact of about the study's 2.1 % (Table 4.2)"),
        ("bb.obstacle_gain", b.obstacle_gain, "avoid-obstacle magnitude: as formation_gain"),
        ("bb.obstacle_sphere", b.obstacle_sphere,
         "m, avoid-obstacle sphere of influence: as formation_gain"),
        ("bb.neighbor_gain", b.neighbor_gain, "avoid-neighbour magnitude: as formation_gain"),
        ("bb.neighbor_sphere", b.neighbor_sphere,
         "m, avoid-neighbour sphere of influence: as formation_gain"),
    ]


#: constants that are taken from the study or from MPE, not chosen to match FC
SOURCED_CONSTANTS = (
    ("beta", "0.75 per iteration (agent_damping 10/3 N s/m with one 0.1 s Euler step)",
     "MPE's velocity damping, the study's world being built on MPE (section 3.1)"),
    ("contact_stiffness", "100 N/m", "MPE's contact force"),
    ("obstacle_coverage", "11 %", "section 3.2"),
    ("sensor_range", "1 m", "section 3.6.4, d = 1"),
    ("n_agents, formation", "3, line", "sections 3.4 and 4"),
)


def variant(name: str, factor: float) -> dict:
    """Env settings with constant ``name`` scaled by ``factor``."""
    import dataclasses

    from mjrescue.envs.formation.env import FormationConfig

    c = FormationConfig()
    if name.startswith("bb."):
        key = name[3:]
        return {"bb": dataclasses.replace(c.bb, **{key: getattr(c.bb, key) * factor})}
    return {name: getattr(c, name) * factor}


def sensitivity(cache: dict, cache_path: Path, quick: bool, eval_seed: int) -> list[dict]:
    """FC's metrics with each continuous calibrated constant at 80 % and 120 %, and at
    its value: in the fixed world (one deterministic episode) and in random worlds
    (experiment 9; 100 episodes, quick 10)."""
    n9 = 10 if quick else 100
    out = []
    names = [n for n, _, _ in calibrated_constants() if n != "layout_seed"]
    worlds = {"fixed": ({}, 1), "random": ({"random_start_goal": True,
                                            "random_obstacles": True}, n9)}
    for world, (wkw, n) in worlds.items():
        for name in ["(as calibrated)", *names]:
            for f in ((1.0,) if name.startswith("(") else (0.8, 1.2)):
                def fn(name=name, f=f, wkw=wkw, n=n):
                    kw = dict(wkw, **({} if name.startswith("(") else variant(name, f)))
                    return study.evaluate_formation(kw, "bb", n, eval_seed, compare_fc=False)
                r = cached_eval(cache, cache_path, ["sensitivity", world, name, f, n,
                                                     eval_seed], fn)
                out.append({"world": world, "constant": name, "factor": f,
                            "episodes": n, **{k: r[k] for k in (
                                "success_rate", "path_ratio", "obstacle_collision_frequency",
                                "avg_formation_displacement", "iterations_to_goal")}})
    return out



def fd_readings(cache: dict, cache_path: Path) -> list[dict]:
    """FC's mean reward on experiments 5-7 under each reading of R_FD (fixed world, one
    deterministic episode) beside the study's FC value implied by Table 4.2 (a
    learner's mean reward minus its change against FC)."""
    out = []
    for exp in (5, 6, 7):
        kw = experiment_env_kwargs(exp)
        implied = {5: 0.12 - 0.01, 6: -0.11 - 0.01, 7: 0.10 - 0.09}[exp]
        row = {"experiment": exp, "study_fc_mean_reward": implied}
        for red in ("final", "mean", "sum"):
            r = cached_eval(cache, cache_path, ["fd_reading", exp, red],
                             lambda red=red: study.evaluate_formation(dict(kw, fd_reduction=red),
                                                                "bb", 1, 0, compare_fc=False))
            row[red] = r["mean_reward"]
        out.append(row)
    return out


def calibration_md(calib: list[dict], readings: list[dict]) -> list[str]:
    lines = ["## Calibration", "",
             "Every constant chosen to match the study's FC figures (the rest of the "
             "env's constants are taken from the study or MPE, listed after):", "",
             "| constant | value | chosen for |", "|---|---|---|"]
    for name, v, what in calibrated_constants():
        lines.append(f"| `{name}` | {v:.4g} | {what} |")
    lines += ["", "Taken, not chosen: " + "; ".join(f"`{n}` {v} ({w})"
                                                   for n, v, w in SOURCED_CONSTANTS) + ".",
              ""]
    if calib:
        lines += ["Sensitivity: FC with each continuous constant at 80 % and 120 % of its "
                  "value (`layout_seed` is a choice among layouts, shown in "
                  "docs/formation_worlds.md). Fixed world: one deterministic episode; "
                  f"random: experiment 9, {calib[-1]['episodes']} episodes "
                  "(`sensitivity.csv`).", "",
                  "| world | constant | x | success | PR | OCF | AFD | Iter. |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in calib:
            lines.append(f"| {r['world']} | `{r['constant']}` | {r['factor']:g} | "
                         f"{fmt3(r['success_rate'], True)} | {fmt3(r['path_ratio'])} | "
                         f"{fmt3(r['obstacle_collision_frequency'], True)} | "
                         f"{fmt3(r['avg_formation_displacement'])} | "
                         f"{fmt3(r['iterations_to_goal'])} |")
    if readings:
        lines += ["", "R_FD's readings: FC's mean reward per robot-step in the fixed world "
                  "under each `fd_reduction`, beside the study's FC value that Table 4.2 "
                  "implies (PPO's mean reward minus its change against FC):", "",
                  "| exp | final (eq. 3.5, default) | mean | sum | study's FC |",
                  "|---|---|---|---|---|"]
        for r in readings:
            lines.append(f"| {r['experiment']} | {r['final']:.3f} | {r['mean']:.3f} | "
                         f"{r['sum']:.3f} | {r['study_fc_mean_reward']:.2f} |")
    return lines + [""]


def differences() -> list[str]:
    """Where the env differs from the study; every figure from the code's own settings."""
    from mjrescue.envs.formation.env import FormationConfig, FormationParallelEnv

    c = FormationConfig()
    terminal = c.agent_gear / c.agent_damping
    E = FormationParallelEnv
    return [
        f"- **World scale and speed.** The study (built on MPE) gives no units. Ours: a "
        f"{c.arena_size:g} m arena, obstacles of radius {c.obstacle_radius:g} m covering "
        f"{100 * c.obstacle_coverage:.0f} % of the floor, robots of radius "
        f"{c.agent_radius:g} m and {c.agent_mass:g} kg, terminal speed {terminal:.3f} m/s, "
        f"sensor range {c.sensor_range:g} m. The constants chosen to match FC's figures "
        "are listed under Calibration.",
        f"- **Physics.** One MuJoCo {E.integrator} step of {E.timestep:g} s per iteration "
        f"(frame skip {E.frame_skip}): eq. 3.1 with beta = 0.75, and MPE's penalty "
        f"contact ({c.contact_stiffness:g} N/m) as F_collision (`contact_model="
        f"{c.contact_model!r}`). `benchmarks/physics_split.py` measured 40 candidate "
        "splits against eq. 3.1 and chose this one as the cheapest within 2 cm "
        "(docs/physics_split.md). A robot counts as colliding while its surface is "
        "within 1 mm of an obstacle or wall (MPE's spring lets it sink in a few cm).",
        f"- **Sensors** (`sensor_model={c.sensor_model!r}`): each of the 8 sensors reads "
        "the nearest neighbour / obstacle within its 45 degree sector (section 3.6.4, "
        "Figure 3.5), exact geometry; power falls linearly from 1 at contact to 0 at the "
        "range (our reading of Figure 3.4, which the text does not give).",
        "- **Behavior gains are ours** (`mjrescue.envs.formation.behaviors.BBParams`); the "
        f"study only says it adjusted Balch & Arkin's. Move-to-goal has magnitude "
        f"{c.bb.goal_gain:g}, so Algorithm 2 leaves head-room for the residual to speed the "
        "group up.",
        "- **Path ratio** divides each robot's travelled distance by the straight "
        "distance from the start centre to the goal: section 3.9.1's \"start and end "
        "position\", the end being the goal as in Table 3.1's \"fixed start/end pos.\"; "
        "the study's PR of 0.32 for a PPO group that froze near its start (exp. 4) rules "
        "out a robot's own start-to-final distance, which cannot give PR < 1. The episode "
        "ends when the first robot reaches the goal, so the flank robots stop short of "
        "it and a straight run gives slightly under 1.",
        f"- **AFD** (eq. 3.7) is in metres with slots {c.formation_spacing:g} m apart. The "
        "only length the study fixes is its sensor range d = 1; ours is 1 m, so metres "
        "are the study's unit under that scaling.",
        f"- **R_FD** (`fd_reduction={c.fd_reduction!r}`): eq. 3.5 as written, paid on the "
        "last iteration as -k_FD times the robots' mean slot distance at that iteration "
        "(the equation has no sum over time). The other readings are options; the table "
        "under Calibration shows FC's mean reward under each beside the study's.",
        "- **Algorithm 2's clip** is read as a rescale to norm 1 (the study writes "
        "clip(F, -1, 1) under ||F|| > 1).",
        f"- **Random worlds** follow the rules in `FormationParallelEnv`'s docstring: "
        f"11 % discs, the direct path blocked, {c.obstacle_gap:g} m least gaps between "
        f"obstacles and {c.wall_gap:g} m to the borders (so a robot can be trapped), no "
        "clearance at the start or goal beyond no overlap.",
    ]

