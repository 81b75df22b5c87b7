"""LCAS / STRANDS topological maps (``tmap2`` YAML) as a :class:`NavGraph`.

The format (topological_navigation's ``.tmap2``)::

    name: riseholme
    nodes:
      - meta: {map: ..., node: WayPoint1, pointset: ...}
        node:
          name: WayPoint1
          parent_frame: map
          pose: {position: {x: 1.0, y: 2.0, z: 0.0}, orientation: {x: 0, y: 0, z: 0, w: 1}}
          edges:
            - {edge_id: WayPoint1_WayPoint2, node: WayPoint2, action: move_base, ...}

Read: each node's ``name``, ``pose.position`` and ``parent_frame`` (one frame for the whole
map), and each edge's ``node`` (its target; edges are directed, as in the file) and
``edge_id``. Ignored: orientations, ``properties`` (goal tolerances), ``restrictions_*``,
``verts`` (footprints), ``localise_by_topic``, ``meta``, the map's ``transformation`` and
``pointset``, and every edge's ``action``, ``action_type``, ``config``, ``goal``,
``fail_policy`` and ``recovery_behaviours_config`` (navq plans over the graph; how a robot
drives an edge stays with the robot). An edge's cost is its Euclidean length.

Node ids become numbers in file order ("0", "1", ...: Nav2's route graph wants integer
ids, so ``save_geojson`` writes a valid route graph); each node keeps its tmap2 name in
``metadata["name"]`` and the edge ids in ``metadata["edge_ids"]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from navq_core.errors import NavqInputError
from navq_core.graph.loaders import _is_number
from navq_core.graph.navgraph import NavGraph

AXES = ("x", "y", "z")


def _position(node: dict, where: str, path: Path) -> list[float]:
    pos = node.get("pose", {}).get("position") if isinstance(node.get("pose"), dict) else None
    if not isinstance(pos, dict):
        raise NavqInputError(f"{where}: missing 'pose.position'", path)
    out = []
    for axis in AXES:
        value = pos.get(axis, 0.0 if axis == "z" else None)
        if not _is_number(value):
            raise NavqInputError(f"{where}: pose.position.{axis} must be a finite number, got {value!r}", path)
        out.append(float(value))
    return out


def load_tmap2(path: str | Path, name: str | None = None) -> NavGraph:
    """Load a tmap2 YAML map (see the module docstring for what is read and ignored)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise NavqInputError(f"cannot read: {err.strerror or err}", path) from None
    except yaml.YAMLError as err:
        raise NavqInputError(f"not valid YAML: {str(err).splitlines()[0]}", path) from None
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), list):
        raise NavqInputError("expected a tmap2 map: a mapping with a 'nodes' list", path)
    names: list[str] = []
    positions: list[list[float]] = []
    frames: set[str] = set()
    raw_edges: list[tuple[str, str, str, str]] = []  # (where, source name, target name, edge id)
    for k, entry in enumerate(data["nodes"]):
        node = entry.get("node") if isinstance(entry, dict) else None
        where = f"nodes[{k}]"
        if not isinstance(node, dict):
            raise NavqInputError(f"{where}: missing 'node'", path)
        if not isinstance(node.get("name"), str) or not node["name"]:
            raise NavqInputError(f"{where}: 'node.name' must be a non-empty string, got {node.get('name')!r}", path)
        nname = node["name"]
        where = f"nodes[{k}] ({nname})"
        if nname in names:
            raise NavqInputError(f"{where}: duplicate node name {nname!r}", path)
        names.append(nname)
        positions.append(_position(node, where, path))
        frames.add(str(node.get("parent_frame", "map")))
        edges = node.get("edges") or []
        if not isinstance(edges, list):
            raise NavqInputError(f"{where}: 'edges' must be a list", path)
        for j, edge in enumerate(edges):
            if not isinstance(edge, dict) or not isinstance(edge.get("node"), str):
                raise NavqInputError(f"{where}.edges[{j}]: needs a target 'node' name", path)
            raw_edges.append((f"{where}.edges[{j}]", nname, edge["node"], str(edge.get("edge_id", f"{nname}_{edge['node']}"))))
    if len(frames) > 1:
        raise NavqInputError(f"nodes use several parent_frames {sorted(frames)}; one map frame expected", path)
    number = {n: str(i) for i, n in enumerate(names)}
    metadata: dict[str, dict[str, Any]] = {number[n]: {"name": n, "edge_ids": {}} for n in names}
    edges = []
    for where, src, dst, edge_id in raw_edges:
        if dst not in number:
            raise NavqInputError(f"{where}: edge {edge_id!r} goes to {dst!r}, which is not a node of this map", path)
        edges.append((number[src], number[dst]))
        metadata[number[src]]["edge_ids"][number[dst]] = edge_id
    try:
        return NavGraph([number[n] for n in names], np.asarray(positions, dtype=np.float64).reshape(-1, 3), edges, directed=True,
                        name=name or str(data.get("name") or path.stem), frame=frames.pop() if frames else "map", metadata=metadata)
    except ValueError as err:
        raise NavqInputError(str(err), path) from None


__all__ = ["load_tmap2"]
