"""Tests for navq_core.synth: seeded houses, their observations, episodes, drawing and the CLI."""

from __future__ import annotations

import argparse
import random
import re

import networkx as nx
import numpy as np
import pytest

from navq_core.observations.view_text import CEILING_CUE, WALL_CUE
from navq_core.commands import synth as synth_cmd
from navq_core.constants import NUM_HEADINGS, NUM_VIEWS
from navq_core.errors import NavqInputError
from navq_core.graph.geometry import heading_elevation, view_index
from navq_core.synth import (
    SPLITS,
    TRAIN_SEEDS,
    UNSEEN_SEEDS,
    HouseConfig,
    describe_house,
    draw_house,
    generate_house,
    iter_split,
    make_episodes,
    split_seeds,
)
from navq_core.synth import catalog as cat
from navq_core.synth.episodes import MIN_GOAL_DISTANCE_M, MIN_GOAL_HOPS
from navq_core.observations.view_text import MAX_NAMES_PER_VIEW

STAT_SEEDS = range(200)  # enough houses for the layout statistics, ~2 s to generate
EPISODE_SEEDS = range(40)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def houses():
    return [generate_house(s) for s in STAT_SEEDS]


@pytest.fixture(scope="module")
def episodes(houses):
    return [(h, make_episodes(h, 4, seed=0)) for h in houses[: len(EPISODE_SEEDS)]]


def _snapshot(house):
    g = house.graph
    obs = [house.scene.observation(n) for n in g.ids]
    return (house.rooms, house.doors, house.objects, g.ids, g.positions.tolist(), sorted(g.nx.edges(data="length")),
            [(o.view_texts, o.objects) for o in obs])


# ----------------------------------------------------------------------------- determinism
def test_same_seed_gives_identical_house_whatever_the_global_rng():
    np.random.seed(1)
    random.seed(1)
    a = _snapshot(generate_house(5))
    np.random.seed(2)
    random.seed(2)
    np.random.random(10)
    b = _snapshot(generate_house(5))
    assert a == b


def test_generation_leaves_global_rng_alone():
    np.random.seed(7)
    state = np.random.get_state()
    house = generate_house(11)
    make_episodes(house, 3)
    after = np.random.get_state()
    assert state[0] == after[0] and np.array_equal(state[1], after[1]) and state[2:] == after[2:]


def test_different_seeds_differ_and_episodes_are_deterministic():
    assert _snapshot(generate_house(1))[4] != _snapshot(generate_house(2))[4]
    house = generate_house(4)
    assert make_episodes(house, 5, seed=3) == make_episodes(generate_house(4), 5, seed=3)
    assert make_episodes(house, 5, seed=3) != make_episodes(house, 5, seed=4)


def test_bad_config_and_seed_are_rejected():
    with pytest.raises(ValueError):
        HouseConfig(num_floors=3)
    with pytest.raises(ValueError):
        generate_house(-1)


# ----------------------------------------------------------------------------- structure
def test_graphs_are_connected_and_reverie_sized(houses):
    nodes = np.array([len(h.graph) for h in houses])
    degree = np.array([h.graph.nx.number_of_edges() / len(h.graph) for h in houses])
    for h in houses:
        assert nx.is_strongly_connected(h.graph.nx), h.name
        assert set(h.node_room) == set(h.graph.ids)
        assert len({o.obj_id for o in h.objects}) == len(h.objects)
        assert 5 <= len(h.rooms) <= 16, (h.name, len(h.rooms))
    assert nodes.min() >= 25 and nodes.max() <= 90 and 35 <= np.median(nodes) <= 70, nodes
    assert 3.0 <= degree.mean() <= 5.0, degree.mean()
    floors = [h.num_floors for h in houses]
    assert 0.15 < floors.count(2) / len(floors) < 0.6


