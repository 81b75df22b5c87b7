"""NavGraph, geometry and the graph loaders (MP3D connectivity, Nav2 route GeoJSON)."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from navq_core.errors import NavqInputError
from navq_core.graph import (
    NavGraph,
    load_connectivity,
    load_connectivity_dir,
    load_geojson,
    load_graph,
    save_geojson,
    view_angles,
    view_index,
)


def _square() -> NavGraph:
    pos = np.array([[0, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0.5]], dtype=float)
    return NavGraph(["a", "b", "c", "d"], pos, [("a", "b"), ("b", "c"), ("c", "d"), ("d", "a")], name="sq")


def test_heading_is_from_plus_y_clockwise() -> None:
    g = _square()
    assert g.heading_elevation("a", "b") == pytest.approx((0.0, 0.0))  # +y
    h, _ = g.heading_elevation("b", "c")  # +x
    assert h == pytest.approx(math.pi / 2)
    h, e = g.heading_elevation("a", "d")  # +x and up
    assert h == pytest.approx(math.pi / 2)
    assert e == pytest.approx(math.atan2(0.5, 1.0))


def test_view_index_round_trips_view_centres() -> None:
    for k in range(36):
        assert view_index(*view_angles(k)) == k
    assert view_index(math.radians(14), 0.0) == 12  # row 1, heading step 0
    assert view_index(math.radians(16), 0.0) == 13
    assert view_index(math.radians(359), math.radians(-40)) == 0
    assert view_index(0.0, math.radians(20)) == 24


def test_distances_and_paths_match_networkx() -> None:
    rng = np.random.default_rng(0)
    pos = rng.random((25, 3)) * [8, 8, 0.2]
    ids = [f"n{i}" for i in range(25)]
    edges = [(ids[i], ids[j]) for i in range(25) for j in range(i + 1, 25) if np.linalg.norm(pos[i] - pos[j]) < 2.5]
    g = NavGraph(ids, pos, edges)
    lengths = dict(nx.all_pairs_dijkstra_path_length(g.nx, weight="length"))
    for a in ids[:6]:
        for b in ids:
            want = lengths[a].get(b, math.inf)
            assert g.distance(a, b) == pytest.approx(want)
            if math.isfinite(want):
                path = g.shortest_path(a, b)
                assert path[0] == a and path[-1] == b
                assert sum(g.edge_length(u, v) for u, v in zip(path, path[1:])) == pytest.approx(want)


def test_graph_rejects_bad_construction() -> None:
    with pytest.raises(ValueError, match="duplicate"):
        NavGraph(["a", "a"], np.zeros((2, 3)), [])
    with pytest.raises(ValueError, match="unknown node"):
        NavGraph(["a"], np.zeros((1, 3)), [("a", "zz")])
    with pytest.raises(ValueError, match="length"):
        NavGraph(["a", "b"], np.zeros((2, 3)), [("a", "b")])  # co-located: zero length
    with pytest.raises(KeyError, match="unknown node id"):
        _square().neighbors("nope")


# ------------------------------------------------------------------ MP3D connectivity
def test_real_connectivity_folder(reverie_dir: Path) -> None:
    graphs = load_connectivity_dir(reverie_dir / "connectivity")
    assert len(graphs) == 64
    nodes = sum(len(g) for g in graphs.values())
    undirected = sum(g.nx.number_of_edges() for g in graphs.values()) // 2
    assert 7000 < nodes < 9000
    assert 3.5 < 2 * undirected / nodes < 4.8  # MP3D mean degree is ~4.1
    g = graphs["17DRP5sb8fy"]
    raw = json.loads((reverie_dir / "connectivity" / "17DRP5sb8fy_connectivity.json").read_text())
    included = [x for x in raw if x["included"]]
    assert len(g) == len(included)
    a = included[0]
    for j, flag in enumerate(a["unobstructed"]):
        b = raw[j]
        if flag and b["included"]:
            assert g.has_edge(a["image_id"], b["image_id"])
            want = math.dist([a["pose"][3], a["pose"][7], a["pose"][11]], [b["pose"][3], b["pose"][7], b["pose"][11]])
            assert g.edge_length(a["image_id"], b["image_id"]) == pytest.approx(want)


def _write(tmp_path: Path, name: str, data: object) -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return p


def _mp3d_entries() -> list[dict]:
    def entry(vid: str, x: float, unob: list[bool], included: bool = True) -> dict:
        pose = [1, 0, 0, x, 0, 1, 0, 0, 0, 0, 1, 1.5, 0, 0, 0, 1]
        return {"image_id": vid, "pose": pose, "included": included, "unobstructed": unob, "visible": unob, "height": 1.5}

    return [entry("v0", 0, [False, True, True]), entry("v1", 2, [True, False, False]), entry("v2", 4, [True, False, False], included=False)]


def test_mp3d_loader_keeps_included_nodes_only(tmp_path: Path) -> None:
    g = load_connectivity(_write(tmp_path, "scan_connectivity.json", _mp3d_entries()))
    assert g.name == "scan" and g.ids == ("v0", "v1")
    assert g.edge_length("v0", "v1") == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d[0].pop("pose"), "missing field 'pose'"),
        (lambda d: d[0].__setitem__("pose", [1, 2, 3]), "'pose' must be 16"),
        (lambda d: d[1].__setitem__("pose", [float("nan")] * 16), "'pose' must be 16"),
        (lambda d: d[1].__setitem__("unobstructed", [True]), "'unobstructed'"),
        (lambda d: d.__setitem__(0, "oops"), "expected an object"),
    ],
)
def test_mp3d_loader_errors_name_file_and_field(tmp_path: Path, mutate, message: str) -> None:
    data = _mp3d_entries()
    mutate(data)
    path = _write(tmp_path, "bad_connectivity.json", data)
    with pytest.raises(NavqInputError, match=message) as err:
        load_connectivity(path)
    assert str(path) in str(err.value)


def test_not_json_is_a_clear_error(tmp_path: Path) -> None:
    path = _write(tmp_path, "x_connectivity.json", "{not json")
    with pytest.raises(NavqInputError, match="not valid JSON"):
        load_graph(path)


# ------------------------------------------------------------------ Nav2 route GeoJSON
def _route_graph() -> dict:
    def node(i: int, x: float, y: float) -> dict:
        return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [x, y]}, "properties": {"id": i, "frame": "map", "metadata": {"class": "room"}}}

    def edge(i: int, a: int, b: int, cost: float | None = None) -> dict:
        props = {"id": i, "startid": a, "endid": b}
        if cost is not None:
            props["cost"] = cost
        return {"type": "Feature", "geometry": {"type": "MultiLineString", "coordinates": [[[0, 0], [1, 1]]]}, "properties": props}

    return {"type": "FeatureCollection", "features": [node(0, 0, 0), node(1, 3, 4), node(2, 3, 0), edge(10, 0, 1), edge(11, 1, 0, cost=7.0), edge(12, 1, 2)]}


def test_geojson_nodes_and_directed_edges(tmp_path: Path) -> None:
    g = load_graph(_write(tmp_path, "route.geojson", _route_graph()))
    assert g.directed and g.frame == "map"
    assert g.edge_length("0", "1") == pytest.approx(5.0)  # Euclidean without a cost
    assert g.edge_length("1", "0") == pytest.approx(7.0)  # the cost when given
    assert g.has_edge("1", "2") and not g.has_edge("2", "1")
    assert g.metadata["0"] == {"class": "room"}


def test_geojson_self_loops_and_parallel_edges_load_and_are_reported(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Nav2's own shipped graphs (turtlebot3_graph, aws_graph) hold parallel edges; self-loops occur too."""
    data = _route_graph()
    edge = data["features"][-1]
    extra = [
        {**edge, "properties": {"id": 20, "startid": 2, "endid": 2}},  # a self-loop
        {**edge, "properties": {"id": 21, "startid": 1, "endid": 0, "cost": 6.0}},  # cheaper than edge 11 (7.0)
        {**edge, "properties": {"id": 22, "startid": 1, "endid": 0, "cost": 9.0}},  # dearer: dropped
        {**edge, "properties": {"id": 23, "startid": 0, "endid": 1}},  # the same as edge 10
    ]
    data["features"] += extra
    path = _write(tmp_path, "nav2.geojson", data)
    with caplog.at_level(logging.WARNING, logger="navq_core.graph.loaders"):
        g = load_graph(path)
    assert g.nx.number_of_edges() == 3 and not g.has_edge("2", "2")
    assert g.edge_length("1", "0") == pytest.approx(6.0)  # the cheapest of the parallel edges
    assert g.edge_length("0", "1") == pytest.approx(5.0)
    text = caplog.text
    assert str(path) in text
    assert "dropped 1 self-loop edge(s): features[6] (id 20)" in text
    assert "merged 3 parallel edge(s)" in text and "features[7] (id 21) ~ features[4] (id 11)" in text
    clean = _write(tmp_path, "clean.geojson", _route_graph())
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="navq_core.graph.loaders"):
        load_graph(clean)
    assert caplog.text == ""  # nothing to repair, nothing said


