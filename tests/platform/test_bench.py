"""Smoke test of ``mjrescue bench``: the run writes its files and keys (no timing asserts)."""

import json

from mjrescue.train import bench


def test_bench_quick_smoke_writes_metrics_and_table(tmp_path, monkeypatch):
    monkeypatch.setenv("MJRESCUE_BENCH_SMOKE", "1")
    m = bench.run(tmp_path, quick=True, sections=["formation", "render"])
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved == json.loads(json.dumps(m))
    for key in ("raw_physics_step_us", "formation_gym_step_us", "env_overhead_ratio",
                "render_fps_640x480", "render_cpu_ms_640x480", "peak_rss_mb_formation",
                "peak_rss_mb_render",
                "wall_time_s"):
        assert key in m and m[key] > 0, key
    if m["mpe2_installed"]:
        assert m["ratio_vs_mpe2"] > 0
    md = (tmp_path / "bench.md").read_text()
    assert "`env_overhead_ratio`" in md and "| goal | value | target | met |" in md
    assert (tmp_path / "profile_formation_parallel_step.txt").read_text().strip()
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["quick"] is True and cfg["cpu_model"] and f"CPU: {cfg['cpu_model']}" in md
    assert (tmp_path / "profile_formation_gym_step.txt").read_text().strip()
    if m["mpe2_installed"]:
        assert m["ratio_vs_mpe2_floor"] > 0
    assert m["raw_physics_includes_kinematics"] == 1


def test_bench_markdown_reports_missing_packages_and_unmeasured_goals():
    md = bench.markdown({"ratio_vs_mpe2": 8.0, "wall_time_s": 5.0, "vmas_installed": 0},
                        quick=True, sections=["formation"], loads={"formation": "1 1 1"},
                        missing=["vmas"])
    assert "vmas: not installed" in md
    assert "| `ratio_vs_mpe2` | 8 | >= 10 | NO |" in md
    assert "| `ratio_vs_vmas_1024` | not measured |" in md


def test_bench_rejects_unknown_section(tmp_path):
    import pytest

    with pytest.raises(ValueError, match="valid"):
        bench.run(tmp_path, sections=["nope"])


def test_a_failed_section_makes_the_bench_exit_non_zero():
    assert bench.exit_code({"formation_failed": 1, "wall_time_s": 2.0}) == 1
    assert bench.exit_code({"formation_failed": 0, "wall_time_s": 2.0}) == 0
    assert bench.exit_code({"wall_time_s": 2.0}) == 0


def test_mpe2_under_either_name(monkeypatch):
    import sys
    import types

    mod = types.ModuleType("mpe2")
    v3 = types.ModuleType("mpe2.simple_spread_v3")
    monkeypatch.setitem(sys.modules, "mpe2", mod)
    monkeypatch.setitem(sys.modules, "mpe2.simple_spread_v3", v3)
    monkeypatch.setitem(sys.modules, "mpe2.simple_spread_v4", None)  # an import error
    assert bench.mpe2_simple_spread() is v3
    v4 = types.ModuleType("mpe2.simple_spread_v4")
    monkeypatch.setitem(sys.modules, "mpe2.simple_spread_v4", v4)
    assert bench.mpe2_simple_spread() is v4


def test_bench_train_section_writes_training_rates(tmp_path, monkeypatch):
    monkeypatch.setenv("MJRESCUE_BENCH_SMOKE", "1")
    m = bench.run(tmp_path, quick=True, sections=["train"])
    for key in ("train_ppo_agent_steps_per_s", "train_ddqn_agent_steps_per_s",
                "train_ppo_learning_agent_steps_per_s", "train_readme_wall_s"):
        assert m[key] > 0, key
    from mjrescue.train import registry

    exp2 = registry.get_preset("formation-exp2")  # the copies `mjrescue train` uses for PPO
    assert m["train_ppo_batched"] == 1 and \
        m["train_ppo_n_copies"] == exp2.algo_n_copies.get("ppo", exp2.n_copies)
    assert 0 < m["train_readme_outside_learning_share"] < 1
    if m["train_chain_installed"]:  # the chain, interleaved: its rates and the ratios
        for algo in ("ppo", "ddqn"):
            assert m[f"train_{algo}_chain_agent_steps_per_s"] > 0
            assert m[f"train_{algo}_vs_chain_ratio"] > 0


