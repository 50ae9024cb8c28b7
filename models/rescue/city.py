"""The rescue city: a seeded generator over the one :class:`~mjrescue.models.scene.Scene`.

:func:`generate_city` lays out a Manhattan grid of blocks separated by roads, cuts
every block into lots and puts one building per lot (floors 1/2/3 at 50/25/25 %,
material wood/steel/concrete at 75/20/5 % by default), then places refuges, a fire
station and hydrants. The result is a :class:`City`: the frozen :class:`Scene`
(what the MuJoCo builder compiles and renders) plus the *discrete layer* derived
from it once:

- per-building arrays (centre, half extents, floors, material, area, inflammable),
- the road graph (a :mod:`scipy.sparse.csgraph` graph of road nodes every
  ``node_spacing`` metres, all-pairs shortest path lengths and next hops: tables on
  the study's map, rows computed when read on large maps, :mod:`mjrescue.models.rescue.roads`),
- each building's access node (the nearest road node) and the buildings a
  brigade standing on a node can reach with its hose.

Per-episode things (which buildings ignite, where civilians are) are *not* part of
the map: the environment draws them from its own generator at reset.

The fire model's radiation weights are cast in the MuJoCo scene with
:func:`~mjrescue.models.rescue.rays.wall_ray_weights` (against the building geoms of
the compiled model, by MuJoCo's ``mj_multiRay`` rules; :mod:`mjrescue.models.rescue.rays`),
once per map, and cached per process.

Defaults are the BonabRescue 2010 study's map (fire-brigade study): 740 buildings (plus
4 refuges and 1 fire station, which do not burn), 72 civilians, 3 ignition points,
5 fire brigades, 300 cycles.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from ..scene import AgentStart, Arena, Building, Hydrant, Refuge, Road, Scene
from .rays import wall_ray_weights, wall_ray_weights_reference, wall_segments  # noqa: F401
from .roads import RoadRows, diameter, road_tables

MATERIAL_CODE = {"wood": 0, "steel": 1, "concrete": 2}
_RAY_CACHE: dict = {}


@dataclass(frozen=True)
class CityConfig:
    """Parameters of the generated map (not of an episode)."""

    n_buildings: int = 740
    """Ordinary (inflammable) buildings; the study's map has 740."""
    n_refuges: int = 4
    """Refuges (non-inflammable buildings where brigades refill 500 water/cycle)."""
    n_hydrants: int = 12
    """Hydrants on road nodes (used only with ``RescueConfig.hydrants``: the 2010 rules have none)."""
    n_brigades: int = 5
    """Fire brigades, starting at the fire station (the study: 5; online phase 10)."""
    block_size: float = 80.0
    """Distance between parallel road centre lines, metres."""
    road_width: float = 6.0
    """Road width, metres."""
    lots_per_side: int = 3
    """Each block is cut into ``lots_per_side x lots_per_side`` lots."""
    setback: float = 3.0
    """Free strip between road edge and the first lot, metres."""
    fill_min: float = 0.55
    """Smallest building side as a share of its lot side."""
    fill_max: float = 0.9
    """Largest building side as a share of its lot side."""
    floor_probs: tuple[float, float, float] = (0.5, 0.25, 0.25)
    """Probability of 1, 2 and 3 floors."""
    material_probs: tuple[float, float, float] = (0.75, 0.20, 0.05)
    """Probability of wood, steel frame and reinforced concrete."""
    node_spacing: float = 20.0
    """Road graph nodes are placed every ``node_spacing`` metres along each road."""
    hose_reach: float = 50.0
    """A brigade reaches buildings whose centre is within this distance, metres."""

    def __post_init__(self) -> None:
        for name in ("n_buildings", "n_brigades", "lots_per_side"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"CityConfig.{name} must be an integer >= 1, got {v!r}")
        for name in ("n_refuges", "n_hydrants"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"CityConfig.{name} must be an integer >= 0, got {v!r}")
        if self.n_refuges < 1:
            raise ValueError("CityConfig.n_refuges must be >= 1 (brigades refill there)")
        for name in ("block_size", "road_width", "node_spacing", "hose_reach"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"CityConfig.{name} must be a finite number > 0, got {v!r}")
        if not (0 <= self.setback and 2 * self.setback + self.road_width < self.block_size):
            raise ValueError("CityConfig.setback leaves no room for lots in a block")
        if not (0 < self.fill_min <= self.fill_max <= 1):
            raise ValueError("CityConfig.fill_min/fill_max must satisfy 0 < min <= max <= 1")
        for name in ("floor_probs", "material_probs"):
            p = np.asarray(getattr(self, name), dtype=float)
            if p.shape != (3,) or np.any(p < 0) or not math.isclose(p.sum(), 1.0, abs_tol=1e-6):
                raise ValueError(f"CityConfig.{name} must be 3 probabilities summing to 1")