def test_geojson_round_trip(tmp_path: Path) -> None:
    g = _square()
    save_geojson(g, tmp_path / "sq.geojson")
    back = load_geojson(tmp_path / "sq.geojson", name="sq")
    assert back.ids == g.ids
    np.testing.assert_allclose(back.distances, g.distances)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d["features"][3]["properties"].__setitem__("endid", 99), "endid 99 is not a node"),
        (lambda d: d["features"][4]["properties"].__setitem__("startid", "ghost"), "startid 'ghost'"),
        (lambda d: d["features"][1]["properties"].__setitem__("id", 0), "duplicate node id"),
        (lambda d: d["features"][0]["geometry"].__setitem__("coordinates", ["a", 1]), "Point coordinates"),
        (lambda d: d["features"][3]["properties"].pop("startid"), "missing 'properties.startid'"),
        (lambda d: d["features"][4]["properties"].__setitem__("cost", -1), "'cost' must be a positive"),
        (lambda d: d["features"][0].pop("geometry"), "missing 'geometry'"),
        (lambda d: d.pop("features"), "FeatureCollection"),
    ],
)
def test_geojson_errors_name_file_and_feature(tmp_path: Path, mutate, message: str) -> None:
    data = _route_graph()
    mutate(data)
    path = _write(tmp_path, "bad.geojson", data)
    with pytest.raises(NavqInputError, match=message) as err:
        load_geojson(path)
    assert str(path) in str(err.value)
