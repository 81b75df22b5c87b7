"""MapWalk: one episode of a robot on its map, under the simulator's rules.

Like :class:`navq_core.sim.env.NavEnv`, the agent's map holds the visited waypoints and
the edges seen from them; a move to any node of that map follows its shortest path, and
every waypoint passed is part of the trajectory. Unlike the simulator, the robot really
drives: the bridge sends each waypoint of the path as a goal and calls :meth:`arrive`
when the robot gets there, or :meth:`block` when it does not (that edge is then left out
of the map, of the candidates and of every later path).
"""

from __future__ import annotations

import networkx as nx

from navq_core.graph.navgraph import NavGraph
from navq_core.sim.env import candidates_of
from navq_core.types import Candidate


class MapWalk:
    """The walk of one episode from ``start``; ``steps`` counts the agent's decisions."""

    def __init__(self, graph: NavGraph, start: str, max_steps: int) -> None:
        if start not in graph:
            raise KeyError(f"start waypoint {start!r} is not a node of map {graph.name!r}")
        self.graph = graph
        self.max_steps = max_steps
        self.trajectory: list[str] = [start]
        self.steps = 0
        self.blocked: set[tuple[str, str]] = set()  # (from, to) as the robot failed them, both directions skipped
        self._map = nx.Graph()
        self._map.add_node(start)
        self._add_to_map(start)

    @property
    def current(self) -> str:
        return self.trajectory[-1]

    def known_nodes(self) -> set[str]:
        return set(self._map.nodes)

    def is_blocked(self, a: str, b: str) -> bool:
        return (a, b) in self.blocked or (b, a) in self.blocked

    def candidates(self) -> tuple[Candidate, ...]:
        """The current waypoint's neighbours on the map, blocked edges left out."""
        return candidates_of(self.graph, self.current, exclude=frozenset(
            b for b in self.graph.neighbors(self.current) if self.is_blocked(self.current, b)))

    def heading(self, start_heading: float) -> float:
        """The heading along the last edge walked (``start_heading`` before the first move)."""
        if len(self.trajectory) < 2:
            return start_heading
        return self.graph.heading_elevation(self.trajectory[-2], self.current)[0]

    def plan(self, target: str) -> list[str]:
        """The waypoints from the current one to ``target`` (current excluded) on the known map.

        Raises:
            KeyError: ``target`` is not on the agent's map.
            nx.NetworkXNoPath: blocked edges cut it off.
        """
        if target not in self._map:
            raise KeyError(f"waypoint {target!r} is not on the agent's map of {self.graph.name!r}")
        return nx.shortest_path(self._map, self.current, target, weight="length")[1:]

    def arrive(self, node: str) -> None:
        """The robot reached ``node`` (the next waypoint of a plan)."""
        self.trajectory.append(node)
        self._add_to_map(node)

    def block(self, a: str, b: str) -> None:
        """The robot could not drive a -> b: leave the edge out from now on."""
        self.blocked.add((a, b))
        if self._map.has_edge(a, b):
            self._map.remove_edge(a, b)
        for n in [n for n in self._map.nodes if n not in nx.node_connected_component(self._map, self.current)]:
            self._map.remove_node(n)  # only reachable through the blocked edge

    def _add_to_map(self, node: str) -> None:
        g = self.graph
        for nb in g.neighbors(node):
            if not self.is_blocked(node, nb):
                self._map.add_edge(node, nb, length=g.edge_length(node, nb))
