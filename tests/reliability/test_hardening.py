"""Bad input gets a clear error; physics faults are contained; random layouts
never hang. Parametrized over every registered env, like the conformance suite."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mjrescue.envs as menvs

PZ_MODULES = sorted(menvs.PARALLEL_ENVS)
GYM_IDS = sorted(menvs.GYM_IDS)
EXAMPLES = int(os.environ.get("MJRESCUE_HYPOTHESIS_EXAMPLES", "8"))


def _pz(name, **kw):
    return menvs.PARALLEL_ENVS[name].parallel_env(**kw)


def _a_valid_action(env, agent):
    sp = env.action_space(agent)
    sp.seed(0)
    return sp.sample()


# ------------------------------------------------------------------ actions
@pytest.mark.parametrize("name", PZ_MODULES)
def test_bad_actions_raise_value_error_naming_agent(name):
    env = _pz(name)
    env.reset(seed=0)
    agent = env.agents[0]
    sp = env.action_space(agent)
    good = {a: _a_valid_action(env, a) for a in env.agents}
    bad_values = []
    if isinstance(sp, gym.spaces.Box):
        bad_values = [np.full(sp.shape, np.nan), np.full(sp.shape, np.inf),
                      np.zeros((sp.shape[0] + 1,)), np.array(["a"] * sp.shape[0])]
    elif isinstance(sp, gym.spaces.Discrete):
        bad_values = [sp.start + sp.n, -1 + sp.start, 1.5, "x", np.nan]
    for bad in bad_values:
        acts = dict(good)
        acts[agent] = bad
        with pytest.raises(ValueError, match=agent):
            env.step(acts)
    with pytest.raises(ValueError, match="missing action"):
        env.step({a: v for a, v in good.items() if a != agent})
    with pytest.raises(ValueError):
        env.step({**good, "nobody": good[agent]})
    env.close()


@pytest.mark.parametrize("name", PZ_MODULES)
def test_box_actions_outside_bounds_are_clipped(name):
    env = _pz(name)
    sp = env.action_space(env.possible_agents[0])
    if not isinstance(sp, gym.spaces.Box):
        pytest.skip("discrete actions")

    def run(scale):
        env.reset(seed=1)
        out = []
        for _ in range(5):
            if not env.agents:
                break
            obs, *_ = env.step({a: np.ones(sp.shape, sp.dtype) * scale for a in env.agents})
            out.append(np.concatenate([obs[a] for a in sorted(obs)]))
        return out

    for x, y in zip(run(1.0), run(50.0)):
        np.testing.assert_array_equal(x, y)


# ------------------------------------------------------------------ configs
@pytest.mark.parametrize("env_id", GYM_IDS)
def test_gym_make_unknown_key_lists_valid_keys(env_id):
    with pytest.raises(ValueError, match="valid keys"):
        gym.make(env_id, definitely_not_a_key=3)


@pytest.mark.parametrize("name", PZ_MODULES)
def test_config_is_frozen_dataclass(name):
    env = _pz(name)
    cfg = env.config
    assert dataclasses.is_dataclass(cfg)
    f = dataclasses.fields(cfg)[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(cfg, f.name, getattr(cfg, f.name))
    env.close()


def _field_strategy(f: dataclasses.Field, default):
    if isinstance(default, bool):
        return st.booleans()
    if isinstance(default, int):
        lo, hi = min(default - 3, default // 2), max(default + 3, default + default // 2)
        return st.integers(lo, hi)
    if isinstance(default, float):
        if default == 0.0:
            return st.floats(-0.5, 1.0, allow_nan=False)
        lo, hi = sorted((default * 0.3, default * 1.7))
        return st.one_of(st.floats(lo, hi, allow_nan=False), st.just(-abs(default)),
                         st.just(0.0))
    return st.just(default)


def _config_strategy(cfg_cls):
    base = cfg_cls()
    skip = set(getattr(cfg_cls, "hypothesis_skip", ()))
    draws = {}
    for f in dataclasses.fields(cfg_cls):
        if not f.init or f.name in skip or f.name.startswith("render"):
            continue
        draws[f.name] = _field_strategy(f, getattr(base, f.name))
    return st.fixed_dictionaries({}, optional=draws)


@pytest.mark.parametrize("name", PZ_MODULES)
def test_config_space_property(name):
    """Over random configs: either a ValueError naming a field, or an env that
    builds, resets, takes 50 random steps with finite in-space observations,
    never spawns robots overlapping and holds its own invariants."""
    probe = _pz(name)
    cfg_cls = type(probe.config)
    field_names = [f.name for f in dataclasses.fields(cfg_cls)]
    probe.close()

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(_config_strategy(cfg_cls), st.integers(0, 2**16))
    def check(kwargs, seed):
        try:
            env = _pz(name, **kwargs)
        except ValueError as err:
            assert any(fn in str(err) for fn in field_names), f"error names no field: {err}"
            return
        obs, _ = env.reset(seed=seed)
        _spawn_ok(env)
        inv = getattr(env, "invariants", None)
        if inv is not None:
            assert inv() == [], inv()
        for a in env.possible_agents:
            env.action_space(a).seed(seed)
        for _ in range(50):
            if not env.agents:
                env.reset(seed=seed + 1)
                continue
            obs, rew, term, trunc, info = env.step(
                {a: env.action_space(a).sample() for a in env.agents})
            for a, o in obs.items():
                assert np.all(np.isfinite(o))
                assert env.observation_space(a).contains(o)
        env.close()

    check()


def _spawn_ok(env):
    if not (hasattr(env, "positions") and hasattr(env, "agent_spec")):
        return
    p = env.positions()
    r = env.agent_spec.radius
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9
    assert d.min() >= 2 * r, "robots spawned overlapping"


# ------------------------------------------------------------------ physics
@pytest.mark.parametrize("name", PZ_MODULES)
def test_physics_fault_is_contained(name):
    env = _pz(name)
    if not hasattr(env, "data") or not hasattr(env, "_physics_error"):
        pytest.skip("no MuJoCo physics in this env")
    env.reset(seed=0)
    env.data.qvel[:] = np.nan
    acts = {a: _a_valid_action(env, a) for a in env.agents}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obs, rew, term, trunc, info = env.step(acts)
    assert any("physics error" in str(w.message) for w in caught)
    for a in acts:
        assert trunc[a] and not term[a]
        assert "physics_error" in info[a]
        assert np.all(np.isfinite(obs[a]))
        assert np.isfinite(rew[a])
    assert env.agents == []
    env.reset(seed=1)  # and the env is usable again
    env.close()


# ---------------------------------------------------------------- rendering
def test_missing_gl_backend_names_the_choices():
    code = (
        "import os; os.environ['MUJOCO_GL']='glfw'; os.environ.pop('DISPLAY', None)\n"
        "from mjrescue.envs import formation_v0\n"
        "env = formation_v0.parallel_env(render_mode='rgb_array'); env.reset(seed=0)\n"
        "try:\n    env.render()\nexcept RuntimeError as e:\n    print('ERR', e)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env=env)
    text = out.stdout + out.stderr
    assert "MUJOCO_GL=egl" in text and "libegl1" in text and "osmesa" in text, text


# ---------------------------------------------------------------- invariants
def test_city_invariants_catch_a_cut_road_graph():
    import copy

    import scipy.sparse as sp

    from mjrescue.models.rescue.city import CityConfig, generate_city

    city = generate_city(CityConfig(n_buildings=40), seed=0)
    assert city.invariants() == []
    cut = copy.copy(city)
    cut.graph = sp.csr_matrix(city.graph.shape)
    cut.node_dist = np.where(np.eye(len(city.node_xy), dtype=bool), 0.0, np.inf)
    problems = cut.invariants()
    assert any("separate parts" in p for p in problems)
    assert any("no road to a refuge" in p for p in problems)


def test_evacuation_invariants_catch_a_sealed_exit():
    import dataclasses

    from mjrescue.envs import evacuation_grid_v0

    env = evacuation_grid_v0.parallel_env(layout="simple")
    assert env.invariants() == []
    grid = env.task.grid
    sealed = dataclasses.replace(grid, blocked=grid.blocked | grid.exits) if \
        dataclasses.is_dataclass(grid) else None
    if sealed is None:
        pytest.skip("grid is not a dataclass")
    env.task = dataclasses.replace(env.task, grid=sealed) if dataclasses.is_dataclass(
        env.task) else env.task
    assert env.invariants() != []


# ------------------------------------------------------------------ files
def _interrupted_write(kind, path):
    """Start a write of ``kind`` to ``path`` whose writer raises part-way."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjrescue.envs import rendering
    from mjrescue.train import runio

    frames = [np.full((32, 32, 3), 40 * i, np.uint8) for i in range(5)]
    if kind == "mp4":
        # the encoder is interrupted after two frames
        import imageio.v2 as imageio

        real = imageio.get_writer

        def get_writer(*a, **k):
            w = real(*a, **k)
            orig = w.append_data
            count = [0]

            def append(f):
                count[0] += 1
                if count[0] > 2:
                    raise KeyboardInterrupt("killed mid-way")
                orig(f)

            w.append_data = append
            return w

        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(imageio, "get_writer", get_writer)
            rendering.write_mp4(frames, path, fps=5)
    elif kind == "png":
        fig, ax = plt.subplots()
        ax.plot([0, 1])
        real = fig.canvas.print_figure

        def print_figure(fname, *a, **k):
            with open(fname, "wb") as f:
                f.write(b"\x89PNG partial")
            raise KeyboardInterrupt("killed mid-way")

        fig.canvas.print_figure = print_figure
        try:
            runio.save_figure(fig, path, dpi=50)
        finally:
            fig.canvas.print_figure = real
            plt.close(fig)
    elif kind == "json":
        class Boom:
            pass

        runio.write_json(path, {"a": 1, "b": Boom()})  # TypeError inside json.dumps
    elif kind == "text":
        with runio.atomic_path(path) as tmp:
            tmp.write_text("half a report")
            raise KeyboardInterrupt("killed mid-way")


