"""The bench's ``tabular``, ``city`` and ``render`` sections (their keys:
:mod:`mjrescue.train.bench.suite`): Table 2's compiled Q-learning, the rescue city's
cycles and scaling, and rendering."""

from __future__ import annotations

import os
import time

import numpy as np

from .timing import profile_top, smoke

_TABLE2_CELLS = (("simple", "collab"), ("simple", "independent"),
                 ("complex", "collab"), ("complex", "independent"))


def _table2_settings():
    """The evacuation report's Table 2 conditions and learner settings."""
    try:
        from mjrescue.train.reports import evacuation as ev
    except ImportError:  # older layout
        from mjrescue.train import evacuation as ev
    return ev.CONDITION_SHARING, ev.TABLE2_Q


def _table2_trials(tasks: dict, job: tuple[str, str, int, int, int]) -> float:
    """``trials`` Q-learning trials of one Table 2 cell; returns the kernel seconds.
    Called from worker threads: the compiled kernels release the GIL and numba's
    random state is per thread, seeded at the start of each trial, so every trial
    gives what it gives alone (``tests/evacuation/test_tabular_kernels.py``)."""
    from mjrescue.agents.evacuation.tabular import train
    CONDITION_SHARING, TABLE2_Q = _table2_settings()
    layout, cond, first, trials, episodes = job
    spent = 0.0
    for k in range(first, first + trials):
        res = train(tasks[layout], episodes, sharing=CONDITION_SHARING[cond],
                    config=TABLE2_Q, seed=1000 * 0 + k)  # the report's trial seeds
        spent += res.wall_s
    return spent


