"""Rasterize a :class:`~mjrescue.models.scene.Scene` into the evacuation grid.

The discrete layer of the evacuation study: square cells of ``cell`` metres
(1 m by default, the study's unit), indexed ``[y, x]`` with row 0 at the bottom
(``y = 0``) so that cell ``(x, y)`` covers ``[x, x+1) x [y, y+1)`` metres.

What a cell is, decided by its **centre** point:

- *blocked*: the centre lies inside a wall's rectangle (its segment widened by
  its thickness), a box obstacle or a circle obstacle. Author interior walls
  through cell centres with thickness = one cell and the grid and the MJCF agree
  exactly;
- *core*: inside a static threat's rectangle; *danger*: inside the threat widened
  by its ``danger_margin`` (the study's one-cell ring; the core is danger too);
- *exit*: inside an exit rectangle;
- the *starts* are the cells holding each :class:`AgentStart`.

Moving threats (``ThreatMotion.kind`` ``path`` or ``random``) are not burnt into
the masks; they become :class:`MovingThreat` records (size in cells, margin, the
cyclic cell path) that the grid env and the learners' kernels move each step.

The move rule shared by the env, the learners' kernels and the BFS oracle lives
here too (:func:`try_move`): 8 moves, counter-clockwise from east; a move into a
blocked cell or off the grid leaves the agent where it is, and a diagonal move
may not cut the corner of a blocked cell.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numba
import numpy as np

from ..scene import Scene, Threat, Wall

#: Action k moves by (DX[k], DY[k]): E, NE, N, NW, W, SW, S, SE.
DX = np.array([1, 1, 0, -1, -1, -1, 0, 1], dtype=np.int64)
DY = np.array([0, 1, 1, 1, 0, -1, -1, -1], dtype=np.int64)
ACTION_NAMES = ("E", "NE", "N", "NW", "W", "SW", "S", "SE")
N_ACTIONS = 8

_EPS = 1e-9


@dataclass(frozen=True)
class MovingThreat:
    """A threat that moves on the grid, one cell per step at most.

    ``x, y`` is its lower-left cell at the start; it covers ``w x h`` cells and its
    danger area is the rectangle widened by ``margin`` cells on every side.
    """

    name: str
    x: int
    y: int
    w: int
    h: int
    margin: int
    kind: str
    """``path`` (cyclic cell path ``path``) or ``random`` (a random neighbour cell each step)."""
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    """``(L, 2)`` lower-left cells visited in turn (``path`` only), one per step."""


@dataclass(frozen=True)
class Grid:
    """The occupancy grid of one scene (all masks ``(ny, nx)`` bool, ``[y, x]``)."""

    name: str
    nx: int
    ny: int
    cell: float
    blocked: np.ndarray
    core: np.ndarray
    danger: np.ndarray
    exits: np.ndarray
    starts: np.ndarray
    """``(n_agents, 2)`` int cells ``(x, y)``."""
    moving: tuple[MovingThreat, ...] = ()

    @property
    def n_cells(self) -> int:
        return self.nx * self.ny

    @property
    def target(self) -> tuple[int, int]:
        """The first exit cell in row-major order from the top right (the 'target')."""
        ys, xs = np.nonzero(self.exits)
        order = np.lexsort((-xs, -ys))
        return int(xs[order[0]]), int(ys[order[0]])

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        cx = min(max(int(math.floor(x / self.cell)), 0), self.nx - 1)
        cy = min(max(int(math.floor(y / self.cell)), 0), self.ny - 1)
        return cx, cy

    def centre(self, cx: int, cy: int) -> tuple[float, float]:
        return ((cx + 0.5) * self.cell, (cy + 0.5) * self.cell)

    def passable(self) -> np.ndarray:
        """Cells an agent may stand on safely (not blocked, not static danger)."""
        return ~self.blocked & ~self.danger


def _wall_mask(w: Wall, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    ux, uy = w.x1 - w.x0, w.y1 - w.y0
    length = math.hypot(ux, uy)
    ux, uy = ux / length, uy / length
    rx, ry = px - w.x0, py - w.y0
    along = rx * ux + ry * uy
    across = -rx * uy + ry * ux
    return (along >= -_EPS) & (along <= length + _EPS) & (np.abs(across) <= w.thickness / 2 + _EPS)


def _rect_mask(x, y, hx, hy, yaw, px, py) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    rx, ry = px - x, py - y
    lx = rx * c + ry * s
    ly = -rx * s + ry * c
    return (np.abs(lx) <= hx + _EPS) & (np.abs(ly) <= hy + _EPS)


def _threat_cells(t: Threat, cell: float) -> tuple[int, int, int, int, int]:
    w = max(1, int(round(2 * t.half_x / cell)))
    h = max(1, int(round(2 * t.half_y / cell)))
    x0 = int(round((t.x - t.half_x) / cell))
    y0 = int(round((t.y - t.half_y) / cell))
    margin = int(round(t.danger_margin / cell))
    return x0, y0, w, h, margin


def _path_cells(t: Threat, cell: float, w: int, h: int) -> np.ndarray:
    """Lower-left cells along the closed polyline of threat *centres*, one cell a step."""
    pts = list(t.motion.waypoints)
    if pts[0] != pts[-1]:
        pts.append(pts[0])
    ll = [
        (int(round((px - w * cell / 2) / cell)), int(round((py - h * cell / 2) / cell)))
        for px, py in pts
    ]
    out: list[tuple[int, int]] = []
    for (ax, ay), (bx, by) in zip(ll[:-1], ll[1:]):
        n = max(abs(bx - ax), abs(by - ay))
        for k in range(n):
            out.append((ax + round(k * (bx - ax) / n), ay + round(k * (by - ay) / n)))
    if not out:
        out = [ll[0]]
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


def rasterize(scene: Scene, cell: float = 1.0) -> Grid:
    """The evacuation grid of ``scene`` (see the module docstring for the rules)."""
    if not (math.isfinite(cell) and cell > 0):
        raise ValueError(f"cell must be > 0, got {cell!r}")
    ar = scene.arena
    nx = int(round(ar.width / cell))
    ny = int(round(ar.height / cell))
    if abs(nx * cell - ar.width) > 1e-6 or abs(ny * cell - ar.height) > 1e-6:
        raise ValueError(
            f"arena {ar.width} x {ar.height} m is not a whole number of {cell} m cells"
        )
    ys, xs = np.mgrid[0:ny, 0:nx]
    px = (xs + 0.5) * cell
    py = (ys + 0.5) * cell
    blocked = np.zeros((ny, nx), dtype=bool)
    for w in scene.walls:
        blocked |= _wall_mask(w, px, py)
    for b in scene.boxes:
        blocked |= _rect_mask(b.x, b.y, b.half_x, b.half_y, b.yaw, px, py)
    for c in scene.circles:
        blocked |= (px - c.x) ** 2 + (py - c.y) ** 2 <= c.radius**2 + _EPS
    core = np.zeros_like(blocked)
    danger = np.zeros_like(blocked)
    moving: list[MovingThreat] = []
    for t in scene.threats:
        if t.motion.kind == "static":
            core |= _rect_mask(t.x, t.y, t.half_x, t.half_y, 0.0, px, py)
            m = t.danger_margin
            danger |= _rect_mask(t.x, t.y, t.half_x + m, t.half_y + m, 0.0, px, py)
        else:
            x0, y0, w, h, margin = _threat_cells(t, cell)
            path = _path_cells(t, cell, w, h) if t.motion.kind == "path" else None
            moving.append(
                MovingThreat(
                    name=t.name, x=x0, y=y0, w=w, h=h, margin=margin, kind=t.motion.kind,
                    **({"path": path} if path is not None else {}),
                )
            )
    exits = np.zeros_like(blocked)
    for e in scene.exits:
        exits |= _rect_mask(e.x, e.y, e.half_x, e.half_y, 0.0, px, py)
    if scene.exits and not exits.any():
        raise ValueError(f"scene {scene.name!r}: no exit covers a cell centre")
    starts = np.array(
        [
            [min(max(int(math.floor(a.x / cell)), 0), nx - 1),
             min(max(int(math.floor(a.y / cell)), 0), ny - 1)]
            for a in scene.agents
        ],
        dtype=np.int64,
    ).reshape(-1, 2)
    for sx, sy in starts:
        if blocked[sy, sx]:
            raise ValueError(f"scene {scene.name!r}: a start cell ({sx}, {sy}) is blocked")
    return Grid(
        name=scene.name, nx=nx, ny=ny, cell=cell, blocked=blocked, core=core,
        danger=danger, exits=exits, starts=starts, moving=tuple(moving),
    )


# --------------------------------------------------------------------------- kernels
# Small numba functions: the grid env calls them one step at a time, the learners'
# kernels call them inside their compiled loops, the oracle uses the same rule.


@numba.njit(cache=True)
def try_move(blocked, x, y, a):
    """The cell reached from ``(x, y)`` by action ``a`` (the same cell if the move is blocked)."""
    ny, nx = blocked.shape
    dx = DX[a]
    dy = DY[a]
    x2 = x + dx
    y2 = y + dy
    if x2 < 0 or x2 >= nx or y2 < 0 or y2 >= ny or blocked[y2, x2]:
        return x, y
    if dx != 0 and dy != 0 and (blocked[y, x2] or blocked[y2, x]):
        return x, y  # no cutting the corner of a blocked cell
    return x2, y2


@numba.njit(cache=True)
def in_rect(x, y, rx, ry, w, h, margin):
    """Whether cell ``(x, y)`` lies in the ``w x h`` rectangle at ``(rx, ry)``, widened by
    ``margin`` cells."""
    return (rx - margin <= x <= rx + w - 1 + margin) and (ry - margin <= y <= ry + h - 1 + margin)


@numba.njit(cache=True)
def rect_fits(blocked, rx, ry, w, h):
    """Whether a ``w x h`` threat at lower-left ``(rx, ry)`` lies on free cells of the grid."""
    ny, nx = blocked.shape
    if rx < 0 or ry < 0 or rx + w > nx or ry + h > ny:
        return False
    for yy in range(ry, ry + h):
        for xx in range(rx, rx + w):
            if blocked[yy, xx]:
                return False
    return True


@numba.njit(cache=True)
def rect_offset(x, y, rx, ry, w, h):
    """Offset from cell ``(x, y)`` to the nearest cell of a ``w x h`` rectangle at ``(rx, ry)``."""
    ox = 0
    if x < rx:
        ox = rx - x
    elif x > rx + w - 1:
        ox = rx + w - 1 - x
    oy = 0
    if y < ry:
        oy = ry - y
    elif y > ry + h - 1:
        oy = ry + h - 1 - y
    return ox, oy


# ------------------------------------------------------- distance to the exits
UNREACHABLE = -1


def safe_moves(grid: Grid, avoid_danger: bool, x: int, y: int):
    """Cells reachable in one move: the env's rule, then danger cells dropped (a diagonal
    may pass the corner of a danger cell, as in the env; only walls stop corner cuts)."""
    for a in range(N_ACTIONS):
        x2, y2 = try_move(grid.blocked, x, y, a)
        if (x2, y2) == (x, y) or grid.blocked[y2, x2]:
            continue
        if avoid_danger and grid.danger[y2, x2]:
            continue
        yield a, x2, y2


def distance_map(grid: Grid, avoid_danger: bool = True) -> np.ndarray:
    """Moves from every cell to the nearest exit, ``(ny, nx)`` int; -1 where no safe path."""
    blocked = grid.blocked | (grid.danger if avoid_danger else np.zeros_like(grid.danger))
    dist = np.full((grid.ny, grid.nx), UNREACHABLE, dtype=np.int64)
    q: deque[tuple[int, int]] = deque()
    for y, x in np.argwhere(grid.exits & ~blocked):
        dist[y, x] = 0
        q.append((int(x), int(y)))
    # Moves are symmetric (a move and its reverse are allowed or blocked together), so a
    # BFS from the exits gives the distance *to* them.
    while q:
        x, y = q.popleft()
        for _a, x2, y2 in safe_moves(grid, avoid_danger, x, y):
            if dist[y2, x2] == UNREACHABLE:
                dist[y2, x2] = dist[y, x] + 1
                q.append((x2, y2))
    return dist
