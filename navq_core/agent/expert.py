"""The pseudo expert (DESIGN.md, training stage 3) and the progress targets.

At a goal viewpoint the expert stops; elsewhere it picks the unvisited node n of the
agent's map minimising d(cur, n) + d(n, goal) on the full scene graph, where d(., goal)
is the distance to the nearest goal viewpoint.
"""

from __future__ import annotations

import numpy as np

from navq_core.agent.topo_map import TopoMap
from navq_core.constants import STOP_SLOT
from navq_core.graph.navgraph import NavGraph
from navq_core.types import Episode


class PseudoExpert:
    """Expert decisions and progress ratios for one episode."""

    def __init__(self, graph: NavGraph, episode: Episode) -> None:
        self.graph = graph
        self.episode = episode
        goals = [graph.idx(g) for g in episode.goal_viewpoints if g in graph]
        if not goals:
            goals = [graph.idx(episode.path[-1])]
        self.goals = frozenset(graph.ids[g] for g in goals)
        self.to_goal = graph.distances[:, goals].min(axis=1)  # (N,) metres to the nearest goal
        self.expert_length = max(sum(graph.edge_length(a, b) for a, b in zip(episode.path, episode.path[1:])), 1e-6)

    def target_slot(self, tmap: TopoMap, current: str) -> int:
        """Global slot of the expert's choice (0 = stop)."""
        if current in self.goals:
            return STOP_SLOT
        d = self.graph.distances[self.graph.idx(current)]
        best, best_cost = STOP_SLOT, np.inf
        for slot, node in enumerate(tmap.nodes, start=1):
            if node.visited:
                continue
            k = self.graph.idx(node.node_id)
            cost = d[k] + self.to_goal[k]
            if cost < best_cost:
                best, best_cost = slot, cost
        return best

    def progress_targets(self, tmap: TopoMap, current: str) -> tuple[np.ndarray, np.ndarray]:
        """(G,) s1 = (d(S,C) + d(C,A)) / (2 L*) and s2 = d(A, goal) / L*, clipped to [0, 1]."""
        g = self.graph
        start, cur = g.idx(self.episode.start), g.idx(current)
        s1 = np.zeros(len(tmap) + 1, dtype=np.float32)
        s2 = np.zeros(len(tmap) + 1, dtype=np.float32)
        for slot, node in enumerate(tmap.nodes, start=1):
            a = g.idx(node.node_id)
            s1[slot] = (g.distances[start, cur] + g.distances[cur, a]) / (2.0 * self.expert_length)
            s2[slot] = self.to_goal[a] / self.expert_length
        return np.clip(s1, 0.0, 1.0), np.clip(s2, 0.0, 1.0)
