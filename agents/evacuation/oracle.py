"""Shortest safe paths on the evacuation grid (breadth-first search).

The distance field itself (:func:`~mjrescue.models.evacuation.grid.distance_map`)
is a property of the grid and lives with it; this module walks it.

The oracle every evacuation report compares learned greedy paths with. It uses
the grid's own move rule (:func:`mjrescue.models.evacuation.grid.try_move`: 8 moves of one
cell, no corner cutting) and excludes blocked cells and the static danger area
(threat cores and their ring). One move = one cell = one second of walking, so the
BFS length is also the shortest evacuation time in seconds.

Moving threats are not part of the oracle (their future cells are unknown to the
agent); for those layouts the BFS length is the lower bound on the empty layout.
"""

from __future__ import annotations

import numpy as np

from mjrescue.models.evacuation.grid import N_ACTIONS, UNREACHABLE, Grid, distance_map, safe_moves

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
        for _a, x2, y2 in safe_moves(grid, avoid_danger, x, y):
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
            for a, x2, y2 in safe_moves(grid, avoid_danger, x, y):
                if dist[y2, x2] == dist[y, x] - 1:
                    out[y, x, a] = True
    return out
