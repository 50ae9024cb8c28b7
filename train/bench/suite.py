"""``mjrescue bench [--quick] --out DIR``: speed of mjrescue against its neighbours.

One run on one machine. Each *section* runs in its own fresh Python process (so
its peak memory is its own and imports do not leak between sections) and
returns flat numbers; the parent writes them all to ``DIR/metrics.json``, a
Markdown table with the goals to ``DIR/bench.md``, profiles to
``DIR/profile_*.txt`` and the machine to ``DIR/config.json``. Nothing here is
ever asserted in a test (``tests/platform/test_bench.py`` only checks that a tiny run
produces the keys).

Sections and their keys (times are medians of repeated blocks):

``formation``  (mpe2 runs in the same process)
    ``raw_physics_step_us``: one env step of raw MuJoCo for the formation scene:
    the motor commands written into ``data.ctrl``, ``mj_step`` x ``frame_skip``,
    ``mj_kinematics`` where the env senses the new state
    (``raw_physics_includes_kinematics`` = 1; ``raw_mj_kinematics_us`` alone), and
    the range sensing of all robots (``ray_sensing_us``; ``ray_sensing_mj_multiray_us``
    the same with two ``mj_multiRay`` calls per robot). The sensing is the env's
    sensor's :meth:`~mjrescue.envs.sensing.RaySensor.sense`: one call of the
    compiled entry of ``sense_kernel`` on arrays bound once (an address table), which
    runs the same compiled ray kernel (``cast_rays``, the same argument types) as
    the env's fused step and returns a fresh copy of the powers: the fastest
    sensing the library has, so that the ratio below measures only the task code
    and the API on top. It replays the motor
    commands of the Gymnasium env's own steps (recorded first on a twin env with
    the same seed and actions, restarting where its episodes restart), so that it
    senses the same states: sensing costs with the obstacles in range;
    ``formation_gym_step_us``: ``gym.make("mjrescue/Formation-v0").step``;
    ``env_overhead_ratio`` = the two divided (a figure kept, no longer a goal: 0.2 us
    on one CPU is nothing a user feels);
    ``formation_gym_reset_us``: the median ``reset()`` of that env after an episode's
    last step (what the step's timing pays once an episode), and
    ``formation_gym_episode_length``, the mean episode length of those episodes;
    ``formation_parallel_step_us``: ``formation_v0.parallel_env().step`` with all
    three robots acting; ``mpe2_step_us``: mpe2's ``simple_spread`` (v4, or v3 before
    mpe2 1.2; N = 3,
    continuous) parallel step; ``ratio_vs_mpe2`` = mpe2 / ours (goal >= 5);
    ``ratio_vs_mpe2_floor`` = mpe2 / raw physics and sensing, the most any task code
    could reach. These four are timed in interleaved blocks (``timing.interleaved_us``:
    each round times a block of each in turn; medians over
    ``formation_interleaved_rounds`` rounds) so that their ratios see the same
    machine load; ``..._cpu_us`` and the ratios ``..._cpu`` are the same from the
    process's CPU time; ``ratio_vs_mpe2_batched64``: the same against one env step
    amortized over 64 copies of the batched VecEnv (an extra, not the goal's
    measure).
``batched`` and ``vmas`` (separate processes: torch's and MuJoCo's threads never share one)
    env-steps/s of our :class:`~mjrescue.envs.batched.BatchedVecEnv` (Formation,
    vectorized step; ``..._physics_only_...``: the ``mujoco.rollout`` call alone) and of
    VMAS ``navigation`` (3 agents, CPU; torch with 1 thread
    and with one per core, the faster counts) at 1, 64 and 1024 copies;
    ``ratio_vs_vmas_1024`` = ours / VMAS at 1024 (goal >= 1.5; ours as the trainer
    steps it, ``step_infos=False``; ``ours_batched_<n>_infos_env_steps_per_s`` and
    ``ratio_vs_vmas_<n>_infos`` with every robot's per-step info). Also the physical
    evacuation scene at 64 copies through ``ParallelVecEnv`` and ``BatchedVecEnv``
    (``evacuation_<vecenv>_64_env_steps_per_s``; per-copy task hooks).
``ppo``
    SB3 PPO training throughput on Formation (agent-steps/s, rollouts and updates
    included) with ``ppo_n_copies`` copies through ``ParallelVecEnv`` and through
    ``BatchedVecEnv``.
``train``  (:mod:`.peers`)
    end-to-end ``mjrescue train`` throughput (agent-steps/s over the whole run: env
    steps, updates, a checkpoint and two greedy evaluations; the task kernels compiled
    before) of the formation presets as registered (``BatchedVecEnv``, their
    ``n_copies``): PPO on ``formation-exp2`` (``train_ppo_agent_steps_per_s``, 4
    updates of 2048 env steps per ``--quick`` run, 20 full) and DDQN on
    ``formation-exp7`` (``train_ddqn_agent_steps_per_s``), each against the usual chain
    with the same settings, SB3 on SuperSuit's vectorized MPE2 ``simple_spread`` (SB3
    PPO, SB3 DQN), in interleaved rounds: ``train_<algo>_chain_agent_steps_per_s``,
    ``train_<algo>_vs_chain_ratio`` (median over rounds of ours / the chain's; goals
    PPO >= 3, DDQN >= 2), ``..._learning_...`` the same over the learning alone.
    ``train_readme_...``: the README's line (``mjrescue train formation-exp2 --algo
    ppo --timesteps 30000``) in a fresh process, its wall time and the share of it
    outside learning (``train_readme_outside_learning_share``, goal <= 0.25).
``tabular``
    compiled Q-learning episodes/s per Table 2 cell (multi-agent evacuation, study 1), with the
    lookup-table kernel (the default for rooms without moving threats), the moving-threat
    kernel (``..._reference_...``) and the ``step_world`` one (``..._world_...``), the
    moving-threat and ``step_world`` kernels on study 2's room (``tabular_study2_...``),
    and ``table2_full_s``: the wall time of
    Table 2's 4 cells x 50 trials x 5000 episodes on all cores, one thread per core in
    one process, timed from building the tasks to the last trial (goal <= 10 s;
    ``table2_kernel_s``: the kernels' own seconds summed over threads). ``--quick``
    runs 2 trials per cell and scales to 50 (``table2_full_estimated`` = 1).
``city``
    ``city_300_cycles_s``: 300 cycles of the rescue simulation (fire model,
    brigades on their default behaviour, civilians) on the default 740-building
    city (goal <= 0.3 s); the same for 185 and 2960 buildings
    (``city_<n>_300_cycles_s``, the median of 3 episodes, sizes interleaved), the fire
    model alone (``city_<n>_fire_300_s``), the one-off map build with its radiation
    weights (``city_<n>_build_s``, after a 20-building map has paid the process's
    one-off imports) and both (``city_<n>_total_s``). ``city_scaling_<what><4n>_over_<n>``
    divides a size's figure by that of a map a quarter its size: 300 cycles (no
    ``<what>``), ``build_`` and ``total_`` (goal <= 5 from 740 to 2960 buildings: about
    linear).
``render``
    ``render_fps_640x480``: ``render_frame()`` of the formation scene with EGL
    (the env's default overlays: rays, sensor rings, formation links), and
    ``render_fps_640x480_no_overlays``; ``render_cpu_ms_640x480`` and
    ``render_cpu_ms_640x480_no_overlays``: the process's CPU time per frame (all
    threads, Mesa's rasterizer included), steadier than frames/s on a loaded machine.

Every section adds ``peak_rss_mb_<section>`` (``ru_maxrss`` of its process: the
interpreter and its imports included) and ``wall_s_<section>``. A comparison
package that is not installed (``pip install mjrescue[bench]``) leaves its keys
out, sets ``<package>_installed`` = 0 (``train_chain_installed`` for SuperSuit and
mpe2) and says so in ``bench.md``.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from ..runio import atomic_write_text, cpu_model, machine_description, provenance, write_json
from .formation import bench_formation
from .tasks import bench_city, bench_render, bench_tabular
from .peers import bench_train
from .vecenv import VEC_COUNTS, bench_batched, bench_ppo, bench_vmas

GOALS = {  # key: (comparison, bound)
    "ratio_vs_mpe2": (">=", 10.0),
    "ratio_vs_vmas_1024": (">=", 1.5),
    "train_ppo_vs_chain_ratio": (">=", 3.0),
    "train_ddqn_vs_chain_ratio": (">=", 2.0),
    "train_readme_outside_learning_share": ("<=", 0.25),
    "table2_full_s": ("<=", 10.0),
    "city_300_cycles_s": ("<=", 0.3),
    "city_scaling_2960_over_740": ("<=", 5.0),
    "city_scaling_build_2960_over_740": ("<=", 5.0),
    "city_scaling_total_2960_over_740": ("<=", 5.0),
}
QUICK_GOAL_S = 600.0


#: name -> function(quick) -> {"metrics": flat dict, "profiles": name -> text}
SUITE: dict[str, Callable[..., dict]] = {
    "formation": bench_formation,
    "batched": bench_batched,
    "vmas": bench_vmas,
    "ppo": bench_ppo,
    "train": bench_train,
    "tabular": bench_tabular,
    "city": bench_city,
    "render": bench_render,
}


# ------------------------------------------------------------- GPU figures
#: the JSON ``benchmarks/gpu_check.sh`` writes on a GPU machine (from the project root)
GPU_CHECK_JSON = Path("docs/results/gpu_check.json")


def gpu_check_figures(path: str | Path | None = None) -> tuple[dict, str]:
    """The GPU check's figures for ``metrics.json`` and a paragraph for ``bench.md``.

    Reads ``path`` (default :data:`GPU_CHECK_JSON` under the working directory, else
    under the project root) as ``benchmarks/gpu_check.sh`` writes it. A run on a CUDA
    device gives ``gpu_check_found`` = 1, ``ratio_vs_vmas_gpu_<n>`` (Warp backend
    env-steps/s over VMAS's on the same GPU, ``n`` copies), ``warp_gpu_<n>_...`` /
    ``vmas_gpu_<n>_env_steps_per_s`` and ``ppo_warp_gpu_agent_steps_per_s``; no file,
    or a ``--dry`` / CPU run, gives ``gpu_check_found`` = 0 and says that no GPU
    figures exist. The figures are the GPU machine's, not this run's.
    """
    if path is None:
        root = Path(__file__).resolve().parents[2]
        path = next((p for p in (GPU_CHECK_JSON, root / GPU_CHECK_JSON) if p.exists()),
                    GPU_CHECK_JSON)
    path = Path(path)
    none = ({"gpu_check_found": 0},
            f"\n**No GPU figures exist**: `{path}` is missing (or not a run on a CUDA "
            "device); `ratio_vs_vmas_gpu_<n>` needs `benchmarks/gpu_check.sh` on a GPU "
            "machine (DEVELOPERS.md).\n")
    if not path.exists():
        return none
    try:
        res = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        return none[0], f"\n**No GPU figures**: `{path}` is unreadable ({err}).\n"
    if res.get("dry_run") or not str(res.get("device", "")).startswith("cuda"):
        return none
    out: dict = {"gpu_check_found": 1}
    for n in res.get("sizes", []):
        for key, new in ((f"ratio_vs_vmas_gpu_{n}", f"ratio_vs_vmas_gpu_{n}"),
                         (f"warp_{n}_env_steps_per_s", f"warp_gpu_{n}_env_steps_per_s"),
                         (f"vmas_{n}_env_steps_per_s", f"vmas_gpu_{n}_env_steps_per_s")):
            if isinstance(res.get(key), (int, float)):
                out[new] = float(res[key])
    if isinstance(res.get("ppo_warp_agent_steps_per_s"), (int, float)):
        out["ppo_warp_gpu_agent_steps_per_s"] = float(res["ppo_warp_agent_steps_per_s"])
    ratios = ", ".join(f"{n}: {_fmt(out[f'ratio_vs_vmas_gpu_{n}'])}" for n in res["sizes"]
                       if f"ratio_vs_vmas_gpu_{n}" in out)
    text = (f"\nGPU figures (`{path}`, {res.get('device_name', '?')}, "
            f"{res.get('started_utc', '?')} UTC, `{res.get('command', '?')}`): Warp backend "
            f"/ VMAS env-steps/s by copies: {ratios}.\n")
    return out, text


# ------------------------------------------------------------------ driver
def _child(name: str, quick: bool, seed: int, out_file: str) -> None:
    t0 = time.perf_counter()
    res = SUITE[name](quick, seed)
    res["metrics"][f"wall_s_{name}"] = time.perf_counter() - t0
    res["metrics"][f"peak_rss_mb_{name}"] = \
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    atomic_write_text(out_file, json.dumps(res))


def run_section(name: str, quick: bool, seed: int = 0, timeout: float | None = None) -> dict:
    """Run one section in a fresh interpreter; returns its metrics and profiles."""
    if name not in SUITE:
        raise ValueError(f"unknown bench section {name!r}; valid: {', '.join(SUITE)}")
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    with tempfile.TemporaryDirectory() as tmp:
        out_file = os.path.join(tmp, "res.json")
        code = ("import sys; from mjrescue.train.bench.suite import _child; "
                f"_child({name!r}, {bool(quick)!r}, {int(seed)}, {out_file!r})")
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, timeout=timeout)
        if proc.returncode != 0 or not os.path.exists(out_file):
            tail = (proc.stderr or proc.stdout)[-2000:]
            raise RuntimeError(f"bench section {name!r} failed (exit {proc.returncode}):\n{tail}")
        return json.loads(Path(out_file).read_text())


def _load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:  # pragma: no cover
        return "n/a"


def _mem_gb() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2**20, 1)
    except OSError:  # pragma: no cover
        pass
    return None


def _fmt(v: float) -> str:
    if isinstance(v, int) or float(v).is_integer() and abs(v) < 1e6:
        return str(int(v))
    return f"{v:.4g}"


def markdown(metrics: dict, quick: bool, sections: list[str], loads: dict[str, str],
             missing: list[str], cpu: str | None = None) -> str:
    lines = ([f"CPU: {cpu}", ""] if cpu else []) + ["| goal | value | target | met |",
                                                    "|---|---|---|---|"]
    for key, (op, bound) in GOALS.items():
        if key in metrics:
            v = metrics[key]
            ok = v >= bound if op == ">=" else v <= bound
            lines.append(f"| `{key}` | {_fmt(v)} | {op} {bound:g} | {'yes' if ok else 'NO'} |")
        else:
            lines.append(f"| `{key}` | not measured | {op} {bound:g} | - |")
    if quick:
        ok = metrics["wall_time_s"] <= QUICK_GOAL_S
        lines.append(f"| `wall_time_s` (--quick) | {_fmt(metrics['wall_time_s'])} | <= 600 "
                     f"| {'yes' if ok else 'NO'} |")
    lines += ["", "| metric | value |", "|---|---|"]
    lines += [f"| `{k}` | {_fmt(v)} |" for k, v in sorted(metrics.items())]
    lines += ["", "Load average (1, 5, 15 min) before each section: "
              + "; ".join(f"{s}: {loads[s]}" for s in sections if s in loads)]
    for pkg in missing:
        lines.append(f"\n**{pkg}: not installed** (`pip install mjrescue[bench]`); "
                     "its comparison was skipped.")
    return "\n".join(lines) + "\n"


def derived(metrics: dict) -> dict:
    """The ratios made from two sections' figures (``batched`` and ``vmas``)."""
    out = {}
    for n in VEC_COUNTS:
        theirs = metrics.get(f"vmas_{n}_env_steps_per_s")
        for tail in ("", "_infos"):
            ours = metrics.get(f"ours_batched_{n}{tail}_env_steps_per_s")
            if ours and theirs:
                out[f"ratio_vs_vmas_{n}{tail}"] = ours / theirs
    return out


def run(out: str | Path, quick: bool = False, sections: list[str] | None = None,
        seed: int = 0) -> dict:
    """Run the suite (or ``sections`` of it); write metrics.json, bench.md, profiles."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(sections or SUITE)
    for n in names:
        if n not in SUITE:
            raise ValueError(f"unknown bench section {n!r}; valid: {', '.join(SUITE)}")
    t0 = time.time()
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(t0))
    metrics: dict = {}
    loads: dict[str, str] = {}
    failed: dict[str, str] = {}
    for name in names:
        loads[name] = _load()
        print(f"bench: {name} ...", flush=True)
        try:
            res = run_section(name, quick, seed)
        except (RuntimeError, subprocess.TimeoutExpired) as err:  # keep the other sections
            print(f"bench: section {name} failed: {err}", file=sys.stderr, flush=True)
            failed[name] = str(err).strip().splitlines()[-1][:300]
            metrics[f"{name}_failed"] = 1
            continue
        metrics.update(res["metrics"])
        for pname, text in res["profiles"].items():
            atomic_write_text(out / f"profile_{pname}.txt", text)
    metrics.update(derived(metrics))
    gpu, gpu_text = gpu_check_figures()
    metrics.update(gpu)
    metrics["wall_time_s"] = round(time.time() - t0, 3)
    metrics["quick"] = int(bool(quick))
    metrics["cpu_count"] = os.cpu_count() or 1
    missing = [p for p in ("mpe2", "vmas") if metrics.get(f"{p}_installed") == 0]
    if metrics.get("train_chain_installed") == 0:
        missing.append("supersuit")
    write_json(out / "metrics.json", metrics)
    write_json(out / "config.json", {"command": f"mjrescue bench{' --quick' if quick else ''} "
                                                f"--out {out}",
                                     "quick": quick, "sections": names, "seed": seed,
                                     "load_average": loads, "machine": machine_description(),
                                     "cpu_model": cpu_model(),
                                     "started_utc": started, "mem_total_gb": _mem_gb(),
                                     "platform": platform.platform(), **provenance()})
    md = markdown(metrics, quick, names, loads, missing, cpu=cpu_model())
    md += "".join(f"\n**section {n} failed**: `{e}`\n" for n, e in failed.items())
    md += gpu_text
    atomic_write_text(out / "bench.md", md)
    return metrics


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m mjrescue.train.bench")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default="runs/bench")
    p.add_argument("--sections", nargs="*", default=None, help=f"subset of {list(SUITE)}")
    args = p.parse_args(argv)
    m = run(args.out, quick=args.quick, sections=args.sections)
    print(f"bench: wrote {args.out}/metrics.json, bench.md ({m['wall_time_s']:.1f} s)")
    return exit_code(m)


def exit_code(metrics: dict) -> int:
    """1 when a section failed (its ``<section>_failed`` key is set), else 0."""
    failed = sorted(k[:-len("_failed")] for k, v in metrics.items()
                    if k.endswith("_failed") and v)
    if failed:
        print(f"bench: section(s) failed: {', '.join(failed)} (see bench.md)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
