"""Exact ground-truth Q-features under NavQ's shortest-path rollout policy (paper Eq. 1-4).

For a directed edge c -> A and node descriptors R (N, D)::

    Q(c, A) = sum_N sum_t  P_pi(N, t | c, A) * gamma**t * R(N)

The rollout starts at A (t = 0) and at each node P moves uniformly to one of the
*feasible* neighbours M, those with ``d(c, P) + w(P, M) == d(c, M)`` (d: metric shortest
paths on the full graph); it stops when none is feasible. Ties split the probability
uniformly. If c -> A is not itself a shortest path, nothing is feasible and Q = R(A).

Since Q depends on the trajectory only through its last node c, it is a property of the
directed edge. The rollout is a Markov chain on the shortest-path DAG rooted at c, so all
edges of a graph are solved at once as one sparse *triangular* linear system over states
(edge r, node P):

    x = s + T^T x,   x[(r, P)] = sum_t P(at P after t steps | rollout r) * gamma**t

where T holds gamma / outdeg_c(P) on every DAG edge P -> M and s puts mass 1 on
(r, A_r). Ordering each edge's states by d(c, .) makes I - T^T lower triangular (the DAG
only goes to strictly farther nodes), so one SuperLU triangular solve is exact. Then
Q = K @ R with K the (E, N) coefficient matrix: a single dense matmul carries the D
feature dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csc_matrix
from scipy.sparse.linalg import spsolve_triangular

from navq_core.constants import PATH_LENGTH_ATOL, PATH_LENGTH_RTOL
from navq_core.graph.navgraph import NavGraph


@dataclass(frozen=True)
class EdgeQ:
    """Q-features of every directed edge of one graph (edge order of ``graph.edges``)."""

    scan: str
    src: np.ndarray  # (E,) int64 node index of c
    dst: np.ndarray  # (E,) int64 node index of A
    q: np.ndarray  # (E, D) float32

    def as_dict(self, graph: NavGraph) -> dict[tuple[str, str], np.ndarray]:
        """{(c_id, A_id): q} for look-ups by node id."""
        return {(graph.ids[s], graph.ids[d]): self.q[k] for k, (s, d) in enumerate(zip(self.src, self.dst))}


def feasible_edges(graph: NavGraph) -> np.ndarray:
    """(N, E) bool: edge e = (P, M) lies on a shortest path from source c to M.

    That is ``d(c, P) + w(P, M) == d(c, M)`` (within PATH_LENGTH_* tolerances) with P
    reachable from c: the edges of c's shortest-path DAG.
    """
    e = graph.edges
    dist = graph.distances
    d_src = dist[:, e.src]  # (N, E) d(c, P)
    d_dst = dist[:, e.dst]  # (N, E) d(c, M)
    through = d_src + e.length[None, :]
    with np.errstate(invalid="ignore"):
        close = np.abs(through - d_dst) <= PATH_LENGTH_ATOL + PATH_LENGTH_RTOL * np.abs(d_dst)
    return close & np.isfinite(d_src)


def _offsets_within_groups(counts: np.ndarray) -> np.ndarray:
    """[0..counts[0]-1, 0..counts[1]-1, ...] without a Python loop."""
    total = int(counts.sum())
    return np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)


def rollout_coefficients(graph: NavGraph, gamma: float) -> np.ndarray:
    """(E, N) matrix K with Q = K @ R: K[r, N] = sum_t P(N, t | c_r, A_r) gamma**t."""
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
    e = graph.edges
    n, n_edges = len(graph), len(e.src)
    dist = graph.distances
    coef = np.zeros((n_edges, n), dtype=np.float64)
    coef[np.arange(n_edges), e.dst] = 1.0  # t = 0: R(A) with weight 1
    if n_edges == 0:
        return coef
    feas = feasible_edges(graph)  # (N, E)
    outdeg = np.zeros((n, n), dtype=np.float64)  # outdeg[c, P]: feasible moves out of P
    c_of, e_of = np.nonzero(feas)
    np.add.at(outdeg, (c_of, e.src[e_of]), 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):  # 0/0 off the DAG, masked
        move_p = np.where(feas, gamma / outdeg[:, e.src], 0.0)  # (N, E) weight of a DAG move

    # Only rows whose first move c -> A is a shortest path roll on past A. From A the
    # rollout reaches exactly the nodes P with d(c, A) + d(A, P) == d(c, P): any shortest
    # path through A is made of DAG edges, and any DAG path from A is that short.
    rows = np.nonzero(feas[e.src, np.arange(n_edges)])[0]
    if rows.size == 0:
        return coef
    c_r, a_r = e.src[rows], e.dst[rows]
    via_a = dist[c_r, a_r][:, None] + dist[a_r, :]  # (R, N)
    d_c = dist[c_r, :]
    with np.errstate(invalid="ignore"):
        reach = np.abs(via_a - d_c) <= PATH_LENGTH_ATOL + PATH_LENGTH_RTOL * np.abs(d_c)
    reach &= np.isfinite(d_c)

    # Compact states (row, node), ordered by distance from c within each row so that every
    # move goes to a later state: I - T^T is then lower triangular.
    by_dist = np.argsort(dist, axis=1, kind="stable")[c_r]  # (R, N) nodes, nearest to c first
    s_row, s_rank = np.nonzero(np.take_along_axis(reach, by_dist, axis=1))
    s_node = by_dist[s_row, s_rank]
    size = s_row.size
    state = np.full((rows.size, n), -1, dtype=np.int64)
    state[s_row, s_node] = np.arange(size)

    # Moves: the DAG edges (of c_r) out of each state's node, grouped by state, which are
    # the columns of the CSC matrix I - T^T (diagonal first in each column).
    out_ptr = np.searchsorted(e.src, np.arange(n + 1))  # edges are sorted by src
    n_out = out_ptr[s_node + 1] - out_ptr[s_node]
    m_state = np.repeat(np.arange(size), n_out)
    m_edge = out_ptr[s_node][m_state] + _offsets_within_groups(n_out)
    keep = feas[c_r[s_row[m_state]], m_edge]
    m_state, m_edge = m_state[keep], m_edge[keep]
    v = state[s_row[m_state], e.dst[m_edge]]
    w = move_p[c_r[s_row[m_state]], m_edge]
    per_col = np.bincount(m_state, minlength=size) + 1
    indptr = np.concatenate([[0], np.cumsum(per_col)])
    indices = np.empty(indptr[-1], dtype=np.int64)
    data = np.empty(indptr[-1], dtype=np.float64)
    indices[indptr[:-1]] = np.arange(size)
    data[indptr[:-1]] = 1.0
    slot = np.repeat(indptr[:-1] + 1, per_col - 1) + _offsets_within_groups(per_col - 1)
    indices[slot] = v
    data[slot] = -w
    system = csc_matrix((data, indices, indptr), shape=(size, size))
    system.sort_indices()
    start = np.zeros(size)
    start[state[np.arange(rows.size), a_r]] = 1.0
    x = spsolve_triangular(system, start, lower=True, unit_diagonal=True, overwrite_A=True, overwrite_b=True)
    coef[rows[s_row], s_node] = x
    return coef


def q_features(graph: NavGraph, descriptors: np.ndarray, gamma: float) -> EdgeQ:
    """Ground-truth Q-features of every directed edge (shortest-path rollout policy).

    Args:
        graph: the full scene graph.
        descriptors: (N, D) node descriptors R in ``graph.ids`` order.
        gamma: decay in [0, 1].
    """
    r = np.asarray(descriptors)
    if r.ndim != 2 or r.shape[0] != len(graph):
        raise ValueError(f"descriptors must be ({len(graph)}, D) for graph {graph.name!r}, got {r.shape}")
    coef = rollout_coefficients(graph, gamma)
    dtype = np.result_type(r.dtype, np.float32)  # float32 features: a float32 matmul
    q = (coef.astype(dtype) @ r.astype(dtype)).astype(np.float32)
    e = graph.edges
    return EdgeQ(graph.name, e.src.copy(), e.dst.copy(), q)
