"""Files of ``navq qgt``: node-descriptor npz in, per-edge Q-feature npz out.

Input features npz: ``ids`` (str, node ids; ``<scan>_<id>`` keys are accepted too, as in
DUET's feature files) and ``feats`` (float32 N x D). ``random:D[:SEED]`` instead draws
standard-normal descriptors, for benchmarks and smoke tests.
Output npz: ``scan``, ``src``, ``dst`` (str arrays) and ``q`` (float32 E x D).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navq_core.errors import NavqInputError
from navq_core.graph.navgraph import NavGraph
from navq_core.qgt.shortest_path import EdgeQ

RANDOM_PREFIX = "random:"


@dataclass(frozen=True)
class NodeFeatures:
    """Descriptors by node id (all rows finite, one dimension)."""

    ids: dict[str, int]
    feats: np.ndarray  # (N, D) float32
    source: str

    @property
    def dim(self) -> int:
        return int(self.feats.shape[1])

    def for_graph(self, graph: NavGraph) -> np.ndarray:
        """(len(graph), D) rows in graph order; every node must have a row."""
        rows, missing = [], []
        for nid in graph.ids:
            k = self.ids.get(f"{graph.name}_{nid}", self.ids.get(nid))
            (missing.append(nid) if k is None else rows.append(k))
        if missing:
            raise NavqInputError(f"no features for {len(missing)} nodes of {graph.name!r}, e.g. {missing[:3]}", self.source)
        return self.feats[np.asarray(rows, dtype=np.int64)]


def load_node_features(spec: str, graphs: list[NavGraph]) -> NodeFeatures:
    """Read a features npz, or draw ``random:D[:SEED]`` descriptors for the given graphs."""
    if spec.startswith(RANDOM_PREFIX):
        parts = spec[len(RANDOM_PREFIX):].split(":")
        try:
            dim, seed = int(parts[0]), int(parts[1]) if len(parts) > 1 else 0
        except (ValueError, IndexError):
            raise NavqInputError(f"expected random:D[:SEED], got {spec!r}", "--features") from None
        if dim < 1 or len(parts) > 2:
            raise NavqInputError(f"expected random:D[:SEED] with D >= 1, got {spec!r}", "--features")
        keys = [f"{g.name}_{nid}" for g in graphs for nid in g.ids]
        feats = np.random.default_rng(seed).standard_normal((len(keys), dim), dtype=np.float32)
        return NodeFeatures({k: i for i, k in enumerate(keys)}, feats, spec)
    path = Path(spec)
    try:
        with np.load(path, allow_pickle=False) as data:
            if "ids" not in data or "feats" not in data:
                raise NavqInputError(f"needs arrays 'ids' and 'feats', has {sorted(data.files)}", path)
            ids, feats = data["ids"], data["feats"]
    except FileNotFoundError:
        raise NavqInputError("file not found", path) from None
    except (zipfile.BadZipFile, OSError, ValueError) as err:
        if isinstance(err, NavqInputError):
            raise
        raise NavqInputError(f"not a readable npz file ({err})", path) from None
    if ids.dtype.kind not in "US":
        raise NavqInputError(f"'ids' must be strings, got dtype {ids.dtype}", path)
    if feats.ndim != 2 or feats.shape[0] != ids.shape[0]:
        raise NavqInputError(f"'feats' must be (N, D) with N = len(ids) = {ids.shape[0]}, got {feats.shape}", path)
    if feats.dtype.kind != "f":
        raise NavqInputError(f"'feats' must be floating point, got dtype {feats.dtype}", path)
    bad = ~np.isfinite(feats).all(axis=1)
    if bad.any():
        raise NavqInputError(f"'feats' has NaN/inf in {int(bad.sum())} rows, e.g. id {str(ids[bad][0])!r}", path)
    index = {str(k): i for i, k in enumerate(ids)}
    if len(index) != len(ids):
        raise NavqInputError("duplicate ids", path)
    return NodeFeatures(index, feats.astype(np.float32, copy=False), str(path))


def save_edge_q(results: list[EdgeQ], graphs: dict[str, NavGraph], path: str | Path) -> int:
    """Write the Q-features of several graphs to one npz; returns the number of edges."""
    scans, srcs, dsts, qs = [], [], [], []
    for res in results:
        g = graphs[res.scan]
        ids = np.asarray(g.ids)
        scans.append(np.full(len(res.src), res.scan))
        srcs.append(ids[res.src] if len(res.src) else np.zeros(0, dtype=str))
        dsts.append(ids[res.dst] if len(res.dst) else np.zeros(0, dtype=str))
        qs.append(res.q)
    q = np.concatenate(qs) if qs else np.zeros((0, 0), np.float32)
    np.savez(path, scan=np.concatenate(scans).astype(str), src=np.concatenate(srcs).astype(str), dst=np.concatenate(dsts).astype(str), q=q)
    return int(q.shape[0])
