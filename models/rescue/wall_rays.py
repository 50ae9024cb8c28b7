"""Radiation rays between polygon buildings, cast as the RoboCup Rescue fire simulator casts them.

The server's rule (``modules/oldsims/firesimulator/world/Wall.java``, ``findHits``, and
``Building.initWallValues``; ``firesimulator/util/Geometry.java`` for the points):

- every wall of every building (``Building.initWalls``: apex ``k`` to ``k + 1``, and
  the closing wall from the last apex back to the first; walls of zero length are
  dropped, ``Wall.validate``) emits ``ceil(length_mm x ray_rate)`` rays, ``ray_rate``
  being ``resq-fire.ray_rate`` (0.0025 per mm in every map; a Java ``float`` times
  the ``double`` length, reproduced here with :data:`numpy.float32`);
- a ray starts at a uniformly random point of its wall (``Geometry.getRndPoint(a, b)``)
  and runs ``resq-fire.max_ray_distance`` (200 000 mm) in a uniformly random direction
  over the full circle (``getRndPoint(start, length)``: ``x = sin(angle) d``,
  ``y = cos(angle) d``), *not* only outward;
- it is tested against every other wall of the map (the emitting wall excepted; the
  other walls of its own building included): the crossing nearest to the start wins
  (``Geometry.intersect``: both segment parameters in ``[0, 1]``);
- a ray whose nearest wall belongs to its own building is a self hit, one that meets
  nothing is lost; both count in the building's total of rays;
  ``W[i, j] = hits of j / total rays of i`` (``connectedValues``).

Where we differ: the server works in integer millimetres with ``float`` crossings and
its own generator (``Rnd``, seeded by ``random.seed``); we compute in ``float64``
millimetres with NumPy's generator (seeded per map): the same rule, other random
rays. Ties (a ray through a shared corner) go to the wall listed first, as the
server's strict ``<`` does.

Two casters give the same hits (``tests/rescue/test_rescue_gml.py``):
:func:`cast_reference` tests every ray against every wall (NumPy, in chunks: the
rule as written, ``O(rays x walls)``); :func:`cast` walks a uniform grid cell by cell
(Amanatides & Woo, "A fast voxel traversal algorithm for ray tracing", Eurographics
1987) and stops at the first cell that ends beyond the nearest hit, ``O(1)`` walls
per cell. It is hand-written (numba) because no geometry library here answers
"first segment hit by each of many rays": shapely's ``STRtree.query`` returns every
wall whose box meets a ray's box, which for 200 m rays is most of a district.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import scipy.sparse as sp

#: Grid cell of :func:`cast`, millimetres.
GRID_CELL_MM = 10_000.0


def draw_rays(wall_a: np.ndarray, wall_b: np.ndarray, ray_rate: float, max_distance_mm: float,
              seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rays of every wall: ``(wall_of_ray, start, end)`` (millimetres).

    ``wall_a`` / ``wall_b``: ``(n_walls, 2)`` ends of each wall. Per wall
    ``ceil(length x float32(ray_rate))`` rays; one generator draws, for all rays at
    once, the position along the wall, then the direction.
    """
    d = wall_b - wall_a
    length = np.hypot(d[:, 0], d[:, 1])
    rate = float(np.float32(ray_rate))
    n = np.ceil(length * rate).astype(np.int64)
    n[length == 0] = 0
    wall = np.repeat(np.arange(len(length)), n)
    rng = np.random.default_rng(seed)
    u = rng.random(len(wall))
    ang = rng.random(len(wall)) * 2.0 * np.pi
    start = wall_a[wall] + u[:, None] * d[wall]
    end = start + max_distance_mm * np.stack([np.sin(ang), np.cos(ang)], axis=1)
    return wall, start, end


def _hit_params(p, r, q0, q):
    """Ray parameters ``t`` of the crossings of rays ``p + t r`` with walls
    ``q0 + s q`` (``inf`` where they do not cross), elementwise."""
    denom = r[:, 0] * q[:, 1] - r[:, 1] * q[:, 0]
    w = q0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[:, 0] * q[:, 1] - w[:, 1] * q[:, 0]) / denom
        s = (w[:, 0] * r[:, 1] - w[:, 1] * r[:, 0]) / denom
    ok = (denom != 0) & (t >= 0) & (t <= 1) & (s >= 0) & (s <= 1)
    return np.where(ok, t, np.inf)


def cast_reference(wall_a, wall_b, wall_of_ray, start, end, chunk: int = 256) -> np.ndarray:
    """The first wall each ray meets (-1: none), every ray against every wall."""
    q = wall_b - wall_a
    out = np.full(len(start), -1, dtype=np.int64)
    idx = np.arange(len(wall_a))
    for lo in range(0, len(start), chunk):
        hi = min(lo + chunk, len(start))
        p, r = start[lo:hi], end[lo:hi] - start[lo:hi]
        k = hi - lo
        t = _hit_params(np.repeat(p, len(q), axis=0), np.repeat(r, len(q), axis=0),
                        np.tile(wall_a, (k, 1)), np.tile(q, (k, 1))).reshape(k, len(q))
        t[np.arange(k), wall_of_ray[lo:hi]] = np.inf  # the emitting wall
        best = np.argmin(t, axis=1)  # first index among equal t: the wall listed first
        hit = np.isfinite(t[np.arange(k), best])
        out[lo:hi] = np.where(hit, idx[best], -1)
    return out


