"""Range sensing with geom-group masks: neighbours and obstacles kept apart.

Each robot carries ``n_rays`` planar range sensors, evenly spaced over 360 degrees
(ray 0 along +x), read from its body's position ``data.xpos`` against the geoms'
poses ``data.geom_xpos`` / ``data.geom_xmat``, i.e. the kinematics ``data`` holds
(``PhysicalParallelEnv.kinematics_after_step`` says which state that is). Every
sensor reports two channels: one sees only robots (geom group 1, the robot's own
body excluded), the other only obstacles (group 2: walls, circles, boxes, threats,
buildings) -- two masks, never one cast split by geom id afterwards, since a
neighbour in front of an obstacle would hide it. What one sensor sees is the
sensor model, :class:`RaySensor`'s ``mode`` (the env configs' ``sensor_model``):

``"ray"``
    a thin ray along the sensor's direction: the distance to the first surface it
    hits (a neighbour between two rays goes unseen);
``"sector"``
    the sensor's whole sector of ``360 / n_rays`` degrees centred on its direction:
    the distance to the nearest point of any sensed geom inside the sector, exact
    for the convex geoms of the scenes (the nearest point of the geom, or the first
    hit of one of the sector's two boundary rays, :func:`boundary_directions`).

A reading at distance ``d`` from the centre leaves a gap ``g = d - radius`` to the
robot's surface, turned into a *power*

    power = clip(1 - g / range, 0, 1)

1 at contact, falling linearly with the gap, 0 at ``range`` and beyond (and when
nothing is seen, reported as distance -1; readings beyond the cutoff
``radius + range`` count as nothing seen).

Two back ends compute the same thing, for both sensor models:

``"numba"`` (default when every sensed geom is a sphere, box or cylinder, as in
    all mjrescue scenes): one compiled kernel (:func:`cast_rays`) reads all sensors
    of all robots -- and of many env copies at once -- with MuJoCo's own exclusion
    rules for ``mj_ray`` (geom group, own body, invisible geoms; MuJoCo's API
    reference, "mj_ray") and a bounding-sphere cull; the sector model's nearest
    points of spheres, cylinders and boxes are closed-form;
``"mujoco"``: ``mujoco.mj_multiRay``, two C calls per robot (one per mask), and for
    the sector model ``mujoco.mj_geomDistance`` per robot and geom. About 8 us of
    Python-binding overhead per call made this the env's largest cost after
    ``mj_step`` itself; it stays as the reference the kernel is tested against and
    as the fallback for other geom types (meshes, capsules, ...).
"""

from __future__ import annotations

import math

import mujoco
import numba
import numpy as np

from mjrescue.models.builder import AGENT_GROUP, OBSTACLE_GROUP

from .calls import address_table, compiled_entry, f64s, i32s

_MASK_AGENTS = np.zeros(6, dtype=np.uint8)
_MASK_AGENTS[AGENT_GROUP] = 1
_MASK_OBSTACLES = np.zeros(6, dtype=np.uint8)
_MASK_OBSTACLES[OBSTACLE_GROUP] = 1

_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
_KERNEL_TYPES = (_SPHERE, _CYLINDER, _BOX)


def power_from_distance(dist: np.ndarray, radius: float, sensor_range: float) -> np.ndarray:
    """Map ray distances from the centre (-1 = miss) to powers in [0, 1]."""
    dist = np.asarray(dist, dtype=np.float64)
    gap = np.maximum(dist - radius, 0.0)
    power = np.clip(1.0 - gap / sensor_range, 0.0, 1.0)
    return np.where(dist < 0, 0.0, power)


