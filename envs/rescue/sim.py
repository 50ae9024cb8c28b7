"""The rescue city simulation: ResQ fire, civilians and fire brigades, cycle by cycle.

:class:`RescueSim` is the library layer under ``mjrescue/RescueCity-v0`` and
``rescue_city_v0``; reports drive it directly. One cycle (60 s of RoboCup Rescue
time) runs, in order:

1. **brigades** (each in index order): a brigade whose tank holds less than one
   cycle's water drives to the refill point where its tank is full soonest (driving
   time plus filling time) and refills there until full. The 2010 rules (default):
   refuges only, 500 per cycle. With ``hydrants=True`` (later servers) hydrants too,
   at the server's rate (``resq-fire.water_hydrant_refill_rate: 400`` in
   ``maps/*/config/resq-fire.cfg``) and one brigade at a time: in
   ``firesimulator/world/FireBrigade.java``, ``refillInHydrant`` refills a brigade only
   if no brigade with a lower id stands on the same hydrant. Otherwise, if its target no longer
   burns it picks a new one with its current behaviour
   (:mod:`mjrescue.envs.rescue.behaviors`); a brigade within hose reach (50 m from the
   building centre) of its target sends ``min(500, tank)`` water to it, else it
   drives ``speed`` metres (40 per cycle) along the shortest road path toward the
   nearest road node within reach;
2. **police** and **ambulances** when ``teams`` is on (below);
3. **fire**: :class:`mjrescue.envs.rescue.fire.FireModel` (burn, cool, air, exchange,
   cool), water sent in step 1 is applied first;
4. **civilians** (``civilian_model="server"``, the RCRS misc simulator): each has HP
   10000 and three damages (fire, bury, collapse; ``modules/misc/src/misc/HumanAttributes.java``).
   Every cycle, in the order of ``MiscSimulator.processCommands``:

   - *fire injury* (``MiscSimulator.processBurningBuildings``, which today's server
     ships commented out; the study counts burnt civilians, so it is on here): a
     civilian inside a burning building (fieryness 1-3) is *burnt* and draws an
     injury from ``misc.injury.fire.*`` of ``maps/*/config/misc.cfg`` (every material
     and degree: slight 0.4, serious 0.2, critical 0.1, else none) adding
     ``misc.injury.fire.slight/serious/critical`` = 5 / 20 / 100 to its fire damage
     (``MiscParameters.getFireDamage``);
   - *progression* (``DamageType.progress``): every damage ``d > 0`` becomes
     ``d + k d² + l + N(0.1, 0.01)`` with ``(k, l)`` fire (0.00025, 0.03), bury
     (0.000035, 0.01), collapse (0.00025, 0.01) (``misc.injury.*.k/l/noise``);
   - HP falls by the rounded total (``HumanAttributes.getTotalDamage``); HP 0 is
     death. A civilian in a refuge takes no further damage.

   Bury and collapse damage come only from a collapse (``teams=True``, below); without
   one, civilians start unhurt. ``civilian_model="legacy"`` keeps our earlier rule: a
   bury damage drawn uniform in [0, 15) for everyone at the start, a fire damage set
   to ``fire_injury_start`` (100) when first burnt, growth without noise.

**Teams** (``teams=True``; RoboCup Rescue has them, the study names them as future
work): at cycle 0 the earthquake collapses buildings as the server's collapse
simulator does (``maps/*/config/collapse.cfg``: per material the probabilities of
destroyed / severe / moderate / slight / none, wood 0.2 / 0.15 / 0.15 / 0.1 / 0.4,
steel 0.2 each, concrete 0.35 / 0.25 / 0.2 / 0.1 / 0.1; brokenness ``N(100 / 75 / 50 /
25, 5)``). A civilian in a collapsed building (``MiscSimulator.processBrokenBuildings``)
is buried with the probability ``misc.buriedness.<material>.<degree>.rate`` (wood 1,
steel and concrete 0.008; degrees partial 1-25, half 26-50, all 51-100 of
brokenness, ``MiscParameters.BrokennessDegree``) to the buriedness
``misc.buriedness.<material>.<degree>.value`` (wood 20 / 30 / 60, steel 20 / 35 / 70,
concrete 35 / 60 / 80) and draws a bury injury (slight 0.4, serious 0.5, critical
0.1: 3 / 15 / 100); every civilian there draws a collapse injury (wood 0.5 / 0.3 /
0.02, steel and concrete 0.1 / 0.03 / 0.005: 2 / 10 / 10000). Roads carry blockades (each road node starts blocked with probability
``blockade_prob``, a blockade of ``blockade_area`` m²); brigades and ambulances
route around blocked nodes (routes recomputed with Dijkstra when one is cleared).
Police force ``p`` drives to the blocked node minimising (its distance to brigade
``p mod n_brigades`` + its own distance) and clears 15 m² per cycle there (RCRS:
within 10 m). Ambulances dig buried civilians out (buriedness -1 per ambulance
per cycle at the building, ``MiscSimulator`` ``AKRescue``), then carry them (one at a
time; only unburied civilians load, ``AKLoad``) out of buildings that are not burnt
out to the nearest refuge (refuges have beds; a full refuge sends them on);
a civilian in a refuge takes no further damage. Without teams (the study's
set-up) no road is blocked and civilians stay where they are.

All randomness comes from the generator passed to :meth:`RescueSim.reset`.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from mjrescue.envs.rescue.behaviors import RANDOM_TARGET, select_target
from mjrescue.models.rescue.city import CityConfig, cached_city

from .fire import FireModel, FireParams

LEGACY_FACTOR = np.array([1.0, 0.66, 0.33, 0.0, 0.9, 0.75, 0.5, 0.25, 0.0])
"""Legacy score factor per fieryness 0-8."""

# The RCRS misc simulator's constants (``maps/*/config/misc.cfg``, the same in every
# map of roborescue/rcrs-server) and collapse simulator's (``maps/*/config/collapse.cfg``).
FIRE_INJURY_P = np.cumsum([0.4, 0.2, 0.1])
"""``misc.injury.fire.<material>.<degree>.slight/serious/critical`` (cumulative)."""
FIRE_INJURY = np.array([5.0, 20.0, 100.0])
"""``misc.injury.fire.slight/serious/critical``: damage added per injury."""
DAMAGE_KL = {"civ_fire": (0.00025, 0.03), "civ_bury": (0.000035, 0.01),
             "civ_collapse": (0.00025, 0.01)}
"""``misc.injury.<fire|bury|collapse>.k`` and ``.l`` of ``DamageType.progress``."""
DAMAGE_NOISE = (0.1, 0.01)
"""``misc.injury.*.noise.mean`` / ``.sd``."""
COLLAPSE_P = np.array([[0.2, 0.15, 0.15, 0.1, 0.4],     # wood
                       [0.2, 0.2, 0.2, 0.2, 0.2],       # steel
                       [0.35, 0.25, 0.2, 0.1, 0.1]])    # concrete
"""``collapse.<material>.p-destroyed/p-severe/p-moderate/p-slight/p-none``."""
BURY_RATE = np.array([[0, 1, 1, 1], [0, 0.008, 0.008, 0.008], [0, 0.008, 0.008, 0.008]])
"""``misc.buriedness.<material>.<none|partial|half|all>.rate``."""
BURIEDNESS = np.array([[0, 20, 30, 60], [0, 20, 35, 70], [0, 35, 60, 80]], dtype=float)
"""``misc.buriedness.<material>.<none|partial|half|all>.value``."""
COLLAPSE_INJURY_P = np.array([[0.5, 0.3, 0.02], [0.1, 0.03, 0.005], [0.1, 0.03, 0.005]])
"""``misc.injury.collapse.<material>.<degree>.slight/serious/critical`` (degrees alike)."""


#: Upper limits of :class:`RescueConfig` (memory and time of one env stay sane).
RESCUE_LIMITS = {"n_buildings": 5000, "n_refuges": 100, "n_hydrants": 500, "n_brigades": 50,
                 "n_police": 50, "n_ambulances": 50, "n_civilians": 10_000,
                 "n_cycles": 100_000, "render_width": 4096, "render_height": 4096}


@dataclass(frozen=True)
class RescueConfig:
    """One rescue-city task. Defaults: the BonabRescue 2010 study's map.

    Limits (a ``ValueError`` names the field beyond them; :data:`RESCUE_LIMITS`):
    ``n_buildings`` <= 5000, ``n_refuges`` <= 100, ``n_hydrants`` <= 500,
    ``n_brigades`` / ``n_police`` / ``n_ambulances`` <= 50, ``n_civilians`` <= 10 000,
    ``n_cycles`` <= 100 000, frames <= 4096 px a side.
    """

    #: fields that change the map (each new map costs seconds to build): left out of
    #: the random-config property test
    hypothesis_skip: ClassVar[tuple[str, ...]] = ("n_buildings", "map_seed", "n_refuges",
                                                  "map")
    #: fields a RoboCup Rescue map decides (:meth:`for_map` fills them in)
    map_fields: ClassVar[tuple[str, ...]] = ("n_buildings", "n_refuges", "n_hydrants")

    n_buildings: int = 740
    """Ordinary buildings on the map."""
    n_civilians: int = 72
    """Civilians, placed in random ordinary buildings each episode."""
    n_ignitions: int = 3
    """Buildings set on fire at cycle 0 (the study: 3; online phase 4)."""
    n_brigades: int = 5
    """Fire brigades (the study: 5; online phase 10)."""
    n_cycles: int = 300
    """Episode length in cycles."""
    map_seed: int = 0
    """Seed of the city generator (the map is fixed per task; ignitions and
    civilians are drawn per episode). With ``map``: the seed of the floors and
    building codes the server draws (``gis.map.*-placement.random``) and of the
    radiation rays."""
    map: str | None = None
    """A RoboCup Rescue map folder (``rcrs-server/maps/kobe``: ``map/map.gml``,
    ``map/scenario.xml``, ``config/*.cfg``) instead of the generated city
    (:mod:`mjrescue.models.rescue.map_city`). Build the config with
    :meth:`RescueConfig.for_map` (or pass ``map=`` to the envs), which takes the
    map's water settings, counts and start positions; the map's scenario civilians
    (and fires, where it has them) start every episode."""
    decision_period: int = 5
    """Cycles between two behaviour decisions of a brigade."""
    tank: float = 7500.0
    """Water tank of a brigade (2010-era RCRS default)."""
    water_per_cycle: float = 500.0
    """Most water one brigade sends per cycle."""
    refuge_refill: float = 500.0
    """Refill per cycle at a refuge (2010-era RCRS default)."""
    hydrants: bool = False
    """Brigades may refill at hydrants too (later servers; the 2010 rules have none)."""
    hydrant_refill: float = 400.0
    """Refill per cycle at a hydrant (``resq-fire.water_hydrant_refill_rate`` of the
    server's ``maps/*/config/resq-fire.cfg``), one brigade per hydrant at a time."""
    speed: float = 40.0
    """Metres driven per cycle (RCRS: about 0.7 m/s over 60 s)."""
    hose_reach: float = 50.0
    """Largest distance from a brigade to the building centre it waters, metres."""
    fire_injury: bool = True
    """Civilians inside burning buildings are hurt (RCRS has it off; the study counts burns)."""
    fire_injury_start: float = 100.0
    """``civilian_model="legacy"``: fire damage of a civilian when first burnt."""
    civilian_model: str = "server"
    """``"server"``: the RCRS misc simulator's damage (random per-cycle fire injuries,
    noisy progression, bury damage only after a collapse); ``"legacy"``: our earlier
    rule (see the module docstring)."""
    teams: bool = False
    """Add police forces (road blockades) and ambulances (carry civilians to refuges)."""
    n_police: int = 4
    """Police forces when ``teams`` is on."""
    n_ambulances: int = 4
    """Ambulance teams when ``teams`` is on."""
    blockade_prob: float = 0.1
    """Share of road nodes blocked at the start when ``teams`` is on."""
    blockade_area: float = 60.0
    """Blockade size, m² (police clear 15 m² per cycle)."""
    n_refuges: int = 4
    """Refuges on the map."""
    n_hydrants: int = 12
    """Hydrants on the map."""
    building_penalty: float = 1.0
    """Env reward: minus this per building newly damaged by fire."""
    civilian_penalty: float = 10.0
    """Env reward: minus this per civilian newly burnt."""
    render_width: int = 640
    """Width of ``rgb_array`` frames, pixels."""
    render_height: int = 480
    """Height of ``rgb_array`` frames, pixels."""

    def __post_init__(self) -> None:
        for name in ("n_buildings", "n_ignitions", "n_brigades", "n_cycles", "decision_period"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"RescueConfig.{name} must be an integer >= 1, got {v!r}")
        for name in ("n_civilians", "n_police", "n_ambulances", "n_hydrants", "map_seed"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
                raise ValueError(f"RescueConfig.{name} must be an integer >= 0, got {v!r}")
        if not isinstance(self.n_refuges, (int, np.integer)) or self.n_refuges < 1:
            raise ValueError("RescueConfig.n_refuges must be >= 1")
        for name, hi in RESCUE_LIMITS.items():
            if getattr(self, name) > hi:
                raise ValueError(f"RescueConfig.{name} must be <= {hi}, got "
                                 f"{getattr(self, name)!r}")
        if self.n_ignitions > self.n_buildings:
            raise ValueError("RescueConfig.n_ignitions must be <= n_buildings")
        for name in ("tank", "water_per_cycle", "refuge_refill", "hydrant_refill", "speed",
                     "hose_reach", "blockade_area"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"RescueConfig.{name} must be a finite number > 0, got {v!r}")
        if not (0.0 <= self.fire_injury_start and np.isfinite(self.fire_injury_start)):
            raise ValueError("RescueConfig.fire_injury_start must be >= 0")
        for name in ("building_penalty", "civilian_penalty"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"RescueConfig.{name} must be a finite number >= 0, got {v!r}")
        for name in ("render_width", "render_height"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 16:
                raise ValueError(f"RescueConfig.{name} must be an integer >= 16, got {v!r}")
        if self.civilian_model not in ("server", "legacy"):
            raise ValueError("RescueConfig.civilian_model must be 'server' or 'legacy', "
                             f"got {self.civilian_model!r}")
        if not (0.0 <= self.blockade_prob <= 1.0):
            raise ValueError("RescueConfig.blockade_prob must be in [0, 1]")

    @classmethod
    def for_map(cls, map: str, **overrides) -> RescueConfig:
        """The task on a RoboCup Rescue map folder: the map's settings
        (:func:`mjrescue.models.rescue.map_city.map_task_values`: tank, water per cycle,
        refill rates, hose reach from ``config/resq-fire.cfg``; buildings, refuges,
        hydrants, civilians, brigades, police, ambulances and fires from the
        scenario), then ``overrides``."""
        from mjrescue.models.rescue.map_city import map_task_values

        values = map_task_values(map)
        values.update(overrides)
        values["map"] = str(map)
        return cls(**values)

    @property
    def city_config(self) -> CityConfig:
        return CityConfig(n_buildings=self.n_buildings, n_refuges=self.n_refuges,
                          n_hydrants=self.n_hydrants, n_brigades=self.n_brigades,
                          hose_reach=self.hose_reach)


def make_rescue_config(config: RescueConfig | None = None, /, **kwargs) -> RescueConfig:
    """:func:`~mjrescue.envs.config.make_config` for the rescue city: with ``map=`` (and
    no base ``config``) the map's own settings come first (:meth:`RescueConfig.for_map`),
    the other keyword arguments over them."""
    from ..config import make_config

    if config is None and kwargs.get("map"):
        from mjrescue.models.rescue.map_city import map_task_values

        kwargs = {**map_task_values(kwargs["map"]), **kwargs}
    return make_config(RescueConfig, config, **kwargs)


# brigade modes
FIGHT, REFILL = 0, 1


class RescueSim:
    """Fire, civilians and brigades on one map (see the module docstring).

    Brigade state arrays (length ``n_brigades``): ``br_node`` (road node),
    ``br_water``, ``br_target`` (building or -1), ``br_behavior``, ``br_mode``.
    Civilians: ``civ_building`` (-1 once in a refuge), ``civ_hp``, ``civ_burned``.
    """

    def __init__(self, config: RescueConfig | None = None, fire_params: FireParams | None = None):
        self.config = cfg = config or RescueConfig()
        if cfg.map:
            from mjrescue.models.rescue.map_city import cached_map_city

            self.city = cached_map_city(cfg.map, n_brigades=cfg.n_brigades,
                                        hose_reach=cfg.hose_reach, seed=cfg.map_seed)
            for name in RescueConfig.map_fields:
                if getattr(cfg, name) != self.city.task_values[name]:
                    raise ValueError(
                        f"RescueConfig.{name}={getattr(cfg, name)} but the map {cfg.map} has "
                        f"{self.city.task_values[name]}; build the config with "
                        "RescueConfig.for_map(path, ...) (or pass map= to the env)")
            if fire_params is None:
                fire_params = FireParams(**self.city.fire_values)
        else:
            self.city = cached_city(cfg.city_config, cfg.map_seed)
        self.fire = FireModel.from_city(self.city, fire_params)
        self.weights = self.city.ray_weights().tocsr()
        self.n_brigades = cfg.n_brigades
        self.floor_area = self.city.area * self.city.floors
        self.ordinary = self.city.ordinary
        self.mean_floor_area = float(self.floor_area[self.ordinary].mean())
        hydrant_nodes = self.city.hydrant_nodes if cfg.hydrants else np.zeros(0, np.int64)
        refill_nodes = np.r_[self.city.refuge_nodes, hydrant_nodes]
        self._refill_nodes = refill_nodes.astype(np.int64)
        self._refill_rate = np.r_[np.full(len(self.city.refuge_nodes), cfg.refuge_refill),
                                  np.full(len(hydrant_nodes), cfg.hydrant_refill)]
        self._rate_at = {}
        for v, r in zip(self._refill_nodes, self._refill_rate):
            self._rate_at[int(v)] = max(self._rate_at.get(int(v), 0.0), float(r))
        # nodes where only one brigade refills at a time (hydrants that are not refuges)
        self._one_at_a_time = set(int(v) for v in hydrant_nodes) - set(
            int(v) for v in self.city.refuge_nodes)
        reach = self.city.reach  # csr, sorted: the buildings in hose reach of each node
        self._reach = [frozenset(reach.indices[reach.indptr[v]:reach.indptr[v + 1]].tolist())
                       for v in range(reach.shape[0])]
        self.rng = np.random.default_rng(0)

    @functools.cached_property
    def weights_dense(self) -> np.ndarray:
        """``weights`` as a dense array (built when first read: ``n_buildings`` squared)."""
        return self.weights.toarray()

    # -- episode ----------------------------------------------------------------
    def reset(self, rng: np.random.Generator, behaviors=None, ignitions=None, civilians=None,
              brigades: bool = True) -> None:
        """A new episode. ``ignitions`` / ``civilians`` (building indices) fix the
        scenario (else drawn from ``rng``); ``brigades=False`` leaves the brigades at the
        station (the no-brigade baseline of a scenario)."""
        cfg, city = self.config, self.city
        self.rng = rng
        self.cycle = 0
        self.brigades_on = bool(brigades)
        self.fire.reset()
        if ignitions is None:
            ignitions = city.scenario_ignitions(cfg.n_ignitions)
        if ignitions is None:
            self.ignited = rng.choice(self.ordinary, size=cfg.n_ignitions, replace=False)
        else:
            self.ignited = np.asarray(ignitions, dtype=np.int64).copy()
        self.fire.ignite(self.ignited)
        n = cfg.n_brigades
        self.br_node = city.start_nodes("firebrigade", n)
        self.br_budget = np.zeros(n)
        self.br_water = np.full(n, cfg.tank)
        self.br_target = np.full(n, -1, dtype=np.int64)
        self.br_goal = np.full(n, -1, dtype=np.int64)  # road node driven to
        self.br_behavior = np.zeros(n, dtype=np.int64) if behaviors is None else \
            np.asarray(behaviors, dtype=np.int64).copy()
        self.br_mode = np.full(n, FIGHT, dtype=np.int64)
        self.br_sent = np.zeros(n)  # water sent during the current cycle
        self.water_used = 0.0
        m = cfg.n_civilians
        if civilians is None:
            civilians = city.scenario_civilians(m)
        if civilians is None:
            self.civ_building = rng.choice(self.ordinary, size=m, replace=True).astype(np.int64)
        else:
            self.civ_building = np.asarray(civilians, dtype=np.int64).copy()
            if len(self.civ_building) != m:
                raise ValueError(f"civilians: {m} buildings expected, got {len(civilians)}")
        self.civ_hp = np.full(m, 10000.0)
        legacy = cfg.civilian_model == "legacy"
        self.civ_bury = rng.uniform(0.0, 15.0, size=m) if legacy else np.zeros(m)
        self.civ_fire = np.zeros(m)
        self.civ_collapse = np.zeros(m)
        self.civ_buried = np.zeros(m)  # buriedness (cycles of one ambulance's digging)
        self.brokenness = np.zeros(city.n_buildings)
        self.civ_burned = np.zeros(m, dtype=bool)
        self.civ_saved = np.zeros(m, dtype=bool)
        self.blocked = np.zeros(len(city.node_xy))
        if cfg.teams:
            self._reset_teams(rng)
        self._n_blocked = int((self.blocked > 0).sum())
        self._routes = {}
        self._refresh()
        self.trace_fiery = []  # fiery (fire-damaged) ordinary buildings after each cycle
        self.trace_burning = []

    def cached(self, key: str, fn):
        """``fn()`` computed once per cycle (behaviour scores over the burning buildings)."""
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    def _refresh(self) -> None:
        self._metrics = None
        self._cache = {}
        self.fieryness = self.fire.fieryness()
        self.burning_idx = np.flatnonzero((self.fieryness >= 1) & (self.fieryness <= 3))

    def is_burning(self, b: int) -> bool:
        return 1 <= self.fieryness[b] <= 3

    def road_distance(self, brigade: int, idx: np.ndarray) -> np.ndarray:
        """Road distance (m) from ``brigade`` to the access nodes of buildings ``idx``."""
        return self.city.node_dist[self.br_node[brigade]][self.city.access_node[idx]]

    def burning_distance(self, brigade: int) -> np.ndarray:
        """:meth:`road_distance` to every burning building (cached per cycle and node)."""
        node = int(self.br_node[brigade])
        return self.cached(("dist", node), lambda: self.road_distance(brigade, self.burning_idx))

    # -- behaviours --------------------------------------------------------------
    def set_behavior(self, brigade: int, behavior: int, retarget: bool = True) -> None:
        """Give ``brigade`` a behaviour; it re-picks its target now (if fighting)."""
        if not (0 <= behavior <= RANDOM_TARGET):
            raise ValueError(f"behavior must be in 0..{RANDOM_TARGET}, got {behavior}")
        self.br_behavior[brigade] = behavior
        if retarget and self.br_mode[brigade] == FIGHT:
            self._retarget(brigade)

    def _retarget(self, k: int) -> None:
        t = select_target(self, k, int(self.br_behavior[k]), self.rng)
        self.br_target[k] = t
        self.br_goal[k] = -1 if t < 0 else self.city.attack_node(t, int(self.br_node[k]))

    # -- one cycle ----------------------------------------------------------------
    def step_cycle(self) -> None:
        cfg = self.config
        self.br_sent[:] = 0.0
        if self.brigades_on:
            for k in range(self.n_brigades):
                self._brigade(k)
        if cfg.teams:
            self._teams()
        self.fire.step(self.rng)
        self._refresh()
        self._civilians()
        self._metrics = None
        self._cache = {}
        self.cycle += 1
        f = self.fieryness[self.ordinary]
        self.trace_fiery.append(int(((f >= 1) & (f != 4)).sum()))
        self.trace_burning.append(int(((f >= 1) & (f <= 3)).sum()))

    def run(self, n_cycles: int) -> None:
        for _ in range(n_cycles):
            if self.cycle >= self.config.n_cycles:
                break
            self.step_cycle()

    @property
    def done(self) -> bool:
        return self.cycle >= self.config.n_cycles

    def _brigade(self, k: int) -> None:
        cfg = self.config
        here = int(self.br_node[k])
        if self.br_mode[k] == FIGHT and self.br_water[k] < min(cfg.water_per_cycle, cfg.tank):
            self.br_mode[k] = REFILL
            # the refill point that fills the tank soonest: drive there, then refill
            need = cfg.tank - self.br_water[k]
            cost = self.city.node_dist[here, self._refill_nodes] / cfg.speed \
                + need / self._refill_rate
            self.br_goal[k] = int(self._refill_nodes[int(np.argmin(cost))])
        if self.br_mode[k] == REFILL:
            goal = int(self.br_goal[k])
            if here == goal:
                if here in self._one_at_a_time and np.any(self.br_node[:k] == here):
                    return  # a brigade with a lower id refills at this hydrant first
                self.br_water[k] = min(cfg.tank, self.br_water[k] + self._rate_at.get(here, 0.0))
                if self.br_water[k] >= cfg.tank:
                    self.br_mode[k] = FIGHT
                    self.br_target[k] = -1
                return
            self._drive(k, goal)
            return
        t = int(self.br_target[k])
        if t < 0 or not self.is_burning(t):
            self._retarget(k)
            t = int(self.br_target[k])
            if t < 0:
                return
        if t in self._reach[here]:
            q = min(cfg.water_per_cycle, self.br_water[k])
            self.fire.add_water([t], [q])
            self.br_water[k] -= q
            self.br_sent[k] = q
            self.water_used += q
            return
        self._drive(k, int(self.br_goal[k]))

    def _drive(self, k: int, goal: int) -> None:
        self._move(self.br_node, self.br_budget, k, goal, through_blocks=False)

    def _next_hop(self, goal: int, here: int, through_blocks: bool) -> int:
        """Next road node from ``here`` toward ``goal`` (-1: no way). Routes avoid blocked
        nodes unless ``through_blocks``; they are recomputed when a blockade is cleared."""
        if through_blocks or not self._n_blocked:
            return int(self.city.next_hop[goal, here])
        pred = self._routes.get(goal)
        if pred is None:
            from scipy.sparse import csgraph

            open_ = (self.blocked <= 0).astype(float)
            open_[goal] = 1.0
            G = self.city.graph.multiply(open_[None, :]).tocsr()  # u -> v only into open v
            _, pred = csgraph.dijkstra(G.T.tocsr(), directed=True, indices=goal,
                                       return_predecessors=True)
            self._routes[goal] = pred
        return int(pred[here]) if here != goal else goal

    def _civilians(self) -> None:
        if self.config.civilian_model == "legacy":
            self._civilians_legacy()
            return
        rng = self.rng
        m = len(self.civ_hp)
        alive = self.civ_hp > 0
        hurt = alive & ~self.civ_saved
        inside = self.civ_building >= 0
        if self.config.fire_injury:
            f = self.fieryness[np.where(inside, self.civ_building, 0)]
            now = hurt & inside & (f >= 1) & (f <= 3)
            self.civ_burned |= now
            u = rng.random(m)
            # misc.cfg misc.injury.fire.<material>.<degree>.slight/serious/critical
            inj = np.where(u < FIRE_INJURY_P[0], FIRE_INJURY[0],
                           np.where(u < FIRE_INJURY_P[1], FIRE_INJURY[1],
                                    np.where(u < FIRE_INJURY_P[2], FIRE_INJURY[2], 0.0)))
            self.civ_fire = self.civ_fire + np.where(now, inj, 0.0)
        noise = rng.normal(DAMAGE_NOISE[0], DAMAGE_NOISE[1], size=(3, m))
        total = np.zeros(m)
        for i, (name, (k, l)) in enumerate(DAMAGE_KL.items()):
            d = getattr(self, name)
            grow = hurt & (d > 0)
            d = np.where(grow, d + k * d * d + l + noise[i], d)
            setattr(self, name, d)
            total += d
        self.civ_hp = np.where(hurt, np.maximum(0.0, self.civ_hp - np.round(total)), self.civ_hp)

    def _collapse(self, rng: np.random.Generator) -> None:
        """The earthquake at cycle 0 (``teams=True``): see the module docstring."""
        city = self.city
        nb = city.n_buildings
        mat = city.material
        u = rng.random(nb)
        cum = np.cumsum(COLLAPSE_P[mat], axis=1)  # destroyed, severe, moderate, slight, none
        deg = (u[:, None] >= cum).sum(axis=1)  # 0 destroyed .. 4 none
        mean = np.array([100.0, 75.0, 50.0, 25.0, 0.0])[np.minimum(deg, 4)]
        broken = np.where(deg < 4, np.clip(rng.normal(mean, 5.0), 0.0, 100.0), 0.0)
        broken[~city.inflammable] = 0.0  # refuges and the station stand
        self.brokenness = broken
        inside = self.civ_building >= 0  # a map's civilians on roads: no collapse
        b = np.maximum(self.civ_building, 0)
        br = np.where(inside, np.round(broken[b]), 0.0)
        degree = np.where(br <= 0, 0, np.where(br <= 25, 1, np.where(br <= 50, 2, 3)))
        m = len(b)
        cm = mat[b]
        hit = degree > 0
        bury = hit & (rng.random(m) < BURY_RATE[cm, degree])
        self.civ_buried = np.where(bury, BURIEDNESS[cm, degree], 0.0).astype(float)
        u = rng.random(m)
        bury_inj = np.where(u < 0.4, 3.0, np.where(u < 0.9, 15.0, np.where(u < 1.0, 100.0, 0.0)))
        self.civ_bury = np.where(bury, bury_inj, 0.0)
        u = rng.random(m)
        p = COLLAPSE_INJURY_P[cm]
        c = np.cumsum(p, axis=1)
        col = np.where(u < c[:, 0], 2.0, np.where(u < c[:, 1], 10.0,
                                                  np.where(u < c[:, 2], 10000.0, 0.0)))
        self.civ_collapse = np.where(hit, col, 0.0)

    def _civilians_legacy(self) -> None:
        cfg = self.config
        alive = self.civ_hp > 0
        inside = self.civ_building >= 0
        self.civ_bury = np.where(alive & ~self.civ_saved,
                                 self.civ_bury + 0.000035 * self.civ_bury ** 2 + 0.01,
                                 self.civ_bury)
        if cfg.fire_injury:
            b = np.where(inside, self.civ_building, 0)
            f = self.fieryness[b]
            now = alive & inside & (f >= 1) & (f <= 3)
            start = now & (self.civ_fire <= 0)
            self.civ_burned |= now
            grow = alive & (self.civ_fire > 0) & ~self.civ_saved
            self.civ_fire = np.where(grow, self.civ_fire + 0.00025 * self.civ_fire ** 2 + 0.03,
                                     self.civ_fire)
            self.civ_fire = np.where(start, max(cfg.fire_injury_start, 1e-6), self.civ_fire)
        hurt = alive & ~self.civ_saved
        self.civ_hp = np.where(hurt, np.maximum(0.0, self.civ_hp - self.civ_bury - self.civ_fire),
                               self.civ_hp)

    # -- teams (police, ambulances) --------------------------------------------------
    def _reset_teams(self, rng: np.random.Generator) -> None:
        cfg, city = self.config, self.city
        nn = len(city.node_xy)
        keep = np.zeros(nn, dtype=bool)
        keep[city.refuge_nodes] = True
        keep[city.station_node] = True
        keep[city.hydrant_nodes] = True
        block = (rng.random(nn) < cfg.blockade_prob) & ~keep & city.blockable
        self.blocked = np.where(block, cfg.blockade_area, 0.0)
        if cfg.civilian_model == "server":
            self._collapse(rng)
        self.po_node = city.start_nodes("policeforce", cfg.n_police)
        self.po_budget = np.zeros(cfg.n_police)
        self.am_node = city.start_nodes("ambulanceteam", cfg.n_ambulances)
        self.am_budget = np.zeros(cfg.n_ambulances)
        self.am_carry = np.full(cfg.n_ambulances, -1, dtype=np.int64)
        self.refuge_load = np.zeros(len(city.refuge_nodes), dtype=np.int64)
        self.refuge_beds = np.array([r.beds for r in city.scene.refuges], dtype=np.int64)

    def _move(self, node: np.ndarray, budget: np.ndarray, k: int, goal: int,
              through_blocks: bool) -> None:
        """Drive agent ``k`` up to ``speed`` metres (plus one cycle's carry) toward ``goal``."""
        city = self.city
        budget[k] = min(budget[k] + self.config.speed, 2 * self.config.speed)
        here = int(node[k])
        while here != goal:
            nxt = self._next_hop(goal, here, through_blocks)
            if nxt < 0 or (not through_blocks and self.blocked[nxt] > 0 and nxt != goal):
                break
            step = float(city.node_dist[here, nxt])
            if step > budget[k]:
                break
            budget[k] -= step
            here = nxt
            if through_blocks and self.blocked[here] > 0:  # police stop to clear it
                break
        node[k] = here
        if here == goal:
            budget[k] = 0.0

    def _teams(self) -> None:
        cfg, city = self.config, self.city
        # police: clear the blockade nearest to (their paired brigade + themselves), 15 m²
        # per cycle
        blocked = np.flatnonzero(self.blocked > 0)
        for k in range(cfg.n_police):
            here = int(self.po_node[k])
            if self.blocked[here] > 0:
                self.blocked[here] = max(0.0, self.blocked[here] - 15.0)
                if self.blocked[here] <= 0:  # cleared: routes change
                    self._n_blocked -= 1
                    self._routes = {}
                continue
            if len(blocked) == 0:
                continue
            ref = self.br_node[k % self.n_brigades]
            goal = int(blocked[np.argmin(city.node_dist[ref, blocked] + city.node_dist[here, blocked])])
            self._move(self.po_node, self.po_budget, k, goal, through_blocks=True)
        # ambulances: fetch the civilian in most danger and carry them to a refuge
        for k in range(cfg.n_ambulances):
            here = int(self.am_node[k])
            c = int(self.am_carry[k])
            if c >= 0:
                free = np.flatnonzero(self.refuge_load < self.refuge_beds)
                if len(free) == 0:
                    continue
                nodes = city.refuge_nodes[free]
                r = int(free[np.argmin(city.node_dist[here, nodes])])
                goal = int(city.refuge_nodes[r])
                if here == goal:
                    self.civ_saved[c] = True
                    self.refuge_load[r] += 1
                    self.am_carry[k] = -1
                else:
                    self._move(self.am_node, self.am_budget, k, goal, through_blocks=False)
                continue
            taken = set(int(v) for v in self.am_carry if v >= 0)
            waiting = [i for i in np.flatnonzero((self.civ_hp > 0) & (self.civ_building >= 0))
                       if i not in taken and self.fieryness[self.civ_building[i]] < 8]
            if not waiting:
                continue
            waiting = np.asarray(waiting)
            nodes = city.access_node[self.civ_building[waiting]]
            # most at risk first: burning or next to fire, then nearest
            risk = (self.fieryness[self.civ_building[waiting]] >= 1).astype(float)
            order = np.lexsort((city.node_dist[here, nodes], -risk))
            i = int(waiting[order[0]])
            goal = int(city.access_node[self.civ_building[i]])
            if here == goal:
                if self.civ_buried[i] > 0:  # AKRescue: buriedness - 1 per cycle
                    self.civ_buried[i] = max(0.0, self.civ_buried[i] - 1.0)
                    continue
                self.am_carry[k] = i
                self.civ_building[i] = -1
            else:
                self._move(self.am_node, self.am_budget, k, goal, through_blocks=False)

    # -- snapshots (lookahead) --------------------------------------------------------
    _STATE = ("cycle", "brigades_on", "ignited", "br_node", "br_budget", "br_water",
              "br_target", "br_goal", "br_behavior", "br_mode", "br_sent", "water_used",
              "civ_building", "civ_hp", "civ_bury", "civ_fire", "civ_collapse", "civ_buried",
              "civ_burned", "civ_saved", "brokenness", "blocked", "_n_blocked", "trace_fiery",
              "trace_burning", "po_node", "po_budget", "am_node", "am_budget", "am_carry",
              "refuge_load", "refuge_beds")
    _FIRE_STATE = ("energy", "fuel", "water", "watered", "air", "burnt_energy")

    def snapshot(self) -> dict:
        """A copy of the episode's state (generator included) for :meth:`restore`."""
        st = {k: copy.copy(getattr(self, k)) for k in self._STATE if hasattr(self, k)}
        st["fire"] = {k: getattr(self.fire, k).copy() for k in self._FIRE_STATE}
        st["rng"] = copy.deepcopy(self.rng.bit_generator.state)
        st["routes"] = dict(self._routes)
        return st

    def restore(self, st: dict) -> None:
        """Back to a :meth:`snapshot` (the same generator state: the same future noise)."""
        for k, v in st.items():
            if k not in ("fire", "rng", "routes"):
                setattr(self, k, copy.copy(v))
        for k, v in st["fire"].items():
            getattr(self.fire, k)[...] = v
        self.rng.bit_generator.state = copy.deepcopy(st["rng"])
        self._routes = dict(st["routes"])
        self._refresh()

    # -- measures ------------------------------------------------------------------
    def metrics(self) -> dict[str, float]:
        """Counts and scores of the current state (a fresh dict; computed once per cycle)."""
        if self._metrics is None:
            self._metrics = self._compute_metrics()
        return dict(self._metrics)

    def _compute_metrics(self) -> dict[str, float]:
        f = self.fieryness[self.ordinary]
        n_civ = max(1, self.config.n_civilians)
        alive = self.civ_hp > 0
        hp = self.civ_hp.sum()
        rsl21 = float(alive.sum() * np.exp(-5.0 * (1.0 - hp / (10000.0 * n_civ))))
        fa = self.floor_area[self.ordinary]
        bfac = float((fa * LEGACY_FACTOR[f]).sum() / fa.sum())
        legacy = float((alive.sum() + hp / (10000.0 * n_civ)) * np.sqrt(bfac))
        return {
            "fiery_buildings": int(((f >= 1) & (f != 4)).sum()),
            "burning_buildings": int(((f >= 1) & (f <= 3)).sum()),
            "burnt_out": int((f == 8).sum()),
            "burned_share": float(((f >= 1) & (f != 4)).mean()),
            "burned_civilians": int(self.civ_burned.sum()),
            "dead_civilians": int((~alive).sum()),
            "alive_civilians": int(alive.sum()),
            "civilian_hp_share": float(hp / (10000.0 * n_civ)),
            "rescued_civilians": int(self.civ_saved.sum()),
            "score_rsl21": rsl21,
            "score_legacy": legacy,
            "water_used": float(self.water_used),
        }

    def automata_state(self) -> int:
        """The study's 6 states by share of burnt buildings: 0-2, 2-5, 5-10, 10-20, 20-50, 50-100 %."""
        share = self.metrics()["burned_share"]
        return int(np.searchsorted(np.array([0.02, 0.05, 0.10, 0.20, 0.50]), share, side="right"))