def bench_tabular(quick: bool, seed: int = 0) -> dict:
    import concurrent.futures as cf

    from mjrescue.agents.evacuation.tabular import static_world, train
    from mjrescue.envs.evacuation.grid import EvacuationGridConfig, make_task
    CONDITION_SHARING, TABLE2_Q = _table2_settings()
    episodes, full_trials = 5000, 50
    trials = 2 if quick else full_trials
    out: dict = {}
    t0 = time.perf_counter()  # numba loads the kernels from its cache (compiles if none)
    train(make_task(EvacuationGridConfig(layout="simple")), 2, sharing="shared", seed=0)
    train(make_task(EvacuationGridConfig(layout="simple")), 2, sharing="shared", seed=0,
          kernel="reference")
    out["tabular_kernel_load_s"] = time.perf_counter() - t0
    train(make_task(EvacuationGridConfig(layout="simple")), 2, sharing="shared", seed=0,
          kernel="world")  # the tests' kernel, loaded outside the timing
    total_eps = 0
    total_s = 0.0
    for layout, cond in _TABLE2_CELLS:
        task = make_task(EvacuationGridConfig(layout=layout))
        # the default lookup-table kernel, the moving-threat kernel and the one that
        # calls step_world (the same results bit for bit)
        for kernel in ("world", "reference", "static"):
            res = train(task, episodes, sharing=CONDITION_SHARING[cond], config=TABLE2_Q,
                        seed=seed, kernel=kernel)
            tag = "" if kernel == "static" else f"_{kernel}"
            out[f"tabular_{layout}_{cond}{tag}_episodes_per_s"] = episodes / res.wall_s
            out[f"tabular_{layout}_{cond}{tag}_ms_per_episode"] = 1e3 * res.wall_s / episodes
        out[f"tabular_{layout}_{cond}_agent_moves_per_episode"] = \
            float(res.time_s.sum()) / episodes
        total_eps += episodes
        total_s += res.wall_s
    out["tabular_episodes_per_s"] = total_eps / total_s
    # a room with a moving threat (study 2's room, its learning rates): the moving-threat
    # kernel, the default there, against the step_world one
    from mjrescue.agents.evacuation.tabular import QConfig

    task = make_task(EvacuationGridConfig(layout="study2"))
    n_tr = 2 if quick else 6
    for kernel in ("world", "reference"):
        wall = moves = 0.0
        for k in range(n_tr):
            res = train(task, episodes, sharing="shared", config=QConfig(alpha=0.1, gamma=0.99),
                        seed=seed + k, kernel=kernel)
            wall += res.wall_s
            moves += float(res.time_s.sum())
        out[f"tabular_study2_{kernel}_episodes_per_s"] = n_tr * episodes / wall
        out[f"tabular_study2_{kernel}_us_per_agent_move"] = 1e6 * wall / moves
    out["tabular_study2_trials"] = n_tr
    # The whole table, timed from scratch (tasks, lookup tables, threads): each cell's
    # trials split over one thread per core, trial k seeded as in the report.
    workers = os.cpu_count() or 1
    t0 = time.perf_counter()
    tasks = {lay: make_task(EvacuationGridConfig(layout=lay)) for lay in ("simple", "complex")}
    for task in tasks.values():
        static_world(task)
    jobs = []
    for layout, cond in _TABLE2_CELLS:
        per = -(-trials // workers)
        for first in range(0, trials, per):
            jobs.append((layout, cond, first, min(per, trials - first), episodes))
    with cf.ThreadPoolExecutor(max_workers=workers) as pool:
        kernel_s = sum(pool.map(lambda job: _table2_trials(tasks, job), jobs))
    wall = time.perf_counter() - t0
    out["table2_workers"] = workers
    out["table2_trials_run"] = trials
    out["table2_run_s"] = wall
    out["table2_kernel_s"] = kernel_s
    out["table2_full_s"] = wall * full_trials / trials
    out["table2_full_estimated"] = int(trials != full_trials)
    return {"metrics": out, "profiles": {}}


def bench_city(quick: bool, seed: int = 0) -> dict:
    from mjrescue.envs.rescue.sim import RescueConfig, RescueSim

    out: dict = {}
    # one-off process costs (numba's cached kernels, the MuJoCo builder's imports) are
    # paid on a small map first, so that each size's build is the map's own cost
    RescueSim(RescueConfig(n_buildings=20))
    sizes = (185, 740, 2960)
    sims = {}
    for n in sizes:
        t0 = time.perf_counter()
        sims[n] = RescueSim(RescueConfig(n_buildings=n))
        out[f"city_{n}_build_s"] = time.perf_counter() - t0
        sims[n].reset(np.random.default_rng(seed))
        sims[n].run(2)  # warm
    reps = 1 if quick else 3
    runs = {n: [] for n in sizes}
    fire_runs = {n: [] for n in sizes}
    burning = {n: [] for n in sizes}
    for r in range(reps):  # sizes interleaved: a load change hits all of them alike
        for n in sizes:
            sim = sims[n]
            sim.reset(np.random.default_rng(seed + 1 + r))
            t0 = time.perf_counter()
            sim.run(300)
            runs[n].append(time.perf_counter() - t0)
            burning[n].append(len(sim.burning_idx))
            sim.reset(np.random.default_rng(seed + 1 + r))
            rng = np.random.default_rng(seed)
            t0 = time.perf_counter()
            for _ in range(300):
                sim.fire.step(rng)
            fire_runs[n].append(time.perf_counter() - t0)
    for n in sizes:
        out[f"city_{n}_300_cycles_s"] = float(np.median(runs[n]))
        out[f"city_{n}_fire_300_s"] = float(np.median(fire_runs[n]))
        out[f"city_{n}_burning_at_300"] = float(np.median(burning[n]))
        out[f"city_{n}_total_s"] = out[f"city_{n}_build_s"] + out[f"city_{n}_300_cycles_s"]
    sim = sims[740]
    sim.reset(np.random.default_rng(seed + 1))
    prof = profile_top(lambda: sim.step_cycle(), 300, top=15)
    out["city_300_cycles_s"] = out["city_740_300_cycles_s"]
    for big, small in ((2960, 740), (740, 185)):
        for what, key in (("", "300_cycles_s"), ("build_", "build_s"), ("total_", "total_s")):
            out[f"city_scaling_{what}{big}_over_{small}"] = \
                out[f"city_{big}_{key}"] / out[f"city_{small}_{key}"]
    out["city_reps"] = reps
    return {"metrics": out, "profiles": {"city_cycle": prof}}


def bench_render(quick: bool, seed: int = 0) -> dict:
    from mjrescue.envs import formation_v0

    n = 3 if smoke() else (20 if quick else 60)
    out: dict = {}
    for key, overlays in (("render_fps_640x480", True), ("render_fps_640x480_no_overlays", False)):
        env = formation_v0.parallel_env(render_mode="rgb_array", render_overlays=overlays)
        env.reset(seed=seed)
        frame = env.render_frame()
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            frame = env.render_frame()
        out[key] = n / (time.perf_counter() - t0)
        out[key.replace("render_fps", "render_cpu_ms")] = 1e3 * (time.process_time() - c0) / n
        env.close()
    out.update({"render_width": int(frame.shape[1]), "render_height": int(frame.shape[0]),
                "render_backend_egl": int(os.environ.get("MUJOCO_GL") == "egl")})
    return {"metrics": out, "profiles": {}}