@dataclass(eq=False)
class City:
    """A generated map: the scene plus its discrete layer (see the module docstring)."""

    config: CityConfig
    seed: int
    scene: Scene
    # buildings, in scene.buildings order (ordinary buildings, then refuges, station)
    bx: np.ndarray
    by: np.ndarray
    half_x: np.ndarray
    half_y: np.ndarray
    floors: np.ndarray
    material: np.ndarray  # MATERIAL_CODE
    inflammable: np.ndarray  # bool: False for refuges and the fire station
    # road graph
    node_xy: np.ndarray  # (n_nodes, 2)
    graph: sp.csr_matrix
    # (n_nodes, n_nodes) shortest road distance (metres, float32) and next hop
    # (next_hop[target, here] = next node toward target): arrays, or on large maps
    # RoadRows that compute a row when read (mjrescue.models.rescue.roads)
    node_dist: np.ndarray | RoadRows
    next_hop: np.ndarray | RoadRows
    access_node: np.ndarray  # (n_buildings,) nearest road node of each building
    refuge_nodes: np.ndarray
    hydrant_nodes: np.ndarray
    station_node: int
    reach: sp.csr_matrix  # (n_nodes, n_buildings) bool: building within hose reach of node
    _ray_cache: dict = field(default_factory=dict, repr=False)

    def invariants(self) -> list[str]:
        """What must hold for every map: one connected road graph, and a road from
        every building to a refuge (empty when all is well)."""
        problems = []
        n_comp, _ = csgraph.connected_components(self.graph, directed=False)
        if n_comp != 1:
            problems.append(f"the road graph has {n_comp} separate parts")
        # the graph is undirected: refuge -> building rows give building -> refuge
        to_refuge = self.node_dist[self.refuge_nodes][:, self.access_node].min(axis=0)
        bad = np.flatnonzero(~np.isfinite(to_refuge))
        if len(bad):
            problems.append(f"{len(bad)} buildings (e.g. {bad[:5].tolist()}) have no road to a "
                            "refuge")
        return problems

    @functools.cached_property
    def road_diameter(self) -> float:
        """The longest shortest road path between two nodes, metres (finite pairs)."""
        return diameter(self.node_dist, self.node_xy)

    @property
    def n_buildings(self) -> int:
        return len(self.bx)

    @property
    def area(self) -> np.ndarray:
        """Ground area of each building, m²."""
        return 4.0 * self.half_x * self.half_y

    @property
    def ordinary(self) -> np.ndarray:
        """Indices of the ordinary (inflammable) buildings."""
        return np.flatnonzero(self.inflammable)

    def building_node_dist(self, node: int | np.ndarray) -> np.ndarray:
        """Road distance from ``node`` to every building's access node (metres)."""
        return self.node_dist[node][..., self.access_node]

    def attack_node(self, building: int, here: int) -> int:
        """The road node within hose reach of ``building`` nearest to ``here`` by road."""
        col = self.reach_t[building]
        cand = col.indices
        if len(cand) == 0:
            return int(self.access_node[building])
        return int(cand[np.argmin(self.node_dist[here, cand])])

    @functools.cached_property
    def reach_t(self) -> sp.csr_matrix:
        return self.reach.T.tocsr()

    def wall_perimeter(self, closing_wall: bool = False) -> np.ndarray:
        """Length of the walls each building radiates from, metres: in apex order
        bottom (2 hx), right (2 hy), top (2 hx), then the closing left wall (2 hy),
        which the server leaves out of the wall area unless ``closing_wall``."""
        return 4.0 * self.half_x + (4.0 if closing_wall else 2.0) * self.half_y

    def cell_cover(self, cell_size: float = 5.0):
        """``(C, (nx, ny))``: :func:`cell_cover` of this city."""
        return cell_cover(self, cell_size)

    @property
    def blockable(self) -> np.ndarray:
        """Road nodes a blockade may close (``teams=True``): all of a generated city's."""
        return np.ones(len(self.node_xy), dtype=bool)

    def start_nodes(self, kind: str, n: int) -> np.ndarray:
        """Road nodes where ``n`` agents of ``kind`` start: the fire station, for all."""
        return np.full(n, self.station_node, dtype=np.int64)

    def scenario_civilians(self, n: int) -> np.ndarray | None:
        """Fixed civilian buildings of the map (``None``: a generated map draws them)."""
        return None

    def scenario_ignitions(self, n: int) -> np.ndarray | None:
        """Fixed ignitions of the map (``None``: a generated map draws them)."""
        return None

    def model(self):
        """``(MjModel, SceneIndex)`` of the city, compiled once (see :func:`build_city_model`).

        Shared by every env on this map: treat it as read-only, or copy it
        (``copy.copy(model)``) before changing e.g. ``geom_rgba``.
        """
        if "model" not in self._ray_cache:
            self._ray_cache["model"] = build_city_model(self)
        return self._ray_cache["model"]

    def ray_weights(self, model=None, ray_rate: float = 2.5, max_distance: float = 200.0,
                    seed: int | None = None) -> sp.csr_matrix:
        """The radiation share matrix ``W[i, j]`` (cached per map, see :func:`wall_ray_weights`)."""
        # the buildings do not depend on brigades, hydrants, hose reach or road nodes
        layout = dataclasses.replace(self.config, n_brigades=1, n_hydrants=0, hose_reach=50.0,
                                     node_spacing=20.0)
        key = (layout, self.seed, ray_rate, max_distance, self.seed if seed is None else seed)
        if key not in _RAY_CACHE:
            if model is None:
                model = self.model()[0]
            _RAY_CACHE[key] = wall_ray_weights(self, model=model, ray_rate=ray_rate,
                                               max_distance=max_distance, seed=key[-1])
        return _RAY_CACHE[key]


