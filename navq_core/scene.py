"""Scene: a navigation graph plus per-node observations, behind one interface.

Every data source (synthetic houses, REVERIE scans, a robot's GeoJSON map) produces a
:class:`Scene`, so the same agent code runs on all of them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from navq_core.graph.navgraph import NavGraph
from navq_core.types import NodeObservation


class Scene:
    """A graph and a way to observe each of its nodes.

    Args:
        graph: the navigation graph.
        observe: node id -> NodeObservation, or a mapping from node id to observations.
            Results are cached, so a lazy loader reads each node once.
    """

    def __init__(self, graph: NavGraph, observe: Callable[[str], NodeObservation] | Mapping[str, NodeObservation]) -> None:
        self.graph = graph
        self._observe = observe.__getitem__ if isinstance(observe, Mapping) else observe
        self._cache: dict[str, NodeObservation] = {}

    @property
    def scan(self) -> str:
        return self.graph.name

    def observation(self, node_id: str) -> NodeObservation:
        """The observation at node_id (KeyError for a node outside the graph)."""
        if node_id not in self.graph:
            raise KeyError(f"unknown node id {node_id!r} in scene {self.scan!r}")
        obs = self._cache.get(node_id)
        if obs is None:
            obs = self._cache[node_id] = self._observe(node_id)
        return obs

    def node_texts(self, node_id: str) -> tuple[str, ...]:
        """The 36 view descriptions of a node (the text observation space)."""
        return self.observation(node_id).view_texts

    def __repr__(self) -> str:
        return f"Scene({self.graph!r})"
