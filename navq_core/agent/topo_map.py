"""TopoMap: the agent's own topological map of one episode (DUET's graph map).

Visited nodes hold the panorama embedding computed there; an unvisited (frontier) node
holds the running mean of the candidate tokens that pointed at it, and, for the future
branch, the running mean of the Q-features predicted for it. Global slot 0 is [stop];
node k of ``nodes`` is slot k + 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import networkx as nx
import numpy as np
import torch
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from navq_core.constants import DIST_SCALE_M, POS_DIM
from navq_core.graph.geometry import heading_elevation

HOP_SCALE = 10.0  # ... and hops / 10


@dataclass
class _Node:
    node_id: str
    position: np.ndarray
    visited: bool = False
    step: int = 0  # step it was first visited (1-based), 0 while unvisited
    embed: torch.Tensor | None = None  # visited: panorama embedding (H,)
    cand_sum: torch.Tensor | None = None  # unvisited: sum of candidate tokens (H,)
    cand_count: int = 0
    q_sum: np.ndarray | None = None  # unvisited: sum of predicted Q-features (Dq,)
    q_count: int = 0
    descriptor: np.ndarray | None = None  # visited: R(N)


class TopoMap:
    """The map of one episode, grown step by step."""

    def __init__(self) -> None:
        self.nodes: list[_Node] = []
        self._slot: dict[str, int] = {}
        self.graph = nx.Graph()
        # node -> (stop probability, grounded object) at each visited node, for the fallback
        self.stop_scores: dict[str, tuple[float, str | None]] = {}

    def __len__(self) -> int:
        return len(self.nodes)

    def slot(self, node_id: str) -> int:
        return self._slot[node_id]

    def is_visited(self, node_id: str) -> bool:
        return node_id in self._slot and self.nodes[self._slot[node_id] - 1].visited

    def _ensure(self, node_id: str, position: np.ndarray) -> _Node:
        if node_id not in self._slot:
            self.nodes.append(_Node(node_id, np.asarray(position, dtype=np.float64)))
            self._slot[node_id] = len(self.nodes)
            self.graph.add_node(node_id)
        return self.nodes[self._slot[node_id] - 1]

    def visit(self, node_id: str, position: np.ndarray, step: int, embed: torch.Tensor, descriptor: np.ndarray) -> None:
        node = self._ensure(node_id, position)
        if not node.visited:
            node.visited, node.step = True, step
        node.embed, node.descriptor = embed, descriptor

    def see_candidate(self, current: str, node_id: str, position: np.ndarray, length: float, token: torch.Tensor) -> None:
        node = self._ensure(node_id, position)
        self.graph.add_edge(current, node_id, length=float(length))
        if not node.visited:
            node.cand_sum = token if node.cand_sum is None else node.cand_sum + token
            node.cand_count += 1

    def block(self, a: str, b: str, current: str) -> None:
        """The robot could not drive a <-> b: drop the edge, and every unvisited node only it reached.

        Visited nodes stay (they hold the stop scores of the end-of-budget fallback).
        """
        if self.graph.has_edge(a, b):
            self.graph.remove_edge(a, b)
        if current not in self.graph:
            return
        reachable = nx.node_connected_component(self.graph, current)
        gone = {n.node_id for n in self.nodes if not n.visited and n.node_id not in reachable}
        if not gone:
            return
        self.graph.remove_nodes_from(gone)
        self.nodes = [n for n in self.nodes if n.node_id not in gone]
        self._slot = {n.node_id: k for k, n in enumerate(self.nodes, start=1)}

    def add_q(self, node_id: str, q: np.ndarray) -> None:
        node = self.nodes[self._slot[node_id] - 1]
        node.q_sum = q.astype(np.float32) if node.q_sum is None else node.q_sum + q
        node.q_count += 1

    # ------------------------------------------------------------ tensors for the model
    def node_embeds(self, hidden: int, device: torch.device) -> torch.Tensor:
        """(G, H), slot 0 zeros (the model adds its stop embedding)."""
        rows = [torch.zeros(hidden, device=device)]
        for n in self.nodes:
            rows.append(n.embed if n.visited else n.cand_sum / max(n.cand_count, 1))
        return torch.stack(rows)

    def future_feats(self, q_dim: int) -> np.ndarray:
        """(G, Dq): visited nodes R(N), frontier nodes their mean Q-feature (0 if none)."""
        out = np.zeros((len(self.nodes) + 1, q_dim), dtype=np.float32)
        for k, n in enumerate(self.nodes, start=1):
            if n.visited and n.descriptor is not None:
                out[k] = n.descriptor
            elif n.q_count:
                out[k] = n.q_sum / n.q_count
        return out

    def visited_mask(self) -> np.ndarray:
        return np.array([False] + [n.visited for n in self.nodes])

    def step_ids(self) -> np.ndarray:
        return np.array([0] + [n.step for n in self.nodes], dtype=np.int64)

    def distances(self) -> tuple[np.ndarray, np.ndarray]:
        """(G, G) metric and hop distances on the map (slot 0 row/col 0; inf -> 0 never happens:
        the map is connected by construction)."""
        n = len(self.nodes)
        rows, cols, lens = [], [], []
        for a, b, w in self.graph.edges(data="length"):
            i, j = self._slot[a] - 1, self._slot[b] - 1
            rows += [i, j]
            cols += [j, i]
            lens += [w, w]
        adj = csr_matrix((lens, (rows, cols)), shape=(n, n))
        metric = dijkstra(adj, directed=False)
        hops = dijkstra(adj, directed=False, unweighted=True)
        g_metric = np.zeros((n + 1, n + 1))
        g_hops = np.zeros((n + 1, n + 1))
        g_metric[1:, 1:] = np.where(np.isfinite(metric), metric, 0.0)
        g_hops[1:, 1:] = np.where(np.isfinite(hops), hops, 0.0)
        return g_metric, g_hops

    def pos_feats(self, current: str, heading: float, metric: np.ndarray, hops: np.ndarray) -> np.ndarray:
        """(G, POS_DIM) position of every slot seen from the current node (stop row 0)."""
        out = np.zeros((len(self.nodes) + 1, POS_DIM), dtype=np.float32)
        cur = self._slot[current]
        here = self.nodes[cur - 1].position
        for k, n in enumerate(self.nodes, start=1):
            abs_h, elev = heading_elevation(here, n.position)
            rel_h = abs_h - heading
            out[k] = (math.sin(rel_h), math.cos(rel_h), math.sin(elev), math.cos(elev), float(np.linalg.norm(n.position - here)) / DIST_SCALE_M, metric[cur, k] / DIST_SCALE_M, hops[cur, k] / HOP_SCALE)
        return out