@functools.lru_cache(maxsize=8)
def cached_city(config: CityConfig | None = None, seed: int = 0) -> City:
    """:func:`generate_city`, memoized per ``(config, seed)`` (the map, its graph and,
    once asked for, its ray weights are built once per process)."""
    return generate_city(config, seed)


def _choose(rng: np.random.Generator, n: int, p) -> np.ndarray:
    return rng.choice(len(p), size=n, p=np.asarray(p, dtype=float))


def generate_city(config: CityConfig | None = None, seed: int = 0) -> City:
    """Lay out a city from ``config`` with the generator seeded by ``seed``."""
    cfg = config or CityConfig()
    rng = np.random.default_rng(seed)
    k = cfg.lots_per_side
    n_lots_needed = cfg.n_buildings + cfg.n_refuges + 1
    n_blocks = math.ceil(n_lots_needed / (k * k))
    nbx = max(1, math.ceil(math.sqrt(n_blocks * 1.1)))
    nby = max(1, math.ceil(n_blocks / nbx))
    P = float(cfg.block_size)
    W, H = nbx * P, nby * P
    inner = P - cfg.road_width - 2 * cfg.setback
    lot = inner / k

    lots = []  # (cx, cy)
    for bi in range(nbx):
        for bj in range(nby):
            x0 = bi * P + cfg.road_width / 2 + cfg.setback
            y0 = bj * P + cfg.road_width / 2 + cfg.setback
            for li in range(k):
                for lj in range(k):
                    lots.append((x0 + (li + 0.5) * lot, y0 + (lj + 0.5) * lot))
    lots = np.asarray(lots)
    order = rng.permutation(len(lots))[:n_lots_needed]
    # refuges and the station go on lots spread over the map: pick them from the chosen lots
    chosen = lots[order]
    special = _spread_pick(chosen, cfg.n_refuges + 1, rng)
    is_special = np.zeros(len(chosen), bool)
    is_special[special] = True
    ordinary_lots = chosen[~is_special]
    special_lots = chosen[special]

    n = cfg.n_buildings
    fill = rng.uniform(cfg.fill_min, cfg.fill_max, size=(n, 2))
    hx, hy = fill[:, 0] * lot / 2, fill[:, 1] * lot / 2
    slack_x, slack_y = lot / 2 - hx, lot / 2 - hy
    cx = ordinary_lots[:, 0] + rng.uniform(-1, 1, n) * slack_x * 0.8
    cy = ordinary_lots[:, 1] + rng.uniform(-1, 1, n) * slack_y * 0.8
    floors = _choose(rng, n, cfg.floor_probs) + 1
    materials = _choose(rng, n, cfg.material_probs)
    names = ("wood", "steel", "concrete")
    buildings = [
        Building(name=f"building_{i:03d}", x=float(cx[i]), y=float(cy[i]), half_x=float(hx[i]),
                 half_y=float(hy[i]), floors=int(floors[i]), material=names[materials[i]])
        for i in range(n)
    ]
    refuges = []
    for r in range(cfg.n_refuges):
        x, y = special_lots[r]
        buildings.append(Building(name=f"refuge_{r}_bldg", x=float(x), y=float(y),
                                  half_x=lot * 0.4, half_y=lot * 0.4, floors=1,
                                  material="concrete", kind="refuge"))
    x, y = special_lots[-1]
    buildings.append(Building(name="fire_station", x=float(x), y=float(y), half_x=lot * 0.4,
                              half_y=lot * 0.4, floors=1, material="concrete",
                              kind="fire_station"))

    # roads along every grid line, one Road per block edge
    roads = []
    for i in range(nbx + 1):
        for j in range(nby):
            roads.append(Road(name=f"road_v{i}_{j}", x0=i * P, y0=j * P, x1=i * P, y1=(j + 1) * P,
                              width=cfg.road_width))
    for j in range(nby + 1):
        for i in range(nbx):
            roads.append(Road(name=f"road_h{i}_{j}", x0=i * P, y0=j * P, x1=(i + 1) * P, y1=j * P,
                              width=cfg.road_width))
    node_xy, edges = _road_nodes(roads, cfg.node_spacing)
    nn = len(node_xy)
    lengths = np.linalg.norm(node_xy[edges[:, 0]] - node_xy[edges[:, 1]], axis=1)
    graph = sp.coo_matrix((np.r_[lengths, lengths], (np.r_[edges[:, 0], edges[:, 1]],
                                                      np.r_[edges[:, 1], edges[:, 0]])),
                          shape=(nn, nn)).tocsr()
    node_dist, next_hop = road_tables(graph)

    bx = np.array([b.x for b in buildings])
    by = np.array([b.y for b in buildings])
    access, reach = _access_and_reach(bx, by, node_xy, cfg.hose_reach)

    refuge_nodes = access[n:n + cfg.n_refuges].copy()
    station_node = int(access[-1])
    hyd_nodes = _spread_pick(node_xy, cfg.n_hydrants, rng) if cfg.n_hydrants else np.zeros(0, int)
    hydrants = [Hydrant(name=f"hydrant_{h}", x=float(node_xy[v, 0]), y=float(node_xy[v, 1]))
                for h, v in enumerate(hyd_nodes)]
    refuge_sites = [Refuge(name=f"refuge_{r}", x=float(node_xy[v, 0]), y=float(node_xy[v, 1]))
                    for r, v in enumerate(refuge_nodes)]
    sx, sy = node_xy[station_node]
    agents = tuple(AgentStart(name=f"brigade_{i}", x=float(sx), y=float(sy))
                   for i in range(cfg.n_brigades))
    scene = Scene(
        name=f"rescue_city_{seed}",
        arena=Arena(width=W, height=H, border_walls=True, wall_thickness=1.0, wall_height=2.0),
        buildings=tuple(buildings), roads=tuple(roads), refuges=tuple(refuge_sites),
        hydrants=tuple(hydrants), agents=agents,
    )
    city = City(
        config=cfg, seed=seed, scene=scene, bx=bx, by=by,
        half_x=np.array([b.half_x for b in buildings]),
        half_y=np.array([b.half_y for b in buildings]),
        floors=np.array([b.floors for b in buildings], dtype=np.int32),
        material=np.array([MATERIAL_CODE[b.material] for b in buildings], dtype=np.int32),
        inflammable=np.array([b.kind == "building" for b in buildings]),
        node_xy=node_xy, graph=graph, node_dist=node_dist, next_hop=next_hop,
        access_node=access, refuge_nodes=refuge_nodes.astype(np.int32),
        hydrant_nodes=np.asarray(hyd_nodes, dtype=np.int32), station_node=station_node,
        reach=reach,
    )
    problems = city.invariants()
    if problems:
        raise ValueError(f"CityConfig (seed {seed}): " + "; ".join(problems))
    return city