def sensed_geoms(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Geoms a ray can hit and their channel (0 neighbour, 1 obstacle).

    MuJoCo's ray rules: the geom's group must be in the mask, and geoms that are
    invisible (alpha 0, of the geom or of its material) are skipped.
    """
    ids, chan = [], []
    for g in range(model.ngeom):
        grp = int(model.geom_group[g])
        if grp == AGENT_GROUP:
            c = 0
        elif grp == OBSTACLE_GROUP:
            c = 1
        else:
            continue
        mat = int(model.geom_matid[g])
        alpha = model.mat_rgba[mat, 3] if mat >= 0 else model.geom_rgba[g, 3]
        if alpha == 0:
            continue
        ids.append(g)
        chan.append(c)
    return np.array(ids, dtype=np.int32), np.array(chan, dtype=np.int32)


@numba.njit(cache=True, inline="always")
def _local(px, py, pz, vx, vy, vz, cx, cy, cz, R):
    # world -> geom frame: R is row-major, world = R @ local, so local = R^T @ world
    dx, dy, dz = px - cx, py - cy, pz - cz
    lx = R[0] * dx + R[3] * dy + R[6] * dz
    ly = R[1] * dx + R[4] * dy + R[7] * dz
    lz = R[2] * dx + R[5] * dy + R[8] * dz
    ux = R[0] * vx + R[3] * vy + R[6] * vz
    uy = R[1] * vx + R[4] * vy + R[7] * vz
    uz = R[2] * vx + R[5] * vy + R[8] * vz
    return lx, ly, lz, ux, uy, uz


@numba.njit(cache=True, inline="always")
def _quad(a, b, c):
    # smallest t >= 0 of a t^2 + 2 b t + c = 0, else -1 (MuJoCo's ray_quad)
    det = b * b - a * c
    if det < 1e-15 or a < 1e-15:
        return -1.0
    det = np.sqrt(det)
    x1 = (-b - det) / a
    if x1 >= 0:
        return x1
    x2 = (-b + det) / a
    if x2 >= 0:
        return x2
    return -1.0


@numba.njit(cache=True)
def _ray_geom(gtype, size, lx, ly, lz, ux, uy, uz):
    if gtype == 2:  # sphere
        r = size[0]
        return _quad(ux * ux + uy * uy + uz * uz, lx * ux + ly * uy + lz * uz,
                     lx * lx + ly * ly + lz * lz - r * r)
    if gtype == 5:  # cylinder along local z
        r, h = size[0], size[1]
        best = -1.0
        if abs(uz) > 1e-15:  # caps
            for side in (-1.0, 1.0):
                t = (side * h - lz) / uz
                if t >= 0:
                    x, y = lx + t * ux, ly + t * uy
                    if x * x + y * y <= r * r and (best < 0 or t < best):
                        best = t
        t = _quad(ux * ux + uy * uy, lx * ux + ly * uy, lx * lx + ly * ly - r * r)
        if t >= 0 and abs(lz + t * uz) <= h and (best < 0 or t < best):
            best = t
        return best
    if gtype == 6:  # box: slab test
        tmin, tmax = -1e300, 1e300
        for k in range(3):
            o = lx if k == 0 else (ly if k == 1 else lz)
            u = ux if k == 0 else (uy if k == 1 else uz)
            s = size[k]
            if abs(u) < 1e-15:
                if o < -s or o > s:
                    return -1.0
                continue
            t1, t2 = (-s - o) / u, (s - o) / u
            if t1 > t2:
                t1, t2 = t2, t1
            if t1 > tmin:
                tmin = t1
            if t2 < tmax:
                tmax = t2
        if tmax < tmin or tmax < 0:
            return -1.0
        return tmin if tmin >= 0 else tmax
    return -1.0


@numba.njit(cache=True)
def _nearest_point(gtype, size, lx, ly, lz):
    # the point of a sphere, cylinder (axis local z) or box nearest to (lx, ly, lz), in
    # the geom's frame (the point itself when it lies inside); MuJoCo's geom shapes
    if gtype == 2:
        r = size[0]
        d = math.sqrt(lx * lx + ly * ly + lz * lz)
        s = 1.0 if d <= r else r / d
        return lx * s, ly * s, lz * s
    if gtype == 5:
        r, h = size[0], size[1]
        d = math.sqrt(lx * lx + ly * ly)
        s = 1.0 if d <= r else r / d
        return lx * s, ly * s, min(max(lz, -h), h)
    return (min(max(lx, -size[0]), size[0]), min(max(ly, -size[1]), size[1]),
            min(max(lz, -size[2]), size[2]))


@numba.njit(cache=True)
def _sector_geom(g, gtype, gsize, cx, cy, cz, Rm, px, py, pz, vec, bvec, cutoff, c, b, i,
                 dist, geomid):
    """Fold geom ``g`` into robot ``i``'s sector distances (see :class:`RaySensor`)."""
    R = vec.shape[0]
    # 1. the geom's point nearest to the robot centre, in the sector of its direction
    dx, dy, dz = px - cx, py - cy, pz - cz
    lx = Rm[0] * dx + Rm[3] * dy + Rm[6] * dz
    ly = Rm[1] * dx + Rm[4] * dy + Rm[7] * dz
    lz = Rm[2] * dx + Rm[5] * dy + Rm[8] * dz
    qx, qy, qz = _nearest_point(gtype[g], gsize[g], lx, ly, lz)
    wx = cx + Rm[0] * qx + Rm[1] * qy + Rm[2] * qz - px  # world offset robot -> point
    wy = cy + Rm[3] * qx + Rm[4] * qy + Rm[5] * qz - py
    wz = cz + Rm[6] * qx + Rm[7] * qy + Rm[8] * qz - pz
    t = math.sqrt(wx * wx + wy * wy + wz * wz)
    if t <= cutoff:
        ux, uy = wx, wy
        if t < 1e-12:  # the centre lies inside the geom: the direction of its centre
            ux, uy = cx - px, cy - py
        best, k = -2.0, 0
        for r in range(R):
            dot = ux * vec[r, 0] + uy * vec[r, 1]
            if dot > best:
                best, k = dot, r
        if dist[b, i, k, c] < 0 or t < dist[b, i, k, c]:
            dist[b, i, k, c] = t
            geomid[b, i, k, c] = g
    # 2. the first hits of the sector's two boundary rays (boundary j lies between
    # sector j and sector j + 1)
    for j in range(R):
        lx, ly, lz, ux, uy, uz = _local(px, py, pz, bvec[j, 0], bvec[j, 1], bvec[j, 2],
                                        cx, cy, cz, Rm)
        t = _ray_geom(gtype[g], gsize[g], lx, ly, lz, ux, uy, uz)
        if t >= 0 and t <= cutoff:
            for k in (j, (j + 1) % R):
                if dist[b, i, k, c] < 0 or t < dist[b, i, k, c]:
                    dist[b, i, k, c] = t
                    geomid[b, i, k, c] = g


def boundary_directions(directions: np.ndarray) -> np.ndarray:
    """Unit directions halfway between sensor ``j`` and ``j + 1`` (planar, evenly
    spaced sensors): the boundaries of the sectors."""
    d = np.asarray(directions, dtype=np.float64)
    b = d + np.roll(d, -1, axis=0)
    if len(d) == 2:  # opposite sensors: the boundaries are perpendicular
        b = np.stack([-d[:, 1], d[:, 0], d[:, 2]], axis=1)
    return np.ascontiguousarray(b / np.linalg.norm(b, axis=1, keepdims=True))


@numba.njit(cache=True)
def cast_rays(pnt, active, agent_body, vec, geoms, chan, gtype, gsize, gbody, grbound,
              gxpos, gxmat, cutoff, radius, sensor_range, dist, geomid, power, sector,
              bvec):
    """Cast every robot's rays in ``B`` scene copies at once.

    ``pnt (B, n, 3)`` ray origins, ``active (B, n)``, ``agent_body (n,)`` body
    excluded per robot, ``vec (R, 3)``, ``geoms``/``chan`` from
    :func:`sensed_geoms`, per-geom model arrays ``gtype, gsize, gbody, grbound``,
    poses ``gxpos (B, G, 3)``, ``gxmat (B, G, 9)``. Writes ``dist``/``geomid``
    ``(B, n, R, 2)`` (-1 on a miss) and ``power`` (same shape). With ``sector``
    each sensor reads the nearest point within its sector (``bvec (R, 3)``: the
    sector boundaries of :func:`boundary_directions`; see :class:`RaySensor`).
    """
    B, n = pnt.shape[0], pnt.shape[1]
    R = vec.shape[0]
    for b in range(B):
        for i in range(n):
            for r in range(R):
                for c in range(2):
                    dist[b, i, r, c] = -1.0
                    geomid[b, i, r, c] = -1
                    power[b, i, r, c] = 0.0
            if not active[b, i]:
                continue
            px, py, pz = pnt[b, i, 0], pnt[b, i, 1], pnt[b, i, 2]
            for k in range(geoms.shape[0]):
                g = geoms[k]
                if gbody[g] == agent_body[i]:
                    continue
                cx, cy, cz = gxpos[b, g, 0], gxpos[b, g, 1], gxpos[b, g, 2]
                dc = np.sqrt((px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2)
                if dc - grbound[g] > cutoff:
                    continue
                c = chan[k]
                Rm = gxmat[b, g]
                if sector:
                    _sector_geom(g, gtype, gsize, cx, cy, cz, Rm, px, py, pz, vec, bvec,
                                 cutoff, c, b, i, dist, geomid)
                    continue
                for r in range(R):
                    lx, ly, lz, ux, uy, uz = _local(px, py, pz, vec[r, 0], vec[r, 1], vec[r, 2],
                                                    cx, cy, cz, Rm)
                    t = _ray_geom(gtype[g], gsize[g], lx, ly, lz, ux, uy, uz)
                    if t >= 0 and t <= cutoff and (dist[b, i, r, c] < 0 or t < dist[b, i, r, c]):
                        dist[b, i, r, c] = t
                        geomid[b, i, r, c] = g
            for r in range(R):
                for c in range(2):
                    d = dist[b, i, r, c]
                    if d >= 0:
                        gap = d - radius
                        if gap < 0:
                            gap = 0.0
                        p = 1.0 - gap / sensor_range
                        power[b, i, r, c] = 0.0 if p < 0 else (1.0 if p > 1 else p)


#: The dtypes of a :class:`RaySensor`'s table (:func:`sense_kernel`), in its order:
#: ``data``'s xpos, geom_xpos, geom_xmat; the sensor's agent_body, directions, geoms,
#: chan, gtype, gsize, gbody, grbound, boundaries; its buffers dist4, gid4, pow4 and
#: the ray origins ``pnt``; ``(cutoff, radius, sensor_range, sector)`` as floats.
SENSE_TABLE_DTYPES = tuple(np.dtype(t) for t in (
    np.float64, np.float64, np.float64, np.int32, np.float64, np.int32, np.int32, np.int32,
    np.float64, np.int32, np.float64, np.float64, np.float64, np.int32, np.float64,
    np.float64, np.float64))


@numba.njit(cache=True)
def sense_kernel(tab, active):
    """:func:`cast_rays` for one scene, on the arrays of a :class:`RaySensor`'s table
    ``tab`` (:data:`SENSE_TABLE_DTYPES`; viewed in place) and ``active (n,)``: the ray
    origins are the robots' bodies' ``xpos``; writes the sensor's ``dist4``,
    ``gid4`` and ``pow4``. The arrays go to :func:`cast_rays` with the types of the
    formation env's fused step, so both run the same compiled ray code."""
    G = tab[3 * 7 + 1]
    xpos = f64s(tab, 0)
    geom_xpos = f64s(tab, 1).reshape((1, G, 3))
    geom_xmat = f64s(tab, 2).reshape((1, G, 9))
    agent_body = i32s(tab, 3)
    n = agent_body.shape[0]
    R = tab[3 * 4 + 1] // 3
    directions = f64s(tab, 4).reshape((R, 3))
    geoms, chan, gtype = i32s(tab, 5), i32s(tab, 6), i32s(tab, 7)
    gsize = f64s(tab, 8).reshape((G, 3))
    gbody, grbound = i32s(tab, 9), f64s(tab, 10)
    boundaries = f64s(tab, 11).reshape((R, 3))
    dist4 = f64s(tab, 12).reshape((1, n, R, 2))
    gid4 = i32s(tab, 13).reshape((1, n, R, 2))
    pow4 = f64s(tab, 14).reshape((1, n, R, 2))
    pnt = f64s(tab, 15).reshape((1, n, 3))
    sc = f64s(tab, 16)
    for i in range(n):
        b = agent_body[i]
        pnt[0, i, 0] = xpos[3 * b]
        pnt[0, i, 1] = xpos[3 * b + 1]
        pnt[0, i, 2] = xpos[3 * b + 2]
    cast_rays(pnt, active.reshape((1, n)), agent_body, directions, geoms, chan, gtype, gsize,
              gbody, grbound, geom_xpos, geom_xmat, sc[0], sc[1], sc[2], dist4, gid4, pow4,
              sc[3] != 0, boundaries)


class RaySensor:
    """Neighbour and obstacle powers for every robot of a model.

    ``sense(data)`` returns an array ``(n_agents, n_rays, 2)``: ``[..., 0]`` the
    neighbour power, ``[..., 1]`` the obstacle power. Raw distances of the last
    call stay in ``self.dist`` (same shape, -1 on a miss or beyond the cutoff) and
    the hit geoms in ``self.geomid``, for overlays and tests. ``backend`` is
    ``"auto"`` (the numba kernel where it covers the scene's geoms, else
    MuJoCo), ``"numba"`` or ``"mujoco"``.

    ``mode`` is what one sensor sees:

    ``"ray"``
        a thin ray along its direction: the first surface the ray hits;
    ``"sector"``
        everything within its sector of ``360 / n_rays`` degrees centred on its
        direction: the distance to the nearest point of any sensed geom inside
        the sector. Exact for convex geoms: the nearest point of (geom ∩ sector)
        to the robot centre is the geom's nearest point when that lies inside the
        sector, else it lies on one of the sector's two boundary rays, where it is
        the ray's first hit (the distance is convex, the sector and geom are
        convex). So each geom costs one nearest-point test and the ``n_rays``
        boundary rays (shared by neighbouring sectors). The numba backend computes
        the nearest point of spheres, cylinders and boxes in closed form and casts
        the boundary rays with the same ray tests as ``"ray"``; the MuJoCo backend
        takes the nearest point from ``mujoco.mj_geomDistance`` against the
        robot's own sphere and the boundary hits from ``mujoco.mj_multiRay``.
        Exact geometry rather than a fan of sampled rays, because sampled rays
        miss a neighbour that falls between them, the thin-ray model's fault; the
        compiled kernel is hand-written because the MuJoCo calls cost several
        microseconds each through the Python binding (one ``mj_geomDistance`` per
        robot and geom, two ``mj_multiRay`` per robot: about ten times the whole
        compiled step), and they stay the tests' reference.

    With the numba backend ``sense`` is one call of :func:`sense_kernel`'s compiled
    entry (:func:`~mjrescue.envs.calls.compiled_entry`) with two arguments: a table
    of the addresses of ``data``'s pose arrays and of this sensor's arrays and
    buffers, made when a ``data`` is first handed over (again for another one; its
    arrays stay where they are for its life, and the sensor holds it meanwhile), and
    ``active`` copied into a buffer of its own. So the sensor's arrays are read as
    they were at construction (the formation env's step reads them the same way),
    and the call costs well under a microsecond above the rays themselves; it runs the
    very ray code of the formation env's fused step, bit for bit
    (``tests/formation/test_sensing.py``).
    """

    def __init__(self, model: mujoco.MjModel, agent_body: np.ndarray, directions: np.ndarray,
                 radius: float, sensor_range: float = 1.0, backend: str = "auto",
                 mode: str = "ray", agent_geom: np.ndarray | None = None):
        if not (np.isfinite(sensor_range) and sensor_range > 0):
            raise ValueError(f"sensor_range must be > 0, got {sensor_range!r}")
        if backend not in ("auto", "numba", "mujoco"):
            raise ValueError(f"backend must be 'auto', 'numba' or 'mujoco', got {backend!r}")
        if mode not in ("ray", "sector"):
            raise ValueError(f"mode must be 'ray' or 'sector', got {mode!r}")
        self.mode = mode
        self.sector = mode == "sector"
        self.agent_geom = None if agent_geom is None else np.asarray(agent_geom, np.int32)
        self.model = model
        self.agent_body = np.ascontiguousarray(agent_body, dtype=np.int32)
        self.directions = np.ascontiguousarray(np.asarray(directions, dtype=np.float64))
        self.vec = np.ascontiguousarray(self.directions.reshape(-1))
        self.boundaries = boundary_directions(self.directions)
        self.bvec = np.ascontiguousarray(self.boundaries.reshape(-1))
        self.n_rays = len(directions)
        self.radius = float(radius)
        self.sensor_range = float(sensor_range)
        self.cutoff = self.radius + self.sensor_range
        n = len(self.agent_body)
        self.geoms, self.chan = sensed_geoms(model)
        covered = bool(np.isin(model.geom_type[self.geoms], _KERNEL_TYPES).all())
        if backend == "numba" and not covered:
            raise ValueError("backend='numba' covers sphere, box and cylinder geoms only")
        self.backend = "numba" if backend == "numba" or (backend == "auto" and covered) \
            else "mujoco"
        self.gtype = np.ascontiguousarray(model.geom_type, dtype=np.int32)
        self.gsize = np.ascontiguousarray(model.geom_size, dtype=np.float64)
        self.gbody = np.ascontiguousarray(model.geom_bodyid, dtype=np.int32)
        self.grbound = np.ascontiguousarray(model.geom_rbound, dtype=np.float64)
        self._dist4 = np.full((1, n, self.n_rays, 2), -1.0)
        self._gid4 = np.full((1, n, self.n_rays, 2), -1, dtype=np.int32)
        self._pow4 = np.zeros((1, n, self.n_rays, 2))
        self.dist = self._dist4[0]
        self.geomid = self._gid4[0]
        self._pow = self._pow4[0]
        self._all_active = np.ones(n, dtype=bool)
        self._active = np.ones(n, dtype=bool)
        self._pnt = np.zeros((1, n, 3))
        self._scalars = np.array([self.cutoff, self.radius, self.sensor_range,
                                  float(self.sector)])
        self._unbind()
        self._d = np.empty(self.n_rays)
        self._g = np.empty(self.n_rays, dtype=np.int32)

    def _unbind(self) -> None:
        # (data, table, the arrays it views, the kernel's compiled entry): see _bind
        self._data = self._table = self._table_arrays = self._entry = None

    def _bind(self, data: mujoco.MjData) -> None:
        """The table of :func:`sense_kernel` for ``data`` (its arrays' addresses stay
        for its life) and this sensor's arrays, held with ``data`` as long as it is the
        one sensed."""
        arrays = (data.xpos, data.geom_xpos, data.geom_xmat, self.agent_body,
                  self.directions, self.geoms, self.chan, self.gtype, self.gsize, self.gbody,
                  self.grbound, self.boundaries, self._dist4, self._gid4, self._pow4,
                  self._pnt, self._scalars)
        self._table = address_table(arrays, SENSE_TABLE_DTYPES, name="RaySensor")
        self._table_arrays, self._data = arrays, data
        if self._entry is None:  # the types are fixed: the table and a 1-d bool array
            self._entry = compiled_entry(sense_kernel, (self._table, self._active))

    def __getstate__(self) -> dict:
        # a copy has arrays of its own (and the compiled entry does not pickle): it
        # binds again on its first call; the views of the buffers are made again
        # (a copied view would be an array apart)
        state = dict(self.__dict__)
        for k in ("dist", "geomid", "_pow"):
            del state[k]
        state.update(_data=None, _table=None, _table_arrays=None, _entry=None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.dist, self.geomid, self._pow = self._dist4[0], self._gid4[0], self._pow4[0]

    def sense(self, data: mujoco.MjData, active: np.ndarray | None = None) -> np.ndarray:
        if self.backend == "numba":
            # one compiled call on the arrays bound once (see sense_kernel), no
            # indexing here: the rays and about 0.7 us
            if data is not self._data:
                self._bind(data)
            if active is None:
                act = self._all_active
            else:
                act = self._active
                act[:] = active
            self._entry(self._table, act)
            return self._pow.copy()
        if self.sector:
            return self._sense_mujoco_sectors(data, active)
        return self._sense_mujoco(data, active)

    def _sense_mujoco_sectors(self, data: mujoco.MjData, active: np.ndarray | None):
        if self.agent_geom is None:
            raise ValueError("mode='sector' with backend='mujoco' needs agent_geom")
        m = self.model
        R = self.n_rays
        fromto = np.zeros(6)
        for i, body in enumerate(self.agent_body):
            self.dist[i] = -1.0
            self.geomid[i] = -1
            if active is not None and not active[i]:
                continue
            pnt = data.xpos[body]
            own = int(self.agent_geom[i])
            for k, g in enumerate(self.geoms):  # nearest points
                if m.geom_bodyid[g] == body:
                    continue
                c = int(self.chan[k])
                gap = mujoco.mj_geomDistance(m, data, own, int(g), self.cutoff, fromto)
                t = max(gap + self.radius, 0.0)  # from the centre: the robot is a sphere
                if t > self.cutoff:
                    continue
                u = fromto[3:5] - pnt[:2]
                if t < 1e-12 or np.linalg.norm(u) < 1e-12:
                    u = data.geom_xpos[g, :2] - pnt[:2]
                r = int(np.argmax(self.directions[:, :2] @ u))
                if self.dist[i, r, c] < 0 or t < self.dist[i, r, c]:
                    self.dist[i, r, c] = t
                    self.geomid[i, r, c] = g
            for c, mask in enumerate((_MASK_AGENTS, _MASK_OBSTACLES)):  # boundary rays
                mujoco.mj_multiRay(
                    m=m, d=data, pnt=pnt, vec=self.bvec, geomgroup=mask, flg_static=1,
                    bodyexclude=int(body), geomid=self._g, dist=self._d, normal=None,
                    nray=R, cutoff=self.cutoff,
                )
                for j in range(R):
                    t = self._d[j]
                    if t < 0 or t > self.cutoff:
                        continue
                    for r in (j, (j + 1) % R):
                        if self.dist[i, r, c] < 0 or t < self.dist[i, r, c]:
                            self.dist[i, r, c] = t
                            self.geomid[i, r, c] = self._g[j]
        return power_from_distance(self.dist, self.radius, self.sensor_range)

    def _sense_mujoco(self, data: mujoco.MjData, active: np.ndarray | None) -> np.ndarray:
        m = self.model
        for i, body in enumerate(self.agent_body):
            if active is not None and not active[i]:
                self.dist[i] = -1.0
                self.geomid[i] = -1
                continue
            pnt = data.xpos[body]
            for j, mask in enumerate((_MASK_AGENTS, _MASK_OBSTACLES)):
                mujoco.mj_multiRay(
                    m=m, d=data, pnt=pnt, vec=self.vec, geomgroup=mask, flg_static=1,
                    bodyexclude=int(body), geomid=self._g, dist=self._d, normal=None,
                    nray=self.n_rays, cutoff=self.cutoff,
                )
                far = self._d > self.cutoff
                self._d[far] = -1.0
                self._g[far] = -1
                self.dist[i, :, j] = self._d
                self.geomid[i, :, j] = self._g
        return power_from_distance(self.dist, self.radius, self.sensor_range)
