"""Wall rays of the rescue city: the radiation shares of the fire model, cast in the MuJoCo scene.

ResQ (the RCRS fire simulator) splits the heat a building radiates among the
buildings that its walls "see": each wall emits ``ceil(length * ray_rate)`` rays
from random points on the wall in uniformly random directions, and building ``j``
gets the share of building ``i``'s rays whose first hit is a wall of ``j``
(``connectedValues`` in ResQ's ``firesimulator/world/Wall.java``). The rays are
drawn once per map.

Two casters give the same matrix:

- :func:`wall_ray_weights_reference` casts every bundle of rays with
  ``mujoco.mj_multiRay`` against the building geoms (geom group 2). MuJoCo tests
  each call's rays against every geom of the model (it culls by distance and
  bounding angles, but after visiting each geom), so a map of ``n`` buildings costs
  ``O(n)`` rays times ``O(n)`` geoms: a 2960-building city takes four times the rays
  of the 740-building one and about five times the time per ray.
- :func:`wall_ray_weights` (the one maps use) draws the same rays from the same
  generator and casts them against the same geoms, read from the compiled
  ``MjModel`` (``geom_xpos``, ``geom_size``, ``geom_rbound``), with MuJoCo's own
  rules: ``mj_multiRay`` drops geoms whose centre is farther than
  ``cutoff + geom_rbound`` from the ray's start, and its box test
  (``ray_box`` in MuJoCo's ``src/engine/engine_ray.c``: the face planes of the box
  in its frame, a hit where the face rectangle contains the crossing, the nearest
  hit wins, ties to the lower geom id) is repeated here operation for operation.
  Only the geoms of the grid cells a ray crosses are tested (a uniform grid walked
  cell by cell, Amanatides & Woo, "A fast voxel traversal algorithm for ray
  tracing", Eurographics 1987), and a ray stops at the first cell that ends beyond
  its nearest hit: ``O(1)`` geoms per ray, so the cost grows with the rays, i.e.
  linearly in the buildings. It is hand-written (numba) because MuJoCo has no
  ray query restricted to a set of geoms, and neither a KD-tree of centres nor
  ``mj_multiRay`` itself gives each ray's first hit among nearby boxes only.

``tests/rescue/test_rescue.py`` holds the two to the same matrix, and the default map's
matrix to a checksum taken from the reference caster.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import scipy.sparse as sp

#: MuJoCo's ``mjMINVAL``: ``ray_box`` skips a face axis when ``|vec| <= mjMINVAL``.
MJ_MINVAL = 1e-15
#: Ray start height above the ground, metres (every building is at least one floor, 3 m).
RAY_Z = 1.5
#: Offset of a ray's start from its wall, outward, metres.
WALL_OFFSET = 1e-3
#: Grid cell of the fast caster, metres (buildings are 12-20 m across on the study's map).
GRID_CELL = 10.0


def wall_segments(city) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every building's four walls: ``(owner, a, b, outward_normal)``, axis-aligned boxes."""
    n = city.n_buildings
    x, y, hx, hy = city.bx, city.by, city.half_x, city.half_y
    cx = np.stack([x - hx, x + hx, x + hx, x - hx], axis=1)  # corners, counter-clockwise
    cy = np.stack([y - hy, y - hy, y + hy, y + hy], axis=1)
    a = np.stack([cx, cy], axis=2).reshape(-1, 2)
    b = np.stack([np.roll(cx, -1, axis=1), np.roll(cy, -1, axis=1)], axis=2).reshape(-1, 2)
    nrm = np.tile(np.array([(0, -1), (1, 0), (0, 1), (-1, 0)], float), (n, 1))
    return np.repeat(np.arange(n), 4), a, b, nrm


def _scene_arrays(city, model):
    """``(model, data, geom_to_building, group mask)`` of the city's compiled scene."""
    import mujoco

    from ..builder import OBSTACLE_GROUP

    if model is None:
        model = city.model()[0]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geom_to_b = np.full(model.ngeom, -1, dtype=np.int64)
    for i, b in enumerate(city.scene.buildings):
        geom_to_b[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, b.name)] = i
    mask = np.zeros(6, dtype=np.uint8)
    mask[OBSTACLE_GROUP] = 1
    return model, data, geom_to_b, mask


