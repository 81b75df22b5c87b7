"""Ground-truth Q-features against a brute-force enumeration of every rollout."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from navq_core.constants import PATH_LENGTH_ATOL, PATH_LENGTH_RTOL
from navq_core.graph import NavGraph
from navq_core.qgt import q_features, q_features_random, q_features_reference

TOL = 1e-5


def _same_length(a: float, b: float) -> bool:
    return abs(a - b) <= PATH_LENGTH_ATOL + PATH_LENGTH_RTOL * abs(b)


def brute_force_q(graph: NavGraph, r: np.ndarray, gamma: float, c: str, a: str) -> np.ndarray:
    """Enumerate every rollout of the shortest-path policy from c -> a (DESIGN.md, Eq. 4)."""
    g = graph.nx
    d = nx.single_source_dijkstra_path_length(g, c, weight="length")  # independent of scipy
    out = np.zeros(r.shape[1])
    if not _same_length(g.edges[c, a]["length"], d[a]):
        return r[graph.index[a]].astype(np.float64)

    def rollout(p: str, t: int, prob: float) -> None:
        nonlocal out
        out = out + prob * gamma**t * r[graph.index[p]]
        feasible = [m for m in g.successors(p) if m in d and _same_length(d[p] + g.edges[p, m]["length"], d[m])]
        for m in feasible:
            rollout(m, t + 1, prob / len(feasible))

    rollout(a, 0, 1.0)
    return out


def check_against_brute_force(graph: NavGraph, gamma: float, dim: int = 3, seed: int = 0) -> None:
    r = np.random.default_rng(seed).normal(size=(len(graph), dim))
    fast = q_features(graph, r, gamma)
    assert fast.q.shape == (len(graph.edges.src), dim)
    for k, (s, t) in enumerate(zip(fast.src, fast.dst)):
        want = brute_force_q(graph, r, gamma, graph.ids[s], graph.ids[t])
        np.testing.assert_allclose(fast.q[k], want, atol=TOL, rtol=TOL, err_msg=f"edge {graph.ids[s]}->{graph.ids[t]}")


# ------------------------------------------------------------------ graph strategies
@st.composite
def grid_graphs(draw) -> NavGraph:
    """Unit grids with random edges removed: many equal-length shortest paths (ties)."""
    w, h = draw(st.integers(1, 5)), draw(st.integers(1, 4))
    ids = [f"{x}_{y}" for y in range(h) for x in range(w)]
    pos = np.array([[x, y, 0.0] for y in range(h) for x in range(w)], dtype=float)
    cand = [(f"{x}_{y}", f"{x + 1}_{y}") for y in range(h) for x in range(w - 1)]
    cand += [(f"{x}_{y}", f"{x}_{y + 1}") for y in range(h - 1) for x in range(w)]
    keep = draw(st.lists(st.booleans(), min_size=len(cand), max_size=len(cand)))
    return NavGraph(ids, pos, [e for e, k in zip(cand, keep) if k or draw(st.booleans())], name="grid")


@st.composite
def integer_length_graphs(draw) -> NavGraph:
    """Random graphs with integer edge lengths 1-3: ties of different hop counts."""
    n = draw(st.integers(1, 9))
    ids = [f"n{i}" for i in range(n)]
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    chosen = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=min(len(pairs), 16))) if pairs else []
    edges = [(ids[i], ids[j], draw(st.integers(1, 3))) for i, j in chosen]
    return NavGraph(ids, np.zeros((n, 3)), edges, name="intlen")


@st.composite
def geometric_graphs(draw) -> NavGraph:
    """Random geometric graphs (Euclidean lengths, like MP3D), possibly disconnected."""
    n = draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**31 - 1))
    radius = draw(st.floats(0.2, 0.7))
    rng = np.random.default_rng(seed)
    pos = np.concatenate([rng.random((n, 2)), rng.random((n, 1)) * 0.1], axis=1)
    ids = [f"v{i}" for i in range(n)]
    edges = [(ids[i], ids[j]) for i in range(n) for j in range(i + 1, n) if np.linalg.norm(pos[i, :2] - pos[j, :2]) < radius]
    return NavGraph(ids, pos, edges, name="geo")


@st.composite
def directed_graphs(draw) -> NavGraph:
    """Directed graphs (Nav2 route graphs have one-way edges)."""
    n = draw(st.integers(2, 8))
    ids = [f"d{i}" for i in range(n)]
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    chosen = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=20))
    edges = [(ids[i], ids[j], draw(st.sampled_from([1.0, 1.5, 2.0, 2.5]))) for i, j in chosen]
    return NavGraph(ids, np.zeros((n, 3)), edges, directed=True, name="dir")


SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(grid_graphs(), st.sampled_from([0.0, 0.3, 0.5, 0.7, 1.0]))
def test_grid_graphs_match_brute_force(graph: NavGraph, gamma: float) -> None:
    check_against_brute_force(graph, gamma)


@SETTINGS
@given(integer_length_graphs(), st.sampled_from([0.3, 0.5, 0.9]))
def test_integer_length_graphs_match_brute_force(graph: NavGraph, gamma: float) -> None:
    check_against_brute_force(graph, gamma)


@SETTINGS
@given(geometric_graphs(), st.sampled_from([0.5, 0.7]))
def test_geometric_graphs_match_brute_force(graph: NavGraph, gamma: float) -> None:
    check_against_brute_force(graph, gamma)


@SETTINGS
@given(directed_graphs(), st.sampled_from([0.5]))
def test_directed_graphs_match_brute_force(graph: NavGraph, gamma: float) -> None:
    check_against_brute_force(graph, gamma)


@settings(max_examples=40, deadline=None)
@given(st.one_of(grid_graphs(), integer_length_graphs(), geometric_graphs()))
def test_reference_dp_matches_fast(graph: NavGraph) -> None:
    r = np.random.default_rng(1).normal(size=(len(graph), 4))
    np.testing.assert_allclose(q_features(graph, r, 0.5).q, q_features_reference(graph, r, 0.5), atol=TOL)


# ------------------------------------------------------------------ hand-made cases
def test_path_graph_by_hand() -> None:
    g = NavGraph(["a", "b", "c", "d"], np.zeros((4, 3)), [("a", "b", 1), ("b", "c", 1), ("c", "d", 1)])
    r = np.eye(4)
    q = q_features(g, r, 0.5).as_dict(g)
    np.testing.assert_allclose(q["a", "b"], [0, 1, 0.5, 0.25])
    np.testing.assert_allclose(q["c", "b"], [0.5, 1, 0, 0])
    np.testing.assert_allclose(q["d", "c"], [0.25, 0.5, 1, 0])


def test_tie_splits_probability_uniformly() -> None:
    # a square a-b-d, a-c-d: from a, d is reached through b or c; from b -> d nothing
    # beyond, but from a -> b the rollout reaches d with probability 1 at t = 1.
    g = NavGraph(["a", "b", "c", "d", "e"], np.zeros((5, 3)), [("a", "b", 1), ("a", "c", 1), ("b", "d", 1), ("c", "d", 1), ("d", "e", 1)])
    r = np.eye(5)
    q = q_features(g, r, 0.5).as_dict(g)
    np.testing.assert_allclose(q["a", "b"], [0, 1, 0, 0.5, 0.25])
    np.testing.assert_allclose(q["a", "c"], [0, 0, 1, 0.5, 0.25])
    # from b: c is reached via a (b-a-c, 2) or via d (b-d-c, 2); moving to d, d has two
    # feasible continuations (c and e), each with probability 1/2.
    np.testing.assert_allclose(q["b", "d"], [0, 0, 0.25, 1, 0.25])


def test_non_shortest_first_edge_gives_r_of_a() -> None:
    # the direct edge a-c (length 5) is longer than a-b-c (2): Q(a, c) = R(c) only.
    g = NavGraph(["a", "b", "c", "d"], np.zeros((4, 3)), [("a", "b", 1), ("b", "c", 1), ("a", "c", 5), ("c", "d", 1)])
    r = np.eye(4)
    q = q_features(g, r, 0.5).as_dict(g)
    np.testing.assert_allclose(q["a", "c"], [0, 0, 1, 0])
    np.testing.assert_allclose(q["a", "b"], [0, 1, 0.5, 0.25])


def test_single_node_and_empty_graphs() -> None:
    g = NavGraph(["only"], np.zeros((1, 3)), [])
    res = q_features(g, np.ones((1, 7)), 0.5)
    assert res.q.shape == (0, 7)


def test_bad_descriptors_and_gamma() -> None:
    g = NavGraph(["a", "b"], np.zeros((2, 3)), [("a", "b", 1)])
    with pytest.raises(ValueError, match="descriptors"):
        q_features(g, np.ones((3, 4)), 0.5)
    with pytest.raises(ValueError, match="gamma"):
        q_features(g, np.ones((2, 4)), 1.5)


def test_each_future_node_feeds_one_action_without_ties() -> None:
    # Paper claim: without ties each node contributes to exactly one candidate of c.
    rng = np.random.default_rng(3)
    pos = rng.random((30, 3)) * [10, 10, 0.1]
    ids = [f"p{i}" for i in range(30)]
    edges = [(ids[i], ids[j]) for i in range(30) for j in range(i + 1, 30) if np.linalg.norm(pos[i] - pos[j]) < 3.5]
    g = NavGraph(ids, pos, edges)
    from navq_core.qgt import rollout_coefficients

    coef = rollout_coefficients(g, 0.5)
    e = g.edges
    for c in range(len(g)):
        rows = np.nonzero(e.src == c)[0]
        support = (coef[rows] > 0).sum(axis=0)
        assert support.max() <= 1, f"node reached through two candidates of {ids[c]}"


# ------------------------------------------------------------------ random policy
def test_random_policy_on_a_path_is_exact() -> None:
    # on a path graph the random policy has no choice: it equals the shortest-path one.
    g = NavGraph(list("abcde"), np.zeros((5, 3)), [("a", "b", 1), ("b", "c", 1), ("c", "d", 1), ("d", "e", 1)])
    r = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(q_features_random(g, r, 0.5, samples=4).q, q_features(g, r, 0.5).q, atol=1e-6)


def test_random_policy_matches_enumeration_in_expectation() -> None:
    # a star with a tail: from the hub's leaf a, the random walk visits every other node.
    g = NavGraph(["h", "a", "b", "c", "t"], np.zeros((5, 3)), [("h", "a", 1), ("h", "b", 1), ("h", "c", 1), ("c", "t", 1)])
    r = np.eye(5)
    q = q_features_random(g, r, 0.5, samples=20000, seed=1).as_dict(g)
    # a -> h (t=0), then b or c at t=1 with prob 1/2 each; after c: t (t=2); after b: stop.
    np.testing.assert_allclose(q["a", "h"], [1, 0, 0.25, 0.25, 0.125], atol=0.01)
    assert math.isclose(q["a", "h"][0], 1.0)
