"""GPU check: the Warp backend against VMAS on one device, and PPO end to end.

Run through ``benchmarks/gpu_check.sh`` (which makes sure the packages are there);
``--device cpu --sizes 8,16 --dry`` runs every step of it on Warp's CPU device in
about a minute, so that nothing trivial breaks on the GPU machine.

Measures, for each ``n`` of ``--sizes`` (copies):

- ``warp_<n>_env_steps_per_s``: ``BatchedVecEnv(formation_v0.parallel_env, n,
  backend="warp", device=...)`` (the study's fixed world, 3 robots) stepped through
  :meth:`~mjrescue.envs.batched.WarpBatchedVecEnv.step_tensors` with zero actions
  (torch tensors on the device, resets on the device, no infos): copies x steps /
  seconds, synchronized before and after the timed steps;
- ``vmas_<n>_env_steps_per_s``: VMAS ``navigation`` (3 agents, continuous actions) on
  the same device, zero actions, timed the same way;
- ``ratio_vs_vmas_gpu_<n>`` = the two divided;

and ``ppo_warp_agent_steps_per_s``: SB3 PPO (``MlpPolicy`` on the device) on
``ppo_copies`` copies through the VecEnv API (numpy observations), rollouts and
updates included. Writes one JSON (``--out``, default ``docs/results/gpu_check.json``)
with the device, package versions, command and wall time; ``mjrescue bench`` and
``benchmarks/write_doc.py`` read it.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np

DEFAULT_SIZES = "1024,4096,16384,65536"
#: where ``mjrescue bench`` and ``benchmarks/write_doc.py`` look for the figures
GPU_JSON = "docs/results/gpu_check.json"


def _version(pkg: str) -> str | None:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return None


def _sync(device: str) -> None:
    import torch
    import warp as wp

    wp.synchronize_device(device)
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def bench_warp(n: int, device: str, steps: int) -> float:
    import torch

    from mjrescue.envs import formation_v0
    from mjrescue.envs.batched import BatchedVecEnv

    venv = BatchedVecEnv(formation_v0.parallel_env, n, backend="warp", device=device)
    venv.seed(0)
    venv.reset()
    act = torch.zeros(venv.num_envs, 2, device=venv.batch.torch_views("act")["act"].device)
    for _ in range(3):  # kernels loaded, CUDA graph captured
        venv.step_tensors(act)
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        venv.step_tensors(act)
    _sync(device)
    dt = time.perf_counter() - t0
    venv.close()
    return n * steps / dt


def bench_vmas(n: int, device: str, steps: int) -> float:
    import torch
    import vmas

    env = vmas.make_env("navigation", num_envs=n, device=device, continuous_actions=True,
                        n_agents=3, seed=0)
    env.reset()
    acts = [torch.zeros(n, 2, device=device) for _ in range(3)]
    for _ in range(3):
        env.step(acts)
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(acts)
    _sync(device)
    return n * steps / (time.perf_counter() - t0)


def bench_ppo(n: int, device: str, n_steps: int, rollouts: int) -> float:
    from stable_baselines3 import PPO

    from mjrescue.envs import formation_v0
    from mjrescue.envs.batched import BatchedVecEnv

    venv = BatchedVecEnv(formation_v0.parallel_env, n, backend="warp", device=device,
                         step_infos=False)
    torch_device = "cuda" if device.startswith("cuda") else "cpu"
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=min(4096, n_steps * venv.num_envs),
                n_epochs=2, seed=0, device=torch_device)
    model.learn(total_timesteps=n_steps * venv.num_envs)  # warm-up rollout and update
    t0 = time.perf_counter()
    before = model.num_timesteps
    model.learn(total_timesteps=rollouts * n_steps * venv.num_envs, reset_num_timesteps=False)
    rate = (model.num_timesteps - before) / (time.perf_counter() - t0)
    venv.close()
    return rate


def device_name(device: str) -> str:
    if device.startswith("cuda"):
        import torch

        return torch.cuda.get_device_name(torch.device(device))
    return platform.processor() or platform.machine()


def run(device: str, sizes: list[int], out: Path, dry: bool, ppo_copies: int) -> dict:
    t_start = time.time()
    res: dict = {"device": device, "device_name": device_name(device), "dry_run": int(dry),
                 "sizes": sizes, "command": " ".join(["benchmarks/gpu_check.sh", *sys.argv[1:]]),
                 "started_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(t_start)),
                 "python": platform.python_version(),
                 "versions": {p: _version(p) for p in ("mjrescue", "mujoco", "mujoco-warp",
                                                       "warp-lang", "torch", "vmas",
                                                       "stable-baselines3")}}
    steps = 5 if dry else 200
    for n in sizes:
        print(f"gpu_check: {n} copies ...", flush=True)
        w = bench_warp(n, device, steps)
        v = bench_vmas(n, device, steps)
        res[f"warp_{n}_env_steps_per_s"] = w
        res[f"vmas_{n}_env_steps_per_s"] = v
        res[f"ratio_vs_vmas_gpu_{n}"] = w / v
        print(f"gpu_check: {n} copies: warp {w:.4g}, vmas {v:.4g} env-steps/s", flush=True)
    print(f"gpu_check: PPO on {ppo_copies} copies ...", flush=True)
    res["ppo_copies"] = ppo_copies
    res["ppo_warp_agent_steps_per_s"] = bench_ppo(ppo_copies, device, 8 if dry else 128,
                                                  1 if dry else 3)
    res["wall_s"] = round(time.time() - t_start, 3)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    tmp.replace(out)
    print(f"gpu_check: wrote {out} ({res['wall_s']:.0f} s)")
    return res


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        sizes = []
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"--sizes wants positive integers like 1024,4096, "
                                         f"got {text!r}")
    return sizes


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/gpu_check.sh")
    p.add_argument("--device", default="cuda:0", help="Warp/torch device (default cuda:0)")
    p.add_argument("--sizes", type=_sizes, default=_sizes(DEFAULT_SIZES),
                   help=f"copies, comma-separated (default {DEFAULT_SIZES})")
    p.add_argument("--ppo-copies", type=int, default=None,
                   help="copies for PPO (default 1024; 8 with --dry)")
    p.add_argument("--out", type=Path, default=None,
                   help="JSON to write (default docs/results/gpu_check.json; "
                        "runs/gpu_check_dry.json with --dry)")
    p.add_argument("--dry", action="store_true",
                   help="a few steps of everything (to test the script, e.g. on cpu)")
    args = p.parse_args(argv)
    import warp as wp

    wp.init()
    names = [str(d) for d in wp.get_devices()]
    if args.device not in names:
        print(f"gpu_check: Warp has no device {args.device!r} here (it has: {', '.join(names)})",
              file=sys.stderr)
        return 2
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            print(f"gpu_check: torch {torch.__version__} has no CUDA here: install a CUDA "
                  "build of torch", file=sys.stderr)
            return 2
    if args.out is None:  # a dry run never lands where the bench reads GPU figures
        args.out = Path("runs/gpu_check_dry.json" if args.dry else GPU_JSON)
    ppo = args.ppo_copies or (8 if args.dry else 1024)
    np.seterr(all="ignore")
    run(args.device, args.sizes, args.out, args.dry, ppo)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
