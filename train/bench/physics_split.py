"""Which MuJoCo physics split reproduces the formation study's eq. 3.1, and at what cost.

The study moves each robot once per iteration (its section 3.2, eq. 3.1):

    v_i(t + delta) = beta * v_i(t) + (F_i,control + F_i,collision) / m_i

in a world "built on top of the work by Mordatch et al." (section 3.1), the
multi-agent particle environment, whose step (``integrate_state``) also moves the
position once, ``x <- x + delta * v(t + delta)``, and whose collision force is a
soft penalty, ``F = contact_force * k * log(1 + exp(-(d - d_min) / k))`` along the
centre line, ``contact_force = 100``, ``k = 1e-3`` (also applied against the
borders here, which the study draws as obstacles, Figure 3.1). :func:`reference`
is that update in numpy, with the env's ``beta = 0.75`` per 0.1 s iteration and
terminal speed (``agent_gear / agent_damping`` of the current config).

A candidate is a MuJoCo ``(timestep, frame_skip, integrator)`` with
``timestep * frame_skip = 0.1 s``; its damping and gear are derived (not fitted)
so that free motion decays by ``beta`` per iteration and reaches the same terminal
speed: for the Euler family (``euler``, ``implicitfast``, ``implicit``, all
implicit in joint damping) one substep is ``v <- (v + h g u / m) / (1 + h c / m)``,
so ``c = m / h * (beta ** (-1 / N) - 1)``; for ``rk4`` (explicit damping)
``c = -m ln(beta) / (N h)``; ``g = v_T * c`` in both.

Fixed before running (the grid below is published whole, in
``docs/physics_split.md`` and ``.json``):

* candidates: frame skips 1, 2, 4, 5, 10 (timestep 0.1 / skip) x integrators
  euler, implicitfast, implicit, rk4 (20 in all);
* scenarios: free motion under piecewise-random controls; a robot driven head-on
  into an obstacle and back; one grazing an obstacle; one driven into a border
  wall; two robots driven into each other; one pushing a resting neighbour;
* tolerance: in every scenario, at every iteration, every robot within
  ``TOLERANCE_M = 0.02`` m of eq. 3.1's position (a fifth of the robot radius,
  under half of one iteration's travel at terminal speed, 0.045 m);
* cost: the bench's physics floor (:func:`mjrescue.train.bench.vecenv.physics_floor`,
  CPU time per ``mj_step`` of the formation scene through ``mujoco.rollout``)
  times ``frame_skip``: microseconds of MuJoCo per env step (see "Cost noise");
* choice: the cheapest candidate within tolerance.

Cost noise. On the shared 2-core machine (load average about 8) the median of
five floors per candidate let the choice flip between ``euler`` and
``implicitfast`` from one run to the next at one step per iteration: the two give
identical trajectories for this model (joint damping only, no actuator velocity
terms), and their costs differed by less than the spread between identical
models. So, decided after that second run: the floor is measured once per
(frame skip, integrator) (it has no contacts, so both contact rounds share it),
the cost is the least of ``--repeats`` floors (the run least disturbed by other
load), and candidates within ``TIE`` (10 %) of the cheapest are a tie, broken
by the fewest physics steps and then by the order of ``INTEGRATORS`` (the plain
Euler step first: it is MPE's update itself).

Contacts. The first run held MuJoCo's default soft contacts (``contact_model =
'mujoco'``) for every candidate: none came within tolerance (free motion was
exact at one Euler step, contact 4-6 cm off, MuJoCo's contacts being far stiffer
than MPE's spring, which lets robots sink ~4 cm into an obstacle). The grid was
then run again, same candidates, scenarios and tolerance, with contacts set to
MPE's spring (``contact_model='penalty'``, derived in
:meth:`mjrescue.envs.formation.env.FormationParallelEnv._configure_model`); both
rounds are published. The choice is made among all 40 rows.

Run: ``MUJOCO_GL=egl python benchmarks/physics_split.py [--out docs]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from mjrescue.train.runio import git_commit, machine_description

TOLERANCE_M = 0.02
TIE = 0.10  # costs within 10 % of the cheapest are a tie (see the docstring)
FRAME_SKIPS = (1, 2, 4, 5, 10)
INTEGRATORS = ("euler", "implicitfast", "implicit", "rk4")
CONTACTS = ("mujoco", "penalty")
DT = 0.1  # one iteration (env step), s
BETA = 0.75  # MPE's velocity damping 0.25 per step
CONTACT_FORCE, CONTACT_MARGIN = 100.0, 1e-3  # MPE's contact model
TOUCH_TOL = 1e-3  # the env's touching test (surface gap <= 1 mm)


def derived_constants(frame_skip: int, integrator: str, mass: float, v_term: float):
    """(damping N s/m, gear N) that give ``beta`` per iteration and terminal ``v_term``."""
    h = DT / frame_skip
    if integrator == "rk4":
        c = -mass * math.log(BETA) / (frame_skip * h)
    else:
        c = mass / h * (BETA ** (-1.0 / frame_skip) - 1.0)
    return c, v_term * c


# ------------------------------------------------------------------ scenarios
def scenarios(L: float, r_obs: float, r_a: float) -> dict[str, dict]:
    """name -> robots' start positions ``(k, 2)``, controls ``(T, k, 2)``, circles."""
    rng = np.random.default_rng(0)
    mid = np.array([L / 2, L / 2])
    out = {}
    T = 100
    u = np.repeat(rng.uniform(-1, 1, (T // 5, 1, 2)), 5, axis=0)
    u /= np.maximum(1.0, np.linalg.norm(u, axis=2, keepdims=True))
    out["free_motion"] = dict(x0=np.array([mid]), u=u, circles=np.zeros((0, 2)))
    c = mid + [1.0, 0.0]
    x0 = np.array([c - [r_obs + r_a + 0.5, 0.0]])
    u = np.zeros((60, 1, 2))
    u[:40, 0] = [1.0, 0.0]
    u[40:, 0] = [-1.0, 0.0]
    out["obstacle_head_on"] = dict(x0=x0, u=u, circles=np.array([c]))
    x0 = np.array([c - [r_obs + r_a + 0.5, 0.3]])
    u = np.zeros((60, 1, 2))
    u[:, 0] = [1.0, 0.0]
    out["obstacle_grazing"] = dict(x0=x0, u=u, circles=np.array([c]))
    x0 = np.array([[L - r_a - 0.5, L / 2]])
    u = np.zeros((50, 1, 2))
    u[:, 0] = [1.0, 0.0]
    out["wall"] = dict(x0=x0, u=u, circles=np.zeros((0, 2)))
    x0 = np.array([mid - [0.5, 0.0], mid + [0.5, 0.02]])
    u = np.zeros((50, 2, 2))
    u[:, 0] = [1.0, 0.0]
    u[:, 1] = [-1.0, 0.0]
    out["neighbours_head_on"] = dict(x0=x0, u=u, circles=np.zeros((0, 2)))
    x0 = np.array([mid - [0.6, 0.0], mid])
    u = np.zeros((50, 2, 2))
    u[:, 0] = [1.0, 0.0]
    out["neighbour_push"] = dict(x0=x0, u=u, circles=np.zeros((0, 2)))
    return out


def _penalty(d: float, d_min: float) -> float:
    return CONTACT_FORCE * CONTACT_MARGIN * np.logaddexp(0.0, -(d - d_min) / CONTACT_MARGIN)


def reference(sc: dict, L: float, r_obs: float, r_a: float, mass: float, v_term: float):
    """Eq. 3.1 (MPE's step): positions ``(T + 1, k, 2)``."""
    x = sc["x0"].astype(float).copy()
    v = np.zeros_like(x)
    b = (1.0 - BETA) * v_term  # velocity gained per iteration under a unit control
    out = [x.copy()]
    k = len(x)
    for u in sc["u"]:
        f = np.zeros_like(x)  # collision forces, N
        for i in range(k):
            for q in sc["circles"]:
                dv = x[i] - q
                d = np.linalg.norm(dv)
                f[i] += _penalty(d, r_obs + r_a) * dv / d
            for j in range(k):
                if j != i:
                    dv = x[i] - x[j]
                    d = np.linalg.norm(dv)
                    f[i] += _penalty(d, 2 * r_a) * dv / d
            for ax in range(2):  # border walls: inner faces at 0 and L
                f[i, ax] += _penalty(x[i, ax], r_a) - _penalty(L - x[i, ax], r_a)
        v = BETA * v + b * u + DT * f / mass
        x = x + DT * v
        out.append(x.copy())
    return np.array(out)


def touches(traj: np.ndarray, sc: dict, L: float, r_obs: float, r_a: float) -> int:
    """Robot-iterations touching an obstacle or wall (the env's 1 mm test)."""
    n = 0
    for x in traj[1:]:
        for p in x:
            t = bool(np.any(p - r_a <= TOUCH_TOL) or np.any(p + r_a >= L - TOUCH_TOL))
            for q in sc["circles"]:
                t |= np.linalg.norm(p - q) - r_obs - r_a <= TOUCH_TOL
            n += int(t)
    return int(n)


def simulate(env, sc: dict) -> np.ndarray:
    """The candidate env's MuJoCo model on a scenario: positions ``(T + 1, k, 2)``."""
    m, d = env.model, env.data
    mujoco.mj_resetData(m, d)
    far = np.array([-500.0, -500.0])
    idx = env.index
    circ = sc["circles"]
    for j, mid in enumerate(idx.circle_mocap):
        d.mocap_pos[mid, :2] = circ[j] if j < len(circ) else far + [0.0, -10.0 * j]
    k = len(sc["x0"])
    for i in range(env.n):
        d.qpos[idx.agent_qpos[i]] = sc["x0"][i] if i < k else env._parked[i]
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    out = [d.qpos[idx.agent_qpos[:k]].copy()]
    for u in sc["u"]:
        d.ctrl[:] = 0.0
        for i in range(k):
            d.ctrl[idx.agent_ctrl[i]] = u[i]
        mujoco.mj_step(m, d, env.frame_skip)
        out.append(d.qpos[idx.agent_qpos[:k]].copy())
    return np.array(out)


def candidate_env(frame_skip: int, integrator: str, contact: str):
    from mjrescue.envs.formation.env import FormationConfig, FormationParallelEnv

    base = FormationConfig()
    v_term = 1.3 / 2.88  # the terminal speed of the env before this study (0.451 m/s)
    c, g = derived_constants(frame_skip, integrator, base.agent_mass, v_term)
    cls = type(f"Formation_{frame_skip}_{integrator}", (FormationParallelEnv,),
               {"frame_skip": frame_skip, "timestep": DT / frame_skip,
                "integrator": integrator})
    env = cls(agent_damping=c, agent_gear=g, contact_model=contact)
    env.reset(seed=0)
    return env, c, g, v_term


def main(argv=None) -> int:
    from mjrescue.train.runio import atomic_write_text, write_json

    from .vecenv import physics_floor

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs", help="folder for physics_split.{json,md}")
    ap.add_argument("--copies", type=int, default=64, help="copies for the physics floor")
    ap.add_argument("--floor-steps", type=int, default=40, help="rollout calls per floor")
    ap.add_argument("--repeats", type=int, default=7,
                    help="physics floors per (frame skip, integrator); the least is reported")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    rows = []
    floor_cache: dict = {}
    for contact, fs, integ in [(a, b, c) for a in CONTACTS for b in FRAME_SKIPS
                               for c in INTEGRATORS]:
        if True:
            env, c, g, v_term = candidate_env(fs, integ, contact)
            cfg = env.config
            L, r_o, r_a, mass = cfg.arena_size, cfg.obstacle_radius, cfg.agent_radius, \
                cfg.agent_mass
            errs, tch = {}, {}
            for name, sc in scenarios(L, r_o, r_a).items():
                ref = reference(sc, L, r_o, r_a, mass, v_term)
                got = simulate(env, sc)
                errs[name] = float(np.linalg.norm(got - ref, axis=2).max())
                tch[name] = (touches(got, sc, L, r_o, r_a), touches(ref, sc, L, r_o, r_a))
            if (fs, integ) not in floor_cache:  # the floor has no contacts: one model
                floors = [physics_floor(env, args.copies, args.floor_steps)
                          for _ in range(args.repeats)]
                floor_cache[fs, integ] = (
                    min(f["floor_formation_mj_step_cpu_us"] for f in floors) * fs,
                    min(f["floor_formation_mj_step_direct_cpu_us"] for f in floors) * fs)
            us, direct = floor_cache[fs, integ]
            worst = max(errs.values())
            rows.append(dict(contact=contact, frame_skip=fs, timestep=DT / fs,
                             integrator=integ,
                             damping=c, gear=g, max_error_m=errs, worst_error_m=worst,
                             touch_steps_candidate_vs_eq31=tch,
                             physics_us_per_env_step=us,
                             physics_direct_us_per_env_step=direct,
                             within_tolerance=worst <= TOLERANCE_M))
            print(f"{contact:8s} skip {fs:2d} {integ:12s} worst {worst * 100:6.2f} cm  "
                  f"{us:6.2f} us/env-step  " + " ".join(f"{k}={v * 100:.2f}"
                                                        for k, v in errs.items()), flush=True)
    ok = [r for r in rows if r["within_tolerance"]]
    choice = None
    if ok:  # the cheapest; within TIE of it, the earliest of INTEGRATORS (then contacts)
        low = min(r["physics_us_per_env_step"] for r in ok)
        tied = [r for r in ok if r["physics_us_per_env_step"] <= (1 + TIE) * low]
        choice = min(tied, key=lambda r: (r["frame_skip"], INTEGRATORS.index(r["integrator"])))
    wall = time.perf_counter() - t_start
    commit = (git_commit() or "")[:7]
    meta = dict(command="MUJOCO_GL=egl python benchmarks/physics_split.py " +
                " ".join(argv if argv is not None else sys.argv[1:]),
                machine=machine_description(),
                wall_s=wall, git_commit=commit, mujoco=mujoco.__version__,
                tolerance_m=TOLERANCE_M, beta=BETA, iteration_s=DT,
                contact_force=CONTACT_FORCE, contact_margin=CONTACT_MARGIN)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "physics_split.json", dict(meta=meta, rows=rows, choice=choice))
    names = list(rows[0]["max_error_m"])
    lines = ["# Physics split: MuJoCo against the study's eq. 3.1", "",
             "Written by `benchmarks/physics_split.py` (its docstring: the reference, the "
             "candidates, the tolerance and the cost, all fixed before the run).", "",
             f"- command: `{meta['command']}`", f"- machine: {meta['machine']}",
             f"- wall time: {wall:.0f} s; MuJoCo {mujoco.__version__}; commit {commit}",
             f"- tolerance: every robot within {TOLERANCE_M} m of eq. 3.1 at every "
             "iteration of every scenario", "",
             "Largest distance to eq. 3.1's positions (cm) per scenario; cost: CPU us of "
             "MuJoCo per env step (physics floor, `mujoco.rollout`, the least of "
             f"{args.repeats} runs, shared by both contact models; in brackets one "
             "`mj_step` call per env step on one thread). Costs within "
             f"{100 * TIE:.0f} % of the cheapest are a tie (the docstring's rule).", "",
             "| contacts | skip | timestep s | integrator | damping N s/m | gear N | " +
             " | ".join(names) + " | worst | within | us/env step |",
             "|" + "---|" * (len(names) + 9)]
    for r in rows:
        lines.append(
            f"| {r['contact']} | {r['frame_skip']} | {r['timestep']:.3g} | {r['integrator']} | "
            f"{r['damping']:.4f} | {r['gear']:.4f} | " +
            " | ".join(f"{r['max_error_m'][k] * 100:.2f}" for k in names) +
            f" | {r['worst_error_m'] * 100:.2f} | {'yes' if r['within_tolerance'] else 'no'} "
            f"| {r['physics_us_per_env_step']:.2f} ({r['physics_direct_us_per_env_step']:.2f}) |")
    lines += ["", "Robot-iterations touching an obstacle or wall (1 mm test), candidate / "
              "eq. 3.1, for the chosen split:", ""]
    if choice:
        lines.append(", ".join(f"{k}: {a} / {b}" for k, (a, b) in
                               choice["touch_steps_candidate_vs_eq31"].items()))
        lines += ["", f"**Chosen**: {choice['contact']} contacts, frame skip "
                  f"{choice['frame_skip']}, timestep "
                  f"{choice['timestep']:.3g} s, {choice['integrator']} (worst "
                  f"{choice['worst_error_m'] * 100:.2f} cm, "
                  f"{choice['physics_us_per_env_step']:.2f} us per env step)."]
    else:
        lines += ["", "No candidate is within tolerance."]
    atomic_write_text(out / "physics_split.md", "\n".join(lines) + "\n")
    print("\n".join(lines[-3:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