def _access_and_reach(bx, by, node_xy, hose_reach: float):
    """Each building's nearest road node (the lowest index among equally near ones) and
    the ``(n_nodes, n_buildings)`` bool matrix of buildings within ``hose_reach`` of a
    node. Candidates come from a KD-tree (``scipy.spatial.cKDTree``) with a small margin;
    the distances that decide are ``np.hypot`` of the coordinate differences, as a
    dense distance table would give them, without its ``n_buildings x n_nodes`` cost."""
    from scipy.spatial import cKDTree

    tree = cKDTree(node_xy)
    pts = np.stack([bx, by], axis=1)
    near, _ = tree.query(pts, k=1)

    def within(radius):
        lists = tree.query_ball_point(pts, radius * (1 + 1e-9) + 1e-9, return_sorted=True)
        lens = np.array([len(v) for v in lists])
        b = np.repeat(np.arange(len(pts)), lens)
        v = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])
        return b, v, np.hypot(bx[b] - node_xy[v, 0], by[b] - node_xy[v, 1]), lens

    b, v, d, lens = within(near)
    starts = np.cumsum(lens) - lens
    access = np.array([v[s + int(np.argmin(d[s:s + n]))] for s, n in zip(starts, lens)],
                      dtype=np.int32)
    b, v, d, _ = within(np.full(len(pts), float(hose_reach)))
    ok = d <= hose_reach
    reach = sp.csr_matrix((np.ones(int(ok.sum()), dtype=bool), (v[ok], b[ok])),
                          shape=(len(node_xy), len(pts)))
    reach.sort_indices()
    return access, reach


