"""A straightforward per-source dynamic programme for the ground-truth Q-features.

Kept as the benchmark baseline (``navq bench qgt``) and as a second oracle in the tests:
for each source c, walk the nodes from the farthest to the nearest and set
``V_c(P) = R(P) + gamma * mean(V_c(M) for feasible M)``; then ``Q(c, A) = V_c(A)``.
"""

from __future__ import annotations

import numpy as np

from navq_core.constants import PATH_LENGTH_ATOL, PATH_LENGTH_RTOL
from navq_core.graph.navgraph import NavGraph


def q_features_reference(graph: NavGraph, descriptors: np.ndarray, gamma: float) -> np.ndarray:
    """(E, D) Q-features in ``graph.edges`` order, one Python DP per source node."""
    r = np.asarray(descriptors, dtype=np.float64)
    dist = graph.distances
    e = graph.edges
    succ: list[list[tuple[int, float]]] = [[] for _ in range(len(graph))]
    for s, d, w in zip(e.src, e.dst, e.length):
        succ[s].append((int(d), float(w)))
    out = np.zeros((len(e.src), r.shape[1]), dtype=np.float64)
    for c in range(len(graph)):
        value: dict[int, np.ndarray] = {}
        reachable = [p for p in range(len(graph)) if np.isfinite(dist[c, p])]
        for p in sorted(reachable, key=lambda p: -dist[c, p]):
            feasible = [m for m, w in succ[p] if abs(dist[c, p] + w - dist[c, m]) <= PATH_LENGTH_ATOL + PATH_LENGTH_RTOL * abs(dist[c, m])]
            value[p] = r[p] + (gamma * np.mean([value[m] for m in feasible], axis=0) if feasible else 0.0)
        for k in np.nonzero(e.src == c)[0]:
            a, w = int(e.dst[k]), float(e.length[k])
            shortest = abs(w - dist[c, a]) <= PATH_LENGTH_ATOL + PATH_LENGTH_RTOL * abs(dist[c, a])
            out[k] = value[a] if shortest else r[a]
    return out