def test_edges_are_euclidean_and_viewpoints_inside_their_rooms(houses):
    for h in houses[:20]:
        g = h.graph
        for a, b, length in g.nx.edges(data="length"):
            assert length == pytest.approx(g.euclidean(a, b))
            assert length < 4.0, (h.name, a, b, length)
        for n in g.ids:
            x0, y0, x1, y1 = h.room_of(n).bounds
            x, y, _ = g.position(n)
            assert x0 < x < x1 and y0 < y < y1, (h.name, n)


def test_two_floor_houses_join_floors_only_by_the_stairs():
    house = generate_house(3, HouseConfig(num_floors=2))
    assert house.num_floors == 2
    cross = [(a, b) for a, b in house.graph.nx.edges if house.room_of(a).floor != house.room_of(b).floor]
    assert cross and all(house.room_of(n).room_type == cat.STAIRCASE for e in cross for n in e)
    assert generate_house(3, HouseConfig(num_floors=1)).num_floors == 1


# ----------------------------------------------------------------------------- layout regularities
def _linked(house, type_a, type_b):
    return any({house.room(a).room_type, house.room(b).room_type} == {type_a, type_b}
               for a, b in map(tuple, house.room_links()))


def test_layout_regularities_hold_across_seeds(houses):
    n = len(houses)
    assert sum(_linked(h, cat.KITCHEN, cat.DINING) for h in houses) >= 0.9 * n
    with_garage = [h for h in houses if any(r.room_type == cat.GARAGE for r in h.rooms)]
    assert 0.2 * n < len(with_garage) and all(_linked(h, cat.GARAGE, cat.LAUNDRY) for h in with_garage)
    for h in houses:
        links = {frozenset((h.room(a).room_type, h.room(b).room_type)) for a, b in map(tuple, h.room_links())}
        for bath in (r for r in h.rooms if r.room_type == cat.BATHROOM):
            neighbours = {h.room(o).room_type for pair in h.room_links() if bath.room_id in pair for o in pair - {bath.room_id}}
            assert neighbours & {cat.BEDROOM, cat.HALLWAY}, h.name
        assert frozenset((cat.DINING, cat.BEDROOM)) not in links
        if h.num_floors == 2:
            assert all(r.floor == 1 for r in h.rooms if r.room_type == cat.BEDROOM)
    for h in houses:  # the front door opens into the living room, at one end of the public row
        front = next(o for o in h.objects if o.name == cat.FRONT_DOOR.name)
        living = h.room(front.room_id)
        assert living.room_type == cat.LIVING
        x0, y0, x1, y1 = living.bounds
        assert min(abs(front.position[0] - x0), abs(front.position[0] - x1), abs(front.position[1] - y0),
                   abs(front.position[1] - y1)) < 0.05


def test_objects_are_room_typical(houses):
    typical = {t: {s.name for s in spec.anchors + spec.extras} for t, spec in cat.ROOM_SPECS.items()}
    anywhere = {s.name for s in cat.GENERIC_OBJECTS} | {cat.DOOR.name, cat.FRONT_DOOR.name}
    for h in houses[:50]:
        for o in h.objects:
            assert o.name in typical[h.room(o.room_id).room_type] | anywhere, (h.name, o.name)
        for room in h.rooms:
            names = {o.name for o in h.objects if o.room_id == room.room_id}
            assert {s.name for s in cat.ROOM_SPECS[room.room_type].anchors} <= names
    generic_rooms = {o.room_id for h in houses[:1] for o in h.objects if o.name in anywhere}
    assert len(generic_rooms) >= 5


