"""NavEnv: one episode on a scene graph, the simulator that sim_node and batch eval share.

At each step the agent observes its viewpoint (the 36 views, objects) and the candidate
neighbours, and answers with an :class:`Action`: move to a node of its own map (a
neighbour or any frontier node seen before), or stop and name an object. The walk's rules
(the agent's map, shortest-path moves, the step budget, the end-of-budget fallback) are
:class:`~navq_core.walk.KnownMapWalk`'s; the simulator adds instant arrival (every
viewpoint of a move's path is walked at once) and the observations.
"""

from __future__ import annotations

from navq_core.constants import REVERIE_MAX_STEPS
from navq_core.scene import Scene
from navq_core.types import Action, Episode, Observation
from navq_core.walk import KnownMapWalk


class NavEnv(KnownMapWalk):
    """One episode: reset() gives the first observation, step(action) the next or None."""

    def __init__(self, scene: Scene, episode: Episode, max_steps: int = REVERIE_MAX_STEPS) -> None:
        if episode.start not in scene.graph:
            raise ValueError(f"episode {episode.instr_id}: start {episode.start!r} is not a node of {scene.scan!r}")
        self.scene = scene
        self.episode = episode
        super().__init__(scene.graph, episode.start, max_steps)

    def reset(self) -> Observation:
        super().reset()
        return self._observe()

    def step(self, action: Action) -> Observation | None:
        """Apply an action; returns the next observation, or None when the episode ended.

        Raises:
            RuntimeError: the episode is over.
            ValueError: the move's target is not on the agent's map.
        """
        if self.done:
            raise RuntimeError(f"episode {self.episode.instr_id} is over")
        try:
            self.decide(action)
        except ValueError as err:
            raise ValueError(f"episode {self.episode.instr_id}: {err}") from None
        if action.is_stop:
            return None
        self._walk(self.plan(action.target))
        return None if self.budget_spent else self._observe()

    def finish(self, target: str | None, obj_id: str | None) -> list[str]:
        """End-of-budget fallback: walk to ``target`` (a known node) and ground ``obj_id``."""
        path = super().finish(target, obj_id)
        self._walk(path)
        return path

    def _walk(self, path: list[str]) -> None:
        for node in path:
            self.arrive(node)

    def _observe(self) -> Observation:
        node = self.current
        return Observation(
            self.episode.instr_id,
            self.steps,
            node,
            tuple(float(v) for v in self.graph.position(node)),
            float(self.heading(self.episode.heading)),
            self.scene.observation(node),
            self.candidates(),
        )
