"""LCAS tmap2 YAML maps: names to numeric ids, directed edges, what is read, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from navq_core.errors import NavqInputError
from navq_core.graph import load_geojson, load_graph, load_tmap2, save_geojson


def _node(name: str, x: float, y: float, edges: list[str], frame: str = "map") -> dict:
    return {"meta": {"map": "m", "node": name, "pointset": "p"},
            "node": {"name": name, "parent_frame": frame,
                     "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                     "properties": {"xy_goal_tolerance": 0.3}, "verts": [{"x": 0.1, "y": 0.1}],
                     "edges": [{"edge_id": f"{name}_{t}", "node": t, "action": "move_base", "config": [], "goal": {}} for t in edges]}}


def _write(tmp_path: Path, nodes: list[dict], name: str = "farm.tmap2") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"name": "riseholme", "pointset": "p", "transformation": {}, "nodes": nodes}))
    return path


def test_names_become_numeric_ids_and_edges_stay_directed(tmp_path: Path) -> None:
    path = _write(tmp_path, [_node("WayPoint1", 0, 0, ["WayPoint2"]), _node("WayPoint2", 3, 4, ["WayPoint1", "WayPoint3"]),
                             _node("WayPoint3", 3, 8, [])])
    g = load_tmap2(path)
    assert g.ids == ("0", "1", "2") and g.name == "riseholme" and g.frame == "map"
    assert [g.metadata[i]["name"] for i in g.ids] == ["WayPoint1", "WayPoint2", "WayPoint3"]
    assert g.has_edge("0", "1") and g.has_edge("1", "0") and g.has_edge("1", "2") and not g.has_edge("2", "1")
    assert g.edge_length("0", "1") == pytest.approx(5.0)
    assert g.metadata["1"]["edge_ids"] == {"0": "WayPoint2_WayPoint1", "2": "WayPoint2_WayPoint3"}
    assert load_graph(path).ids == g.ids  # by suffix
    # exported as a Nav2 route graph: integer-like ids, the same directed edges
    save_geojson(g, tmp_path / "farm.geojson")
    back = load_geojson(tmp_path / "farm.geojson")
    assert sorted(back.nx.edges) == sorted(g.nx.edges)
    ids = [f["properties"]["id"] for f in json.loads((tmp_path / "farm.geojson").read_text())["features"] if f["geometry"]["type"] == "Point"]
    assert all(i.isdigit() for i in ids)


@pytest.mark.parametrize("nodes, match", [
    ([_node("A", 0, 0, ["B"]), _node("A", 1, 0, [])], "duplicate node name 'A'"),
    ([_node("A", 0, 0, ["Ghost"])], r"edge 'A_Ghost' goes to 'Ghost', which is not a node"),
    ([{**_node("A", 0, 0, []), "node": {**_node("A", 0, 0, [])["node"], "pose": {"position": {"x": "one", "y": 0}}}}],
     r"nodes\[0\] \(A\): pose.position.x must be a finite number"),
    ([_node("A", 0, 0, []), _node("B", 1, 0, [], frame="odom")], "several parent_frames"),
    ([{"meta": {}}], r"nodes\[0\]: missing 'node'"),
    ([_node("A", 0, 0, ["B"]), _node("B", 0, 0, [])], "length"),  # two nodes at one place
])
def test_bad_maps_are_clear_errors(tmp_path: Path, nodes: list[dict], match: str) -> None:
    path = _write(tmp_path, nodes)
    with pytest.raises(NavqInputError, match=match) as err:
        load_tmap2(path)
    assert str(path) in str(err.value)


def test_not_a_tmap2_file(tmp_path: Path) -> None:
    (tmp_path / "x.yaml").write_text("just: [a, list")
    with pytest.raises(NavqInputError, match="not valid YAML"):
        load_tmap2(tmp_path / "x.yaml")
    (tmp_path / "y.yaml").write_text("name: no nodes here\n")
    with pytest.raises(NavqInputError, match="'nodes' list"):
        load_tmap2(tmp_path / "y.yaml")
