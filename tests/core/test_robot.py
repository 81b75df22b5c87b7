"""navq_core.robot: labels -> text observations, panoramas, the robot's walk, arrival, the house map."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
import torch

from navq_core.agent.topo_map import TopoMap
from navq_core.constants import NUM_VIEWS
from navq_core.graph.geometry import heading_from_yaw, view_angles, yaw_from_heading
from navq_core.graph.loaders import load_graph
from navq_core.robot.arrival import ArrivalMonitor, Leg, LegStatus
from navq_core.robot.house_map import render_view, save_house_map, view_detections
from navq_core.observations.labels import Detection, floor_cue_of, labels_observation
from navq_core.observations.panorama import Panorama
from navq_core.synth import generate_house, split_seeds
from navq_core.observations.view_text import CEILING_CUE, DEFAULT_FLOOR_CUE, WALL_CUE


@pytest.fixture(scope="module")
def houses():
    return [generate_house(s) for s in split_seeds("val_unseen")[:2]]


def _objects(obs):
    return [(o.obj_id, o.name, o.attributes, o.view_indices, o.heading, o.elevation, o.size) for o in obs.objects]


def test_detector_labels_give_the_training_observation_at_every_node(houses, tmp_path) -> None:
    """An ideal detector's labels through the map's metadata reproduce the simulator's texts and objects exactly."""
    for house in houses:
        graph = load_graph(save_house_map(house, tmp_path / f"{house.name}.geojson"))
        for node in house.graph.ids:
            obs = labels_observation(node, dict(enumerate(view_detections(house, node))), floor_cue_of(graph.metadata[node]))
            ref = house.scene.observation(node)
            assert obs.view_texts == ref.view_texts, node
            assert _objects(obs) == _objects(ref), node


def test_house_map_round_trip_keeps_neighbour_order_and_lengths(houses, tmp_path) -> None:
    house = houses[0]
    graph = load_graph(save_house_map(house, tmp_path / "m.geojson"))
    assert graph.ids == house.graph.ids
    for n in house.graph.ids:
        assert graph.neighbors(n) == house.graph.neighbors(n)
        assert graph.metadata[n]["class"] == house.room_of(n).room_type
        for b in graph.neighbors(n):
            assert graph.edge_length(n, b) == house.graph.edge_length(n, b)


def test_labels_order_nearest_first_dedupe_and_cue_empty_views() -> None:
    near = Detection("7", "sink", ("white",), 0.9, 0.0, 0.0, 1.0, 0.2)
    far = Detection("3", "stove", (), 0.5, 0.1, 0.0, 4.0, 0.1)
    unknown = Detection("x", "apple", (), 0.99, 0.2, 0.0, 0.0, 0.0)
    obs = labels_observation("n", {12: [unknown, far, near, near]}, "a tiled floor")
    assert obs.view_texts[12] == "a white sink, a stove, an apple"
    assert obs.view_texts[0] == "a tiled floor" and obs.view_texts[13] == WALL_CUE and obs.view_texts[24] == CEILING_CUE
    assert [o.obj_id for o in obs.objects] == ["3", "7", "x"]  # numeric ids in numeric order, then the others
    assert floor_cue_of({}) == DEFAULT_FLOOR_CUE
    assert floor_cue_of({"class": "Kitchen"}) != DEFAULT_FLOOR_CUE
    assert floor_cue_of({"class": "kitchen", "floor_cue": "red carpet"}) == "red carpet"


def test_panorama_fills_missing_rows_then_headings() -> None:
    pano: Panorama[str] = Panorama()
    for h in range(0, 12, 2):  # level row, every other heading
        pano.add(*view_angles(12 + h), f"L{h}")
    pano.add(*view_angles(0 + 4), "D4")
    assert not pano.covers([1])
    filled = pano.filled()
    assert len(filled) == NUM_VIEWS
    assert filled[12 + 2] == "L2" and filled[24 + 2] == "L2"  # up copies level
    assert filled[4] == "D4" and filled[24 + 4] == "L4"
    assert filled[12 + 1] in ("L0", "L2")  # a missing heading copies a neighbour column
    for h in range(1, 12, 2):
        pano.add(*view_angles(12 + h), f"L{h}")
    assert pano.covers([1]) and not pano.covers([0, 1])
    with pytest.raises(ValueError, match="no camera view"):
        Panorama().filled()


def test_heading_yaw_round_trip() -> None:
    for heading in np.linspace(0.0, 2 * math.pi, 13)[:-1]:
        assert heading_from_yaw(yaw_from_heading(heading)) == pytest.approx(heading, abs=1e-12)
    assert heading_from_yaw(0.0) == pytest.approx(math.pi / 2)  # facing +x (ROS yaw 0) is MP3D heading 90 deg


def test_topo_map_block_drops_edge_and_cut_off_frontier() -> None:
    m = TopoMap()
    z = torch.zeros(4)
    m.visit("s", np.zeros(3), 1, z, np.zeros(4))
    for n, pos in (("a", [1, 0, 0]), ("b", [0, 1, 0])):
        m.see_candidate("s", n, np.array(pos, float), 1.0, z)
    m.see_candidate("b", "a", np.array([1.0, 0, 0]), 1.4, z)
    m.block("s", "a", "s")  # a is still reachable through b
    assert [n.node_id for n in m.nodes] == ["s", "a", "b"] and not m.graph.has_edge("s", "a")
    m.block("b", "a", "s")  # now cut off: dropped, slots renumbered
    assert [n.node_id for n in m.nodes] == ["s", "b"] and m.slot("b") == 2
    assert nx.is_connected(m.graph)


def test_arrival_monitor() -> None:
    mon = ArrivalMonitor(0.3, 2.0)
    leg = Leg("s", "t", np.array([1.0, 1.0, 0.0]), started=10.0)
    assert mon.status(leg, None, 11.0) is LegStatus.MOVING
    assert mon.status(leg, np.array([1.2, 1.1, 5.0]), 11.0) is LegStatus.ARRIVED  # horizontal distance only
    assert mon.status(leg, np.array([0.0, 0.0, 0.0]), 12.0) is LegStatus.TIMED_OUT
    assert ArrivalMonitor(0.3, 0.0).status(leg, np.zeros(3), 1e9) is LegStatus.MOVING  # 0 = wait forever
    upstairs = ArrivalMonitor(0.3, 2.0, use_z=True)  # a waypoint right above the goal is not the goal
    assert upstairs.status(leg, np.array([1.0, 1.0, 2.6]), 11.0) is LegStatus.MOVING
    assert upstairs.nearest(np.array([0.0, 0.0, 2.5]), np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 2.6]])) == (1, pytest.approx(math.hypot(0.1, 0.1)))
    with pytest.raises(ValueError, match="tolerance_m"):
        ArrivalMonitor(0.0, 1.0)


def test_rendered_views_show_the_room_and_objects(houses) -> None:
    house = houses[0]
    node = next(n for n in house.graph.ids if house.scene.observation(n).objects)
    k = next(k for k in range(12, 24) if view_detections(house, node)[k])
    empty = next((j for j in range(12, 24) if not view_detections(house, node)[j]), None)
    image = render_view(house, node, *view_angles(k))
    assert image.shape == (96, 96, 3) and image.dtype == np.uint8
    assert np.array_equal(image, render_view(house, node, *view_angles(k)))  # deterministic
    if empty is not None:
        assert not np.array_equal(image, render_view(house, node, *view_angles(empty)))
