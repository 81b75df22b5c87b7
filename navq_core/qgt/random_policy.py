"""Ablation: Q-features under a *random* rollout policy (paper, supplementary Table).

The rollout starts at A (t = 0) having visited {c, A} and moves uniformly to an unvisited
neighbour until none is left. There is no closed form worth computing (the state is the
visited set), so the expectation is estimated by simulating ``samples`` rollouts per edge,
all edges and samples of a graph stepped together in numpy.
"""

from __future__ import annotations

import numpy as np

from navq_core.constants import DEFAULT_SAMPLES
from navq_core.graph.navgraph import NavGraph
from navq_core.qgt.shortest_path import EdgeQ


def random_rollout_coefficients(graph: NavGraph, gamma: float, samples: int = DEFAULT_SAMPLES, seed: int = 0) -> np.ndarray:
    """(E, N) Monte-Carlo estimate of sum_t P(N, t | c, A) gamma**t under the random policy."""
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    e = graph.edges
    n, n_edges = len(graph), len(e.src)
    coef = np.zeros((n_edges, n), dtype=np.float64)
    if n_edges == 0:
        return coef
    rng = np.random.default_rng(seed)
    # Padded neighbour table: nbr[P, j] is the j-th successor of P, -1 past the end.
    deg = np.bincount(e.src, minlength=n)
    nbr = np.full((n, max(int(deg.max()), 1)), -1, dtype=np.int64)
    first = np.concatenate([[0], np.cumsum(deg)[:-1]])
    nbr[e.src, np.arange(n_edges) - first[e.src]] = e.dst
    row = np.repeat(np.arange(n_edges), samples)  # one walker per (edge, sample)
    cur = e.dst[row].copy()
    visited = np.zeros((row.size, n), dtype=bool)
    walkers = np.arange(row.size)
    visited[walkers, e.src[row]] = True
    visited[walkers, cur] = True
    weight = np.ones(row.size)
    alive = walkers
    while alive.size:
        np.add.at(coef, (row[alive], cur[alive]), weight[alive] / samples)
        cand = nbr[cur[alive]]  # (W, maxdeg)
        ok = cand >= 0
        ok[ok] = ~visited[np.repeat(alive, ok.sum(1)), cand[ok]]
        n_ok = ok.sum(1)
        moving = n_ok > 0
        alive, ok, cand, n_ok = alive[moving], ok[moving], cand[moving], n_ok[moving]
        pick = (rng.random(alive.size) * n_ok).astype(np.int64)  # the pick-th allowed slot
        slot = np.argmax(np.cumsum(ok, axis=1) > pick[:, None], axis=1)
        cur[alive] = cand[np.arange(alive.size), slot]
        visited[alive, cur[alive]] = True
        weight[alive] *= gamma
    return coef


def q_features_random(graph: NavGraph, descriptors: np.ndarray, gamma: float, samples: int = DEFAULT_SAMPLES, seed: int = 0) -> EdgeQ:
    """Q-features of every directed edge under the random rollout policy (Monte Carlo)."""
    r = np.asarray(descriptors)
    if r.ndim != 2 or r.shape[0] != len(graph):
        raise ValueError(f"descriptors must be ({len(graph)}, D) for graph {graph.name!r}, got {r.shape}")
    coef = random_rollout_coefficients(graph, gamma, samples, seed)
    e = graph.edges
    return EdgeQ(graph.name, e.src.copy(), e.dst.copy(), (coef @ r.astype(np.float64)).astype(np.float32))
