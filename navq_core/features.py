"""Encoded observations of a scene: the 36 view features of every node and R(N).

In the text observation space a view's feature is the sentence embedding of its
description, and the node descriptor R(N) of the ground-truth Q-features is the mean of
its 36 view features (DESIGN.md). Encoding goes through a :class:`TextEncoder` (use a
:class:`~navq_core.encoders.CachedTextEncoder` so every distinct string is encoded once);
scenes whose observations carry precomputed ``view_features`` (DUET's HDF5) use those.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from navq_core.constants import NUM_VIEWS
from navq_core.encoders.base import TextEncoder
from navq_core.scene import Scene


@dataclass(frozen=True)
class SceneFeatures:
    """View features of every node of a scene, in ``ids`` order."""

    scan: str
    ids: tuple[str, ...]
    views: np.ndarray  # (N, 36, D) float32
    # Encoded object names (a feature store's pools): node i's objects, in observation order,
    # are rows object_rows[i] of object_table; None: featurize encodes the names itself.
    object_table: np.ndarray | None = None  # (U, D) float16, memory-mapped
    object_rows: tuple[np.ndarray, ...] | None = None  # N int64 arrays

    @cached_property
    def index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.ids)}

    @property
    def dim(self) -> int:
        return int(self.views.shape[2])

    @cached_property
    def descriptors(self) -> np.ndarray:
        """(N, D) R(N): the mean view feature of each node."""
        return self.views.mean(axis=1)

    def view(self, node_id: str) -> np.ndarray:
        """(36, D) view features of one node."""
        return self.views[self.index[node_id]]

    def descriptor(self, node_id: str) -> np.ndarray:
        return self.descriptors[self.index[node_id]]

    def objects(self, node_id: str) -> np.ndarray | None:
        """(K, D) float32 encoded names of the node's objects, None when not precomputed."""
        if self.object_rows is None:
            return None
        return np.asarray(self.object_table[self.object_rows[self.index[node_id]]], dtype=np.float32)


def encode_scene(scene: Scene, encoder: TextEncoder | None) -> SceneFeatures:
    """Encode every node's 36 views (precomputed features win over text when present)."""
    ids = scene.graph.ids
    observations = [scene.observation(n) for n in ids]
    if observations and all(o.view_features is not None for o in observations):
        views = np.stack([np.asarray(o.view_features, dtype=np.float32) for o in observations])
        return SceneFeatures(scene.scan, ids, views)
    if encoder is None:
        raise ValueError(f"scene {scene.scan!r} has text observations: an encoder is needed")
    texts = [t for o in observations for t in o.view_texts]
    distinct = sorted(set(texts))
    where = {t: i for i, t in enumerate(distinct)}
    table = encoder.encode(distinct) if distinct else np.zeros((0, encoder.dim), np.float32)
    views = table[np.fromiter((where[t] for t in texts), dtype=np.int64, count=len(texts))]
    return SceneFeatures(scene.scan, ids, views.reshape(len(ids), NUM_VIEWS, encoder.dim).astype(np.float32))
