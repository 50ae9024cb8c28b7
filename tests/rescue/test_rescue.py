"""Rescue city (fire-brigade study): generator, ResQ fire calibration, brigades, behaviours,
envs."""

from __future__ import annotations

import numpy as np
import pytest

from mjrescue.envs.rescue.behaviors import BEHAVIORS, RANDOM_TARGET, behavior_id, select_target
from mjrescue.envs.rescue.fire import FireParams, burn_curve, isolated_building
from mjrescue.envs.rescue.sim import REFILL, RescueConfig, RescueSim
from mjrescue.models.rescue.city import CityConfig, cached_city, generate_city


# ------------------------------------------------------------------ fire calibration
# the reference's *derived* calibration was made with all four walls radiating
FOUR_WALLS = FireParams(closing_wall=True)


def test_isolated_wooden_building_calibration():
    """10 x 10 m, one floor, wood, no water: peak within 25 % of 305 °C around cycle 14,
    burnt out near cycle 95 (reference, *derived*, four radiating walls)."""
    peaks, t_peak, t_out = [], [], []
    for seed in range(5):
        T, F = burn_curve(isolated_building("wood", params=FOUR_WALLS),
                          np.random.default_rng(seed), 200)
        peaks.append(T.max())
        t_peak.append(int(T.argmax()) + 1)
        t_out.append(int(np.flatnonzero(F == 8)[0]) + 1)
        assert F[-1] == 8
    assert 0.75 * 305 <= np.mean(peaks) <= 1.25 * 305
    assert 8 <= np.mean(t_peak) <= 24
    assert 75 <= np.mean(t_out) <= 115


@pytest.mark.parametrize("material", ["steel", "concrete"])
def test_isolated_steel_and_concrete_go_out_by_themselves(material):
    T, F = burn_curve(isolated_building(material, params=FOUR_WALLS),
                      np.random.default_rng(0), 60)
    out = np.flatnonzero(T < 47.0)
    assert len(out) and out[0] < 15, "should drop below ignition within about 10 cycles"
    assert np.all(T[out[0]:] < 47.0)
    assert F[-1] == 5  # extinguished, minor damage (most fuel left)


def test_wall_area_counts_three_walls_as_the_server():
    """``Building.initWalls`` leaves the closing wall out of ``totalWallArea``: a 10 m
    square radiates from 30 m of wall (90 m²), a city building from 2 long + 1 short
    side; less radiation keeps an isolated wooden building hotter."""
    three, four = isolated_building("wood"), isolated_building("wood", params=FOUR_WALLS)
    assert three.wall_area[0] == pytest.approx(90.0)
    assert four.wall_area[0] == pytest.approx(120.0)
    city = cached_city(None, 0)
    from mjrescue.envs.rescue.fire import FireModel

    fm = FireModel.from_city(city)
    np.testing.assert_allclose(fm.wall_area, (4 * city.half_x + 2 * city.half_y) * 3.0)
    peaks = [burn_curve(m, np.random.default_rng(0), 60)[0].max() for m in (three, four)]
    assert peaks[0] > 1.05 * peaks[1]


def test_early_water_saves_the_fuel():
    fm = isolated_building("wood")
    rng = np.random.default_rng(0)
    fm.reset()
    fm.ignite(0)
    for t in range(60):
        if t == 3:
            fm.add_water([0], [2000.0])
        fm.step(rng)
    assert fm.fuel[0] / fm.fuel0[0] > 0.9
    assert fm.fieryness()[0] == 5


def test_fieryness_codes():
    fm = isolated_building("wood")
    assert fm.fieryness()[0] == 0
    fm.add_water([0], [10.0])
    assert fm.fieryness()[0] == 4
    fm.reset()
    fm.ignite(0)
    assert fm.fieryness()[0] == 1
    fm.fuel[0] = 0.5 * fm.fuel0[0]
    assert fm.fieryness()[0] == 2
    fm.fuel[0] = 0.1 * fm.fuel0[0]
    assert fm.fieryness()[0] == 3
    fm.energy[0] = 0.0
    assert fm.fieryness()[0] == 7
    fm.fuel[0] = 0.0
    assert fm.fieryness()[0] == 8


