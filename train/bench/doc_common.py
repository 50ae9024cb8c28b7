"""Helpers shared by the benchmark page's writers (:mod:`.doc`, :mod:`.doc_train`):
number formatting, profile excerpts, the GPU section, the before-run's metrics."""

from __future__ import annotations

import json
from pathlib import Path


def f(v, nd=3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, int) or (float(v).is_integer() and abs(v) < 1e7):
        return f"{int(v):,}"
    if abs(v) >= 100:
        return f"{v:,.0f}"
    return f"{v:.{nd}g}"


def profile_head(run: Path, name: str, lines: int = 14) -> str:
    p = run / f"profile_{name}.txt"
    if not p.exists():
        return "(no profile)"
    text = [ln.rstrip() for ln in p.read_text().splitlines() if ln.strip()]
    return "\n".join(text[:lines])


def gpu_section(w, path: Path) -> None:
    """Section 2b from ``benchmarks/gpu_check.sh``'s JSON, or the statement that no GPU
    figures exist (no file, or a ``--dry`` / CPU run)."""
    w("## 2b. GPU: the Warp backend against VMAS\n")
    res = json.loads(path.read_text()) if path.exists() else None
    if not res or res.get("dry_run") or not str(res.get("device", "")).startswith("cuda"):
        w(f"**No GPU figures exist.** `{path}` is missing or not a run on a CUDA device: "
          "`benchmarks/gpu_check.sh` has not been run on a GPU machine (see DEVELOPERS.md). "
          "The Warp backend (`BatchedVecEnv(..., backend=\"warp\")`) is tested on Warp's CPU "
          "device against the C backend (`tests/formation/test_warp_backend.py`), where it is far "
          "slower than C MuJoCo, as MuJoCo Warp is built for GPUs.\n")
        return
    w(f"`{res['command']}` on {res.get('device_name')} ({res['device']}), "
      f"{res.get('started_utc')} UTC, {f(res.get('wall_s'))} s; "
      + ", ".join(f"{k} {v}" for k, v in sorted(res.get("versions", {}).items()) if v)
      + ". Ours: `BatchedVecEnv(formation_v0.parallel_env, n, backend=\"warp\")` (the "
      "study's fixed world, 3 robots, zero actions: the behaviour-based controller "
      "drives) stepped through `step_tensors` (MuJoCo Warp physics and the task step as "
      "Warp kernels, one CUDA graph per step, resets on the device, no infos); VMAS "
      "`navigation` (3 agents) on the same device, zero actions. Both synchronized "
      "before and after the timed steps.\n")
    w("| copies | ours env-steps/s | VMAS env-steps/s | ours / VMAS |")
    w("|---|---|---|---|")
    for n in res.get("sizes", []):
        w(f"| {n} | {f(res.get(f'warp_{n}_env_steps_per_s'))} | "
          f"{f(res.get(f'vmas_{n}_env_steps_per_s'))} | "
          f"{f(res.get(f'ratio_vs_vmas_gpu_{n}'))} |")
    w("")
    w(f"SB3 PPO end to end through the Warp backend's VecEnv API ({res.get('ppo_copies')} "
      f"copies, `MlpPolicy` on the GPU): {f(res.get('ppo_warp_agent_steps_per_s'))} "
      "agent-steps/s.\n")


def repeats_paragraph(folder: Path) -> str:
    """How far the formation section's figures move from run to run: the paragraph
    for a folder of ``benchmarks/formation_repeats.py``."""
    d = json.loads((folder / "repeats.json").read_text())
    sm, runs = d["summary"], d["runs"]
    quick = "--quick" in d["command"]

    def span(key):
        v = sm.get(key)
        return "n/a" if v is None else f"{f(v['min'])} / {f(v['median'])} / {f(v['max'])}"

    over = sum(1 for r in runs if (r.get("env_overhead_ratio") or 0) > 1.08)
    load = d.get("load_average_before")
    return (f"**Run to run ({'quick' if quick else 'full'} budget).** The formation section "
            f"alone, {len(runs)} more times, each in a fresh process, after the runs "
            f"above (`{d['command']}`, {f(d['wall_s'])} s, started "
            f"{d['started_utc']} UTC"
            + (f", load average {load[0]:.2f}" if load else "") + "): min / median / max "
            f"`env_overhead_ratio` {span('env_overhead_ratio')} ({over} of {len(runs)} "
            f"above 1.08), `ratio_vs_mpe2` {span('ratio_vs_mpe2')}, Gymnasium step "
            f"{span('formation_gym_step_us')} us, physics and sensing "
            f"{span('raw_physics_step_us')} us, reset after an episode "
            f"{span('formation_gym_reset_us')} us. These repeats are not the goals' "
            "figures (those are the one run above); they say how much of a margin is "
            "noise on this machine.\n")


def _before(args) -> tuple[dict | None, object]:
    """The ``--before-run`` folder's metrics (or None) and their ``get``."""
    bm = json.loads((Path(args.before_run) / "metrics.json").read_text()) \
        if args.before_run else None
    return bm, (bm or {}).get