@numba.njit(cache=True)
def _cast_grid(ax, ay, qx, qy, wall_of_ray, px, py, rx, ry, cell_ptr, cell_wall, x0, y0, cs,
               ncx, ncy):  # pragma: no cover - compiled
    n = px.shape[0]
    out = np.full(n, -1, np.int64)
    for k in range(n):
        sx, sy, dx, dy = px[k], py[k], rx[k], ry[k]
        own = wall_of_ray[k]
        ix = min(max(int(math.floor((sx - x0) / cs)), 0), ncx - 1)
        iy = min(max(int(math.floor((sy - y0) / cs)), 0), ncy - 1)
        stx = 1 if dx > 0 else -1
        sty = 1 if dy > 0 else -1
        if dx != 0:
            tx = ((x0 + (ix + (1 if dx > 0 else 0)) * cs) - sx) / dx
            dtx = cs / abs(dx)
        else:
            tx, dtx = np.inf, np.inf
        if dy != 0:
            ty = ((y0 + (iy + (1 if dy > 0 else 0)) * cs) - sy) / dy
            dty = cs / abs(dy)
        else:
            ty, dty = np.inf, np.inf
        best, best_w = np.inf, -1
        while True:
            c = ix * ncy + iy
            for j in range(cell_ptr[c], cell_ptr[c + 1]):
                w = cell_wall[j]
                if w == own:
                    continue
                denom = dx * qy[w] - dy * qx[w]
                if denom == 0.0:
                    continue
                wx, wy = ax[w] - sx, ay[w] - sy
                t = (wx * qy[w] - wy * qx[w]) / denom
                s = (wx * dy - wy * dx) / denom
                if (t >= 0.0 and t <= 1.0 and s >= 0.0 and s <= 1.0
                        and (t < best or (t == best and w < best_w))):
                    best, best_w = t, w
            t_exit = min(tx, ty)
            if best < t_exit or t_exit > 1.0:
                break
            if tx < ty:
                ix += stx
                tx += dtx
            else:
                iy += sty
                ty += dty
            if ix < 0 or iy < 0 or ix >= ncx or iy >= ncy:
                break
        out[k] = best_w
    return out


def cast(wall_a, wall_b, wall_of_ray, start, end, cell: float = GRID_CELL_MM) -> np.ndarray:
    """:func:`cast_reference`'s hits, walking a grid (see the module docstring)."""
    q = wall_b - wall_a
    lo = np.minimum(wall_a, wall_b).min(axis=0) - cell
    hi = np.maximum(wall_a, wall_b).max(axis=0) + cell
    ncx, ncy = np.ceil((hi - lo) / cell).astype(np.int64).tolist()
    pad = 1.0  # a wall joins the cells its box overlaps, and those within a millimetre
    c0 = np.floor((np.minimum(wall_a, wall_b) - pad - lo) / cell).astype(np.int64)
    c1 = np.floor((np.maximum(wall_a, wall_b) + pad - lo) / cell).astype(np.int64)
    c0, c1 = np.clip(c0, 0, [ncx - 1, ncy - 1]), np.clip(c1, 0, [ncx - 1, ncy - 1])
    kx, ky = c1[:, 0] - c0[:, 0] + 1, c1[:, 1] - c0[:, 1] + 1
    members = np.repeat(np.arange(len(wall_a)), kx * ky)
    local = np.arange(len(members)) - np.repeat(np.cumsum(kx * ky) - kx * ky, kx * ky)
    cells = (c0[members, 0] + local // ky[members]) * ncy + c0[members, 1] + local % ky[members]
    order = np.argsort(cells, kind="stable")
    cell_ptr = np.zeros(ncx * ncy + 1, np.int64)
    np.add.at(cell_ptr, cells + 1, 1)
    cell_ptr = np.cumsum(cell_ptr)
    r = end - start
    f = np.ascontiguousarray
    return _cast_grid(f(wall_a[:, 0]), f(wall_a[:, 1]), f(q[:, 0]), f(q[:, 1]),
                      wall_of_ray.astype(np.int64), f(start[:, 0]), f(start[:, 1]), f(r[:, 0]),
                      f(r[:, 1]), cell_ptr, members[order].astype(np.int64), float(lo[0]),
                      float(lo[1]), float(cell), ncx, ncy)


def ray_weights(wall_owner, wall_a, wall_b, n_buildings: int, ray_rate: float,
                max_distance_mm: float, seed: int, reference: bool = False) -> sp.csr_matrix:
    """``W[i, j]``: the share of building ``i``'s rays whose first wall is one of ``j``'s
    (the server's ``connectedValues``, see the module docstring)."""
    wall_of_ray, start, end = draw_rays(wall_a, wall_b, ray_rate, max_distance_mm, seed)
    hit = (cast_reference if reference else cast)(wall_a, wall_b, wall_of_ray, start, end)
    owner = wall_owner[wall_of_ray]
    total = np.bincount(owner, minlength=n_buildings).astype(float)
    j = np.where(hit >= 0, wall_owner[np.maximum(hit, 0)], -1)
    ok = (j >= 0) & (j != owner)
    if not ok.any():
        return sp.csr_matrix((n_buildings, n_buildings))
    key, counts = np.unique(owner[ok] * n_buildings + j[ok], return_counts=True)
    i, jj = key // n_buildings, key % n_buildings
    return sp.csr_matrix((counts / total[i], (i, jj)), shape=(n_buildings, n_buildings))