def _weights(owner_of_ray, hit_building, total, nb) -> sp.csr_matrix:
    """The share matrix from each counted ray's ``(owner, hit)`` and each owner's ray total."""
    if len(owner_of_ray) == 0:
        return sp.csr_matrix((nb, nb))
    key, counts = np.unique(owner_of_ray * nb + hit_building, return_counts=True)
    i, j = key // nb, key % nb
    return sp.csr_matrix((counts.astype(float) / total[i], (i, j)), shape=(nb, nb))


def wall_ray_weights_reference(city, model=None, ray_rate: float = 2.5,
                               max_distance: float = 200.0, seed: int = 0,
                               rays_per_point: int = 16) -> sp.csr_matrix:
    """Radiation shares ``W[i, j]`` cast with ``mujoco.mj_multiRay`` (see the module docstring).

    As in ResQ, each wall emits ``ceil(length * ray_rate)`` rays (``ray_rate`` per metre;
    the RCRS maps use 0.0025 per mm) from random points on the wall in uniformly random
    directions; ``mj_multiRay`` ignores geoms farther than ``max_distance`` metres (its
    ``cutoff``). The rays are cast 1.5 m above the ground against the geoms of group 2;
    a ray pointing into its own building is a self hit (counted in the denominator,
    giving nothing), as is a ray that leaves the map or hits the border.
    ``rays_per_point`` rays share one start point so that one ``mj_multiRay`` call
    casts several. Per start point the generator gives the point's position on the
    wall (one uniform), then the directions of its rays.
    """
    import mujoco

    model, data, geom_to_b, mask = _scene_arrays(city, model)
    rng = np.random.default_rng(seed)
    owners, a, b, nrm = wall_segments(city)
    lengths = np.linalg.norm(b - a, axis=1)
    nb = city.n_buildings
    total = np.zeros(nb)
    dist = np.empty(rays_per_point)
    gid = np.empty(rays_per_point, dtype=np.int32)
    hit_owner, hit_b = [], []
    for w in range(len(owners)):
        i = int(owners[w])
        n_rays = int(math.ceil(lengths[w] * ray_rate))
        total[i] += n_rays
        left = n_rays
        for _ in range(int(math.ceil(n_rays / rays_per_point))):
            m = min(rays_per_point, left)
            left -= m
            p = a[w] + rng.uniform() * (b[w] - a[w]) + nrm[w] * WALL_OFFSET
            ang = rng.uniform(0, 2 * np.pi, m)
            vec = np.stack([np.cos(ang), np.sin(ang), np.zeros(m)], axis=1)
            vec = np.ascontiguousarray(vec[vec[:, :2] @ nrm[w] > 0])
            k = len(vec)
            if k == 0:
                continue
            mujoco.mj_multiRay(m=model, d=data, pnt=np.array([p[0], p[1], RAY_Z]),
                               vec=vec.reshape(-1), geomgroup=mask, flg_static=1,
                               bodyexclude=-1, geomid=gid[:k], dist=dist[:k], normal=None,
                               nray=k, cutoff=max_distance)
            for g, d in zip(gid[:k], dist[:k]):
                if g < 0 or d < 0:
                    continue
                j = int(geom_to_b[g])
                if j >= 0 and j != i:
                    hit_owner.append(i)
                    hit_b.append(j)
    return _weights(np.asarray(hit_owner, np.int64), np.asarray(hit_b, np.int64), total, nb)


