"""Stage-1 training data: random walks on scenes, with ground-truth Q-features as targets.

Paper supplementary, "Details of the Q-Model": pick a random scene and a random start,
walk a random number of steps choosing uniformly among *unvisited* neighbours (stopping
early when there is none), and make every neighbour of the last node a candidate. The
target of a candidate A is the ground-truth Q of the directed edge (last, A), a property
of the edge (DESIGN.md), so it is precomputed once per scene for every edge.

Everything is indexed, not keyed by id: a scene's directed edges are ``graph.edges``
(sorted by source), so the out-edges of node i are rows ``nbr_ptr[i]:nbr_ptr[i + 1]``.

Example::

    scenes = build_scene_data([(house.graph, encode_scene(house.scene, enc))], gamma=0.5)
    data = QModelDataset(scenes, max_len=20)
    batch = data.batch(32, np.random.default_rng(0), torch.device("cpu"))
    out = model(batch.inputs)                        # out.q: (32, C, q_dim)
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch

from navq_core.constants import MOVE_ANGLE_DIM, NUM_HEADINGS
from navq_core.features import SceneFeatures
from navq_core.graph.geometry import angle_features, view_index
from navq_core.graph.navgraph import NavGraph
from navq_core.models.qmodel import QBatch, collate, pool_headings
from navq_core.qgt.shortest_path import q_features

logger = logging.getLogger(__name__)

MAX_SAMPLE_TRIES = 100  # resampling a walk that ends on a node without out-edges (directed graphs)


@dataclass(frozen=True)
class SceneQData:
    """One scene's arrays for sampling: pooled views, edges, edge angles and edge Q."""

    scan: str
    ids: tuple[str, ...]
    pooled: np.ndarray  # (N, 12, D) float32 heading-pooled view features
    descriptors: np.ndarray  # (N, Dq) float32 R(N)
    nbr_ptr: np.ndarray  # (N + 1,) int64: out-edges of node i are rows nbr_ptr[i]:nbr_ptr[i + 1]
    edge_dst: np.ndarray  # (E,) int64 destination node of each directed edge
    edge_angles: np.ndarray  # (E, 4) float32 angle features of each edge's move
    edge_column: np.ndarray  # (E,) int64 heading column (0-11) of the source's views that looks along the edge
    edge_q: np.ndarray  # (E, Dq) float32 ground-truth Q-feature of each edge

    @property
    def num_nodes(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class WalkSample:
    """A random walk and its candidates, as indices into one scene."""

    scene: int  # index into the dataset's scenes
    nodes: np.ndarray  # (T,) int64 node indices, all distinct
    moves: np.ndarray  # (T - 1,) int64 edge rows of nodes[i] -> nodes[i + 1]
    cands: np.ndarray  # (C,) int64 edge rows of the out-edges of nodes[-1]


@dataclass
class QTrainBatch:
    inputs: QBatch
    target: torch.Tensor  # (B, C, Dq) ground-truth Q-features (0 where padded)
    cand_descriptor: torch.Tensor  # (B, C, Dq) R(A) of each candidate node (a baseline)
    cand_observed: torch.Tensor  # (B, C, in_dim) the last node's pooled view column toward each candidate (a baseline)


def scene_arrays(graph: NavGraph, features: SceneFeatures, gamma: float) -> SceneQData:
    """Precompute a scene's sampling arrays and the ground-truth Q of every directed edge."""
    if tuple(features.ids) != tuple(graph.ids):
        raise ValueError(f"scene {graph.name!r}: features and graph list different node ids")
    edges = graph.edges
    descriptors = features.descriptors.astype(np.float32)
    edge_q = q_features(graph, descriptors, gamma).q
    angles = np.zeros((len(edges.src), MOVE_ANGLE_DIM), dtype=np.float32)
    columns = np.zeros(len(edges.src), dtype=np.int64)
    for k, (s, d) in enumerate(zip(edges.src, edges.dst)):
        heading, elevation = graph.heading_elevation(graph.ids[s], graph.ids[d])
        angles[k] = angle_features(heading, elevation)
        columns[k] = view_index(heading, elevation) % NUM_HEADINGS
    views = features.views if features.q_views is None else features.q_views  # the Q-model's (text) space
    pooled = pool_headings(torch.from_numpy(np.ascontiguousarray(views, dtype=np.float32))).numpy()
    return SceneQData(
        scan=graph.name,
        ids=tuple(graph.ids),
        pooled=pooled,
        descriptors=descriptors,
        nbr_ptr=np.searchsorted(edges.src, np.arange(len(graph) + 1)).astype(np.int64),
        edge_dst=edges.dst.astype(np.int64),
        edge_angles=angles,
        edge_column=columns,
        edge_q=edge_q,
    )


def _scene_arrays_job(args: tuple[NavGraph, SceneFeatures, float]) -> SceneQData:
    return scene_arrays(*args)


def build_scene_data(scenes: Sequence[tuple[NavGraph, SceneFeatures]], gamma: float, workers: int = 1) -> list[SceneQData]:
    """scene_arrays for every (graph, features) pair, in parallel over scenes when workers > 1.

    Workers are spawned (not forked), so a calling script needs the usual
    ``if __name__ == "__main__":`` guard.
    """
    jobs = [(g, f, gamma) for g, f in scenes]
    if workers <= 1 or len(jobs) <= 1:
        return [_scene_arrays_job(j) for j in jobs]
    # spawn, not fork: the parent holds torch / OpenMP threads, which fork does not survive
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(_scene_arrays_job, jobs, chunksize=max(1, len(jobs) // (4 * workers))))


class QModelDataset:
    """Random-walk samples over a list of scenes (seeded by the caller's Generator)."""

    def __init__(self, scenes: Sequence[SceneQData], max_len: int) -> None:
        if not scenes:
            raise ValueError("QModelDataset needs at least one scene")
        if max_len < 1:
            raise ValueError(f"max_len must be >= 1, got {max_len}")
        dims = {(s.pooled.shape[2], s.edge_q.shape[1]) for s in scenes}
        if len(dims) != 1:
            raise ValueError(f"scenes have different feature dims (view, Q): {sorted(dims)}")
        self.scenes = list(scenes)
        self.max_len = max_len
        self.in_dim, self.q_dim = dims.pop()
        # a walk may start only where some move exists, so it always has a candidate
        self._starts = [np.nonzero(np.diff(s.nbr_ptr) > 0)[0] for s in self.scenes]
        if not any(len(s) for s in self._starts):
            raise ValueError("no scene has an edge: nothing to sample")

    def __repr__(self) -> str:
        return f"QModelDataset(scenes={len(self.scenes)}, max_len={self.max_len})"

    def mean_q(self) -> np.ndarray:
        """(Dq,) mean ground-truth Q over every directed edge of every scene (a baseline)."""
        return np.concatenate([s.edge_q for s in self.scenes]).mean(axis=0)

    def sample(self, rng: np.random.Generator) -> WalkSample:
        for _ in range(MAX_SAMPLE_TRIES):
            k = int(rng.integers(len(self.scenes)))
            if len(self._starts[k]):
                walk = self._walk(k, rng)
                if walk is not None:
                    return walk
        raise RuntimeError(f"no walk with a candidate in {MAX_SAMPLE_TRIES} tries")

    def _walk(self, k: int, rng: np.random.Generator) -> WalkSample | None:
        scene = self.scenes[k]
        ptr, dst = scene.nbr_ptr, scene.edge_dst
        nodes = [int(rng.choice(self._starts[k]))]
        moves: list[int] = []
        length = int(rng.integers(1, self.max_len + 1))
        visited = {nodes[0]}
        while len(nodes) < length:
            rows = np.arange(ptr[nodes[-1]], ptr[nodes[-1] + 1])
            rows = rows[[int(d) not in visited for d in dst[rows]]] if len(rows) else rows
            if not len(rows):
                break
            row = int(rng.choice(rows))
            moves.append(row)
            nodes.append(int(dst[row]))
            visited.add(nodes[-1])
        cands = np.arange(ptr[nodes[-1]], ptr[nodes[-1] + 1])
        if not len(cands):
            return None
        return WalkSample(k, np.asarray(nodes, dtype=np.int64), np.asarray(moves, dtype=np.int64), cands)

    def collate(self, samples: Sequence[WalkSample], device: torch.device,
                mae_ratio: float = 0.0, rng: np.random.Generator | None = None) -> QTrainBatch:
        """Pad samples into a QTrainBatch; mae_ratio > 0 zeroes that share of view tokens (needs rng)."""
        scenes = [self.scenes[s.scene] for s in samples]
        mae = None
        if mae_ratio > 0.0:
            assert rng is not None, "an MAE mask needs an rng"
            mae = [torch.from_numpy(rng.random((len(s.nodes), NUM_HEADINGS)) < mae_ratio) for s in samples]
        inputs = collate([torch.from_numpy(sc.pooled[s.nodes]) for sc, s in zip(scenes, samples)],
                         [torch.from_numpy(sc.edge_angles[s.moves]) for sc, s in zip(scenes, samples)],
                         [torch.from_numpy(sc.edge_angles[s.cands]) for sc, s in zip(scenes, samples)],
                         device, mae)
        B, C = inputs.cand_mask.shape
        target = torch.zeros(B, C, self.q_dim)
        cand_r = torch.zeros(B, C, self.q_dim)
        seen = torch.zeros(B, C, inputs.views.shape[-1])
        for b, (sc, s) in enumerate(zip(scenes, samples)):
            target[b, :len(s.cands)] = torch.from_numpy(sc.edge_q[s.cands])
            cand_r[b, :len(s.cands)] = torch.from_numpy(sc.descriptors[sc.edge_dst[s.cands]])
            seen[b, :len(s.cands)] = torch.from_numpy(sc.pooled[s.nodes[-1], sc.edge_column[s.cands]])
        return QTrainBatch(inputs, target.to(device), cand_r.to(device), seen.to(device))

    def batch(self, batch_size: int, rng: np.random.Generator, device: torch.device,
              mae_ratio: float = 0.0) -> QTrainBatch:
        """batch_size fresh random-walk samples, collated."""
        return self.collate([self.sample(rng) for _ in range(batch_size)], device, mae_ratio, rng)

    def length_buckets(self, num_batches: int, batch_size: int, rng: np.random.Generator) -> list[list[WalkSample]]:
        """num_batches batches of fresh walks, grouped by walk length, in random order.

        Batches are padded to their longest walk; drawing several together and grouping
        similar lengths cuts that padding (about half the tokens with uniform lengths).
        """
        samples = sorted((self.sample(rng) for _ in range(num_batches * batch_size)), key=lambda s: len(s.nodes))
        chunks = [samples[i * batch_size:(i + 1) * batch_size] for i in range(num_batches)]
        return [chunks[k] for k in rng.permutation(num_batches)]

    def fixed_batches(self, num_samples: int, batch_size: int, seed: int, device: torch.device,
                      mae_ratio: float = 0.0) -> list[QTrainBatch]:
        """A reproducible evaluation set: num_samples walks from ``seed``, in batches."""
        rng = np.random.default_rng(seed)
        samples = [self.sample(rng) for _ in range(num_samples)]
        return [self.collate(samples[i:i + batch_size], device, mae_ratio, rng)
                for i in range(0, num_samples, batch_size)]