def test_compiled_fieryness_equals_the_reference():
    sim = RescueSim(RescueConfig(n_cycles=120))
    sim.reset(np.random.default_rng(5))
    sim.fire.add_water(np.arange(0, 740, 7), np.full(106, 50.0))
    for _ in range(12):
        sim.run(10)
        np.testing.assert_array_equal(sim.fire.fieryness(), sim.fire.fieryness_reference())
    assert len(set(sim.fire.fieryness().tolist())) >= 4


def test_fire_params_reject_bad_values():
    with pytest.raises(ValueError, match="water_coefficient"):
        FireParams(water_coefficient=0.0)


# ------------------------------------------------------------------ city generator
def test_default_city_is_the_studys_map():
    city = cached_city(None, 0)
    ordinary = city.ordinary
    assert len(ordinary) == 740
    assert (~city.inflammable).sum() == 5  # 4 refuges + the fire station
    floors = np.bincount(city.floors[ordinary], minlength=4)[1:] / 740
    np.testing.assert_allclose(floors, [0.5, 0.25, 0.25], atol=0.06)
    mats = np.bincount(city.material[ordinary], minlength=3) / 740
    np.testing.assert_allclose(mats, [0.75, 0.20, 0.05], atol=0.05)
    assert len(city.scene.agents) == 5
    # every building can be reached with the hose from some road node
    assert city.reach.sum(axis=0).min() >= 1
    # the road graph is connected
    assert np.isfinite(city.node_dist).all()
    # footprints do not overlap
    b = city
    ox = np.abs(b.bx[:, None] - b.bx[None, :]) < (b.half_x[:, None] + b.half_x[None, :])
    oy = np.abs(b.by[:, None] - b.by[None, :]) < (b.half_y[:, None] + b.half_y[None, :])
    overlap = ox & oy
    np.fill_diagonal(overlap, False)
    assert not overlap.any()


def test_generator_is_seeded():
    cfg = CityConfig(n_buildings=60, n_brigades=2)
    a, b, c = generate_city(cfg, 3), generate_city(cfg, 3), generate_city(cfg, 4)
    np.testing.assert_array_equal(a.bx, b.bx)
    np.testing.assert_array_equal(a.floors, b.floors)
    assert not np.array_equal(a.bx, c.bx)
    names = a.scene.element_names
    assert len(names) == len(set(names))