# ----------------------------------------------------------------------------- observations
def test_every_viewpoint_has_36_view_texts_without_room_names(houses):
    for h in houses[:10]:
        for n in h.graph.ids:
            obs = h.scene.observation(n)
            assert len(obs.view_texts) == NUM_VIEWS and all(obs.view_texts)
            for text in obs.view_texts:
                assert not any(t in text for t in cat.ROOM_TYPES), text
            seen = {k for o in obs.objects for k in o.view_indices}
            cues = (cat.ROOM_SPECS[h.room_of(n).room_type].floor_cue, WALL_CUE, CEILING_CUE)
            for k in set(range(NUM_VIEWS)) - seen:  # an empty view shows floor, wall or ceiling by its row
                assert obs.view_texts[k] == cues[k // NUM_HEADINGS]


def test_visible_objects_respect_walls_range_and_views(houses):
    through_doors = 0
    for h in houses[:10]:
        for n in h.graph.ids:
            obs = h.scene.observation(n)
            room = h.node_room[n]
            reachable = {room} | {o for pair in h.room_links() if room in pair for o in pair}
            for so in obs.objects:
                obj = h.object(so.obj_id)
                assert obj.room_id in reachable, (h.name, n, obj)
                through_doors += obj.room_id != room
                assert np.linalg.norm(np.array(obj.position) - h.graph.position(n)) <= h.config.visibility_range
                assert so.view_indices and all(0 <= k < NUM_VIEWS for k in so.view_indices)
                for k in so.view_indices:
                    text = obs.view_texts[k]
                    assert obj.phrase in text or text.count(", ") == MAX_NAMES_PER_VIEW - 1
    assert through_doors > 0


def test_elevation_rows_follow_object_heights(houses):
    rows = {"rug": set(), "ceiling light": set()}
    for h in houses[:30]:
        for n in h.graph.ids:
            for so in h.scene.observation(n).objects:
                if so.name in rows:
                    rows[so.name] |= {k // NUM_HEADINGS for k in so.view_indices}
    assert rows["rug"] == {0}
    assert 2 in rows["ceiling light"] and 0 not in rows["ceiling light"]


def test_object_directions_follow_the_view_convention(houses):
    for h in houses[:10]:
        for n in h.graph.ids:
            for so in h.scene.observation(n).objects:
                assert view_index(so.heading, so.elevation) in so.view_indices
                heading, elevation = heading_elevation(h.graph.position(n), np.array(h.object(so.obj_id).position))
                assert so.heading == pytest.approx(heading) and so.elevation == pytest.approx(elevation, abs=0.02)


def test_rooms_are_recognisable_from_their_views(houses):
    """A bag-of-names vote over a node's 36 texts finds its room type (hallways excepted:
    they look into every room)."""
    typical = {t: {s.name for s in spec.anchors + spec.extras} for t, spec in cat.ROOM_SPECS.items() if spec.extras}
    right = total = 0
    for h in houses[:20]:
        for n in h.graph.ids:
            room_type = h.room_of(n).room_type
            if room_type in (cat.HALLWAY, cat.STAIRCASE):
                continue
            text = " | ".join(h.scene.node_texts(n))
            votes = {t: sum(text.count(name) for name in names) for t, names in typical.items()}
            right += max(votes, key=votes.get) == room_type
            total += 1
    assert right / total >= 0.9


# ----------------------------------------------------------------------------- episodes
def test_episodes_are_valid(episodes):
    for house, eps in episodes:
        g = house.graph
        for k, ep in enumerate(eps):
            assert ep.instr_id == f"synth{house.seed}_{k}_0" and ep.scan == house.name
            assert ep.goal_viewpoints == house.goal_viewpoints(ep.target_obj_id) and ep.goal_viewpoints
            for goal in ep.goal_viewpoints:
                assert ep.target_obj_id in {o.obj_id for o in house.scene.observation(goal).objects}
            assert ep.start == ep.path[0] and ep.start not in ep.goal_viewpoints
            assert ep.target_obj_id not in {o.obj_id for o in house.scene.observation(ep.start).objects}
            assert ep.path[-1] in ep.goal_viewpoints and len(ep.path) - 1 >= MIN_GOAL_HOPS
            assert all(g.has_edge(a, b) for a, b in zip(ep.path, ep.path[1:]))
            length = sum(g.edge_length(a, b) for a, b in zip(ep.path, ep.path[1:]))
            nearest = min(g.distance(ep.start, v) for v in ep.goal_viewpoints)
            assert length == pytest.approx(g.distance(ep.start, ep.path[-1])) == pytest.approx(nearest)
            assert nearest >= MIN_GOAL_DISTANCE_M
            assert ep.room == house.room(house.object(ep.target_obj_id).room_id).room_type
            assert ep.room in ep.instruction and 0.0 <= ep.heading < 2 * np.pi


def test_instructions_single_out_the_target(episodes):
    templates = set()
    for house, eps in episodes:
        for ep in eps:
            target = house.object(ep.target_obj_id)
            room = house.room(target.room_id)
            if house.num_floors == 2:
                assert re.search("upstairs|first floor" if room.floor else "downstairs|ground floor", ep.instruction)
            k = max(i for i in range(len(target.attributes) + 1)
                    if " ".join((*target.attributes[:i], target.name)) in ep.instruction)
            peers = [o for o in house.objects if o.name == target.name and o.attributes[:k] == target.attributes[:k]
                     and house.room(o.room_id).room_type == room.room_type
                     and (house.num_floors == 1 or house.room(o.room_id).floor == room.floor)]
            assert peers == [target], ep.instruction
            templates.add(re.sub(r"\w+", "w", ep.instruction)[:12])
    assert len(templates) >= 3


def test_splits_are_disjoint_ranges():
    assert split_seeds("train") == TRAIN_SEEDS
    assert set(split_seeds("val_unseen")) | set(split_seeds("test_unseen")) == set(UNSEEN_SEEDS)
    assert not set(TRAIN_SEEDS) & set(UNSEEN_SEEDS)
    assert set(SPLITS) == {"train", "val_seen", "val_unseen", "test_unseen"}
    with pytest.raises(ValueError, match="unknown split"):
        split_seeds("val")
    (house, eps), = iter_split("val_unseen", episodes_per_house=2, max_houses=1)
    assert house.seed == UNSEEN_SEEDS[0] and len(eps) == 2


# ----------------------------------------------------------------------------- inspect, draw, CLI
def test_describe_and_draw(tmp_path):
    for seed, floors in ((1, 1), (3, 2)):
        house = generate_house(seed, HouseConfig(num_floors=floors))
        eps = make_episodes(house, 1)
        text = describe_house(house, eps)
        assert house.name in text and eps[0].instruction in text and cat.HALLWAY in text
        png = draw_house(house, tmp_path / f"h{seed}.png", eps[0])
        assert png.read_bytes()[:8] == PNG_MAGIC


def _synth_parser():
    parser = argparse.ArgumentParser(prog="navq")
    synth_cmd.register(parser.add_subparsers(dest="command", required=True))
    return parser


def test_synth_command(tmp_path, capsys):
    png = tmp_path / "house.png"
    args = _synth_parser().parse_args(["synth", "--seed", "3", "--describe", "--png", str(png), "--episodes", "2"])
    summary = args.func(args)
    house = generate_house(3)
    assert summary == {"seed": 3, "scan": "synth_0003", "floors": house.num_floors, "rooms": len(house.rooms),
                       "nodes": len(house.graph), "edges": house.graph.nx.number_of_edges() // 2,
                       "objects": len(house.objects), "episodes": 2, "png": str(png), "geojson": None}
    assert "synth_0003" in capsys.readouterr().out and png.read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(NavqInputError):
        bad = _synth_parser().parse_args(["synth", "--seed", "-2"])
        bad.func(bad)


def test_synth_through_navq_main(capsys):
    from navq_core.cli import main

    assert main(["synth", "--seed", "2"]) == 0
    assert '"scan": "synth_0002"' in capsys.readouterr().out.strip().splitlines()[-1]
