"""``make mutation``: cosmic-ray over the core modules, the scores to docs/mutation.md.

    python benchmarks/mutation/run.py [--modules a,b] [--jobs 2] [--sample N] [--seed S]
    python benchmarks/mutation/run.py --rerun-survivors [--modules a,b]
    python benchmarks/mutation/run.py --report-only
    python benchmarks/mutation/run.py --bugs

``--bugs`` runs the one-line bugs of :data:`BUGS` instead (the classes of bug a
reviewer of a study checks: each change's tests must pass without it and fail with it),
into the JSON's ``bugs`` and the doc's table of them.

The core modules, each with the test subset that is its specification, are
:data:`MODULES`. For each module the script

1. copies the working tree (git's tracked and untracked, not ignored, files) to
   ``runs/mutation/<module>/tree`` and imports ``mjrescue`` from that copy (a
   ``_site`` folder first on ``PYTHONPATH``), so that mutants of different modules
   run side by side (``--jobs``) without seeing each other, and nothing in the
   worktree is touched;
2. runs the module's tests once unmutated (they must pass; the time sets the
   per-mutant timeout, five times the baseline and at least 60 s);
3. ``cosmic-ray init``; drops the mutants of function annotations (argument,
   return and local-variable annotations: strings never evaluated, every module
   has ``from __future__ import annotations``; dataclass field annotations are kept,
   ``envs/config.py`` evaluates them) and, where the module names ``functions``,
   those outside them; what is left is the module's population;
4. keeps a uniform random sample of ``sample`` mutants of it (seeded by ``--seed``
   and the module's name), ``cosmic-ray exec``, and checks that the copy's module
   file is byte-identical to the original afterwards.

``--rerun-survivors`` refreshes the copy's tests and runs only the mutants that
survived (the killed ones stay killed: tests are only ever added). The score of a
module is killed / tested with its 95 % Clopper-Pearson interval
(``statsmodels.stats.proportion.proportion_confint(method="beta")``). Surviving
mutants are matched with ``benchmarks/mutation/verdicts.toml`` (why each is
equivalent or harmless); ``docs/mutation.md`` is written from
``docs/mutation-results.json`` and that file, never by hand.

Numba kernels (``cache=True``) recompile on every mutant of their file (the cache
is keyed by the file's time stamp); each module's copy has its own
``NUMBA_CACHE_DIR`` so no compiled mutant is ever loaded by another run.
Needs ``pip install cosmic-ray``.
"""

from __future__ import annotations

import argparse
import ast
import concurrent.futures as cf
import hashlib
import json
import os
import random
import shutil
import sqlite3
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..runio import atomic_write_bytes, atomic_write_text

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
VERDICTS = ROOT / "benchmarks" / "mutation" / "verdicts.toml"
PACKAGES = {"mjrescue": "mjrescue_pkg", "agents": "agents", "envs": "envs",
            "models": "models", "train": "train"}


@dataclass(frozen=True)
class Module:
    name: str
    path: str
    why: str
    tests: tuple[str, ...]
    sample: int | None = None
    functions: tuple[str | None, ...] | None = None
    """Score only the mutants inside these functions (by name, as cosmic-ray records
    them; ``None``: the module-level code: constants, tables, registrations)."""


#: The wiring test: every study preset built and read back.
WIRING = "tests/platform/test_preset_wiring.py"
#: The rescue rules' hand-built cases (scenarios and suites among them).
from .mutation_bugs import RESCUE_RULES  # noqa: E402  (the rescue rules' tests)

