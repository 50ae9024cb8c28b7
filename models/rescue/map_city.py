"""The rescue city on a RoboCup Rescue map: a server map folder as a :class:`~.city.City`.

:func:`load_map_city` reads a map folder of the RoboCup Rescue server (``maps/kobe``,
``maps/vc``, ``maps/sakae``, ... of roborescue/rcrs-server; the readers are
:mod:`mjrescue.models.rescue.gml`) and derives the same city data the generated city
has, so the fire model, brigades, civilians, police, ambulances, rendering and the
MuJoCo scene run on it unchanged. Each rule is the server's:

- **coordinates**: the GIS shifts the map so that the smallest node coordinates are
  the origin and scales metres to millimetres, ``(x - min_x) x 1000``
  (``modules/gis2/src/gis2/GMLWorldModelCreator.java``, ``getCoordinateConversion``:
  ``ScaleConversion(map.getMinX(), map.getMinY(), 1000, 1000)``, minima over the
  nodes, ``GMLMap.calculateBounds``); edges store their ends as ``(int)`` millimetres
  (``createEdges``), and an area's apexes are the starts of its edges in face order
  (``rescuecore2/standard/entities/Area.java``, ``getApexList``). We keep those
  integers; the city's metres are them over 1000.
- **buildings**: ground area ``(int) |shoelace area| x 1e-6`` m² and centre
  ``(int)`` centroid of the unrounded millimetre polygon
  (``GMLWorldModelCreator.readMapData`` with ``GeometryTools2D.computeArea`` /
  ``computeCentroid``, the formulas repeated here term by term); floors
  ``min(gis.map.max-floor, rcr:floors)`` and building code
  ``min(gis.map.max-building-code, rcr:buildingcode)`` (0 wood, 1 steel frame, 2
  concrete: ``firesimulator/world/Building.java``, ``codeToString``), unless
  ``gis.map.floor-placement.random`` / ``gis.map.building-code-placement.random``
  is true (it is in every map of the server today): then the server draws each
  building's floors with the weights ``gis.map.floor-placement.random.floor-rate.<k>``
  and its code with ``gis.map.building-code-placement.random.code-rate.<k>``. We draw
  with the same weights from NumPy's generator seeded by ``seed`` (the server's is
  ``java.util.Random`` over ``random.seed``, in its own order: the same
  distribution, other buildings).
- **walls**: from apex ``k`` to ``k + 1`` (zero-length walls dropped) and the closing
  wall back to the first apex, which radiates but does not count in the wall area
  (``Building.initWalls``); radiation shares from :mod:`~.wall_rays`, the server's
  ray rule, with ``resq-fire.ray_rate`` and ``resq-fire.max_ray_distance``.
- **air cells**: ``resq-fire.cell_size`` squares from the buildings' smallest apex,
  ``1 + (max - min) // cell`` of them along each axis (``firesimulator/world/World.java``,
  ``initializeAir``); a building exchanges heat with each cell its polygon overlaps
  in proportion to the overlap (``Building.findCells`` counts 100 sample points of
  the cell inside the polygon; we take the exact share, :func:`shapely.intersection`).
- **road graph**: one node per area (building or road) at the area's ``(int)``
  centroid; two areas are joined where an edge of one names the other as
  ``rcr:neighbour`` (an opening; a building's openings are its entrances). Moving
  between neighbours goes through the midpoint of the shared edge ("target points
  between areas are the midpoint of the shared edge",
  ``modules/traffic3/src/traffic3/simulator/TrafficSimulator.java``, ``handleMove``),
  so an edge's length is centroid -> edge midpoint -> centroid. A building's access
  node is its own area; a brigade reaches the buildings whose centre is within
  ``resq-fire.water_distance`` of its area's centre (``ExtinguishRequest.validate``).
- **scenario** (``map/scenario.xml``, ``GisScenario.apply``): refuges (with their
  ``bedCapacity``), fire stations, police offices and ambulance centres are
  buildings that do not burn (``resq-fire.*_inflammable``, false in every map);
  gas stations are ordinary buildings (kept in :attr:`MapCity.gas_stations`);
  hydrants are roads; fires, civilians and agents name their area. A civilian on a
  road is outside every building (index -1).

Derived tables that take time (the parsed geometry, the road graph, the ray shares,
the air-cell cover) are cached on disk under :func:`cache_dir`, keyed by the SHA-256
of ``map.gml`` (and the ray or cell settings), so a map is built once per machine.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..atomic import atomic_path
from ..scene import AgentStart, Arena, Building, Hydrant, Refuge, Road, Scene
from . import wall_rays
from .city import City, CityConfig, _access_and_reach
from .gml import MapFolder, MapFormatError, read_config, read_gml, read_scenario
from .roads import road_tables

#: Bump when the cached tables change meaning (old caches are then ignored).
CACHE_VERSION = 1
MATERIAL_NAMES = ("wood", "steel", "concrete")


#: In-process copies of the disk tables (SHA-256 of map.gml and settings -> table), so
#: that cities of one map with other brigades or hose reach share them.
_MEMORY: dict = {}


def clear_memory_caches() -> None:
    """Forget the in-process tables (the disk cache stays)."""
    _MEMORY.clear()
    _cached.cache_clear()


def cache_dir() -> Path:
    """``$MJRESCUE_CACHE_DIR`` or ``~/.cache/mjrescue``, then ``maps/``."""
    base = os.environ.get("MJRESCUE_CACHE_DIR") or Path.home() / ".cache" / "mjrescue"
    return Path(base) / "maps"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- config
def _num(cfg: dict, key: str, kind=float):
    v = cfg.get(key)
    if v is None:
        return None
    try:
        return kind(v) if kind is not int else int(float(v))
    except ValueError:
        raise MapFormatError(f"config key {key}: {v!r} is not a number") from None


def _flag(cfg: dict, *keys: str, default: bool = False) -> bool:
    for k in keys:
        if k in cfg:
            return cfg[k].strip().lower() == "true"
    return default


#: FireParams field -> the server's resq-fire key (and its scale to our unit)
FIRE_KEYS = {"burn_rate_mean": ("resq-fire.burn-rate-average", 1.0),
             "burn_rate_sd": ("resq-fire.burn-rate-variance", 1.0),
             "water_coefficient": ("resq-fire.water_thermal_capacity", 1.0),
             "gamma": ("resq-fire.gamma", 1.0),
             "air_to_building": ("resq-fire.air_to_building_flow", 1.0),
             "air_to_air": ("resq-fire.air_to_air_flow", 1.0),
             "energy_loss": ("resq-fire.energy_loss", 1.0),
             "air_cell_heat_capacity": ("resq-fire.air_cell_heat_capacity", 1.0),
             "radiation_coefficient": ("resq-fire.radiation_coefficient", 1.0),
             "cell_size": ("resq-fire.cell_size", 1e-3)}
#: per-material FireParams fields -> the wood / steel / concrete keys
FIRE_MATERIAL_KEYS = {"heat_capacity": ("wooden_capacity", "steel_capacity", "concrete_capacity"),
                      "fuel_density": ("wooden_energy", "steel_energy", "concrete_energy")}
#: task field (RescueConfig) -> the server's key and scale (``World.loadVars``,
#: ``Simulator.loadVars``: the keys the fire simulator itself reads)
TASK_KEYS = {"tank": ("resq-fire.water_capacity", 1.0),
             "water_per_cycle": ("resq-fire.max_extinguish_power_sum", 1.0),
             "refuge_refill": ("resq-fire.water_refill_rate", 1.0),
             "hydrant_refill": ("resq-fire.water_hydrant_refill_rate", 1.0),
             "hose_reach": ("resq-fire.water_distance", 1e-3)}


def fire_values(cfg: dict) -> dict:
    """The ``FireParams`` fields the map's ``resq-fire`` keys set (those present)."""
    out = {}
    for name, (key, scale) in FIRE_KEYS.items():
        v = _num(cfg, key)
        if v is not None:
            out[name] = v * scale
    for name, keys in FIRE_MATERIAL_KEYS.items():
        vals = [_num(cfg, f"resq-fire.{k}") for k in keys]
        if all(v is not None for v in vals):
            out[name] = tuple(vals)
    ign = [_num(cfg, f"resq-fire.{m}_ignition") for m in ("wooden", "steel", "concrete")]
    if all(v is not None for v in ign):
        if len(set(ign)) != 1:
            raise MapFormatError(f"resq-fire.*_ignition differ by material ({ign}); the fire "
                                 "model has one ignition temperature")
        out["ignition"] = ign[0]
    return out