def _spread_pick(points: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """``m`` indices of ``points`` spread out (greedy farthest-point from a random start)."""
    if m <= 0:
        return np.zeros(0, dtype=int)
    idx = [int(rng.integers(len(points)))]
    d = np.linalg.norm(points - points[idx[0]], axis=1)
    for _ in range(m - 1):
        j = int(np.argmax(d))
        idx.append(j)
        d = np.minimum(d, np.linalg.norm(points - points[j], axis=1))
    return np.asarray(idx)


def _road_nodes(roads, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Nodes every ``spacing`` metres along the roads (shared at crossings) and edges."""
    key_to_id: dict[tuple[int, int], int] = {}
    xy: list[tuple[float, float]] = []
    edges: list[tuple[int, int]] = []

    def nid(x: float, y: float) -> int:
        key = (round(x * 100), round(y * 100))
        if key not in key_to_id:
            key_to_id[key] = len(xy)
            xy.append((x, y))
        return key_to_id[key]

    for r in roads:
        m = max(1, math.ceil(r.length / spacing))
        prev = nid(r.x0, r.y0)
        for s in range(1, m + 1):
            t = s / m
            cur = nid(r.x0 + t * (r.x1 - r.x0), r.y0 + t * (r.y1 - r.y0))
            edges.append((prev, cur))
            prev = cur
    return np.asarray(xy, dtype=float), np.asarray(edges, dtype=np.int64)


# ---------------------------------------------------------------------------
# geometry shared with the fire model


def build_city_model(city: City, agent=None):
    """Compile the city's scene with :func:`mjrescue.models.builder.build_spec`.

    The top camera is made a perspective camera high enough to see the whole map
    (MuJoCo rejects a ``fovy`` over 180, which an orthographic camera over a city of
    several hundred metres would need). Returns ``(model, SceneIndex)``.
    """
    import mujoco

    from ..builder import AgentSpec, build_spec, index_model

    agent = agent or AgentSpec(radius=6.0, n_rays=1)
    spec = build_spec(city.scene, agent)
    ar = city.scene.arena
    cam = spec.camera("top")
    fov = 45.0
    h = 0.5 * max(ar.height, ar.width * 3 / 4) / math.tan(math.radians(fov / 2)) * 1.06
    cam.proj = mujoco.mjtProjection.mjPROJ_PERSPECTIVE
    cam.fovy = fov
    cam.pos = [ar.width / 2, ar.height / 2, h]
    spec.visual.map.zfar = 4.0
    # a city seen from far above: no specular glare from the lights
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    for light in spec.lights:
        light.specular = [0.0, 0.0, 0.0]
    model = spec.compile()
    return model, index_model(model, city.scene)


def cell_cover(city: City, cell_size: float = 5.0) -> tuple[sp.csr_matrix, tuple[int, int]]:
    """Share of each air cell covered by each building: ``C[i, c]`` in [0, 1].

    Cells are ``cell_size`` squares over the arena, flattened row-major as
    ``c = ix * ny + iy``; returns ``(C, (nx, ny))``.
    """
    ar = city.scene.arena
    nx = int(math.ceil(ar.width / cell_size))
    ny = int(math.ceil(ar.height / cell_size))
    x0, x1 = city.bx - city.half_x, city.bx + city.half_x
    y0, y1 = city.by - city.half_y, city.by + city.half_y
    ix0 = np.maximum(0, (x0 // cell_size).astype(np.int64))
    ix1 = np.minimum(nx, (x1 // cell_size).astype(np.int64) + 1)
    iy0 = np.maximum(0, (y0 // cell_size).astype(np.int64))
    iy1 = np.minimum(ny, (y1 // cell_size).astype(np.int64) + 1)
    kx, ky = np.maximum(ix1 - ix0, 0), np.maximum(iy1 - iy0, 0)
    # every (building, cell) pair of each footprint's cell box, flat
    i = np.repeat(np.arange(city.n_buildings), kx * ky)
    local = np.arange(len(i)) - np.repeat(np.cumsum(kx * ky) - kx * ky, kx * ky)
    ix, iy = ix0[i] + local // ky[i], iy0[i] + local % ky[i]
    ox = np.clip(np.minimum(x1[i], (ix + 1) * cell_size) - np.maximum(x0[i], ix * cell_size), 0,
                 None)
    oy = np.clip(np.minimum(y1[i], (iy + 1) * cell_size) - np.maximum(y0[i], iy * cell_size), 0,
                 None)
    cov = ox * oy / (cell_size * cell_size)
    keep = cov > 0
    C = sp.csr_matrix((cov[keep], (i[keep], (ix * ny + iy)[keep])),
                      shape=(city.n_buildings, nx * ny))
    return C, (nx, ny)
