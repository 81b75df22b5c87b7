"""Encoded observations of a scene: the 36 view features of every node and R(N).

In the text observation space a view's feature is the sentence embedding of its
description, and the node descriptor R(N) of the ground-truth Q-features is the mean of
its 36 view features (DESIGN.md). Encoding goes through a :class:`TextEncoder` (use a
:class:`~navq_core.encoders.CachedTextEncoder` so every distinct string is encoded once).

Scenes whose observations carry precomputed image rows (``view_features``, DUET's HDF5:
:mod:`navq_core.observations.duet`) give the agent those, and keep the encoded view texts as
``q_views``: the Q-model's text space, in which R(N), the Q-features and the instruction-match
cues live. For a text scene the two are the same array.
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
    views: np.ndarray  # (N, 36, D) float32: what the agent's panorama encoder reads
    # Node i's objects, in observation order, are rows object_rows[i] of object_table: encoded
    # names (a feature store's pools) or image rows (DUET); None: featurize encodes the names itself.
    object_table: np.ndarray | None = None  # (U, D) float16 memory-mapped names, or float32 image rows
    object_rows: tuple[np.ndarray, ...] | None = None  # N int64 arrays
    # Image scenes: the encoded view texts, the Q-model's space (text scenes: None, the views are that space).
    q_views: np.ndarray | None = None  # (N, 36, Dq) float32

    @cached_property
    def index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.ids)}

    @property
    def dim(self) -> int:
        return int(self.views.shape[2])

    @property
    def image(self) -> bool:
        """Whether the agent's views are image rows beside a text Q-space."""
        return self.q_views is not None

    @cached_property
    def descriptors(self) -> np.ndarray:
        """(N, Dq) R(N): the mean view feature of each node, in the Q-model's space."""
        return (self.views if self.q_views is None else self.q_views).mean(axis=1)

    def view(self, node_id: str) -> np.ndarray:
        """(36, D) view features of one node."""
        return self.views[self.index[node_id]]

    def q_view(self, node_id: str) -> np.ndarray | None:
        """(36, Dq) text view features of an image scene's node (None for a text scene)."""
        return None if self.q_views is None else self.q_views[self.index[node_id]]

    def descriptor(self, node_id: str) -> np.ndarray:
        return self.descriptors[self.index[node_id]]

    def objects(self, node_id: str) -> np.ndarray | None:
        """(K, D) float32 encoded names of the node's objects, None when not precomputed."""
        if self.object_rows is None:
            return None
        return np.asarray(self.object_table[self.object_rows[self.index[node_id]]], dtype=np.float32)


def has_image_rows(observations: list) -> bool:
    """Whether every observation carries precomputed image rows (an image scene)."""
    return bool(observations) and all(o.view_features is not None for o in observations)


def image_features(scan: str, ids: tuple[str, ...], observations: list, q_views: np.ndarray | None) -> SceneFeatures:
    """An image scene's features: the image view rows, its objects' image rows, ``q_views`` the text space."""
    views = np.stack([np.asarray(o.view_features, dtype=np.float32) for o in observations])
    rows, table, start = [], [], 0
    for o in observations:
        k = 0 if o.object_features is None else len(o.object_features)
        if o.objects and o.object_features is None:
            raise ValueError(f"scene {scan!r} node {o.node_id}: objects without image rows beside image views")
        rows.append(np.arange(start, start + k, dtype=np.int64))
        if k:
            table.append(np.asarray(o.object_features, dtype=np.float32))
        start += k
    object_table = np.concatenate(table) if table else np.zeros((0, views.shape[2]), np.float32)
    return SceneFeatures(scan, ids, views, object_table, tuple(rows), q_views)


def encode_scene(scene: Scene, encoder: TextEncoder) -> SceneFeatures:
    """Encode every node's 36 views; an image scene's image rows are its views and its encoded
    texts its Q-space (R(N), the Q-model's input)."""
    ids = scene.graph.ids
    observations = [scene.observation(n) for n in ids]
    image = has_image_rows(observations)
    if encoder is None:
        raise ValueError(f"scene {scene.scan!r}: an encoder is needed for its view texts")
    texts = [t for o in observations for t in o.view_texts]
    distinct = sorted(set(texts))
    where = {t: i for i, t in enumerate(distinct)}
    table = encoder.encode(distinct) if distinct else np.zeros((0, encoder.dim), np.float32)
    views = table[np.fromiter((where[t] for t in texts), dtype=np.int64, count=len(texts))]
    text_views = views.reshape(len(ids), NUM_VIEWS, encoder.dim).astype(np.float32)
    if image:
        return image_features(scene.scan, ids, observations, text_views)
    return SceneFeatures(scene.scan, ids, text_views)
