"""Typed data that crosses module boundaries (frozen dataclasses, no string-keyed dicts)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from navq_core.constants import NUM_VIEWS


@dataclass(frozen=True)
class SceneObject:
    """An object seen from a viewpoint.

    ``view_indices`` are the panorama views (0-35) it is visible in; ``heading`` and
    ``elevation`` give its direction from the viewpoint (radians, MP3D conventions).
    """

    obj_id: str
    name: str
    view_indices: tuple[int, ...]
    heading: float
    elevation: float
    attributes: tuple[str, ...] = ()
    size: float = 0.0  # normalised 2D box area in its best view (0 when unknown)
    distance: float = 0.0  # metres from the viewpoint (0 when unknown: REVERIE's bbox views, the synthetic houses)


@dataclass(frozen=True)
class NodeObservation:
    """What the agent perceives at one viewpoint.

    ``view_texts`` holds the 36 view descriptions (text observation space); ``view_features``
    optionally holds precomputed (36, D) view features (e.g. DUET's CLIP features), and then
    ``object_features`` the (K, D) rows of ``objects`` in the same image space.
    """

    node_id: str
    view_texts: tuple[str, ...]
    objects: tuple[SceneObject, ...] = ()
    view_features: np.ndarray | None = field(default=None, compare=False, repr=False)
    description: str = ""  # an optional whole-node description (e.g. a map's metadata)
    object_features: np.ndarray | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if len(self.view_texts) != NUM_VIEWS:
            raise ValueError(f"node {self.node_id}: expected {NUM_VIEWS} view texts, got {len(self.view_texts)}")
        if self.view_features is not None and self.view_features.shape[0] != NUM_VIEWS:
            raise ValueError(f"node {self.node_id}: view_features must be ({NUM_VIEWS}, D), got {self.view_features.shape}")
        if self.object_features is not None and (self.view_features is None or self.object_features.shape != (len(self.objects), self.view_features.shape[1])):
            raise ValueError(f"node {self.node_id}: object_features must be ({len(self.objects)}, D) beside (36, D) view_features, "
                             f"got {self.object_features.shape}")


@dataclass(frozen=True)
class Episode:
    """One instruction-following episode (REVERIE-style: one per instruction).

    ``path`` is the expert path (start first); ``goal_viewpoints`` the nodes where the
    target is visible (success set). For SOON-style success-by-radius, ``goal_viewpoints``
    holds the annotated goal and ``success_radius`` is set.
    """

    instr_id: str
    scan: str
    start: str
    heading: float
    instruction: str
    path: tuple[str, ...]
    goal_viewpoints: frozenset[str]
    target_obj_id: str | None = None
    success_radius: float | None = None  # metres; None = success iff final node in goal_viewpoints
    room: str | None = None  # the named room, when the source knows it (synthetic houses)


@dataclass(frozen=True)
class Candidate:
    """A navigable neighbour of the current viewpoint."""

    node_id: str
    position: tuple[float, float, float]
    heading: float
    elevation: float
    view_index: int
    distance: float


@dataclass(frozen=True)
class Observation:
    """What the agent gets at one step."""

    instr_id: str
    step: int
    node_id: str
    position: tuple[float, float, float]
    heading: float  # the agent's heading: along the last edge walked (the episode's at the start)
    view: NodeObservation
    candidates: tuple[Candidate, ...]


@dataclass(frozen=True)
class Action:
    """Move to ``target`` (a node of the agent's map), or stop (``target is None``).

    ``obj_id`` is the grounded object when stopping.
    """

    target: str | None = None
    obj_id: str | None = None

    @property
    def is_stop(self) -> bool:
        return self.target is None
