"""Range sensing in C: ``mujoco.mj_multiRay`` with geom-group masks.

Each robot casts ``n_rays`` planar rays from its centre. One call per robot sees
only robots (geom group 1, its own body excluded), a second only obstacles
(group 2: walls, circles, boxes, threats, buildings). A hit at distance ``d``
from the centre leaves a gap ``g = d - radius`` to the robot's surface, turned
into a *power*

    power = clip(1 - g / range, 0, 1)

1 at contact, falling linearly with the gap, 0 at ``range`` and beyond (and on a
miss, which ``mj_multiRay`` reports as -1).
"""

from __future__ import annotations

import mujoco
import numpy as np

from mjrescue.models.builder import AGENT_GROUP, OBSTACLE_GROUP

_MASK_AGENTS = np.zeros(6, dtype=np.uint8)
_MASK_AGENTS[AGENT_GROUP] = 1
_MASK_OBSTACLES = np.zeros(6, dtype=np.uint8)
_MASK_OBSTACLES[OBSTACLE_GROUP] = 1


def power_from_distance(dist: np.ndarray, radius: float, sensor_range: float) -> np.ndarray:
    """Map ray distances from the centre (-1 = miss) to powers in [0, 1]."""
    dist = np.asarray(dist, dtype=np.float64)
    gap = np.maximum(dist - radius, 0.0)
    power = np.clip(1.0 - gap / sensor_range, 0.0, 1.0)
    return np.where(dist < 0, 0.0, power)


class RaySensor:
    """Neighbour and obstacle powers for every robot of a model.

    ``sense(data)`` returns an array ``(n_agents, n_rays, 2)``: ``[..., 0]`` the
    neighbour power, ``[..., 1]`` the obstacle power. Raw distances of the last
    call stay in ``self.dist`` (same shape, -1 on a miss or beyond range) for
    overlays and tests.
    """

    def __init__(self, model: mujoco.MjModel, agent_body: np.ndarray, directions: np.ndarray,
                 radius: float, sensor_range: float = 1.0):
        if not (np.isfinite(sensor_range) and sensor_range > 0):
            raise ValueError(f"sensor_range must be > 0, got {sensor_range!r}")
        self.model = model
        self.agent_body = np.asarray(agent_body, dtype=np.int32)
        self.vec = np.ascontiguousarray(np.asarray(directions, dtype=np.float64).reshape(-1))
        self.n_rays = len(directions)
        self.radius = float(radius)
        self.sensor_range = float(sensor_range)
        self.cutoff = self.radius + self.sensor_range
        n = len(self.agent_body)
        self.dist = np.full((n, self.n_rays, 2), -1.0)
        self.geomid = np.full((n, self.n_rays, 2), -1, dtype=np.int32)
        self._d = np.empty(self.n_rays)
        self._g = np.empty(self.n_rays, dtype=np.int32)

    def sense(self, data: mujoco.MjData, active: np.ndarray | None = None) -> np.ndarray:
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
                self.dist[i, :, j] = self._d
                self.geomid[i, :, j] = self._g
        # mj_multiRay's cutoff prunes by bounding volume, so a far hit can still
        # come back: everything beyond range reads as a miss
        far = self.dist > self.cutoff
        self.dist[far] = -1.0
        self.geomid[far] = -1
        return power_from_distance(self.dist, self.radius, self.sensor_range)