def test_formation_repeats_records_each_run_and_the_doc_writes_their_spread(tmp_path,
                                                                           monkeypatch):
    """``benchmarks/formation_repeats.py`` (:mod:`mjrescue.train.bench.repeats`): each
    run's figures and their min / median / max in ``repeats.json``;
    ``doc.repeats_paragraph`` says how many runs were above the goal."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    monkeypatch.setenv("MJRESCUE_BENCH_SMOKE", "1")
    out = tmp_path / "rep"
    res = subprocess.run([sys.executable, str(root / "benchmarks" / "formation_repeats.py"),
                          "--runs", "2", "--quick", "--out", str(out)],
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr
    d = json.loads((out / "repeats.json").read_text())
    assert len(d["runs"]) == 2 and "--quick" in d["command"]
    ratios = [r["env_overhead_ratio"] for r in d["runs"]]
    s = d["summary"]["env_overhead_ratio"]
    assert s["min"] == min(ratios) and s["max"] == max(ratios)
    assert all(r["formation_gym_reset_us"] > 0 for r in d["runs"])
    bad = subprocess.run([sys.executable, str(root / "benchmarks" / "formation_repeats.py"),
                          "--runs", "0", "--out", str(out)], capture_output=True, text=True)
    assert bad.returncode != 0 and "--runs must be >= 1" in bad.stderr

    from mjrescue.train.bench import doc as write_doc

    d["runs"] = [dict(d["runs"][0], env_overhead_ratio=1.2), d["runs"][1]]
    (out / "repeats.json").write_text(json.dumps(d))
    para = write_doc.repeats_paragraph(out)
    assert "quick budget" in para and "of 2 above 1.08" in para
    assert ("1 of 2" if ratios[1] <= 1.08 else "2 of 2") in para


def _bench_root():
    from pathlib import Path

    return Path(__file__).resolve().parents[2]


def test_benchmark_scripts_are_thin_entries_of_the_package(monkeypatch, capsys):
    """Every Python file under ``benchmarks/`` is a docstring, imports and the
    ``__main__`` call of a ``main`` from ``mjrescue.train.bench``, and answers ``--help``
    (so the commands the committed pages record still run)."""
    import ast
    import runpy
    import sys

    import pytest

    root = _bench_root()
    scripts = sorted((root / "benchmarks").rglob("*.py"))
    assert len(scripts) >= 11
    for path in scripts:
        tree = ast.parse(path.read_text())
        body = tree.body
        assert isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
        froms = [n for n in body if isinstance(n, ast.ImportFrom)]
        assert [n.module.split(".")[:3] for n in froms] == [["mjrescue", "train", "bench"]], path
        assert all(isinstance(n, (ast.Expr, ast.Import, ast.ImportFrom, ast.If)) for n in body)
        assert sum(isinstance(n, ast.If) for n in body) == 1, path
        monkeypatch.setattr(sys, "argv", [str(path), "--help"])
        with pytest.raises(SystemExit) as stop:
            runpy.run_path(str(path), run_name="__main__")
        assert stop.value.code in (0, None), path
        assert "usage:" in capsys.readouterr().out, path


def test_bench_package_modules_and_functions_stay_small():
    """The package's modules under 800 lines, its functions under 150."""
    import ast

    root = _bench_root()
    for path in sorted((root / "train" / "bench").glob("*.py")):
        text = path.read_text()
        assert text.count("\n") < 800, path
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                assert node.end_lineno - node.lineno + 1 <= 150, (path.name, node.name)


def test_doc_writes_every_part_of_the_page_in_order(tmp_path):
    """``docs/benchmarks.md``'s writer on a run folder: every section's heading, in the
    page's order, and the figures it reads from the run."""
    import contextlib
    import io

    from mjrescue.train.bench import doc

    run = tmp_path / "run"
    run.mkdir()
    metrics = {"wall_time_s": 12.0, "env_overhead_ratio": 1.05, "raw_physics_step_us": 40.0,
               "formation_parallel_step_us": 60.0, "formation_gym_step_us": 42.0,
               "mpe2_step_us": 400.0, "ratio_vs_mpe2": 6.5, "cpu_count": 2,
               "peak_rss_mb_formation": 321.0}
    (run / "metrics.json").write_text(json.dumps(metrics))
    (run / "config.json").write_text(json.dumps({
        "command": "mjrescue bench --out run", "machine": "x86_64, 2 cores",
        "load_average": {"formation": "1 1 1"}, "sections": ["formation"]}))
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        doc.main([str(run), "--gpu-json", str(tmp_path / "none.json"), "--maps-json",
                  str(tmp_path / "none-maps.json")])
    page = buf.getvalue()
    heads = ["# Benchmarks", "## Goals", "## 1. ", "## 2. ", "## 2b. ", "## 3. ", "## 4. ",
             "## 5. ", "## 5b. ", "## 6. ", "## 7. ", "## What was done for speed",
             "## Reproduce"]
    at = [page.index("\n" + h) if h != "# Benchmarks" else page.index(h) for h in heads]
    assert at == sorted(at)
    assert "| `ratio_vs_mpe2` | 6.5 | >= 10 | **no** |" in page
    assert "| formation | 321 |" in page and "No GPU figures exist" in page
    assert "No map figures exist" in page


def test_interleave_merges_the_sections_of_a_checkout(tmp_path):
    """``mjrescue.train.bench.interleave``: each checkout's section folders become one run
    folder, with the ratio made across two sections and each section's own load."""
    from mjrescue.train.bench.interleave import merge

    parts = []
    for name, m in (("batched", {"ours_batched_1024_env_steps_per_s": 300.0,
                                 "wall_time_s": 2.0}),
                    ("vmas", {"vmas_1024_env_steps_per_s": 100.0, "wall_time_s": 1.0})):
        d = tmp_path / "sections" / name
        d.mkdir(parents=True)
        (d / "metrics.json").write_text(json.dumps(m))
        (d / "config.json").write_text(json.dumps({"command": "x", "machine": "m",
                                                   "load_average": {name: "1 2 3"}}))
        (d / f"profile_{name}.txt").write_text("p")
        parts.append(d)
    m = merge(parts, tmp_path, "interleaved", "2026-01-01 00:00:00", 5.0)
    assert m["ratio_vs_vmas_1024"] == 3.0 and m["wall_time_s"] == 5.0
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["load_average"] == {"batched": "1 2 3", "vmas": "1 2 3"}
    assert cfg["sections"] == ["batched", "vmas"] and cfg["command"] == "interleaved"
    assert (tmp_path / "profile_vmas.txt").exists()
