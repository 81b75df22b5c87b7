"""NavGraph: a navigation graph of viewpoints (networkx underneath).

Nodes have string ids, 3D positions (metres, z up), a frame and free metadata; edges are
directed with a length (metres or a user cost). Undirected sources (MP3D) add both
directions. All-pairs shortest paths come from :mod:`scipy.sparse.csgraph` and are cached.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import networkx as nx
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra, shortest_path

from navq_core.constants import MIN_EDGE_LENGTH
from navq_core.graph.geometry import heading_elevation, view_index


@dataclass(frozen=True)
class DirectedEdges:
    """Every directed edge of a graph as parallel index arrays (sorted by src, then dst)."""

    src: np.ndarray  # (E,) int64 node index
    dst: np.ndarray  # (E,) int64 node index
    length: np.ndarray  # (E,) float64


class NavGraph:
    """A graph of viewpoints with positions and edge lengths.

    Args:
        ids: node ids, unique strings.
        positions: (N, 3) positions in metres (z up).
        edges: (src_id, dst_id) pairs, or (src_id, dst_id, length) triples.
        directed: if False every edge is added in both directions.
        name: the scan / map name.
        frame: the coordinate frame of the positions (ROS frame id).
        metadata: optional per-node metadata dicts.
    """

    def __init__(
        self,
        ids: Sequence[str],
        positions: np.ndarray,
        edges: Iterable[tuple],
        *,
        directed: bool = False,
        name: str = "graph",
        frame: str = "map",
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> None:
        self.name = name
        self.frame = frame
        self.directed = directed
        self.ids: tuple[str, ...] = tuple(str(i) for i in ids)
        self.index: dict[str, int] = {n: i for i, n in enumerate(self.ids)}
        if len(self.index) != len(self.ids):
            dup = sorted({n for n in self.ids if self.ids.count(n) > 1})
            raise ValueError(f"duplicate node ids: {dup[:5]}")
        pos = np.asarray(positions, dtype=np.float64).reshape(len(self.ids), 3) if len(self.ids) else np.zeros((0, 3))
        if not np.all(np.isfinite(pos)):
            raise ValueError("node positions must be finite numbers")
        self.positions = pos
        self.metadata: dict[str, dict[str, Any]] = {n: dict((metadata or {}).get(n, {})) for n in self.ids}
        g = nx.DiGraph()
        g.add_nodes_from(self.ids)
        for edge in edges:
            a, b = str(edge[0]), str(edge[1])
            for n in (a, b):
                if n not in self.index:
                    raise ValueError(f"edge ({a}, {b}) names unknown node {n!r}")
            if a == b:
                continue
            length = float(edge[2]) if len(edge) > 2 and edge[2] is not None else self.euclidean(a, b)
            if not np.isfinite(length) or length < MIN_EDGE_LENGTH:
                raise ValueError(f"edge ({a}, {b}) has length {length}: lengths must be finite and >= {MIN_EDGE_LENGTH}")
            g.add_edge(a, b, length=length)
            if not directed:
                g.add_edge(b, a, length=length)
        self.nx = g

    # ----------------------------------------------------------------- basic queries
    def __len__(self) -> int:
        return len(self.ids)

    def __contains__(self, node_id: object) -> bool:
        return node_id in self.index

    def __repr__(self) -> str:
        return f"NavGraph({self.name!r}, nodes={len(self)}, edges={self.nx.number_of_edges()})"

    def idx(self, node_id: str) -> int:
        try:
            return self.index[node_id]
        except KeyError:
            raise KeyError(f"unknown node id {node_id!r} in graph {self.name!r}") from None

    def position(self, node_id: str) -> np.ndarray:
        return self.positions[self.idx(node_id)]

    def neighbors(self, node_id: str) -> list[str]:
        """Successors of a node, in a stable (sorted) order."""
        self.idx(node_id)
        return sorted(self.nx.successors(node_id))

    def has_edge(self, a: str, b: str) -> bool:
        return self.nx.has_edge(a, b)

    def edge_length(self, a: str, b: str) -> float:
        try:
            return float(self.nx.edges[a, b]["length"])
        except KeyError:
            raise KeyError(f"no edge {a!r} -> {b!r} in graph {self.name!r}") from None

    def euclidean(self, a: str, b: str) -> float:
        return float(np.linalg.norm(self.position(a) - self.position(b)))

    def heading_elevation(self, a: str, b: str) -> tuple[float, float]:
        """Heading (from +y, clockwise) and elevation of the direction a -> b."""
        return heading_elevation(self.position(a), self.position(b))

    def view_index(self, a: str, b: str) -> int:
        """Index (0-35) of the panorama view at a that looks toward b."""
        return view_index(*self.heading_elevation(a, b))

    # ------------------------------------------------------------- matrix forms
    @cached_property
    def edges(self) -> DirectedEdges:
        src, dst, length = [], [], []
        for a, b, w in self.nx.edges(data="length"):
            src.append(self.index[a])
            dst.append(self.index[b])
            length.append(w)
        src_a = np.asarray(src, dtype=np.int64)
        dst_a = np.asarray(dst, dtype=np.int64)
        order = np.lexsort((dst_a, src_a))
        return DirectedEdges(src_a[order], dst_a[order], np.asarray(length, dtype=np.float64)[order])

    @cached_property
    def adjacency(self) -> csr_matrix:
        """(N, N) CSR matrix of edge lengths (an absent edge is a structural zero)."""
        e = self.edges
        return csr_matrix((e.length, (e.src, e.dst)), shape=(len(self), len(self)))

    @cached_property
    def _apsp(self) -> tuple[np.ndarray, np.ndarray]:
        dist, pred = shortest_path(self.adjacency, method="D", directed=True, return_predecessors=True)
        return dist, pred

    @property
    def distances(self) -> np.ndarray:
        """(N, N) metric shortest-path lengths; inf between disconnected nodes."""
        return self._apsp[0]

    @cached_property
    def hops(self) -> np.ndarray:
        """(N, N) hop counts of fewest-edge paths; inf between disconnected nodes."""
        return dijkstra(self.adjacency.astype(bool).astype(np.float64), directed=True, unweighted=True)

    def distance(self, a: str, b: str) -> float:
        return float(self.distances[self.idx(a), self.idx(b)])

    def shortest_path(self, a: str, b: str) -> list[str]:
        """One metric shortest path a -> b (node ids, both ends included)."""
        i, j = self.idx(a), self.idx(b)
        pred = self._apsp[1]
        if i != j and pred[i, j] < 0:
            raise ValueError(f"no path from {a!r} to {b!r} in graph {self.name!r}")
        path = [j]
        while path[-1] != i:
            path.append(int(pred[i, path[-1]]))
        return [self.ids[k] for k in reversed(path)]
