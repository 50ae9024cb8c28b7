"""Trajectories in the pedestrian-dynamics community's format: JuPedSim-style SQLite.

:func:`write_jupedsim_sqlite` writes the schema of JuPedSim's SQLite trajectory
writer (version 2), which PedPy reads with ``pedpy.load_trajectory_from_jupedsim_sqlite``
and ``pedpy.load_walkable_area_from_jupedsim_sqlite``:

==================  =========================================================
``trajectory_data`` ``frame INTEGER, id INTEGER, pos_x REAL, pos_y REAL,
                    ori_x REAL, ori_y REAL`` (metres; orientation = unit
                    velocity, ``(1, 0)`` when standing)
``metadata``        ``key TEXT PRIMARY KEY, value TEXT``: ``version`` = 2,
                    ``fps``, plus ours (``source``, ``scene``, ``dt``)
``geometry``        ``hash INTEGER, wkt TEXT``: the walkable area as a WKT
                    polygon (the arena minus walls, boxes and threat cores)
``frame_data``      ``frame INTEGER, geometry_hash INTEGER``
==================  =========================================================

Agents that have left (evacuated or dead) simply have no rows after their last
frame. :func:`record_episode` runs one episode of the physical evacuation env and
writes it; :func:`walkable_area_wkt` builds the polygon from the scene with shapely.
"""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import numpy as np

from mjrescue.models.atomic import atomic_path
from mjrescue.models.scene import Scene


def walkable_area_wkt(scene: Scene) -> str:
    """The floor of ``scene`` minus its walls, boxes, circles and static threat cores."""
    import shapely
    from shapely import affinity
    from shapely.geometry import LineString, Point, box

    ar = scene.arena
    area = box(0.0, 0.0, ar.width, ar.height)
    holes = []
    for w in scene.walls:
        holes.append(LineString([(w.x0, w.y0), (w.x1, w.y1)]).buffer(w.thickness / 2,
                                                                      cap_style="flat"))
    for b in scene.boxes:
        r = box(b.x - b.half_x, b.y - b.half_y, b.x + b.half_x, b.y + b.half_y)
        holes.append(affinity.rotate(r, b.yaw, origin=(b.x, b.y), use_radians=True))
    for c in scene.circles:
        holes.append(Point(c.x, c.y).buffer(c.radius))
    for t in scene.threats:
        if t.motion.kind == "static":
            holes.append(box(t.x - t.half_x, t.y - t.half_y, t.x + t.half_x, t.y + t.half_y))
    if holes:
        area = area.difference(shapely.union_all(holes))
    if area.geom_type == "MultiPolygon":  # keep the part the agents stand in
        area = max(area.geoms, key=lambda g: g.area)
    return area.wkt


def write_jupedsim_sqlite(path: str | Path, positions: np.ndarray, fps: float,
                          walkable_wkt: str, metadata: dict | None = None) -> Path:
    """Write ``positions`` ``(frames, agents, 2)`` (NaN = not present) as JuPedSim SQLite."""
    path = Path(path)
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 2:
        raise ValueError(f"positions must be (frames, agents, 2), got {pos.shape}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps!r}")
    vel = np.zeros_like(pos)
    vel[1:] = pos[1:] - pos[:-1]
    speed = np.linalg.norm(vel, axis=2, keepdims=True)
    ori = np.where(speed > 1e-9, vel / np.maximum(speed, 1e-12), np.array([1.0, 0.0]))
    rows = []
    for f in range(pos.shape[0]):
        for i in range(pos.shape[1]):
            if np.all(np.isfinite(pos[f, i])):
                rows.append((f, i, float(pos[f, i, 0]), float(pos[f, i, 1]),
                             float(ori[f, i, 0]), float(ori[f, i, 1])))
    # a temporary file beside path, renamed over it when complete (atomic)
    with atomic_path(path) as tmp:
        con = sqlite3.connect(tmp)
        try:
            cur = con.cursor()
            cur.execute("CREATE TABLE trajectory_data (frame INTEGER NOT NULL, "
                        "id INTEGER NOT NULL, pos_x REAL NOT NULL, pos_y REAL NOT NULL, ori_x REAL NOT NULL, "
                        "ori_y REAL NOT NULL)")
            cur.execute("CREATE TABLE metadata (key TEXT NOT NULL UNIQUE PRIMARY KEY, "
                        "value TEXT NOT NULL)")
            cur.execute("CREATE TABLE geometry (hash INTEGER NOT NULL UNIQUE, wkt TEXT NOT NULL)")
            cur.execute("CREATE TABLE frame_data (frame INTEGER NOT NULL, "
                        "geometry_hash INTEGER NOT NULL)")
            cur.executemany("INSERT INTO trajectory_data VALUES (?, ?, ?, ?, ?, ?)", rows)
            meta = {"version": "2", "fps": repr(float(fps)), **{k: str(v) for k, v in
                                                              (metadata or {}).items()}}
            cur.executemany("INSERT INTO metadata VALUES (?, ?)", list(meta.items()))
            # a stable hash of the geometry (Python's hash() changes between processes)
            ghash = int.from_bytes(hashlib.blake2b(walkable_wkt.encode(), digest_size=8).digest(),
                                   "big") % (2**62)
            cur.execute("INSERT INTO geometry VALUES (?, ?)", (ghash, walkable_wkt))
            cur.executemany("INSERT INTO frame_data VALUES (?, ?)",
                            [(f, ghash) for f in range(pos.shape[0])])
            cur.execute("CREATE INDEX frame_id_idx ON trajectory_data(frame, id)")
            con.commit()
        finally:
            con.close()
    return path


def record_episode(env, policy, seed: int, path: str | Path | None = None) -> np.ndarray:
    """Run one episode of a physical env (``policy(obs) -> actions``); positions ``(T+1, n, 2)``.

    With ``path`` the trajectory is also written as JuPedSim SQLite (fps = 1 / dt).
    """
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(env)
    frames = [np.where(env.active[:, None], env.positions(), np.nan)]
    while env.agents:
        was = env.active.copy()
        obs, rew, term, trunc, infos = env.step(policy({a: obs[a] for a in env.agents}))
        now = np.where(env.active[:, None], env.positions(), np.nan)
        # a robot that left this step is recorded where it left (``env.left_at``, taken
        # before the env parks it outside the arena)
        for i in np.flatnonzero(was & ~env.active):
            now[i] = env.left_at[i]
        frames.append(now)
    pos = np.asarray(frames)
    if path is not None:
        write_jupedsim_sqlite(path, pos, fps=1.0 / env.dt,
                              walkable_wkt=walkable_area_wkt(env.scene),
                              metadata={"source": "mjrescue", "scene": env.scene.name,
                                        "dt": env.dt})
    return pos