def draw_wall_rays(city, ray_rate: float = 2.5, seed: int = 0, rays_per_point: int = 16):
    """The rays of :func:`wall_ray_weights_reference`, drawn at once from the same stream.

    ``Generator.uniform(low, high)`` is ``low + (high - low) * next_double``, so the
    reference's per-point ``uniform()`` then ``uniform(0, 2 pi, m)`` read one stream of
    doubles that ``Generator.random(total)`` returns in the same order. Returns
    ``(point_xy, point_owner, ray_point, ray_vec, total)``: start points (outward
    directions only kept, as in the reference), each ray's point, its direction
    ``(cos, sin)`` and each building's number of rays (the denominator).
    """
    owners, a, b, nrm = wall_segments(city)
    lengths = np.linalg.norm(b - a, axis=1)
    n_rays = np.ceil(lengths * ray_rate).astype(np.int64)
    n_pts = -(-n_rays // rays_per_point)
    total = np.bincount(owners, weights=n_rays, minlength=city.n_buildings).astype(float)
    wall_of_pt = np.repeat(np.arange(len(owners)), n_pts)
    # rays of each point: rays_per_point, the wall's last point the rest
    first_pt = np.cumsum(n_pts) - n_pts
    k_in_wall = np.arange(len(wall_of_pt)) - first_pt[wall_of_pt]
    m = np.minimum(rays_per_point, n_rays[wall_of_pt] - k_in_wall * rays_per_point)
    stride = 1 + m
    start = np.cumsum(stride) - stride
    u = np.random.default_rng(seed).random(int(stride.sum()))
    w = wall_of_pt
    pt = a[w] + u[start][:, None] * (b[w] - a[w]) + nrm[w] * WALL_OFFSET
    ray_pt = np.repeat(np.arange(len(w)), m)
    ray_pos = np.arange(len(ray_pt)) - np.repeat(np.cumsum(m) - m, m)
    ang = (2 * np.pi) * u[start[ray_pt] + 1 + ray_pos]
    vec = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    n_ray = nrm[w[ray_pt]]
    keep = vec[:, 0] * n_ray[:, 0] + vec[:, 1] * n_ray[:, 1] > 0
    return pt, owners[w], ray_pt[keep], vec[keep], total


@numba.njit(cache=True)
def _ray_box(px, py, pz, dx, dy, cx, cy, cz, hx, hy, hz):  # pragma: no cover - compiled
    """MuJoCo's ``ray_box`` for an axis-aligned box and a horizontal ray, step for step."""
    lx, ly, lz = px - cx, py - cy, pz - cz
    x = -1.0
    if abs(dx) > MJ_MINVAL:
        for side in (-1.0, 1.0):
            sol = (side * hx - lx) / dx
            if sol >= 0:
                p0 = ly + sol * dy
                p1 = lz + sol * 0.0
                if abs(p0) <= hy and abs(p1) <= hz and (x < 0 or sol < x):
                    x = sol
    if abs(dy) > MJ_MINVAL:
        for side in (-1.0, 1.0):
            sol = (side * hy - ly) / dy
            if sol >= 0:
                p0 = lx + sol * dx
                p1 = lz + sol * 0.0
                if abs(p0) <= hx and abs(p1) <= hz and (x < 0 or sol < x):
                    x = sol
    return x


@numba.njit(cache=True)
def _cast(pt, pz, ray_pt, vec, gx, gy, gz, ghx, ghy, ghz, reach, cell_ptr, cell_geom, x0, y0,
          cs, ncx, ncy, t_max):  # pragma: no cover - compiled
    """First geom hit by each ray (-1: none), walking the grid (see the module docstring).

    ``reach[g]``: geom ``g`` counts for a start point when its centre is within
    ``cutoff + rbound`` (``inf``: no cutoff for this geom), as ``mj_multiRay``.
    """
    n = ray_pt.shape[0]
    out = np.full(n, -1, np.int64)
    for r in range(n):
        q = ray_pt[r]
        px, py = pt[q, 0], pt[q, 1]
        dx, dy = vec[r, 0], vec[r, 1]
        ix = min(max(int(math.floor((px - x0) / cs)), 0), ncx - 1)
        iy = min(max(int(math.floor((py - y0) / cs)), 0), ncy - 1)
        sx = 1 if dx > 0 else -1
        sy = 1 if dy > 0 else -1
        inf = np.inf
        if dx != 0:
            tx = ((x0 + (ix + (1 if dx > 0 else 0)) * cs) - px) / dx
            dtx = cs / abs(dx)
        else:
            tx, dtx = inf, inf
        if dy != 0:
            ty = ((y0 + (iy + (1 if dy > 0 else 0)) * cs) - py) / dy
            dty = cs / abs(dy)
        else:
            ty, dty = inf, inf
        best, best_g = -1.0, -1
        while True:
            c = ix * ncy + iy
            for k in range(cell_ptr[c], cell_ptr[c + 1]):
                g = cell_geom[k]
                ddx, ddy, ddz = gx[g] - px, gy[g] - py, gz[g] - pz
                if math.sqrt(ddx * ddx + ddy * ddy + ddz * ddz) > reach[g]:
                    continue
                t = _ray_box(px, py, pz, dx, dy, gx[g], gy[g], gz[g], ghx[g], ghy[g], ghz[g])
                if t >= 0 and (best < 0 or t < best or (t == best and g < best_g)):
                    best, best_g = t, g
            t_exit = min(tx, ty)
            if (best >= 0 and best < t_exit) or t_exit > t_max:
                break
            if tx < ty:
                ix += sx
                tx += dtx
            else:
                iy += sy
                ty += dty
            if ix < 0 or iy < 0 or ix >= ncx or iy >= ncy:
                break
        out[r] = best_g
    return out


def wall_ray_weights(city, model=None, ray_rate: float = 2.5, max_distance: float = 200.0,
                     seed: int = 0, rays_per_point: int = 16) -> sp.csr_matrix:
    """Radiation shares ``W[i, j]``: of the rays leaving building ``i``'s walls, the share
    whose first hit is a wall of building ``j`` (ResQ's ``connectedValues``).

    The rays of :func:`wall_ray_weights_reference` (same generator, same geoms, same
    MuJoCo rules), cast with the grid walk of the module docstring: the same matrix in
    time linear in the buildings. Geoms other than axis-aligned boxes (none in a
    generated city) send the map to the reference caster.
    """
    import mujoco

    model, data, geom_to_b, mask = _scene_arrays(city, model)
    grp = np.clip(model.geom_group, 0, 5)
    rgba_a = model.geom_rgba[:, 3].copy()  # ray_eliminate: invisible geoms are not hit
    if model.nmat:
        has_mat = model.geom_matid >= 0
        rgba_a[has_mat] = model.mat_rgba[model.geom_matid[has_mat], 3]
    geoms = np.flatnonzero((mask[grp] == 1) & (rgba_a != 0))
    boxes = model.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_BOX
    eye = np.all(data.geom_xmat[geoms] == np.eye(3).reshape(-1), axis=1)
    if not (boxes.all() and eye.all()):
        return wall_ray_weights_reference(city, model, ray_rate, max_distance, seed,
                                          rays_per_point)
    pt, pt_owner, ray_pt, vec, total = draw_wall_rays(city, ray_rate, seed, rays_per_point)
    nb = city.n_buildings
    pos = data.geom_xpos[geoms]
    size = model.geom_size[geoms]
    # mj_multiRay's cutoff acts on the geoms of bodies with a bounding volume
    has_bvh = model.body_bvhadr[model.geom_bodyid[geoms]] != -1
    reach = np.where(has_bvh, max_distance + model.geom_rbound[geoms], np.inf)
    lo = (pos[:, :2] - size[:, :2]).min(axis=0) - GRID_CELL
    hi = (pos[:, :2] + size[:, :2]).max(axis=0) + GRID_CELL
    ncx, ncy = (int(v) for v in np.ceil((hi - lo) / GRID_CELL))
    pad = 0.5  # geoms join the cells they overlap and those within pad metres
    c0 = np.floor((pos[:, :2] - size[:, :2] - pad - lo) / GRID_CELL).astype(np.int64)
    c1 = np.floor((pos[:, :2] + size[:, :2] + pad - lo) / GRID_CELL).astype(np.int64)
    c0, c1 = np.clip(c0, 0, [ncx - 1, ncy - 1]), np.clip(c1, 0, [ncx - 1, ncy - 1])
    # each geom's block of cells, flat, in geom order (each cell lists its geoms by id)
    kx, ky = c1[:, 0] - c0[:, 0] + 1, c1[:, 1] - c0[:, 1] + 1
    members = np.repeat(np.arange(len(geoms)), kx * ky)
    local = np.arange(len(members)) - np.repeat(np.cumsum(kx * ky) - kx * ky, kx * ky)
    cells = (c0[members, 0] + local // ky[members]) * ncy + c0[members, 1] + local % ky[members]
    order = np.argsort(cells, kind="stable")
    cell_ptr = np.zeros(ncx * ncy + 1, np.int64)
    np.add.at(cell_ptr, cells + 1, 1)
    cell_ptr = np.cumsum(cell_ptr)
    t_max = 1.01 * (max_distance + 2 * float(model.geom_rbound[geoms].max())) + GRID_CELL
    hit = _cast(np.ascontiguousarray(pt), RAY_Z, ray_pt.astype(np.int64),
                np.ascontiguousarray(vec), *(np.ascontiguousarray(pos[:, k]) for k in range(3)),
                *(np.ascontiguousarray(size[:, k]) for k in range(3)), reach, cell_ptr,
                members[order].astype(np.int64), float(lo[0]), float(lo[1]), GRID_CELL, ncx,
                ncy, t_max)
    owner = pt_owner[ray_pt]
    j = np.where(hit >= 0, geom_to_b[geoms[np.maximum(hit, 0)]], -1)
    ok = (j >= 0) & (j != owner)
    return _weights(owner[ok], j[ok], total, nb)