def test_city_config_rejects_bad_values():
    with pytest.raises(ValueError, match="floor_probs"):
        CityConfig(floor_probs=(0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="n_buildings"):
        CityConfig(n_buildings=0)


def test_ray_weights_cast_in_mujoco():
    city = cached_city(None, 0)
    W = city.ray_weights()
    rows = np.asarray(W.sum(axis=1)).ravel()
    assert W.shape == (city.n_buildings, city.n_buildings)
    assert np.all(rows <= 1.0 + 1e-9)
    assert 0.2 < rows[city.ordinary].mean() < 0.7  # about half the rays go into the walls
    assert W.diagonal().sum() == 0
    # the nearest building of a building receives some of its rays
    i = 0
    d = np.hypot(city.bx - city.bx[i], city.by - city.by[i])
    d[i] = np.inf
    assert W[i, int(np.argmin(d))] > 0
    assert city.ray_weights() is W  # cast once per map


def _sha1(*arrays) -> str:
    import hashlib

    h = hashlib.sha1()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _csr_sha1(W) -> str:
    import scipy.sparse as sp

    W = sp.csr_matrix(W, copy=True)
    W.sort_indices()
    return _sha1(W.indptr.astype(np.int64), W.indices.astype(np.int64),
                 W.data.astype(np.float64))


def test_default_map_layers_are_those_recorded_before_the_fast_build():
    """The fire model's inputs (wall-ray shares, air-cell cover) and the roads of the
    default map, bit for bit as the mj_multiRay caster and the dense tables gave them
    (``tests/data/rescue_default_city_fingerprint.json``): the committed rescue results
    stay valid."""
    import json
    from pathlib import Path

    from mjrescue.models.rescue.city import cell_cover

    ref = json.loads((Path(__file__).parents[1] / "data" /
                      "rescue_default_city_fingerprint.json").read_text())
    city = cached_city(None, 0)
    W = city.ray_weights()
    C, shape = cell_cover(city)
    assert W.nnz == ref["ray_weights_nnz"]
    assert _csr_sha1(W) == ref["ray_weights"]
    assert _csr_sha1(C) == ref["cell_cover"] and list(shape) == ref["grid_shape"]
    assert _sha1(city.access_node.astype(np.int64)) == ref["access_node"]
    assert _csr_sha1(city.reach.astype(np.float64)) == ref["reach"]
    assert _sha1(np.asarray(city.node_dist, np.float32)) == ref["node_dist"]
    assert _sha1(np.asarray(city.next_hop, np.int32)) == ref["next_hop"]
    assert city.road_diameter == ref["node_dist_max"]


def test_fast_wall_rays_equal_the_mj_multiray_caster():
    from mjrescue.models.rescue.rays import wall_ray_weights, wall_ray_weights_reference

    city = generate_city(CityConfig(n_buildings=60, n_brigades=1), seed=5)
    model = city.model()[0]
    fast = wall_ray_weights(city, model, seed=3)
    ref = wall_ray_weights_reference(city, model, seed=3)
    assert fast.nnz == ref.nnz > 0
    assert (fast != ref).nnz == 0
    # a shorter reach (the cutoff drops far geoms) still agrees
    fast = wall_ray_weights(city, model, max_distance=15.0, seed=3)
    ref = wall_ray_weights_reference(city, model, max_distance=15.0, seed=3)
    assert (fast != ref).nnz == 0 and fast.nnz < wall_ray_weights(city, model, seed=3).nnz


def test_lazy_road_rows_equal_the_all_pairs_tables():
    from mjrescue.models.rescue.roads import RoadRows, all_pairs, diameter, road_tables

    city = cached_city(None, 0)
    dist, hop = all_pairs(city.graph)
    L, H = road_tables(city.graph, eager_nodes=0)
    assert isinstance(L, RoadRows) and L.shape == dist.shape
    np.testing.assert_array_equal(L[17], dist[17])
    np.testing.assert_array_equal(L[17, [3, 9, 17]], dist[17, [3, 9, 17]])
    np.testing.assert_array_equal(L[np.array([4, 2, 4])], dist[[4, 2, 4]])
    np.testing.assert_array_equal(L[np.array([4, 2]), np.array([1, 5])], dist[[4, 2], [1, 5]])
    assert H[40, 12] == hop[40, 12] and H[40, 40] == 40
    np.testing.assert_array_equal(np.asarray(L), dist)
    np.testing.assert_array_equal(np.asarray(H), hop)
    assert diameter(L, city.node_xy) == diameter(dist, city.node_xy) == float(dist.max())
    with pytest.raises(TypeError, match="integer"):
        L[1.5]


# ------------------------------------------------------------------ brigades
@pytest.fixture(scope="module")
def sim():
    return RescueSim(RescueConfig())


def test_brigade_limits(sim):
    cfg = sim.config
    sim.reset(np.random.default_rng(0), behaviors=[0] * cfg.n_brigades)
    pos = sim.br_node.copy()
    refilled = False
    for _ in range(120):
        before = sim.br_water.copy()
        sim.step_cycle()
        assert np.all(sim.br_sent <= cfg.water_per_cycle + 1e-9)
        assert np.all(sim.br_water <= cfg.tank + 1e-9) and np.all(sim.br_water >= 0)
        gain = sim.br_water - before
        assert np.all(gain <= cfg.refuge_refill + 1e-9)
        refilled |= bool((gain > 0).any())
        # at most 2 x 40 m of road per cycle (budget carry-over of one cycle)
        moved = sim.city.node_dist[pos, sim.br_node]
        assert np.all(moved <= 2 * cfg.speed + 1e-6)
        pos = sim.br_node.copy()
    assert sim.water_used > 0
    assert refilled, "a brigade should have emptied its 7500 tank and refilled"


def test_behaviours_pick_what_they_say(sim):
    sim.reset(np.random.default_rng(1), behaviors=[0] * sim.n_brigades)
    sim.run(40)
    idx = sim.burning_idx
    assert len(idx) > 3
    dist = sim.road_distance(0, idx)
    rng = np.random.default_rng(0)
    assert select_target(sim, 0, behavior_id("nearest"), rng) in idx[dist == dist.min()]
    fa = sim.floor_area[idx]
    assert select_target(sim, 0, behavior_id("biggest"), rng) in idx[fa == fa.max()]
    assert select_target(sim, 0, behavior_id("smallest"), rng) in idx[fa == fa.min()]
    e = sim.fire.energy[idx]
    assert select_target(sim, 0, behavior_id("most-difficult"), rng) == idx[np.argmax(e)]
    assert select_target(sim, 0, behavior_id("easiest"), rng) == idx[np.argmin(e)]
    for b in range(len(BEHAVIORS)):
        assert select_target(sim, 0, b, rng) in idx
    assert select_target(sim, 0, RANDOM_TARGET, rng) in idx
    with pytest.raises(ValueError, match="unknown behaviour"):
        behavior_id("bravest")


def test_refill_goes_to_a_refill_point(sim):
    sim.reset(np.random.default_rng(2))
    sim.br_water[0] = 0.0
    sim.step_cycle()
    assert sim.br_mode[0] == REFILL
    goal = sim.br_goal[0]
    assert goal in set(sim.city.refuge_nodes) | set(sim.city.hydrant_nodes)


def test_server_fire_injury_per_cycle():
    """misc.cfg: in a burning building each cycle adds 5 / 20 / 100 with probability
    0.4 / 0.2 / 0.1 (else nothing), then every damage grows by k d² + l + N(0.1, 0.01);
    HP falls by the rounded total. Nobody is hurt at the start (no collapse)."""
    sim = RescueSim(RescueConfig(n_civilians=4000, n_cycles=5))
    sim.reset(np.random.default_rng(1))
    assert np.all(sim.civ_bury == 0) and np.all(sim.civ_fire == 0)
    b = int(sim.ignited[0])
    sim.civ_building[:] = b
    sim.brigades_on = False
    sim.step_cycle()
    assert sim.is_burning(b)
    d = sim.civ_fire
    for inj, p in ((0.0, 0.3), (5.0, 0.4), (20.0, 0.2), (100.0, 0.1)):
        near = np.abs(d - (inj + 0.00025 * inj ** 2 + 0.03 + 0.1)) < 0.05 if inj else d == 0
        assert abs(near.mean() - p) < 0.03, (inj, near.mean())
    np.testing.assert_array_equal(sim.civ_hp, 10000 - np.round(d))
    assert sim.civ_burned.all()


def test_legacy_civilian_model_kept():
    """Our earlier rule: everyone starts with bury damage in [0, 15); first burn sets the
    fire damage to fire_injury_start, growth without noise."""
    sim = RescueSim(RescueConfig(civilian_model="legacy", n_cycles=5))
    sim.reset(np.random.default_rng(3))
    assert np.all((sim.civ_bury >= 0) & (sim.civ_bury < 15)) and sim.civ_bury.max() > 1
    b = int(sim.ignited[0])
    sim.civ_building[0] = b
    bury0 = sim.civ_bury[0]
    sim.brigades_on = False
    sim.step_cycle()
    assert sim.civ_fire[0] == pytest.approx(100.0)
    assert sim.civ_bury[0] == pytest.approx(bury0 + 0.000035 * bury0 ** 2 + 0.01)
    with pytest.raises(ValueError, match="civilian_model"):
        RescueConfig(civilian_model="bogus")


def test_refill_rules():
    """2010 rules: refuges only. Hydrants (option): the server's rate and one brigade at a
    time, the lower index first (FireBrigade.refillInHydrant)."""
    plain = RescueSim(RescueConfig())
    assert set(plain._refill_nodes) == set(plain.city.refuge_nodes)
    sim = RescueSim(RescueConfig(hydrants=True))
    h = int(sorted(sim._one_at_a_time)[0])
    sim.reset(np.random.default_rng(0))
    sim.br_node[:] = h
    sim.br_mode[:] = REFILL
    sim.br_goal[:] = h
    sim.br_water[:] = 0.0
    sim.step_cycle()
    assert sim.br_water[0] == pytest.approx(400.0)
    np.testing.assert_array_equal(sim.br_water[1:], 0.0)


def test_no_brigade_baseline_and_fixed_scenario():
    sim = RescueSim(RescueConfig(n_cycles=40))
    ign, civ = np.array([5, 50, 500]), np.arange(72)
    sim.reset(np.random.default_rng(0), ignitions=ign, civilians=civ, brigades=False)
    np.testing.assert_array_equal(sim.ignited, ign)
    np.testing.assert_array_equal(sim.civ_building, civ)
    node = sim.br_node.copy()
    sim.run(40)
    np.testing.assert_array_equal(sim.br_node, node)
    assert sim.water_used == 0.0 and len(sim.trace_fiery) == 40
    assert sim.trace_fiery[-1] == sim.metrics()["fiery_buildings"]


def test_snapshot_restore_replays_the_same_future():
    sim = RescueSim(RescueConfig(n_cycles=120))
    sim.reset(np.random.default_rng(4))
    sim.run(30)
    st = sim.snapshot()
    sim.run(40)
    a, e = sim.metrics(), sim.fire.energy.copy()
    sim.restore(st)
    assert sim.cycle == 30
    sim.run(40)
    assert sim.metrics() == a
    np.testing.assert_array_equal(sim.fire.energy, e)


def test_civilians_burn_inside_burning_buildings(sim):
    sim.reset(np.random.default_rng(3))
    b = int(sim.ignited[0])
    sim.civ_building[0] = b
    sim.br_water[:] = 0  # brigades busy refilling
    sim.run(40)
    assert sim.civ_burned[0]
    assert sim.civ_hp[0] < 10000 - 1000


def test_episode_is_seeded(sim):
    out = []
    for _ in range(2):
        sim.reset(np.random.default_rng(9), behaviors=[5] * sim.n_brigades)
        sim.run(60)
        out.append((sim.metrics(), sim.fire.energy.copy()))
    assert out[0][0] == out[1][0]
    np.testing.assert_array_equal(out[0][1], out[1][1])


def test_teams_clear_blockades_and_carry_civilians():
    sim = RescueSim(RescueConfig(teams=True, blockade_prob=0.2))
    sim.reset(np.random.default_rng(0))
    blocked0 = (sim.blocked > 0).sum()
    assert blocked0 > 0
    buried0 = sim.civ_buried.sum()
    # the earthquake (collapse.cfg): buriedness takes the server's values only
    assert buried0 > 0
    assert set(np.unique(sim.civ_buried)) <= {0.0, 20.0, 30.0, 35.0, 60.0, 70.0, 80.0}
    wood = sim.city.material[sim.civ_building] == 0
    hit = sim.brokenness[sim.civ_building] > 0
    assert np.all(sim.civ_buried[wood & hit] > 0)  # wood buries with rate 1
    assert np.all(sim.civ_buried[~hit] == 0)
    sim.run(250)
    assert (sim.blocked > 0).sum() < blocked0
    assert sim.civ_buried.sum() < buried0  # dug out, 1 per ambulance per cycle
    assert sim.civ_saved.sum() > 0


def test_rescue_config_rejects_bad_values():
    with pytest.raises(ValueError, match="tank"):
        RescueConfig(tank=-1.0)
    with pytest.raises(ValueError, match="n_cycles"):
        RescueConfig(n_cycles=0)


# ------------------------------------------------------------------ envs
def test_gym_env_decisions_and_end():
    import gymnasium as gym

    import mjrescue.envs  # noqa: F401

    env = gym.make("mjrescue/RescueCity-v0", n_cycles=30, decision_period=5)
    obs, info = env.reset(seed=0)
    assert info["brigade"] == 0 and info["cycle"] == 0
    steps, total = 0, 0.0
    while True:
        obs, r, term, trunc, info = env.step(steps % 8)
        steps += 1
        total += r
        assert not trunc
        if steps % 5:
            assert info["cycle"] == 5 * (steps // 5)
        if term:
            break
    assert info["cycle"] == 30
    assert steps <= 30  # 6 rounds x 5 brigades at most
    assert total == pytest.approx(-(info["fiery_buildings"] - 3) - 10 * info["burned_civilians"])
    env.close()


def test_parallel_env_rewards_shared():
    from mjrescue.envs import rescue_city_v0

    env = rescue_city_v0.parallel_env(n_cycles=20, n_brigades=3)
    obs, infos = env.reset(seed=2)
    assert sorted(obs) == ["brigade_0", "brigade_1", "brigade_2"]
    before = infos["brigade_0"]
    total = 0.0
    for _ in range(4):  # every brigade gets the round's reward: -1 per newly fire-damaged
        obs, rew, term, trunc, infos = env.step({a: 5 for a in env.agents})  # building,
        after = infos["brigade_0"]                                          # -10 per burn
        want = -(after["fiery_buildings"] - before["fiery_buildings"]) \
            - 10 * (after["burned_civilians"] - before["burned_civilians"])
        assert all(r == pytest.approx(want) for r in rew.values())
        total += want
        before = after
    assert total < 0  # the fire spread: the check above was not 0 == 0 throughout
    assert all(infos[a]["cycle"] == 20 for a in infos)
    assert all(term.values()) and "episode_metrics" in infos["brigade_0"]
    em = infos["brigade_0"]["episode_metrics"]
    assert em["fiery_buildings"] == infos["brigade_0"]["fiery_buildings"]
    assert {"burned_civilians", "alive_civilians", "score_rsl21"} <= set(em)
    with pytest.raises(ValueError, match="valid"):
        rescue_city_v0.parallel_env(bogus=1)


def test_rescue_training_writes_task_metrics_to_metrics_json_and_tensorboard(tmp_path):
    """A tiny ``mjrescue train rescue-ppo`` run: fiery buildings, burned civilians and the
    score reach TensorBoard (``task/*`` from the training episodes, ``eval/*``) and
    ``metrics.json`` (``train_<metric>_mean``, ``eval_<metric>``), all finite."""
    import math

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from mjrescue.train import trainer
    from mjrescue.train.runio import read_json

    cfg = trainer.resolve_config("rescue-ppo", tmp_path, timesteps=600, seed=0,
                                 eval_every=600, checkpoint_every=600, eval_episodes=1,
                                 progress=False,
                                 env_overrides={"n_cycles": 20, "n_buildings": 60,
                                                "n_civilians": 8})
    trainer.train(cfg)
    keys = ("fiery_buildings", "burned_civilians", "score_rsl21")
    m = read_json(tmp_path / "metrics.json")
    for k in keys:
        for name in (f"train_{k}_mean", f"eval_{k}"):
            assert isinstance(m.get(name), float) and math.isfinite(m[name]), name
    (run,) = (tmp_path / "tb").iterdir()
    ea = EventAccumulator(str(run))
    ea.Reload()
    tags = set(ea.Tags()["scalars"])
    for k in keys:
        for tag in (f"task/{k}", f"eval/{k}"):
            assert tag in tags, (tag, sorted(tags))
            vals = [e.value for e in ea.Scalars(tag)]
            assert vals and all(math.isfinite(v) for v in vals), tag
    assert m["train_fiery_buildings_mean"] >= 1  # the ignitions themselves are fiery


def _run_episode(env, seed: int = 3) -> tuple[int, int]:
    """Decision rounds and the last cycle of one whole episode, every brigade on 0."""
    env.reset(seed=seed)
    rounds, cycle = 0, 0
    while env.agents:
        _, _, _, _, infos = env.step({a: 0 for a in env.agents})
        rounds += 1
        cycle = next(iter(infos.values()))["cycle"]
    return rounds, cycle


def test_a_subclass_with_its_own_start_hook_still_runs_whole_episodes():
    """reset() owns the "episode running" state: a subclass whose ``_start`` draws its
    own episodes (as the scenario suite does) and never sets it still plays to the end."""
    from mjrescue.envs.rescue.env import RescueCityParallelEnv

    class OwnStart(RescueCityParallelEnv):
        def _start(self, rng):
            self.sim.reset(rng)
            m = self.sim.metrics()
            self._fiery_prev, self._burnt_prev = m["fiery_buildings"], m["burned_civilians"]

    env = OwnStart()
    rounds, cycle = _run_episode(env)
    assert cycle == env.config.n_cycles, (rounds, cycle)
    assert rounds > 1
    base = RescueCityParallelEnv()
    assert _run_episode(base) == (rounds, cycle)


def test_a_suite_training_episode_lasts_the_whole_run():
    from mjrescue.envs.rescue.scenarios import draw_scenario
    from mjrescue.train.reports.rescue_trials import suite_env

    cfg = RescueConfig()
    sim = RescueSim(cfg)
    env = suite_env(cfg, [draw_scenario(sim, i, suite_seed=5) for i in range(2)])
    rounds, cycle = _run_episode(env)
    assert cycle == cfg.n_cycles == 300
    assert len(env.episode_log) == 1
