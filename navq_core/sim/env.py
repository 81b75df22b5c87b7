"""NavEnv: one episode on a scene graph, the simulator that sim_node and batch eval share.

At each step the agent observes its viewpoint (the 36 views, objects) and the candidate
neighbours, and answers with an :class:`Action`: move to a node of its own map (a
neighbour or any frontier node seen before), or stop and name an object. A move to a far
node walks the shortest path on the agent's map (visited nodes and the edges seen from
them); every viewpoint walked through is part of the trajectory.
"""

from __future__ import annotations

from collections.abc import Container

import networkx as nx

from navq_core.constants import REVERIE_MAX_STEPS
from navq_core.graph.navgraph import NavGraph
from navq_core.scene import Scene
from navq_core.types import Action, Candidate, Episode, Observation


def candidates_of(graph: NavGraph, node: str, exclude: Container[str] = ()) -> tuple[Candidate, ...]:
    """The navigable neighbours of ``node`` in the graph's order (``exclude``: left out)."""
    out = []
    for nb in graph.neighbors(node):
        if nb in exclude:
            continue
        heading, elevation = graph.heading_elevation(node, nb)
        out.append(Candidate(nb, tuple(float(v) for v in graph.position(nb)), heading, elevation, graph.view_index(node, nb),
                             graph.edge_length(node, nb)))
    return tuple(out)


class NavEnv:
    """One episode: reset() gives the first observation, step(action) the next or None."""

    def __init__(self, scene: Scene, episode: Episode, max_steps: int = REVERIE_MAX_STEPS) -> None:
        if episode.start not in scene.graph:
            raise ValueError(f"episode {episode.instr_id}: start {episode.start!r} is not a node of {scene.scan!r}")
        self.scene = scene
        self.episode = episode
        self.max_steps = max_steps
        self.trajectory: list[str] = []
        self.pred_obj_id: str | None = None
        self.steps = 0
        self.done = False
        self._map = nx.Graph()  # the agent's map: visited nodes and the edges seen from them

    @property
    def current(self) -> str:
        return self.trajectory[-1]

    def reset(self) -> Observation:
        self.trajectory = [self.episode.start]
        self.pred_obj_id = None
        self.steps = 0
        self.done = False
        self._map = nx.Graph()
        self._map.add_node(self.episode.start)
        return self._observe()

    def known_nodes(self) -> set[str]:
        return set(self._map.nodes)

    def step(self, action: Action) -> Observation | None:
        """Apply an action; returns the next observation, or None when the episode ended."""
        if self.done:
            raise RuntimeError(f"episode {self.episode.instr_id} is over")
        self.steps += 1
        if action.is_stop:
            self.pred_obj_id = action.obj_id
            self.done = True
            return None
        self._walk_to(action.target)
        if self.steps >= self.max_steps:
            self.done = True
            return None
        return self._observe()

    def finish(self, target: str | None, obj_id: str | None) -> None:
        """End-of-budget fallback: walk to ``target`` (a known node) and ground ``obj_id``."""
        if target is not None and target != self.current:
            self._walk_to(target)
        self.pred_obj_id = obj_id
        self.done = True

    def _walk_to(self, target: str) -> None:
        if target not in self._map:
            raise ValueError(f"episode {self.episode.instr_id}: target {target!r} is not on the agent's map")
        path = nx.shortest_path(self._map, self.current, target, weight="length")
        self.trajectory.extend(path[1:])
        for node in path[1:]:
            self._add_to_map(node)

    def _add_to_map(self, node: str) -> None:
        g = self.scene.graph
        for nb in g.neighbors(node):
            self._map.add_edge(node, nb, length=g.edge_length(node, nb))

    def _observe(self) -> Observation:
        g = self.scene.graph
        node = self.current
        self._add_to_map(node)
        heading = g.heading_elevation(self.trajectory[-2], node)[0] if len(self.trajectory) > 1 else self.episode.heading
        return Observation(
            self.episode.instr_id,
            self.steps,
            node,
            tuple(float(v) for v in g.position(node)),
            float(heading),
            self.scene.observation(node),
            candidates_of(g, node),
        )
