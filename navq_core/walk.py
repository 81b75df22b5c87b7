"""KnownMapWalk: one episode's walk on a known map, the rules the simulator and the robot share.

The agent's map holds the visited nodes and the edges seen from them. Each decision of the
agent counts one step of the budget (``max_steps``); a move to any node of that map follows
its shortest path and every node passed is part of the trajectory. When the budget runs
out, :meth:`KnownMapWalk.finish` ends the walk where the agent last said it would end (its
fallback) and grounds the object it named.

Who walks it:

- :class:`navq_core.sim.env.NavEnv`: this walk plus instant arrival and observations;
- :class:`navq_core.robot.bridge.BridgeEpisode` (map_bridge_node): the robot drives each
  waypoint of a :meth:`~KnownMapWalk.plan` and the bridge calls :meth:`~KnownMapWalk.arrive`
  when it gets there, or :meth:`~KnownMapWalk.block` when it does not (the edge is then left
  out of the map, of the candidates and of every later plan). In simulation nothing blocks.
"""

from __future__ import annotations

from collections.abc import Container

import networkx as nx

from navq_core.graph.navgraph import NavGraph
from navq_core.types import Action, Candidate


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


class KnownMapWalk:
    """The walk of one episode from ``start``; ``steps`` counts the agent's decisions.

    Raises:
        ValueError: ``start`` is not a node of ``graph``.
    """

    def __init__(self, graph: NavGraph, start: str, max_steps: int) -> None:
        if start not in graph:
            raise ValueError(f"start {start!r} is not a node of map {graph.name!r}")
        self.graph = graph
        self.start = start
        self.max_steps = max_steps
        KnownMapWalk.reset(self)  # not a subclass's reset: it may observe what its __init__ has not set yet

    def reset(self) -> None:
        """Back to the start: nothing walked, nothing decided, nothing blocked."""
        self.trajectory: list[str] = [self.start]
        self.steps = 0
        self.pred_obj_id: str | None = None
        self.finished = False  # stopped, or the end-of-budget fallback applied
        self.blocked: set[tuple[str, str]] = set()  # (from, to) as the robot failed them, both directions skipped
        self._map = nx.Graph()  # the agent's map: visited nodes and the edges seen from them
        self._map.add_node(self.start)
        self._add_to_map(self.start)

    # ------------------------------------------------------------------ state
    @property
    def current(self) -> str:
        return self.trajectory[-1]

    @property
    def budget_spent(self) -> bool:
        return self.steps >= self.max_steps

    @property
    def done(self) -> bool:
        """No more decisions: the agent stopped, the fallback was applied, or the budget is spent."""
        return self.finished or self.budget_spent

    def known_nodes(self) -> set[str]:
        return set(self._map.nodes)

    def is_blocked(self, a: str, b: str) -> bool:
        return (a, b) in self.blocked or (b, a) in self.blocked

    def candidates(self) -> tuple[Candidate, ...]:
        """The current node's neighbours on the map, blocked edges left out."""
        return candidates_of(self.graph, self.current, exclude=frozenset(
            b for b in self.graph.neighbors(self.current) if self.is_blocked(self.current, b)))

    def heading(self, start_heading: float) -> float:
        """The heading along the last edge walked (``start_heading`` before the first move)."""
        if len(self.trajectory) < 2:
            return start_heading
        return self.graph.heading_elevation(self.trajectory[-2], self.current)[0]

    def path_length(self) -> float:
        """Metres walked along the trajectory's edges."""
        t = self.trajectory
        return sum(self.graph.edge_length(a, b) for a, b in zip(t, t[1:]))

    # ------------------------------------------------------------------ moves
    def plan(self, target: str) -> list[str]:
        """The nodes from the current one to ``target`` (current excluded) on the known map.

        The map stays connected (:meth:`block` drops what only the blocked edge reached), so
        every node on it has a path.

        Raises:
            ValueError: ``target`` is not on the agent's map.
        """
        if target not in self._map:
            raise ValueError(f"waypoint {target!r} is not on the agent's map of {self.graph.name!r}")
        return nx.shortest_path(self._map, self.current, target, weight="length")[1:]

    def decide(self, action: Action) -> None:
        """Count one decision of the agent; a stop ends the walk here, grounding ``action.obj_id``.

        A move is then walked by the caller: :meth:`plan`, then :meth:`arrive` at each node.

        Raises:
            RuntimeError: the walk takes no more decisions (:attr:`done`).
            ValueError: the move's target is not on the agent's map (nothing is counted).
        """
        if self.done:
            raise RuntimeError(f"the walk on {self.graph.name!r} takes no more decisions (step {self.steps} of {self.max_steps})")
        if not action.is_stop and action.target not in self._map:
            raise ValueError(f"waypoint {action.target!r} is not on the agent's map of {self.graph.name!r}")
        self.steps += 1
        if action.is_stop:
            self.finish(None, action.obj_id)

    def arrive(self, node: str) -> None:
        """The walker reached ``node`` (the next node of a plan)."""
        self.trajectory.append(node)
        self._add_to_map(node)

    def block(self, a: str, b: str) -> None:
        """The robot could not drive a -> b: leave the edge out from now on."""
        self.blocked.add((a, b))
        if self._map.has_edge(a, b):
            self._map.remove_edge(a, b)
        for n in [n for n in self._map.nodes if n not in nx.node_connected_component(self._map, self.current)]:
            self._map.remove_node(n)  # only reachable through the blocked edge

    # ------------------------------------------------------------------ end
    def fallback(self, target: str | None) -> tuple[str | None, str]:
        """The end-of-budget fallback ``target`` if the walk can get there (else None: stay), and why not.

        The agent names the fallback with its last decision; a node that is not on the map
        (never seen, or cut off by a blocked edge) is not worth failing the episode over: the
        walk stays.
        """
        if target is not None and target not in self._map:
            return None, f"fallback {target!r} is not on the agent's map; staying"
        return target, ""

    def end_at_budget(self, fallback: Action) -> tuple[list[str], str]:
        """The step budget ran out: end where the agent said it would (``fallback``, its last
        decision's: :meth:`fallback` decides whether the walk can get there, else it stays) and
        ground its object. Returns (the path still to walk, a warning or ""): the one rule of the
        in-process evaluator, sim_node and the robot bridge."""
        target, warning = self.fallback(fallback.target)
        return self.finish(target, fallback.obj_id), warning

    def finish(self, target: str | None, obj_id: str | None) -> list[str]:
        """End the walk: ground ``obj_id`` and return the path still to walk to ``target`` ([]: stay).

        Raises:
            ValueError: ``target`` is not on the agent's map (nothing changes).
        """
        path = [] if target is None or target == self.current else self.plan(target)
        self.pred_obj_id = obj_id
        self.finished = True
        return path

    def _add_to_map(self, node: str) -> None:
        g = self.graph
        for nb in g.neighbors(node):
            if not self.is_blocked(node, nb):
                self._map.add_edge(node, nb, length=g.edge_length(node, nb))


__all__ = ["KnownMapWalk", "candidates_of"]
