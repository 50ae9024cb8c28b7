"""Shortest safe paths on the evacuation grid (breadth-first search).

The oracle every evacuation report compares learned greedy paths with. It uses
the grid's own move rule (:func:`mjrescue.models.grid.try_move`: 8 moves of one
cell, no corner cutting) and excludes blocked cells and the static danger area
(threat cores and their ring). One move = one cell = one second of walking, so the
BFS length is also the shortest evacuation time in seconds.

Moving threats are not part of the oracle (their future cells are unknown to the
agent); for those layouts the BFS length is the lower bound on the empty layout.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from mjrescue.models.grid import N_ACTIONS, Grid, try_move

UNREACHABLE = -1


def _moves(grid: Grid, avoid_danger: bool, x: int, y: int):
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
        for _a, x2, y2 in _moves(grid, avoid_danger, x, y):
            if dist[y2, x2] == UNREACHABLE:
                dist[y2, x2] = dist[y, x] + 1
                q.append((x2, y2))
    return dist


def shortest_safe_path(grid: Grid, start: tuple[int, int] | None = None,
                       avoid_danger: bool = True) -> list[tuple[int, int]]:
    """One shortest safe path of cells from ``start`` (default: the first start) to an exit.

    Empty if no safe path exists. Ties are broken by the lowest action index.
    """
    dist = distance_map(grid, avoid_danger)
    x, y = start if start is not None else (int(grid.starts[0, 0]), int(grid.starts[0, 1]))
    if dist[y, x] == UNREACHABLE:
        return []
    path = [(x, y)]
    while dist[y, x] > 0:
        for _a, x2, y2 in _moves(grid, avoid_danger, x, y):
            if dist[y2, x2] == dist[y, x] - 1:
                x, y = x2, y2
                break
        path.append((x, y))
    return path


def shortest_length(grid: Grid, start: tuple[int, int] | None = None,
                    avoid_danger: bool = True) -> int:
    """Moves (= seconds) of the shortest safe path, or -1 if none."""
    dist = distance_map(grid, avoid_danger)
    x, y = start if start is not None else (int(grid.starts[0, 0]), int(grid.starts[0, 1]))
    return int(dist[y, x])


def optimal_actions(grid: Grid, avoid_danger: bool = True) -> np.ndarray:
    """``(ny, nx, 8)`` bool: which actions start a shortest safe path from each cell."""
    dist = distance_map(grid, avoid_danger)
    out = np.zeros((grid.ny, grid.nx, N_ACTIONS), dtype=bool)
    for y in range(grid.ny):
        for x in range(grid.nx):
            if dist[y, x] <= 0:
                continue
            for a, x2, y2 in _moves(grid, avoid_danger, x, y):
                if dist[y2, x2] == dist[y, x] - 1:
                    out[y, x, a] = True
    return out
