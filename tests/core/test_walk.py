"""KnownMapWalk: the known map, plans, arrival, blocked edges, the step budget and the fallback."""

from __future__ import annotations

import numpy as np
import pytest

from navq_core.sim import NavEnv
from navq_core.synth import generate_house, make_episodes, split_seeds
from navq_core.types import Action
from navq_core.walk import KnownMapWalk, candidates_of


@pytest.fixture(scope="module")
def houses():
    return [generate_house(s) for s in split_seeds("val_unseen")[:2]]


def test_map_walk_follows_the_simulators_rules(houses) -> None:
    """Same targets -> same trajectory and candidates as NavEnv (property over random walks)."""
    house = houses[1]
    rng = np.random.default_rng(0)
    for ep in make_episodes(house, 3):
        env, walk = NavEnv(house.scene, ep, max_steps=50), KnownMapWalk(house.graph, ep.start, 50)
        obs = env.reset()
        for _ in range(8):
            assert walk.candidates() == obs.candidates
            target = sorted(env.known_nodes())[int(rng.integers(len(env.known_nodes())))]
            if target == env.current:
                continue
            assert walk.known_nodes() == env.known_nodes()
            for node in walk.plan(target):
                walk.arrive(node)
            obs = env.step(Action(target))
            assert walk.trajectory == env.trajectory


def test_blocked_edge_leaves_candidates_map_and_plans(houses) -> None:
    house = houses[0]
    start = next(n for n in house.graph.ids if len(house.graph.neighbors(n)) >= 2)
    walk = KnownMapWalk(house.graph, start, 15)
    a, b = house.graph.neighbors(start)[:2]
    walk.block(start, a)
    assert a not in [c.node_id for c in walk.candidates()] and b in [c.node_id for c in walk.candidates()]
    if a in walk.known_nodes():  # still reachable another way: the plan avoids the edge
        path = [start, *walk.plan(a)]
        assert all(not walk.is_blocked(x, y) for x, y in zip(path, path[1:]))
    for node in walk.plan(b):
        walk.arrive(node)
    assert all(not walk.is_blocked(x, y) for x, y in zip(walk.trajectory, walk.trajectory[1:]))


def test_candidates_of_leaves_out_excluded_neighbours(houses) -> None:
    g = houses[0].graph
    node = next(n for n in g.ids if len(g.neighbors(n)) >= 2)
    first, *rest = g.neighbors(node)
    assert [c.node_id for c in candidates_of(g, node)] == g.neighbors(node)
    assert [c.node_id for c in candidates_of(g, node, exclude={first})] == rest


def test_decisions_count_against_the_budget(houses) -> None:
    g = houses[0].graph
    start = g.ids[0]
    walk = KnownMapWalk(g, start, 2)
    nb = g.neighbors(start)[0]
    with pytest.raises(ValueError, match="not on the agent's map"):
        walk.decide(Action("nowhere"))
    assert walk.steps == 0  # a refused move is not counted
    walk.decide(Action(nb))
    assert walk.steps == 1 and not walk.done and walk.trajectory == [start]  # the caller walks the plan
    for node in walk.plan(nb):
        walk.arrive(node)
    walk.decide(Action(start))
    assert walk.budget_spent and walk.done and not walk.finished
    with pytest.raises(RuntimeError, match="no more decisions"):
        walk.decide(Action(None, "obj"))


def test_a_stop_ends_the_walk_and_grounds_the_object(houses) -> None:
    g = houses[0].graph
    walk = KnownMapWalk(g, g.ids[0], 15)
    walk.decide(Action(None, "obj_7"))
    assert walk.finished and walk.done and walk.pred_obj_id == "obj_7" and walk.steps == 1


def test_fallback_stays_when_the_target_is_unknown_or_cut_off(houses) -> None:
    g = houses[0].graph
    start = g.ids[0]
    nb = g.neighbors(start)[0]
    walk = KnownMapWalk(g, start, 1)
    assert walk.fallback(None) == (None, "") and walk.fallback(start) == (start, "")
    assert walk.fallback(nb) == (nb, "")
    target, why = walk.fallback("nowhere")
    assert target is None and "not on the agent's map" in why
    for other in g.neighbors(start):  # every way out blocked: nothing else is reachable
        walk.block(start, other)
    assert walk.known_nodes() == {start}  # the map keeps only what the current node still reaches
    target, why = walk.fallback(nb)
    assert target is None and "not on the agent's map" in why
    with pytest.raises(ValueError):
        walk.finish(nb, "obj")
    assert not walk.finished  # a refused finish changes nothing


def test_finish_returns_the_path_still_to_walk(houses) -> None:
    g = houses[0].graph
    start = g.ids[0]
    walk = KnownMapWalk(g, start, 1)
    nb = g.neighbors(start)[0]
    walk.decide(Action(nb))
    for node in walk.plan(nb):
        walk.arrive(node)
    assert walk.finish(start, "obj") == [start] and walk.pred_obj_id == "obj" and walk.finished
    walk.arrive(start)
    assert walk.trajectory == [start, nb, start]
    assert walk.path_length() == pytest.approx(2 * g.edge_length(start, nb))


def test_start_must_be_on_the_map(houses) -> None:
    with pytest.raises(ValueError, match="is not a node of map"):
        KnownMapWalk(houses[0].graph, "nowhere", 15)