MODULES = (
    Module("config", "envs/config.py",
           "typed config parsing: every `--set`/`--hp` value and every env config passes "
           "through it; a wrong coercion trains on another setting without a word",
           ("tests/platform/test_config_parsing.py",), sample=40),
    Module("runio", "train/runio.py",
           "the run-folder trust boundary (paths from files, checksums, manifest, lock) "
           "and the strict/exact JSON every result and cache is written in",
           ("tests/platform/test_config_parsing.py", "tests/platform/test_runio.py"), sample=40,
           functions=("_jsonable", "_tag_nonfinite", "_untag_nonfinite", "to_exact_json",
                      "plain", "from_exact_json", "dumps_strict", "loads_strict",
                      "write_json", "read_json", "inside", "sha256_file",
                      "verify_checksums", "update_manifest", "read_manifest", "RunLock",
                      "__init__", "acquire", "release", "__enter__", "__exit__",
                      "writable_dir")),
    Module("behaviors", "envs/formation/behaviors.py",
           "the Balch & Arkin motor schemas and Algorithm 2: the force every formation "
           "robot, learned or scripted, is driven by",
           ("tests/formation/test_formation_behaviors.py",
            "tests/formation/test_formation.py::test_avoid_obstacle_zero_beyond_sphere_of_influence",
            "tests/formation/test_formation.py::test_avoid_obstacle_linear_inside_sphere_and_points_away",
            "tests/formation/test_formation.py::test_walls_repel_only_within_sphere",
            "tests/formation/test_formation.py::test_avoid_neighbor_symmetric_and_zero_far",
            "tests/formation/test_formation.py::test_move_to_goal_constant_magnitude",
            "tests/formation/test_formation.py::test_maintain_formation_zones",
            "tests/formation/test_formation.py::test_line_slots_orthogonal_to_goal_direction",
            "tests/formation/test_formation.py::test_formation_offsets_zero_mean_distinct",
            "tests/formation/test_formation.py::test_diamond_of_four_is_balch_arkin_diamond",
            "tests/formation/test_formation.py::test_leader_and_neighbor_references",
            "tests/formation/test_formation.py::test_hungarian_assignment_swaps_crossed_robots",
            "tests/formation/test_formation.py::test_algorithm2_clipping"), sample=40),
    Module("grid", "models/evacuation/grid.py",
           "the evacuation grid: rasterized masks, the move rule and the BFS distances "
           "the oracle, the env and the learners' kernels share",
           ("tests/evacuation/test_evacuation_grid_model.py",
            "tests/evacuation/test_evacuation_grid.py::test_rasterize_rules",
            "tests/evacuation/test_evacuation_grid.py::test_try_move_edges_and_corner_cutting",
            "tests/evacuation/test_evacuation_grid.py::test_bfs_on_an_empty_room_is_chebyshev",
            "tests/evacuation/test_evacuation_grid.py::test_bfs_avoids_danger_and_respects_walls",
            "tests/evacuation/test_evacuation_grid.py::test_study2_obstacle_path_is_a_closed_9x9_square",
            "tests/evacuation/test_evacuation_grid.py::test_study1_rooms_match_the_study"), sample=40),
    Module("fire", "envs/rescue/fire.py",
           "the ResQ fire model: heat, burning, water, air exchange and radiation of "
           "every rescue-city result",
           ("tests/rescue/test_rescue_fire.py",
            "tests/rescue/test_rescue.py::test_isolated_wooden_building_calibration",
            "tests/rescue/test_rescue.py::test_isolated_steel_and_concrete_go_out_by_themselves",
            "tests/rescue/test_rescue.py::test_wall_area_counts_three_walls_as_the_server",
            "tests/rescue/test_rescue.py::test_early_water_saves_the_fuel",
            "tests/rescue/test_rescue.py::test_fieryness_codes",
            "tests/rescue/test_rescue.py::test_compiled_fieryness_equals_the_reference",
            "tests/rescue/test_rescue.py::test_fire_params_reject_bad_values"), sample=40),
    Module("tabular", "agents/evacuation/tabular.py",
           "the compiled tabular Q-learning of the evacuation study (Table 2, study 2, "
           "airports)",
           ("tests/evacuation/test_tabular_learner.py", "tests/evacuation/test_tabular_kernels.py",
            "tests/evacuation/test_evacuation_grid.py::test_kernel_learns_bfs_optimal_path_in_simple_room",
            "tests/evacuation/test_evacuation_grid.py::test_kernel_and_env_agree_on_the_greedy_path"),
           sample=20),
    Module("stats", "train/reports/stats.py",
           "the statistics every report prints: Type III ANOVA, Levene, Wilcoxon, the paired "
           "bootstrap, Holm, the IQM and its bootstraps",
           ("tests/platform/test_report_statistics.py",), sample=60),
    Module("formation-study", "train/formation_study.py",
           "the formation study's tables 3.1/3.2 and its PPO and DQN-family settings, which "
           "the formation presets are made of (scored over the module-level tables and the "
           "settings' functions)",
           (WIRING,), sample=30,
           functions=(None, "ppo_kwargs", "dqn_kwargs", "experiment_env_kwargs",
                      "env_kwargs_for")),
    Module("ddqn-study", "agents/ddqn.py",
           "the study's DDQN settings (one hidden layer of 64 tanh, Baselines' deepq "
           "defaults; scored over the module-level settings)",
           (WIRING,), sample=20, functions=(None,)),
    Module("presets-formation", "train/presets/formation.py",
           "the formation presets: one per experiment of tables 3.1/3.2, with their learners "
           "and env settings", (WIRING,), sample=25),
    Module("presets-evacuation", "train/presets/evacuation.py",
           "the physical evacuation presets and their PPO settings (scored over the presets, "
           "not the evaluator)",
           (f"{WIRING}::test_every_study_preset_is_in_the_table",
            f"{WIRING}::test_the_built_learner_and_env_are_the_studys[evacuation-ppo]",
            f"{WIRING}::test_the_built_learner_and_env_are_the_studys[evacuation-ppo-unguided]"),
           sample=20, functions=(None, "_evac_ppo_kwargs")),
    Module("presets-rescue", "train/presets/rescue.py",
           "the rescue city's PPO and DQN presets",
           (f"{WIRING}::test_every_study_preset_is_in_the_table",
            f"{WIRING}::test_the_built_learner_and_env_are_the_studys[rescue-ppo]",
            f"{WIRING}::test_the_built_learner_and_env_are_the_studys[rescue-dqn]"),
           sample=20),
    Module("factory", "train/factory.py",
           "from a preset to the learner and its VecEnv, and a run folder back to a policy "
           "(the checksummed, unpickling-free load)",
           (WIRING, "tests/reliability/test_trust.py",
            "tests/reliability/test_checksum_coverage.py",
            "tests/reliability/test_cli_errors.py"), sample=30,
           functions=("algo_class", "task_name", "make_parallel", "make_train_vec",
                      "_pz_module", "_n_copies", "find_vecnormalize", "env_config_class",
                      "hp_types", "parse_hp", "new_model", "run_settings", "zip_pickled_keys",
                      "load_model", "reference_model", "load_policy", "save_vecnormalize",
                      "load_vecnormalize", "__init__", "__call__", "reset")),
    Module("physical", "envs/evacuation/physical.py",
           "the physical evacuation env: the scene, the danger rules, the reward terms and "
           "the episode metrics of the evacuation-physical report",
           ("tests/evacuation/test_evacuation_physical.py",
            "tests/evacuation/test_physical_rules.py",
            "tests/platform/test_reward_terms.py::test_physical_evacuation_terms",
            "tests/reliability/test_bounds.py", "tests/platform/test_dm_suite_mapping.py"),
           sample=40),
    Module("dm_suite", "envs/dm_suite.py",
           "the dm_control suite view: which robot each row of an action, observation and "
           "reward is", ("tests/platform/test_dm_suite.py",
                         "tests/platform/test_dm_suite_mapping.py"), sample=40),
    Module("trajectory", "envs/trajectory_io.py",
           "the JuPedSim SQLite trajectory export PedPy reads (positions, orientation, the "
           "walkable area)",
           ("tests/evacuation/test_trajectory_export.py",
            "tests/evacuation/test_evacuation_physical.py::"
            "test_jupedsim_sqlite_trajectories_read_by_pedpy"), sample=40),
    Module("scenarios", "envs/rescue/scenarios.py",
           "the rescue scenarios: their seeded draws, the episodes' common random numbers, "
           "the features the context selector reads", (RESCUE_RULES,), sample=40),
    Module("suites", "train/reports/rescue_trials.py",
           "the rescue reports' scenario suites: the screening rule (a quarter of the "
           "ordinary buildings fire-damaged) and the split into evaluation, validation and "
           "training suites (scored over those functions)",
           (RESCUE_RULES,), sample=30, functions=("build_suites", "suite_trials", "by_key")),
)
BY_NAME = {m.name: m for m in MODULES}