@pytest.mark.parametrize("kind,name", [("mp4", "episode.mp4"), ("png", "figure.png"),
                                       ("json", "metrics.json"), ("text", "report.md")])
def test_interrupted_write_leaves_no_partial_file(tmp_path, kind, name):
    target = tmp_path / name
    with pytest.raises((KeyboardInterrupt, TypeError)):  # no file before: none after
        _interrupted_write(kind, target)
    assert list(tmp_path.iterdir()) == [], "a partial or temporary file was left behind"
    target.write_bytes(b"the previous file")
    with pytest.raises((KeyboardInterrupt, TypeError)):
        _interrupted_write(kind, target)
    assert target.read_bytes() == b"the previous file"
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_every_writer_of_figures_and_videos_is_atomic():
    """Report and command modules write figures/videos only through the atomic helpers."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    files = [*root.glob("train/**/*.py"), *root.glob("envs/*.py"), *root.glob("benchmarks/*.py")]
    direct = re.compile(r"\.savefig\(|plt\.imsave\(|imageio\.(imwrite|get_writer)\(|"
                        r"\.write_text\(|\.write_bytes\(|open\([^)]*['\"][wa]b?['\"]")
    allowed = {("envs/rendering.py", "get_writer"), ("envs/rendering.py", "imwrite"),
               ("train/demo.py", "open(")}  # inside atomic_path / the skipped-parts log
    bad = []
    for f in files:
        rel = f.relative_to(root).as_posix()
        for i, line in enumerate(f.read_text().splitlines(), 1):
            m = direct.search(line)
            if m and "tmp" not in line and not any(rel == a and s in line for a, s in allowed):
                bad.append(f"{rel}:{i}: {line.strip()}")
    assert not bad, "direct (non-atomic) writes:\n" + "\n".join(bad)


def test_metrics_with_nan_are_strict_json_and_the_sweep_cache_still_hits(tmp_path):
    import json

    from mjrescue.train.runio import read_json, write_json
    from mjrescue.train.sweep import make_trials, rows_equal, run_trials

    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))

    m = {"iterations_to_goal": float("nan"), "best": np.float64("inf"), "worst": -np.inf,
         "n": np.int64(3), "ok": np.bool_(True), "curve": np.array([1.0, np.nan])}
    write_json(tmp_path / "metrics.json", m)
    back = strict((tmp_path / "metrics.json").read_text())
    assert back == {"iterations_to_goal": None, "best": None, "worst": None, "n": 3,
                    "ok": True, "curve": [1.0, None]}
    write_json(tmp_path / "cache.json", m, exact=True)  # caches keep NaN/inf exactly
    strict((tmp_path / "cache.json").read_text())
    exact = read_json(tmp_path / "cache.json", exact=True)
    assert np.isnan(exact["iterations_to_goal"]) and exact["best"] == np.inf
    assert exact["worst"] == -np.inf and np.isnan(exact["curve"][1])

    calls = tmp_path / "calls"
    calls.mkdir()
    trials = make_trials([{"x": x, "log": str(calls)} for x in range(3)], seed=0,
                         keys=[f"x={x}" for x in range(3)])
    fresh = run_trials(_nan_trial, trials, workers=0, cache_dir=tmp_path / "trials",
                       progress=False)
    for f in (tmp_path / "trials").glob("*.json"):
        strict(f.read_text())
    again = run_trials(_nan_trial, trials, workers=0, cache_dir=tmp_path / "trials",
                       progress=False)
    assert len(list(calls.iterdir())) == 3, "the cache missed: trials ran again"
    assert rows_equal(fresh, again) and np.isnan(again[0]["iterations_to_goal"])
    assert rows_equal([{"a": None}], [{"a": float("nan")}])
    assert not rows_equal([{"a": 1.0}], [{"a": float("nan")}])


def _nan_trial(params, seed):
    from pathlib import Path

    (Path(params["log"]) / f"{params['x']}").touch()
    return {"iterations_to_goal": float("nan"), "reward": params["x"] * 0.5,
            "curve": (1.0, float("inf"))}


def test_committed_json_results_are_strict_json():
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "docs"
    bad = []
    for f in root.rglob("*.json"):
        try:
            json.loads(f.read_text(), parse_constant=lambda c: (_ for _ in ()).throw(
                ValueError(f"non-strict constant {c}")))
        except ValueError as err:
            bad.append(f"{f.relative_to(root)}: {err}")
    assert not bad, "\n".join(bad)
