"""Training-free baselines: a random walk and a zero-shot text-similarity frontier search."""

from __future__ import annotations

import numpy as np

from navq_core.encoders.base import TextEncoder
from navq_core.types import Action, Episode, Observation

# Zero-shot stop rule: stop once an object name at the current node is at least this
# similar (cosine, MiniLM) to the instruction. Chosen on synthetic train houses.
DEFAULT_STOP_SIMILARITY = 0.45
# ... and only for an object this close, where its distance is known (sightline views, a
# detector with depth): 2.0 m is the 95th percentile of the distance between REVERIE's BBox
# objects and the viewpoints that list them (../shared/DESIGN.md), i.e. "an object of this
# viewpoint". Objects of unknown distance (0: bbox views, the synthetic houses) always count.
DEFAULT_STOP_RANGE_M = 2.0


class RandomWalkAgent:
    """Moves to a random unvisited neighbour (any neighbour when all are visited); never
    stops early; at the end names a random object seen at the final node."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.visited: set[str] = set()
        self.last: Observation | None = None

    def reset(self, episode: Episode) -> None:
        self.visited = set()
        self.last = None

    def act(self, obs: Observation) -> Action:
        self.visited.add(obs.node_id)
        self.last = obs
        fresh = [c.node_id for c in obs.candidates if c.node_id not in self.visited]
        pool = fresh or [c.node_id for c in obs.candidates]
        if not pool:
            return Action(None, self._random_object(obs))
        return Action(pool[int(self.rng.integers(len(pool)))])

    def fallback(self) -> Action:
        return Action(None, self._random_object(self.last) if self.last else None)

    def _random_object(self, obs: Observation) -> str | None:
        objs = obs.view.objects
        return objs[int(self.rng.integers(len(objs)))].obj_id if objs else None


class TextFrontierAgent:
    """Zero-shot frontier search on text observations.

    Every frontier node (seen, not visited) is scored by the similarity between the
    instruction and the text of the view that looked at it; the agent goes to the best
    frontier node anywhere on its map. It stops where an object name matches the
    instruction well enough, naming that object; at the end of the budget it returns to
    the visited node with the best object match. Only objects within ``stop_range_m`` count for
    stopping where distances are known (far ones still score the frontier through the view texts).
    """

    def __init__(self, encoder: TextEncoder, stop_similarity: float = DEFAULT_STOP_SIMILARITY,
                 stop_range_m: float = DEFAULT_STOP_RANGE_M) -> None:
        self.encoder = encoder
        self.stop_similarity = stop_similarity
        self.stop_range_m = stop_range_m
        self._goal = np.zeros(encoder.dim, dtype=np.float32)
        self.frontier: dict[str, float] = {}
        self.visited: set[str] = set()
        self.best_here: dict[str, tuple[float, str | None]] = {}

    def reset(self, episode: Episode) -> None:
        self._goal = self.encoder.encode([episode.instruction])[0]
        self.frontier, self.visited, self.best_here = {}, set(), {}

    def act(self, obs: Observation) -> Action:
        self.visited.add(obs.node_id)
        self.frontier.pop(obs.node_id, None)
        score, obj = self._best_object(obs)
        self.best_here[obs.node_id] = (score, obj)
        if obj is not None and score >= self.stop_similarity:
            return Action(None, obj)
        texts = [obs.view.view_texts[c.view_index] for c in obs.candidates]
        if texts:
            sims = self.encoder.encode(texts) @ self._goal
            for c, s in zip(obs.candidates, sims):
                if c.node_id not in self.visited:
                    self.frontier[c.node_id] = max(self.frontier.get(c.node_id, -np.inf), float(s))
        if not self.frontier:
            return Action(None, obj)
        return Action(max(self.frontier, key=self.frontier.__getitem__))

    def fallback(self) -> Action:
        if not self.best_here:
            return Action(None, None)
        node = max(self.best_here, key=lambda n: self.best_here[n][0])
        return Action(node, self.best_here[node][1])

    def _best_object(self, obs: Observation) -> tuple[float, str | None]:
        objs = [o for o in obs.view.objects if o.distance <= self.stop_range_m]  # 0: unknown, near enough
        if not objs:
            return -1.0, None
        sims = self.encoder.encode([o.name for o in objs]) @ self._goal
        k = int(np.argmax(sims))
        return float(sims[k]), objs[k].obj_id
