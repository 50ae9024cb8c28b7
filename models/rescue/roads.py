"""Shortest road paths of the rescue city, all pairs or one source at a time.

``scipy.sparse.csgraph.shortest_path(method="D")`` runs Dijkstra from every node: its
``n x n`` tables cost ``O(n^2 log n)`` time and ``O(n^2)`` memory, a tenth of a
second for the study's map (707 road nodes) and most of a large city's build
(2529 nodes for 2960 buildings). Maps up to :data:`EAGER_NODES` nodes keep the
tables as arrays, built at once; larger ones get :class:`RoadRows` views that run
``csgraph.dijkstra(indices=s)`` for a source the first time a row is read and keep
the row: the same Dijkstra (``shortest_path`` calls ``dijkstra`` over all sources),
hence the same numbers (``tests/rescue/test_rescue.py`` compares them), at the cost of the
rows an episode reads.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

#: Road graphs with at most this many nodes get their all-pairs tables at once.
EAGER_NODES = 1024


def all_pairs(graph: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """``(dist, next_hop)`` of every pair: ``dist[s, t]`` road metres (float32),
    ``next_hop[t, h]`` the next node from ``h`` toward ``t`` (``next_hop[t, t] = t``,
    -9999 where unreachable)."""
    dist, pred = csgraph.shortest_path(graph, method="D", directed=False,
                                       return_predecessors=True)
    # pred[t, h] is the node before h on the path t -> h: the next hop from h toward t
    next_hop = pred.astype(np.int32)
    np.fill_diagonal(next_hop, np.arange(len(next_hop), dtype=np.int32))
    return dist.astype(np.float32), next_hop


class _Paths:
    """Dijkstra rows of one graph, computed on first use and kept."""

    def __init__(self, graph: sp.csr_matrix):
        self.graph = sp.csr_matrix(graph, dtype=np.float64)
        self.n = self.graph.shape[0]
        self.dist: dict[int, np.ndarray] = {}
        self.hop: dict[int, np.ndarray] = {}

    def ensure(self, sources) -> None:
        todo = sorted({int(s) for s in np.atleast_1d(sources)} - self.dist.keys())
        if not todo:
            return
        for s in todo:
            if not 0 <= s < self.n:
                raise IndexError(f"road node {s} out of range (0..{self.n - 1})")
        d, p = csgraph.dijkstra(self.graph, directed=False, indices=todo,
                                return_predecessors=True)
        for k, s in enumerate(todo):
            hop = p[k].astype(np.int32)
            hop[s] = s
            self.dist[s], self.hop[s] = d[k].astype(np.float32), hop


class RoadRows:
    """A read-only ``(n_nodes, n_nodes)`` table whose rows are computed when read.

    Indexing as a NumPy array: ``t[s]``, ``t[s, cols]``, ``t[rows]``, ``t[rows, cols]``
    (``rows`` integers or integer arrays); ``np.asarray(t)`` builds every row.
    """

    def __init__(self, paths: _Paths, which: str):
        self._paths, self._which = paths, which
        self.dtype = np.dtype(np.float32 if which == "dist" else np.int32)

    @property
    def shape(self) -> tuple[int, int]:
        return (self._paths.n, self._paths.n)

    def __len__(self) -> int:
        return self._paths.n

    def _rows(self) -> dict[int, np.ndarray]:
        return getattr(self._paths, self._which)

    def __getitem__(self, key):
        rows, cols = (key if isinstance(key, tuple) and len(key) == 2 else (key, None))
        if isinstance(rows, (int, np.integer)):  # the common case: one row, already there
            row = self._rows().get(int(rows))
            if row is not None:
                return row if cols is None else row[cols]
        if isinstance(rows, (slice, type(Ellipsis))) or (
                isinstance(key, tuple) and len(key) != 2):
            raise TypeError("RoadRows takes node indices (an integer or an integer array) "
                            "for its rows")
        r = np.asarray(rows)
        if r.dtype.kind not in "iu":
            raise TypeError(f"road node indices must be integers, got {r.dtype}")
        self._paths.ensure(r)
        table = self._rows()
        if r.ndim == 0:
            row = table[int(r)]
            return row if cols is None else row[cols]
        uniq, inv = np.unique(r, return_inverse=True)
        sub = np.stack([table[int(s)] for s in uniq])
        inv = inv.reshape(r.shape)
        return sub[inv] if cols is None else sub[inv, cols]

    def __array__(self, dtype=None, copy=None):
        out = self[np.arange(self._paths.n)]
        return out if dtype is None else out.astype(dtype)


def road_tables(graph: sp.csr_matrix, eager_nodes: int = EAGER_NODES):
    """``(node_dist, next_hop)`` of ``graph``: arrays (:func:`all_pairs`) up to
    ``eager_nodes`` nodes, else :class:`RoadRows` views that compute rows when read."""
    if graph.shape[0] <= eager_nodes:
        return all_pairs(graph)
    paths = _Paths(graph)
    return RoadRows(paths, "dist"), RoadRows(paths, "hop")


def diameter(node_dist, node_xy: np.ndarray) -> float:
    """The largest finite road distance between two nodes (as ``node_dist``'s dtype).

    On an array, its largest finite entry. On :class:`RoadRows`, the exact iFUB
    bound (Crescenzi, Grossi, Habib, Lanzi, Marino, "On computing the diameter of
    real-world undirected graphs", Theor. Comput. Sci. 514, 2013, Alg. 1): from a
    node ``u`` near the map's centre, visit nodes farthest from ``u`` first and keep
    the largest eccentricity ``lb``; once ``2 d(u, x) <= lb`` no pair left can be
    farther (``d(x, y) <= d(u, x) + d(u, y)``). A handful of rows on a street grid.
    """
    if not isinstance(node_dist, RoadRows):
        d = np.asarray(node_dist)
        return float(d[np.isfinite(d)].max())
    centre = node_xy.mean(axis=0)
    u = int(np.argmin(np.hypot(*(node_xy - centre).T)))
    du = node_dist[u].astype(np.float64)
    finite = np.isfinite(du)
    lb = float(du[finite].max())
    for x in np.flatnonzero(finite)[np.argsort(-du[finite], kind="stable")]:
        if 2.0 * du[x] * (1.0 + 1e-6) <= lb:  # float32 rows: a margin over rounding
            break
        row = node_dist[int(x)]
        lb = max(lb, float(row[np.isfinite(row)].max()))
    return float(np.float32(lb))