# --------------------------------------------------------------------------- geometry
def _area_centroid(px: np.ndarray, py: np.ndarray) -> tuple[float, float, float]:
    """``GeometryTools2D.computeAreaUnsigned`` and ``computeCentroid``, term by term."""
    nx, ny = np.roll(px, -1), np.roll(py, -1)
    cross = px * ny - nx * py
    s = 0.0
    xs = ys = 0.0
    for k in range(len(px)):  # the server's summation order (float rounding)
        s += cross[k]
        xs += (px[k] + nx[k]) * cross[k]
        ys += (py[k] + ny[k]) * cross[k]
    area = s / 2.0
    return area, xs / (6.0 * area), ys / (6.0 * area)


def _geometry(gml_path: Path) -> dict[str, np.ndarray]:
    """Everything ``map.gml`` alone decides (see the module docstring), as arrays."""
    g = read_gml(gml_path)
    xs = np.array([c[0] for c in g.nodes.values()])
    ys = np.array([c[1] for c in g.nodes.values()])
    minx, miny = float(xs.min()), float(ys.min())

    def mm(c):
        return int((c[0] - minx) * 1000.0), int((c[1] - miny) * 1000.0)

    shapes = list(g.buildings) + list(g.roads)
    nb = len(g.buildings)
    index = {s.id: i for i, s in enumerate(shapes)}
    if len(index) != len(shapes):
        raise MapFormatError(f"{gml_path}: two shapes share a gml:id")
    ptr, apex, cx, cy, area = [0], [], [], [], []
    ends = []  # (n_edges_total, 4) int mm: start x, y, end x, y of each directed edge
    nbr = []
    for s in shapes:
        pts = [g.edge_points(s, k) for k in range(len(s.edges))]
        for a, b in pts:
            ends.append((*mm(a), *mm(b)))
        nbr.extend(-1 if n is None else index.get(n, -2) for n in s.neighbours)
        apex.extend(mm(a) for a, _ in pts)
        ptr.append(len(apex))
        px = np.array([(a[0] - minx) * 1000.0 for a, _ in pts])
        py = np.array([(a[1] - miny) * 1000.0 for a, _ in pts])
        ar, x, y = _area_centroid(px, py)
        if ar == 0.0:
            raise MapFormatError(f"{gml_path}: shape {s.id} has zero area")
        cx.append(int(x))
        cy.append(int(y))
        area.append(int(abs(ar) * 0.000001))
    ptr = np.asarray(ptr, np.int64)
    ends = np.asarray(ends, np.int64)
    nbr = np.asarray(nbr, np.int64)
    owner = np.repeat(np.arange(len(shapes)), np.diff(ptr))
    cx, cy = np.asarray(cx, np.int64), np.asarray(cy, np.int64)
    # road graph: centroid -> midpoint of the shared edge -> centroid (metres)
    has = nbr >= 0
    i, j = owner[has], nbr[has]
    mx = (ends[has, 0] + ends[has, 2]) / 2.0
    my = (ends[has, 1] + ends[has, 3]) / 2.0
    w = (np.hypot(cx[i] - mx, cy[i] - my) + np.hypot(mx - cx[j], my - cy[j])) / 1000.0
    keep = i != j
    i, j, w = i[keep], j[keep], w[keep]
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    order = np.lexsort((w, hi, lo))
    lo, hi, w = lo[order], hi[order], w[order]
    first = np.r_[True, (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])]
    ext = np.array([(xs.max() - minx) * 1000.0, (ys.max() - miny) * 1000.0])
    b = g.buildings
    return {"version": np.array([CACHE_VERSION]), "n_buildings": np.array([nb]),
            "ids": np.array([s.id for s in shapes], np.int64), "ptr": ptr,
            "apex": np.asarray(apex, np.int64).reshape(-1, 2), "cx": cx, "cy": cy,
            "area": np.asarray(area, np.int64), "neighbour": nbr, "extent_mm": ext,
            "floors": np.array([s.floors for s in b], np.int64),
            "code": np.array([s.code for s in b], np.int64),
            "importance": np.array([s.importance for s in b], np.int64),
            "edge_i": lo[first], "edge_j": hi[first], "edge_w": w[first]}


