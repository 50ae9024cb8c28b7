"""The GPU check's plumbing: its JSON into ``mjrescue bench`` and the benchmarks doc, and
the script itself in its ``--dry`` mode on Warp's CPU device (no timing asserts)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mjrescue.train import bench

ROOT = Path(__file__).resolve().parents[2]

_GPU_RUN = {"device": "cuda:0", "device_name": "a GPU", "dry_run": 0, "sizes": [1024, 4096],
            "command": "benchmarks/gpu_check.sh", "started_utc": "2026-12-16 10:00:00",
            "warp_1024_env_steps_per_s": 2.0e6, "vmas_1024_env_steps_per_s": 1.0e6,
            "ratio_vs_vmas_gpu_1024": 2.0, "warp_4096_env_steps_per_s": 6.0e6,
            "vmas_4096_env_steps_per_s": 4.0e6, "ratio_vs_vmas_gpu_4096": 1.5,
            "ppo_copies": 1024, "ppo_warp_agent_steps_per_s": 5.0e4, "wall_s": 100.0,
            "versions": {"warp-lang": "1.20.1"}}


def _write_doc():
    from mjrescue.train.bench import doc

    return doc


def test_bench_reports_gpu_ratios_when_the_json_exists(tmp_path):
    p = tmp_path / "gpu_check.json"
    p.write_text(json.dumps(_GPU_RUN))
    m, text = bench.gpu_check_figures(p)
    assert m["gpu_check_found"] == 1
    assert m["ratio_vs_vmas_gpu_1024"] == 2.0 and m["ratio_vs_vmas_gpu_4096"] == 1.5
    assert m["warp_gpu_4096_env_steps_per_s"] == 6.0e6
    assert m["ppo_warp_gpu_agent_steps_per_s"] == 5.0e4
    assert "a GPU" in text and "1024: 2" in text


@pytest.mark.parametrize("content", [None, {**_GPU_RUN, "dry_run": 1},
                                     {**_GPU_RUN, "device": "cpu"}])
def test_bench_says_no_gpu_figures_exist_without_a_gpu_run(tmp_path, content):
    p = tmp_path / "gpu_check.json"
    if content is not None:
        p.write_text(json.dumps(content))
    m, text = bench.gpu_check_figures(p)
    assert m == {"gpu_check_found": 0}
    assert "No GPU figures exist" in text


def test_doc_writer_has_a_gpu_section_either_way(tmp_path):
    wd = _write_doc()
    out: list[str] = []
    wd.gpu_section(out.append, tmp_path / "missing.json")
    assert "No GPU figures exist" in "\n".join(out)
    p = tmp_path / "gpu_check.json"
    p.write_text(json.dumps(_GPU_RUN))
    out.clear()
    wd.gpu_section(out.append, p)
    doc = "\n".join(out)
    assert "| 4096 | 6,000,000 | 4,000,000 | 1.5 |" in doc and "50,000" in doc


def test_gpu_check_rejects_bad_sizes_and_devices_in_one_line():
    py = [sys.executable, str(ROOT / "benchmarks/gpu_check.py")]
    r = subprocess.run(py + ["--sizes", "8,x"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "--sizes wants positive integers" in r.stderr
    pytest.importorskip("warp")
    r = subprocess.run(py + ["--device", "cuda:9", "--dry"], capture_output=True, text=True,
                       cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith("gpu_check: Warp has no device")


@pytest.mark.slow
def test_gpu_check_dry_run_on_cpu_writes_every_key(tmp_path):
    """The whole script (``gpu_check.sh`` checking its packages, then the Warp backend,
    VMAS and PPO) at toy sizes on the CPU, so that nothing trivial breaks on a GPU."""
    pytest.importorskip("mujoco_warp")
    pytest.importorskip("vmas")
    out = tmp_path / "dry.json"
    r = subprocess.run(["bash", str(ROOT / "benchmarks/gpu_check.sh"), "--device", "cpu",
                        "--sizes", "2,3", "--ppo-copies", "2", "--dry", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHON": sys.executable})
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(out.read_text())
    assert res["dry_run"] == 1 and res["device"] == "cpu"
    for n in (2, 3):
        for key in (f"warp_{n}_env_steps_per_s", f"vmas_{n}_env_steps_per_s",
                    f"ratio_vs_vmas_gpu_{n}"):
            assert res[key] > 0, key
    assert res["ppo_warp_agent_steps_per_s"] > 0
    assert bench.gpu_check_figures(out)[0] == {"gpu_check_found": 0}  # a dry run never counts