from .mutation_bugs import BUGS, Bug  # noqa: E402,F401  (the --bugs run's bugs)


# ------------------------------------------------------------------ statistics
def clopper_pearson(k: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """Exact binomial interval of k successes in n (statsmodels' ``beta`` method)."""
    from statsmodels.stats.proportion import proportion_confint

    if n == 0:
        return (0.0, 1.0)
    lo, hi = proportion_confint(k, n, alpha=alpha, method="beta")
    return (float(lo), float(hi))


# ------------------------------------------------------------ the module's copy
def _tree_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT,
                         check=True, capture_output=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


def make_copy(dest: Path, only: tuple[str, ...] | None = None) -> None:
    """Copy the working tree (or just the files under ``only``) to ``dest``; lay ``_site``."""
    for f in _tree_files():
        if only and not any(f == o or f.startswith(o.rstrip("/") + "/") for o in only):
            continue
        (dest / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dest / f)
    site = dest / "_site" / "mjrescue"
    if not site.exists():
        site.mkdir(parents=True)
        for f in (dest / "mjrescue_pkg").iterdir():
            if f.suffix == ".py":
                (site / f.name).symlink_to(f)
        for sub, src in PACKAGES.items():
            if sub != "mjrescue":
                (site / sub).symlink_to(dest / src, target_is_directory=True)


def test_command(m: Module, tree: Path) -> str:
    env = (f"env MUJOCO_GL=egl PYTHONPATH={tree / '_site'} "
           f"NUMBA_CACHE_DIR={tree / '.numba-cache'} PYTHONDONTWRITEBYTECODE=1")
    tests = " ".join(f"'{t}'" for t in m.tests)
    return (f"{env} {sys.executable} -m pytest -x -q -p no:cacheprovider -p no:xdist "
            f"-p no:timeout {tests}")


# ------------------------------------------------------------- mutant filters
def annotation_spans(source: str) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """(start, end) (line, col) of every function argument/return annotation and every
    annotation of a variable inside a function: never evaluated at run time."""
    spans = []

    def add(node):
        if node is not None:
            spans.append(((node.lineno, node.col_offset),
                          (node.end_lineno, node.end_col_offset)))

    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        a = fn.args
        for arg in a.posonlyargs + a.args + a.kwonlyargs + [a.vararg, a.kwarg]:
            if arg is not None:
                add(arg.annotation)
        add(fn.returns)
        for node in ast.walk(fn):
            if isinstance(node, ast.AnnAssign):
                add(node.annotation)
    return spans


def _within(pos, span) -> bool:
    return span[0] <= pos and pos <= span[1]


def filter_specs(con: sqlite3.Connection, m: Module, source: str) -> dict[str, int]:
    spans = annotation_spans(source)
    rows = con.execute("select job_id, start_pos_row, start_pos_col, end_pos_row, "
                       "end_pos_col, definition_name from mutation_specs").fetchall()
    drop_ann, drop_fn = [], []
    for job, r0, c0, r1, c1, name in rows:
        if any(_within((r0, c0), s) and _within((r1, c1), s) for s in spans):
            drop_ann.append(job)
        elif m.functions is not None and name not in m.functions:
            drop_fn.append(job)
    _drop(con, drop_ann + drop_fn)
    return {"all": len(rows), "annotations": len(drop_ann), "outside_functions": len(drop_fn)}


def _drop(con: sqlite3.Connection, jobs: list[str]) -> None:
    con.executemany("delete from work_items where job_id = ?", [(j,) for j in jobs])
    con.executemany("delete from mutation_specs where job_id = ?", [(j,) for j in jobs])
    con.commit()


# ----------------------------------------------------------------- one module
def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _cr(cmd: str, toml: Path, db: Path, cwd: Path, log: Path) -> None:
    """``cosmic-ray CMD``; its output appended to ``log`` (written whole, atomically)."""
    res = subprocess.run([str(BIN / "cosmic-ray"), cmd, str(toml), str(db)], cwd=cwd,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    before = log.read_text() if log.exists() else ""
    atomic_write_text(log, before + res.stdout)
    if res.returncode != 0:
        raise subprocess.CalledProcessError(res.returncode, res.args, res.stdout)


def run_module(m: Module, seed: int, sample: int | None, rerun: bool,
               extend: int = 0) -> dict:
    base = ROOT / "runs" / "mutation" / m.name
    tree, db, toml, log = base / "tree", base / "session.sqlite", base / "cr.toml", base / "log.txt"
    state_file = base / "state.json"
    t0 = time.time()
    load0 = os.getloadavg()[0]
    if rerun or extend:
        state = json.loads(state_file.read_text())
        if _sha(ROOT / m.path) != state["module_sha256"]:
            raise SystemExit(f"{m.path} changed since its session; run it anew")
        make_copy(tree, only=("tests",))  # the tests as they are now; the module unchanged
    else:
        shutil.rmtree(base, ignore_errors=True)
        base.mkdir(parents=True)
        make_copy(tree)
        state = {"module_sha256": _sha(ROOT / m.path), "passes": []}
    cmd = test_command(m, tree)
    where = subprocess.run(
        f"{cmd.split(' -m pytest')[0]} -c 'import mjrescue; print(mjrescue.__file__)'",
        shell=True, capture_output=True, text=True, cwd=tree)
    if not where.stdout.strip().startswith(str(tree)):
        raise SystemExit(f"{m.name}: the copy does not import from {tree}: {where.stdout}"
                         f"{where.stderr}")
    tb = time.time()
    base_run = subprocess.run(cmd, shell=True, cwd=tree, capture_output=True, text=True)
    baseline_s = time.time() - tb
    if base_run.returncode != 0:
        raise SystemExit(f"{m.name}: the unmutated tests fail:\n{base_run.stdout[-3000:]}")
    timeout = max(60.0, 5 * baseline_s)
    atomic_write_text(
        toml,
        "[cosmic-ray]\n"
        f'module-path = "{m.path}"\n'
        f"timeout = {timeout:.0f}.0\n"
        "excluded-modules = []\n"
        f"test-command = {json.dumps(cmd)}\n"
        "[cosmic-ray.distributor]\n"
        'name = "local"\n')
    if extend:
        _extend(m, base, state, toml, log, extend)
        con = sqlite3.connect(db)
    elif rerun:
        con = sqlite3.connect(db)
        con.execute("delete from work_results where test_outcome != 'KILLED' "
                    "and test_outcome != 'killed'")
        con.commit()
    else:
        _cr("init", toml, db, tree, log)
        con = sqlite3.connect(db)
        counts = filter_specs(con, m, (ROOT / m.path).read_text())
        ids = sorted(r[0] for r in con.execute("select job_id from mutation_specs"))
        counts["population"] = len(ids)
        if sample is not None and sample < len(ids):
            keep = set(random.Random(f"{seed}:{m.name}").sample(ids, sample))
            _drop(con, [i for i in ids if i not in keep])
        state.update(counts=counts, seed=seed, sample=sample)
    con.close()
    _cr("exec", toml, db, tree, log)
    if _sha(tree / m.path) != state["module_sha256"]:
        raise SystemExit(f"{m.name}: {tree / m.path} was not restored after the run")
    state["passes"].append({"kind": "extend" if extend else
                            ("survivors" if rerun else "sample"),
                            "command": "python benchmarks/mutation/run.py "
                                       + " ".join(sys.argv[1:]),
                            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                            "baseline_s": round(baseline_s, 1),
                            "load_average_1min": [round(load0, 1),
                                                  round(os.getloadavg()[0], 1)],
                            "wall_time_s": round(time.time() - t0, 1)})
    atomic_write_text(state_file, json.dumps(state, indent=1))
    return summarize(m, base)


def _extend(m: Module, base: Path, state: dict, toml: Path, log: Path, n: int) -> None:
    """Add ``n`` mutants of the population not yet in the session, drawn uniformly
    (a second seeded draw from what the first left: together one uniform sample)."""
    ext = base / "extend.sqlite"
    ext.unlink(missing_ok=True)
    _cr("init", toml, ext, base / "tree", log)
    econ = sqlite3.connect(ext)
    filter_specs(econ, m, (ROOT / m.path).read_text())
    rows = econ.execute("select job_id, operator_name, occurrence from mutation_specs")
    con = sqlite3.connect(base / "session.sqlite")
    have = set(con.execute("select operator_name, occurrence from mutation_specs"))
    cand = sorted(j for j, op, occ in rows if (op, occ) not in have)
    econ.close()
    k = 1 + sum(1 for p in state["passes"] if p["kind"] == "extend")
    pick = random.Random(f"{state['seed']}:{m.name}:extend{k}").sample(cand, min(n, len(cand)))
    con.execute("attach database ? as ext", (str(ext),))
    marks = ",".join("?" * len(pick))
    for table in ("work_items", "mutation_specs"):
        con.execute(f"insert into main.{table} select * from ext.{table} "
                    f"where job_id in ({marks})", pick)
    con.commit()
    con.execute("detach database ext")
    con.close()
    state["sample"] = (state["sample"] or 0) + len(pick)


def compiles(source: str, operator: str, args: str | None, occurrence: int) -> bool:
    """Whether a mutant is Python at all: cosmic-ray (8.9) also "mutates" the ``/`` and
    ``*`` markers of a parameter list, which gives a syntax error, not a mutant."""
    import cosmic_ray.plugins
    from cosmic_ray.mutating import mutate_code

    kw = args or {}
    while isinstance(kw, str):  # stored as JSON text, sometimes twice over
        kw = json.loads(kw) if kw else {}
    op = cosmic_ray.plugins.get_operator(operator)(**kw)
    code = mutate_code(source, op, occurrence)
    if code is None:
        return False
    try:
        compile(code, "<mutant>", "exec")
    except SyntaxError:
        return False
    return True


def summarize(m: Module, base: Path) -> dict:
    state = json.loads((base / "state.json").read_text())
    con = sqlite3.connect(base / "session.sqlite")
    rows = con.execute(
        "select s.operator_name, s.start_pos_row, s.definition_name, r.test_outcome, "
        "r.output, r.diff, s.operator_args, s.occurrence from mutation_specs s "
        "join work_results r on r.job_id = s.job_id "
        "order by s.start_pos_row, s.operator_name").fetchall()
    source = (ROOT / m.path).read_text()
    drawn = len(rows)
    rows = [r for r in rows if compiles(source, r[0], r[6], r[7])]
    killed = [r for r in rows if str(r[3]).lower() == "killed"]
    timeouts = sum(1 for r in killed if str(r[4]).strip() == "timeout")
    survived = []
    for op, line, fn, outcome, _out, diff, *_ in rows:
        if str(outcome).lower() == "killed":
            continue
        minus = [x[1:].strip() for x in diff.splitlines()
                 if x.startswith("-") and not x.startswith("---")]
        plus = [x[1:].strip() for x in diff.splitlines()
                if x.startswith("+") and not x.startswith("+++")]
        survived.append({"line": line, "function": fn, "operator": op,
                         "outcome": str(outcome).lower(),
                         "before": " / ".join(minus), "after": " / ".join(plus)})
    lo, hi = clopper_pearson(len(killed), len(rows))
    return {"module": m.name, "path": m.path, "why": m.why, "tests": list(m.tests),
            "functions": list(m.functions) if m.functions is not None else None,
            "counts": state["counts"], "sample_seed": state["seed"],
            "sample_size": state["sample"], "drawn": drawn,
            "not_compiling": drawn - len(rows), "tested": len(rows), "killed": len(killed),
            "killed_by_timeout": timeouts,
            "score": len(killed) / len(rows) if rows else None,
            "clopper_pearson95": [lo, hi], "passes": state["passes"],
            "wall_time_s": round(sum(p["wall_time_s"] for p in state["passes"]), 1),
            "survived": survived}


# ----------------------------------------------------------------- one-line bugs
def _pytest(tests: tuple[str, ...], tree: Path) -> tuple[int, float, str]:
    """One run of ``tests`` in ``tree`` as the mutants' judge runs them: (rc, s, tail)."""
    m = Module("bugs", "", "", tests)
    t0 = time.time()
    res = subprocess.run(test_command(m, tree), shell=True, cwd=tree, capture_output=True,
                         text=True)
    return res.returncode, time.time() - t0, res.stdout[-1500:]


def run_bugs() -> dict:
    """Each bug of :data:`BUGS` in a copy of the tree: its tests once clean (they must
    pass), then with the one-line change (pytest's exit status 1, failing tests, counts
    as caught), then the file restored byte for byte."""
    base = ROOT / "runs" / "mutation" / "_bugs"
    shutil.rmtree(base, ignore_errors=True)
    tree = base / "tree"
    make_copy(tree)
    t_all = time.time()
    load0 = os.getloadavg()[0]
    clean: dict[tuple[str, ...], tuple[int, float]] = {}
    rows = []
    for bug in BUGS:
        f = tree / bug.path
        text = f.read_text()
        if text.count(bug.before) != 1:
            raise SystemExit(f"bug {bug.what!r}: {bug.path} holds {text.count(bug.before)} "
                             f"copies of {bug.before!r}, not one; update BUGS")
        if bug.tests not in clean:
            rc, secs, tail = _pytest(bug.tests, tree)
            if rc != 0:
                raise SystemExit(f"bug {bug.what!r}: its tests fail without it:\n{tail}")
            clean[bug.tests] = (rc, secs)
        original = f.read_bytes()
        line = text[:text.index(bug.before)].count("\n") + 1
        try:
            atomic_write_text(f, text.replace(bug.before, bug.after))
            rc, secs, tail = _pytest(bug.tests, tree)
        finally:
            atomic_write_bytes(f, original)
        if f.read_bytes() != (ROOT / bug.path).read_bytes():
            raise SystemExit(f"{f} was not restored")
        rows.append({"what": bug.what, "path": bug.path, "line": line,
                     "before": bug.before.strip(), "after": bug.after.strip(),
                     "tests": list(bug.tests), "clean_s": round(clean[bug.tests][1], 1),
                     "rc": rc, "caught": rc == 1, "wall_time_s": round(secs, 1),
                     "output_tail": tail[-400:]})
        print(f"bug {bug.what}: {'caught' if rc == 1 else f'NOT caught (rc {rc})'}",
              flush=True)
    return {"rows": rows, "command": "python benchmarks/mutation/run.py "
            + " ".join(sys.argv[1:]), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": machine(), "wall_time_s": round(time.time() - t_all, 1),
            "load_average_1min": [round(load0, 1), round(os.getloadavg()[0], 1)]}


def _bugs_section(bugs: dict | None) -> list[str]:
    if not bugs:
        return []
    rows = bugs["rows"]
    caught = sum(r["caught"] for r in rows)
    L = ["## One-line bugs of the classes that matter", "",
         "Each class of bug a reviewer of a study looks for, introduced as a one-line change "
         "(`BUGS` in `mjrescue.train.bench.mutation`) in a copy of the tree, its tests run "
         "there once clean (they pass) and once with the bug, the file then restored: "
         f"`{bugs['command']}`, {bugs['date']}, {bugs['machine']}, shared with other work "
         + (f"(load average {bugs['load_average_1min'][0]}-{bugs['load_average_1min'][1]}), "
            if bugs.get("load_average_1min") else "")
         + f"{bugs['wall_time_s']:.0f} s in all. {caught} of {len(rows)} are caught "
         "(pytest fails).", "",
         "| class of bug | where | the change | caught by | with the bug |", "|---|---|---|---|---|"]
    for r in rows:
        change = f"`{r['before']}` -> `{r['after']}`".replace("|", "\\|").replace("\n", " ")
        tests = "<br>".join(f"`{t}`" for t in r["tests"])
        out = "fails (caught)" if r["caught"] else f"NOT caught (exit status {r['rc']})"
        L.append(f"| {r['what']} | `{r['path']}:{r['line']}` | {change} | {tests} | {out} |")
    return L + [""]


# --------------------------------------------------------------------- report
def _verdict(v: list[dict], mod: str, s: dict) -> dict | None:
    for e in v:
        if (e["module"] == mod and e["before"] == s["before"] and e["after"] == s["after"]
                and e.get("function", s["function"]) == s["function"]):
            return e
    return None


def _verdict_line(mods: list[dict]) -> str:
    low = min(mods, key=lambda r: r["score"])
    below = [f"`{r['path']}`" for r in mods if r["score"] < 0.9]
    return (f"Every module's score is at least {_pct(low['score'])} (`{low['path']}`)"
            + (f"; below 90 %: {', '.join(below)}." if below else
               ", so each core module, and all of them together, reach 90 % killed."))


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def write_doc(res: dict, path: Path) -> None:
    verdicts = tomllib.loads(VERDICTS.read_text()).get("verdict", []) if VERDICTS.exists() \
        else []
    mods = [r for r in res["modules"] if r is not None]
    k = sum(r["killed"] for r in mods)
    n = sum(r["tested"] for r in mods)
    lo, hi = clopper_pearson(k, n)
    L = ["# Mutation testing", "",
         "<!-- written by benchmarks/mutation/run.py from docs/mutation-results.json and "
         "benchmarks/mutation/verdicts.toml; do not edit by hand -->", "",
         f"`make mutation` runs [cosmic-ray](https://cosmic-ray.readthedocs.io) "
         f"{res['cosmic_ray']} over the core modules, each against the tests that specify "
         "it (`benchmarks/mutation/run.py`, whose docstring says how). It is not part of "
         "`make test`. Each mutant is one pytest run of the module's test subset in a copy "
         "of the tree; the modules' populations are thousands of mutants, so each module "
         "is scored on a seeded uniform random sample, with its 95 % Clopper-Pearson "
         "interval.", "",
         "## Which modules are core", "",
         "The code whose wrong behaviour silently corrupts results (a wrong number, not a "
         "crash):", "",
         "| module | why | tests (the mutants' judge) |", "|---|---|---|"]
    for r in mods:
        L.append(f"| `{r['path']}` | {r['why']} | "
                 + "<br>".join(f"`{t}`" for t in r["tests"]) + " |")
    L += ["", "Each mutant is judged by one run, in the module's copy of the tree, of "
          "`env MUJOCO_GL=egl PYTHONPATH=<copy>/_site NUMBA_CACHE_DIR=<copy>/.numba-cache "
          "python -m pytest -x -q -p no:cacheprovider -p no:xdist -p no:timeout <tests>`: "
          "a failing test kills it. The numba kernels of the grid, the fire model and the "
          "tabular learner recompile for every mutant of their file (numba's cache is keyed "
          "by the file's time stamp), which adds the compile to each of their mutants; the "
          "tabular learner's kernels compile longest, hence its smaller sample.", "",
          "Left out: the formation and rescue envs and the MuJoCo kernels (their tests "
          "step long episodes or compile, seconds to minutes per run), the reports' "
          "plumbing and the trainers (their tests train). Scored over named functions "
          "only: " + "; ".join(
              f"`{r['path']}` over " + ", ".join(
                  "its module-level code" if f is None else f"`{f}`"
                  for f in BY_NAME[r["module"]].functions)
              for r in mods if r["module"] in BY_NAME
              and BY_NAME[r["module"]].functions is not None)
          + " (of `train/runio.py`, `provenance`, `git_commit` and `machine_description` "
          "are left out: they only describe the machine).", "",
          "## Score", "",
          f"`docs/mutation-results.json`, written by `benchmarks/mutation/run.py` on "
          f"{res['machine']}, shared with other work (the load averages below), in these "
          "passes:", "",
          "| module | pass | command | date | baseline test run | wall time | "
          "load average (1 min, start-end) |", "|---|---|---|---|---|---|---|"]
    for r in mods:
        for p in r["passes"]:
            la = p.get("load_average_1min")
            L.append(f"| `{r['path']}` | {p['kind']} | `{p.get('command', res['command'])}` | "
                     f"{p.get('date', res['date'])} | {p['baseline_s']} s | "
                     f"{p['wall_time_s']:.0f} s | "
                     + (f"{la[0]}-{la[1]}" if la else "not recorded") + " |")
    L += ["",
          "| module | mutants (population) | drawn (seed) | not Python | tested | killed | "
          "of them by timeout | score | 95 % Clopper-Pearson | wall time |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in mods:
        c = r["counts"]
        lo_m, hi_m = r["clopper_pearson95"]
        L.append(f"| `{r['path']}` | {c['population']} | {r.get('drawn', r['tested'])} "
                 f"({r['sample_seed']}) | {r.get('not_compiling', 0)} | {r['tested']} | "
                 f"{r['killed']} | "
                 f"{r['killed_by_timeout']} | {_pct(r['score'])} | "
                 f"{_pct(lo_m)}-{_pct(hi_m)} | {r['wall_time_s']:.0f} s |")
    L += [f"| all (pooled sample) | {sum(r['counts']['population'] for r in mods)} | "
          f"{sum(r.get('drawn', r['tested']) for r in mods)} | "
          f"{sum(r.get('not_compiling', 0) for r in mods)} | {n} | {k} | {sum(r['killed_by_timeout'] for r in mods)} | {_pct(k / n)} | "
          f"{_pct(lo)}-{_pct(hi)} | {sum(r['wall_time_s'] for r in mods):.0f} s |", "",
          _verdict_line(mods), "",
          "Population: cosmic-ray's mutants of the module less those inside function "
          "annotations (never evaluated: `from __future__ import annotations`) and, for "
          "the modules scored over named functions, those outside them. \"Not Python\": drawn "
          "mutants whose code does not compile (cosmic-ray 8.9 also replaces the `/` and `*` "
          "markers of parameter lists), left out of the score.", "",
          "| module | cosmic-ray mutants | in annotations | outside the scored functions | "
          "population |", "|---|---|---|---|---|"]
    for r in mods:
        c = r["counts"]
        L.append(f"| `{r['path']}` | {c['all']} | {c['annotations']} | "
                 f"{c['outside_functions']} | {c['population']} |")
    L += ["", "The sample of each module is drawn with `random.Random(\"<seed>:<module>\")`; "
          "a pass with `--extend N` draws N more with `random.Random(\"<seed>:<module>:"
          "extend<k>\")` from the mutants not drawn yet, so that the union is one uniform "
          "sample. "
          "A run with `--rerun-survivors` runs the survivors again after tests were added "
          "(a killed mutant stays killed: tests are only added); the passes and their "
          "wall times are in the JSON. A timeout (five times the unmutated run, at least "
          "60 s) counts as killed: the mutant made the tests hang.", "",
          *_bugs_section(res.get("bugs")),
          "## Survivors, and why they are equivalent or harmless", ""]
    open_ = 0
    for r in mods:
        if not r["survived"]:
            continue
        L += [f"### `{r['path']}`", "", "| line | function | mutation | verdict | why |",
              "|---|---|---|---|---|"]
        for s in r["survived"]:
            v = _verdict(verdicts, r["module"], s)
            if v is None:
                open_ += 1
            op = s["operator"].split("/")[-1]
            mut = f"`{s['before']}` -> `{s['after']}` ({op})".replace("|", "\\|")
            L.append(f"| {s['line']} | `{s['function']}` | {mut} | "
                     f"{v['kind'] if v else 'not judged'} | "
                     f"{v['why'] if v else 'not yet judged'} |")
        L.append("")
    eq = sum(1 for r in mods for s in r["survived"]
             if (v := _verdict(verdicts, r["module"], s)) and v["kind"] == "equivalent")
    L += [f"Of the {n - k} survivors, {eq} are equivalent mutants (no test can tell them "
          f"apart from the original); {n - k - eq - open_} are harmless as the table says"
          + (f"; {open_} are not judged yet." if open_ else "."), ""]
    atomic_write_text(path, "\n".join(L))


def machine() -> str:
    from ..runio import machine_description

    return machine_description()


def cosmic_ray_version() -> str:
    from importlib import metadata

    return metadata.version("cosmic-ray")


def _save(out: Path, done: list[dict]) -> dict:
    res = json.loads(out.read_text()) if out.exists() else {}
    old = {r["module"]: r for r in res.get("modules", []) if isinstance(r, dict)}
    old.update({r["module"]: r for r in done})
    res = {"modules": [old[m.name] for m in MODULES if m.name in old],
           **({"bugs": bugs} if (bugs := res.get("bugs")) else {}),
           "cosmic_ray": cosmic_ray_version(), "machine": machine(),
           "command": "python benchmarks/mutation/run.py " + " ".join(sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    atomic_write_text(out, json.dumps(res, indent=1) + "\n")
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--modules", default=",".join(m.name for m in MODULES),
                    help="comma-separated: " + ", ".join(m.name for m in MODULES))
    ap.add_argument("--jobs", type=int, default=1, help="modules run side by side")
    ap.add_argument("--sample", type=int, default=None,
                    help="mutants per module (default: each module's own)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rerun-survivors", action="store_true")
    ap.add_argument("--extend", type=int, default=0,
                    help="add N more mutants of each module's population to its session")
    ap.add_argument("--bugs", action="store_true",
                    help="run the one-line bugs of BUGS (each against its tests) instead of "
                         "mutants")
    ap.add_argument("--out", default=str(ROOT / "docs" / "mutation-results.json"))
    ap.add_argument("--doc", default=str(ROOT / "docs" / "mutation.md"))
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite --out from the sessions in runs/mutation/ (where they are) "
                         "and the doc from --out, running nothing")
    args = ap.parse_args(argv)
    out = Path(args.out)
    names = [s for s in args.modules.split(",") if s]
    for s in names:
        if s not in BY_NAME:
            raise SystemExit(f"unknown module {s!r}; valid: {', '.join(BY_NAME)}")
    failed = []
    if args.bugs:
        bugs = run_bugs()
        res = json.loads(out.read_text()) if out.exists() else {"modules": []}
        res["bugs"] = bugs
        atomic_write_text(out, json.dumps(res, indent=1) + "\n")
        failed = [r["what"] for r in bugs["rows"] if not r["caught"]]
    elif args.report_only:
        base = ROOT / "runs" / "mutation"
        done = [summarize(BY_NAME[n], base / n) for n in names
                if (base / n / "state.json").exists()]
        if done:
            _save(out, done)
    else:
        import threading

        lock = threading.Lock()

        def one(name):
            m = BY_NAME[name]
            try:
                r = run_module(m, args.seed,
                               args.sample if args.sample is not None else m.sample,
                               args.rerun_survivors, args.extend)
            except (Exception, SystemExit) as err:  # the other modules go on
                print(f"mutation {name}: FAILED: {err}", flush=True)
                failed.append(name)
                return
            with lock:
                _save(out, [r])
            print(f"mutation {name}: {r['killed']}/{r['tested']} killed "
                  f"({_pct(r['score'])}), {len(r['survived'])} survived", flush=True)

        with cf.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            list(pool.map(one, names))
    res = json.loads(out.read_text())
    write_doc(res, Path(args.doc))
    print(f"wrote {args.doc}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