def building_walls(apex: np.ndarray, ptr: np.ndarray, n: int):
    """``(owner, a, b, counted)``: every wall of buildings ``0..n-1`` in the server's
    order (``Building.initWalls``; ``counted`` False for the closing wall)."""
    owner, a, b, counted = [], [], [], []
    for k in range(n):
        p = apex[ptr[k]:ptr[k + 1]]
        for m in range(len(p) - 1):
            if p[m, 0] == p[m + 1, 0] and p[m, 1] == p[m + 1, 1]:
                continue  # Wall.validate: the server drops it
            owner.append(k)
            a.append(p[m])
            b.append(p[m + 1])
            counted.append(True)
        if not (p[-1, 0] == p[0, 0] and p[-1, 1] == p[0, 1]):
            owner.append(k)
            a.append(p[-1])
            b.append(p[0])
            counted.append(False)
    return (np.asarray(owner, np.int64), np.asarray(a, float).reshape(-1, 2),
            np.asarray(b, float).reshape(-1, 2), np.asarray(counted, bool))


def polygon_cover(polygons, cell: float, origin: tuple[float, float],
                  shape: tuple[int, int]) -> sp.csr_matrix:
    """``C[i, c]``: the share of air cell ``c`` (``c = ix * ny + iy``, cells of side
    ``cell`` from ``origin``) that polygon ``i`` covers (exact, shapely)."""
    import shapely

    nx, ny = shape
    rows, cols, vals = [], [], []
    boxes_i, boxes = [], []
    for i, poly in enumerate(polygons):
        x0, y0, x1, y1 = poly.bounds
        ix0 = max(0, int((x0 - origin[0]) // cell))
        ix1 = min(nx - 1, int((x1 - origin[0]) // cell))
        iy0 = max(0, int((y0 - origin[1]) // cell))
        iy1 = min(ny - 1, int((y1 - origin[1]) // cell))
        gx, gy = np.meshgrid(np.arange(ix0, ix1 + 1), np.arange(iy0, iy1 + 1), indexing="ij")
        gx, gy = gx.ravel(), gy.ravel()
        boxes_i.append(np.full(len(gx), i))
        boxes.append(np.stack([gx, gy], axis=1))
    if not boxes:
        return sp.csr_matrix((0, nx * ny))
    bi = np.concatenate(boxes_i)
    bc = np.concatenate(boxes)
    bx0 = origin[0] + bc[:, 0] * cell
    by0 = origin[1] + bc[:, 1] * cell
    cells = shapely.box(bx0, by0, bx0 + cell, by0 + cell)
    polys = np.asarray(polygons, dtype=object)[bi]
    share = shapely.area(shapely.intersection(polys, cells)) / (cell * cell)
    keep = share > 0
    rows, cols, vals = bi[keep], (bc[keep, 0] * ny + bc[keep, 1]), share[keep]
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(polygons), nx * ny))


def _valid_polygon(points: np.ndarray):
    import shapely
    from shapely.geometry import Polygon

    poly = Polygon(points)
    if not poly.is_valid:
        fixed = shapely.make_valid(poly)
        parts = [p for p in getattr(fixed, "geoms", [fixed]) if p.geom_type == "Polygon"]
        poly = max(parts, key=lambda p: p.area) if parts else poly.convex_hull
    return poly


# --------------------------------------------------------------------------- the city
@dataclass(eq=False)
class MapCity(City):
    """A city read from a RoboCup Rescue map folder (see the module docstring).

    Besides :class:`~.city.City`'s arrays (``half_x`` / ``half_y`` are the half
    extents of each footprint's bounding box): ``ground_area`` (m², the server's
    integer), ``importance``, ``gml_ids`` (each building's ``gml:id``), ``footprints``
    (apexes in metres), the walls (``wall_owner``, ``wall_a``, ``wall_b``,
    ``wall_counted``), ``node_ids`` (the area id of each road-graph node: buildings
    first, then roads), the scenario's ``starts`` (kind -> nodes), ``civilian_nodes``,
    ``fire_buildings``, ``gas_stations``, the map's ``config`` (key -> text),
    ``fire_values`` (FireParams fields the map sets), ``task_values`` (RescueConfig
    fields it sets), ``build_info`` (seconds per step, cache hits) and ``problems``
    (what :meth:`invariants` found).
    """

    map_dir: str = ""
    map_hash: str = ""
    ground_area: np.ndarray = field(default=None, repr=False)
    importance: np.ndarray = field(default=None, repr=False)
    gml_ids: np.ndarray = field(default=None, repr=False)
    footprints: tuple = field(default=(), repr=False)
    wall_owner: np.ndarray = field(default=None, repr=False)
    wall_a: np.ndarray = field(default=None, repr=False)
    wall_b: np.ndarray = field(default=None, repr=False)
    wall_counted: np.ndarray = field(default=None, repr=False)
    node_ids: np.ndarray = field(default=None, repr=False)
    starts: dict = field(default_factory=dict, repr=False)
    civilian_nodes: np.ndarray = field(default=None, repr=False)
    fire_buildings: np.ndarray = field(default=None, repr=False)
    gas_stations: np.ndarray = field(default=None, repr=False)
    config_values: dict = field(default_factory=dict, repr=False)
    fire_values: dict = field(default_factory=dict, repr=False)
    task_values: dict = field(default_factory=dict, repr=False)
    ray_rate: float = 0.0025
    max_ray_distance: float = 200_000.0
    ray_seed: int = 0
    build_info: dict = field(default_factory=dict, repr=False)
    problems: list = field(default_factory=list, repr=False)

    @property
    def area(self) -> np.ndarray:
        return self.ground_area

    @property
    def n_areas(self) -> int:
        return len(self.node_xy)

    @property
    def blockable(self) -> np.ndarray:
        """Blockades lie on roads (the collapse simulator puts them on ``Road`` areas),
        not in buildings."""
        out = np.zeros(len(self.node_xy), dtype=bool)
        out[self.n_buildings:] = True
        return out

    def wall_perimeter(self, closing_wall: bool = False) -> np.ndarray:
        """Length of the walls each building radiates from, metres (the server's
        ``totalWallArea`` over the floor height: the closing wall left out unless
        ``closing_wall``)."""
        d = self.wall_b - self.wall_a
        length = np.hypot(d[:, 0], d[:, 1]) / 1000.0
        use = self.wall_counted | closing_wall
        return np.bincount(self.wall_owner[use], weights=length[use],
                           minlength=self.n_buildings)

    def cell_cover(self, cell_size: float = 5.0):
        """``(C, (nx, ny))`` of the server's air grid (see the module docstring), cached."""
        key = ("cover", float(cell_size))
        if key not in self._ray_cache:
            self._ray_cache[key] = _cached_cover(self, float(cell_size))
        return self._ray_cache[key]

    def ray_weights(self, model=None, ray_rate: float | None = None,
                    max_distance: float | None = None, seed: int | None = None) -> sp.csr_matrix:
        """The radiation shares of :mod:`~.wall_rays` (the server's rule), cached on disk;
        defaults: the map's ``resq-fire.ray_rate`` (per mm), ``max_ray_distance`` (mm)
        and the city's seed. ``model`` is unused (the rays are cast on the walls)."""
        rate = self.ray_rate if ray_rate is None else float(ray_rate)
        dist = self.max_ray_distance if max_distance is None else float(max_distance)
        seed = self.ray_seed if seed is None else int(seed)
        key = ("rays", rate, dist, seed)
        if key not in self._ray_cache:
            self._ray_cache[key] = _cached_rays(self, rate, dist, seed)
        return self._ray_cache[key]

    def start_nodes(self, kind: str, n: int) -> np.ndarray:
        """The scenario's start areas of ``n`` agents of ``kind`` (``firebrigade``,
        ``policeforce``, ``ambulanceteam``), repeated in order when more are asked for;
        the fire station (or the first brigade's area) when the scenario has none."""
        nodes = self.starts.get(kind)
        if nodes is None or len(nodes) == 0:
            return np.full(n, self.station_node, dtype=np.int64)
        return np.resize(np.asarray(nodes, np.int64), n)

    def scenario_civilians(self, n: int) -> np.ndarray | None:
        """The scenario's civilians as building indices (-1: on a road) when it has
        ``n`` of them, else ``None`` (the episode draws them)."""
        if self.civilian_nodes is None or len(self.civilian_nodes) != n:
            return None
        c = self.civilian_nodes
        return np.where(c < self.n_buildings, c, -1).astype(np.int64)

    def scenario_ignitions(self, n: int) -> np.ndarray | None:
        """The scenario's fires when it has ``n`` of them, else ``None`` (drawn)."""
        if self.fire_buildings is None or len(self.fire_buildings) != n or n == 0:
            return None
        return self.fire_buildings.astype(np.int64)

    def invariants(self) -> list[str]:
        return list(self.problems)


def _cache_file(city: MapCity, name: str) -> Path:
    return cache_dir() / f"{city.map_hash[:20]}-v{CACHE_VERSION}" / name


def _load_npz(path: Path) -> dict | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError):
        return None


def _save_npz(path: Path, **arrays) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)
    except OSError:  # a read-only home: the tables are rebuilt next time
        pass


def _csr_arrays(m: sp.csr_matrix) -> dict:
    m = sp.csr_matrix(m)
    return {"data": m.data, "indices": m.indices, "indptr": m.indptr,
            "shape": np.asarray(m.shape, np.int64)}


def _csr(d: dict) -> sp.csr_matrix:
    return sp.csr_matrix((d["data"], d["indices"], d["indptr"]), shape=tuple(d["shape"]))


def _cached_rays(city: MapCity, rate: float, dist: float, seed: int) -> sp.csr_matrix:
    key = ("rays", city.map_hash, rate, dist, seed)
    if key in _MEMORY:
        city.build_info.update(rays_cached="memory", rays_s=0.0)
        return _MEMORY[key]
    path = _cache_file(city, f"rays-{rate!r}-{dist!r}-{seed}.npz")
    hit = _load_npz(path)
    t = time.perf_counter()
    if hit is not None:
        W = _csr(hit)
        city.build_info["rays_cached"] = "disk"
    else:
        W = wall_rays.ray_weights(city.wall_owner, city.wall_a, city.wall_b, city.n_buildings,
                                  rate, dist, seed)
        _save_npz(path, **_csr_arrays(W))
        city.build_info["rays_cached"] = False
    city.build_info["rays_s"] = time.perf_counter() - t
    _MEMORY[key] = W
    return W


def _cached_cover(city: MapCity, cell: float):
    apex = np.concatenate(city.footprints) if city.footprints else np.zeros((0, 2))
    lo, hi = np.floor(apex.min(axis=0) * 1000.0 + 0.5), np.floor(apex.max(axis=0) * 1000.0 + 0.5)
    cell_mm = round(cell * 1000.0)
    shape = (int(1 + (hi[0] - lo[0]) // cell_mm), int(1 + (hi[1] - lo[1]) // cell_mm))
    key = ("cover", city.map_hash, cell)
    if key in _MEMORY:
        return _MEMORY[key]
    path = _cache_file(city, f"cover-{cell!r}.npz")
    hit = _load_npz(path)
    if hit is not None and tuple(hit["grid"]) == shape:
        _MEMORY[key] = (_csr(hit), shape)
        return _MEMORY[key]
    from shapely.geometry import Polygon

    polys = [Polygon(f) if Polygon(f).is_valid else _valid_polygon(f) for f in city.footprints]
    C = polygon_cover(polys, cell, (lo[0] / 1000.0, lo[1] / 1000.0), shape)
    _save_npz(path, grid=np.asarray(shape, np.int64), **_csr_arrays(C))
    _MEMORY[key] = (C, shape)
    return C, shape


def _geometry_cached(folder: MapFolder, sha: str) -> tuple[dict, str | bool]:
    """The tables of ``map.gml`` and where they came from (``"memory"``, ``"disk"`` or
    ``False``: computed now)."""
    key = ("geometry", sha)
    if key in _MEMORY:
        return _MEMORY[key], "memory"
    path = cache_dir() / f"{sha[:20]}-v{CACHE_VERSION}" / "geometry.npz"
    hit = _load_npz(path)
    if hit is not None and int(hit.get("version", [0])[0]) == CACHE_VERSION:
        _MEMORY[key] = hit
        return hit, "disk"
    geo = _geometry(folder.gml)
    _save_npz(path, **geo)
    _MEMORY[key] = geo
    return geo, False


def _placement(cfg: dict, gml_values: np.ndarray, what: str, lo: int, default_max: int,
               rng: np.random.Generator) -> np.ndarray:
    """Floors (``what="floor"``) or building codes (``"building-code"``) as the GIS
    sets them (see the module docstring)."""
    max_key = "gis.map.max-floor" if what == "floor" else "gis.map.max-building-code"
    top = _num(cfg, max_key, int) or default_max
    values = np.minimum(top, gml_values)
    if what == "floor":
        random_key, rate_key = "gis.map.floor-placement.random", \
            "gis.map.floor-placement.random.floor-rate."
    else:
        random_key, rate_key = "gis.map.building-code-placement.random", \
            "gis.map.building-code-placement.random.code-rate."
    if not _flag(cfg, random_key):
        return values
    ks = np.arange(lo, top + 1)
    rates = []
    for k in ks:
        v = _num(cfg, f"{rate_key}{k}", int)
        if v is None:
            raise MapFormatError(f"{random_key} is true but {rate_key}{k} is not set in the "
                                 "map's config")
        rates.append(v)
    p = np.asarray(rates, float)
    if p.sum() <= 0:
        raise MapFormatError(f"{rate_key}*: the weights sum to 0")
    return ks[rng.choice(len(ks), size=len(gml_values), p=p / p.sum())]


def _name(prefix: str, ident: int) -> str:
    return f"{prefix}_{ident}"


def load_map_city(folder: str | Path, n_brigades: int | None = None,
                  hose_reach: float | None = None, seed: int = 0) -> MapCity:
    """The city of a RoboCup Rescue map folder (see the module docstring).

    ``n_brigades``: fire brigades in the scene (default: the scenario's, at least 1);
    ``hose_reach``: metres (default ``resq-fire.water_distance``); ``seed``: the
    generator of the random floors / building codes and of the radiation rays.
    """
    t0 = time.perf_counter()
    mf = MapFolder.find(folder)
    sha = _sha(mf.gml)
    geo, geo_hit = _geometry_cached(mf, sha)
    t1 = time.perf_counter()
    cfg = read_config(mf.config)
    scen = read_scenario(mf.scenario, _num(cfg, "gis.map.refuge.default-bedCapacity", int) or 1000,
                         _num(cfg, "gis.map.refuge.default-refillCapacity", int) or 1000)
    nb = int(geo["n_buildings"][0])
    ids = geo["ids"]
    index = {int(v): i for i, v in enumerate(ids)}
    where = f"{mf.scenario}"

    def locate(kind: str, buildings_only: bool = False, roads_only: bool = False) -> np.ndarray:
        out = []
        for loc in scen.get(kind):
            i = index.get(int(loc))
            if i is None:
                raise MapFormatError(f"{where}: {kind} at {loc}, which is not an area of "
                                     f"{mf.gml}")
            if buildings_only and i >= nb:
                raise MapFormatError(f"{where}: {kind} at {loc}, which is a road (a "
                                     f"{kind} must be a building)")
            if roads_only and i < nb:
                raise MapFormatError(f"{where}: {kind} at {loc}, which is a building (a "
                                     f"{kind} must be a road)")
            out.append(i)
        return np.asarray(out, np.int64)

    refuges = locate("refuge", buildings_only=True)
    if len(refuges) == 0:
        raise MapFormatError(f"{where}: the scenario has no refuge (brigades refill there); "
                             "add a scenario:refuge")
    stations = locate("firestation", buildings_only=True)
    police_offices = locate("policeoffice", buildings_only=True)
    centres = locate("ambulancecentre", buildings_only=True)
    gas = locate("gasstation", buildings_only=True)
    hydrants = locate("hydrant", roads_only=True)
    fires = locate("fire", buildings_only=True)
    starts = {k: locate(k) for k in ("firebrigade", "policeforce", "ambulanceteam")}
    civilians = locate("civilian")

    rng = np.random.default_rng(seed)
    floors = np.maximum(1, _placement(cfg, geo["floors"], "floor", 1, 3, rng)).astype(np.int32)
    code = _placement(cfg, geo["code"], "building-code", 0, 2, rng)
    material = np.minimum(code, 2).astype(np.int32)
    inflammable = np.ones(nb, bool)
    for arr, keys in ((refuges, ("resq-fire.refuge_inflammable",)),
                      (stations, ("resq-fire.fire_station_inflammable",
                                  "resq-fire.firestation_inflammable")),
                      (police_offices, ("resq-fire.police_office_inflammable",
                                        "resq-fire.policeoffice_inflammable")),
                      (centres, ("resq-fire.ambulance_center_inflammable",
                                 "resq-fire.ambulancecenter_inflammable"))):
        if len(arr) and not _flag(cfg, *keys):
            inflammable[arr] = False
    if not inflammable.any():
        raise MapFormatError(f"{mf.gml}: no building can burn")

    ptr, apex = geo["ptr"], geo["apex"]
    footprints = tuple(apex[ptr[k]:ptr[k + 1]] / 1000.0 for k in range(len(ids)))
    node_xy = np.stack([geo["cx"], geo["cy"]], axis=1) / 1000.0
    nn = len(node_xy)
    ei, ej, ew = geo["edge_i"], geo["edge_j"], geo["edge_w"]
    graph = sp.coo_matrix((np.r_[ew, ew], (np.r_[ei, ej], np.r_[ej, ei])), shape=(nn, nn)).tocsr()
    node_dist, next_hop = road_tables(graph)
    bx, by = node_xy[:nb, 0], node_xy[:nb, 1]
    reach_m = _num(cfg, "resq-fire.water_distance")
    hose = float(hose_reach) if hose_reach is not None else (
        reach_m / 1000.0 if reach_m else 50.0)
    _, reach = _access_and_reach(bx, by, node_xy, hose)
    access = np.arange(nb, dtype=np.int32)
    if len(stations):
        station_node = int(stations[0])
    elif len(starts["firebrigade"]):
        station_node = int(starts["firebrigade"][0])
    else:
        station_node = int(refuges[0])
    n_br = int(n_brigades) if n_brigades is not None else max(1, len(starts["firebrigade"]))
    city_cfg = CityConfig(n_buildings=int(inflammable.sum()), n_refuges=len(refuges),
                          n_hydrants=len(hydrants), n_brigades=n_br, hose_reach=hose)

    bmin = np.array([f.min(axis=0) for f in footprints[:nb]])
    bmax = np.array([f.max(axis=0) for f in footprints[:nb]])
    half = (bmax - bmin) / 2.0
    half = np.maximum(half, 1e-3)
    is_refuge = np.zeros(nb, bool)
    is_refuge[refuges] = True
    is_station = np.zeros(nb, bool)
    is_station[stations] = True
    buildings = []
    for k in range(nb):
        kind = "refuge" if is_refuge[k] else ("fire_station" if is_station[k] else "building")
        buildings.append(Building(
            name=_name("building", int(ids[k])), x=float(bx[k]), y=float(by[k]),
            half_x=float(half[k, 0]), half_y=float(half[k, 1]), floors=int(floors[k]),
            material=MATERIAL_NAMES[material[k]], kind=kind,
            footprint=tuple((float(x), float(y)) for x, y in footprints[k])))
    roads = tuple(Road(name=_name("road", int(ids[k])), x0=float(node_xy[k, 0]),
                       y0=float(node_xy[k, 1]), x1=float(node_xy[k, 0]), y1=float(node_xy[k, 1]),
                       footprint=tuple((float(x), float(y)) for x, y in footprints[k]))
                  for k in range(nb, nn))
    refuge_sites = tuple(Refuge(name=_name("refuge", int(ids[v])), x=float(node_xy[v, 0]),
                                y=float(node_xy[v, 1]), beds=int(scen.bed_capacity[int(ids[v])]))
                         for v in refuges)
    hydrant_sites = tuple(Hydrant(name=_name("hydrant", int(ids[v])), x=float(node_xy[v, 0]),
                                  y=float(node_xy[v, 1])) for v in hydrants)
    city_tmp = MapCity(config=city_cfg, seed=seed, scene=None, bx=bx, by=by, half_x=half[:, 0],
                       half_y=half[:, 1], floors=floors, material=material,
                       inflammable=inflammable, node_xy=node_xy, graph=graph,
                       node_dist=node_dist, next_hop=next_hop, access_node=access,
                       refuge_nodes=refuges.astype(np.int32),
                       hydrant_nodes=hydrants.astype(np.int32), station_node=station_node,
                       reach=reach)
    city_tmp.starts = starts
    agent_nodes = city_tmp.start_nodes("firebrigade", n_br)
    agents = tuple(AgentStart(name=f"brigade_{i}", x=float(node_xy[v, 0]), y=float(node_xy[v, 1]))
                   for i, v in enumerate(agent_nodes))
    ext = geo["extent_mm"] / 1000.0
    scene_name = re.sub(r"[^A-Za-z0-9_\-]", "_", f"rcrs_{mf.root.resolve().name}")
    scene = Scene(name=scene_name,
                  arena=Arena(width=max(float(ext[0]), 1.0), height=max(float(ext[1]), 1.0),
                              border_walls=True, wall_thickness=1.0, wall_height=2.0),
                  buildings=tuple(buildings), roads=roads, refuges=refuge_sites,
                  hydrants=hydrant_sites, agents=agents)
    owner, wa, wb, counted = building_walls(apex, ptr, nb)
    rate = _num(cfg, "resq-fire.ray_rate")
    dist = _num(cfg, "resq-fire.max_ray_distance")
    task = {}
    for name, (key, scale) in TASK_KEYS.items():
        v = _num(cfg, key)
        if v is not None:
            task[name] = v * scale
    task.update(n_buildings=int(inflammable.sum()), n_refuges=len(refuges),
                n_hydrants=len(hydrants), hydrants=bool(len(hydrants)),
                n_civilians=len(civilians), n_brigades=max(1, len(starts["firebrigade"])))
    if len(starts["policeforce"]):
        task["n_police"] = len(starts["policeforce"])
    if len(starts["ambulanceteam"]):
        task["n_ambulances"] = len(starts["ambulanceteam"])
    if len(fires):
        task["n_ignitions"] = len(fires)
    city = dataclasses.replace(
        city_tmp, scene=scene, map_dir=str(mf.root.resolve()), map_hash=sha,
        ground_area=geo["area"][:nb].astype(float), importance=geo["importance"],
        gml_ids=ids[:nb], footprints=footprints[:nb], wall_owner=owner, wall_a=wa, wall_b=wb,
        wall_counted=counted, node_ids=ids, starts=starts, civilian_nodes=civilians,
        fire_buildings=fires, gas_stations=gas, config_values=cfg, fire_values=fire_values(cfg),
        task_values=task, ray_rate=float(rate) if rate is not None else 0.0025,
        max_ray_distance=float(dist) if dist is not None else 200_000.0, ray_seed=seed,
        build_info={"geometry_cached": geo_hit, "geometry_s": t1 - t0})
    city.problems = _problems(city, geo)
    city.build_info["build_s"] = time.perf_counter() - t0
    return city


def _problems(city: MapCity, geo: dict) -> list[str]:
    from scipy.sparse import csgraph

    out = []
    dangling = int((geo["neighbour"] == -2).sum())
    if dangling:
        out.append(f"{dangling} openings name an area that is not a building or road")
    n_comp, label = csgraph.connected_components(city.graph, directed=False)
    if n_comp > 1:
        sizes = np.bincount(label)
        out.append(f"the road graph has {n_comp} separate parts (the largest has "
                   f"{sizes.max()} of {len(label)} areas)")
    refuge_parts = set(label[city.refuge_nodes].tolist())
    cut = ~np.isin(label[:city.n_buildings], list(refuge_parts))
    if cut.any():
        out.append(f"{int(cut.sum())} buildings have no road to a refuge")
    return out


@functools.lru_cache(maxsize=8)
def _cached(folder: str, stamp: tuple, n_brigades, hose_reach, seed) -> MapCity:
    return load_map_city(folder, n_brigades, hose_reach, seed)


def cached_map_city(folder: str | Path, n_brigades: int | None = None,
                    hose_reach: float | None = None, seed: int = 0) -> MapCity:
    """:func:`load_map_city`, memoized per process (the files' sizes and modification
    times are part of the key, so an edited map is read again)."""
    mf = MapFolder.find(folder)
    files = [mf.gml, mf.scenario, *sorted(mf.config.glob("*.cfg"))] if mf.config.is_dir() \
        else [mf.gml, mf.scenario]
    stamp = tuple((str(p), p.stat().st_size, p.stat().st_mtime_ns) for p in files if p.exists())
    return _cached(str(mf.root.resolve()), stamp, n_brigades,
                   None if hose_reach is None else float(hose_reach), int(seed))


def map_task_values(folder: str | Path) -> dict:
    """The task settings a map folder sets (``RescueConfig`` field -> value): water
    (``resq-fire.water_capacity``, ``max_extinguish_power_sum``, ``water_refill_rate``,
    ``water_hydrant_refill_rate``, ``water_distance``) and the scenario's counts."""
    return dict(cached_map_city(folder).task_values)


__all__ = [
    "MapCity",
    "clear_memory_caches",
    "building_walls",
    "cache_dir",
    "cached_map_city",
    "fire_values",
    "load_map_city",
    "map_task_values",
    "polygon_cover",
]
