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


def shortest_time_past_path_threats(task, start: tuple[int, int] | None = None,
                                    phase: int = 0, max_time: int = 10_000) -> int:
    """Fewest moves from ``start`` to an exit that never meet a threat, on a task whose
    moving threats all follow cyclic paths (study 2): breadth-first search over (cell,
    time mod the threats' common period), with the rules of
    :func:`~mjrescue.envs.evacuation.grid.step_world` (the agent moves, then the threats
    move; a collision with a threat's cells before or after its move, or with the static
    danger area, is a death). ``phase``: the threats' phase at the start. -1 if none
    within ``max_time`` moves. The greedy path a learner takes from the start of an
    episode is optimal when its length equals this."""
    import math

    from mjrescue.models.evacuation.grid import in_rect, try_move

    geom, paths, plen = task.mv_geom, task.mv_path, task.mv_plen
    if any(g[3] != 1 for g in geom):
        raise ValueError("shortest_time_past_path_threats needs threats on cyclic paths")
    period = 1
    for n in plen:
        period = period * int(n) // math.gcd(period, int(n))
    x0, y0 = start if start is not None else (int(task.starts[0, 0]), int(task.starts[0, 1]))

    def cells(t):
        return [(int(paths[k, (phase + t) % plen[k], 0]), int(paths[k, (phase + t) % plen[k], 1]))
                for k in range(len(geom))]

    def hit(x, y, pos):
        return any(in_rect(x, y, px, py, int(geom[k, 0]), int(geom[k, 1]), int(geom[k, 2]))
                   for k, (px, py) in enumerate(pos))

    seen = {(x0, y0, 0)}
    frontier = [(x0, y0)]
    for t in range(max_time):
        old, new = cells(t), cells(t + 1)
        nxt = []
        for x, y in frontier:
            for a in range(N_ACTIONS):
                x2, y2 = try_move(task.blocked, x, y, a)
                if task.danger[y2, x2] or hit(x2, y2, old) or hit(x2, y2, new):
                    continue
                if task.exits[y2, x2]:
                    return t + 1
                key = (x2, y2, (t + 1) % period)
                if key not in seen:
                    seen.add(key)
                    nxt.append((x2, y2))
        frontier = nxt
        if not frontier:
            return -1
    return -1
