"""Graph loaders: MP3D connectivity JSON, a connectivity folder, Nav2 route-graph GeoJSON.

Every loader raises :class:`~navq_core.errors.NavqInputError` naming the file and the
field at fault; nothing is silently skipped. What a loader repairs instead of refusing (a
Nav2 graph's self-loops and parallel edges, which Nav2's own shipped graphs contain) it
logs as a warning naming the features.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from navq_core.errors import NavqInputError
from navq_core.graph.navgraph import NavGraph

log = logging.getLogger(__name__)

CONNECTIVITY_SUFFIX = "_connectivity.json"
LISTED_FEATURES = 8  # feature ids named in a repair warning
POSE_LEN = 16  # row-major 4x4 pose; the position is pose[3], pose[7], pose[11]


def read_json(path: str | Path) -> Any:
    """Parse a JSON file; NavqInputError naming the file when it is missing or malformed."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise NavqInputError("file not found", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise NavqInputError(f"not valid JSON ({err})", path) from None


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def load_connectivity(path: str | Path, scan: str | None = None) -> NavGraph:
    """Load one MP3D ``<scan>_connectivity.json``: included nodes, unobstructed edges,
    Euclidean lengths between the pose positions."""
    path = Path(path)
    if scan is None:
        scan = path.name[: -len(CONNECTIVITY_SUFFIX)] if path.name.endswith(CONNECTIVITY_SUFFIX) else path.stem
    data = read_json(path)
    if not isinstance(data, list):
        raise NavqInputError("expected a list of viewpoint entries", path)
    n = len(data)
    ids: list[str] = []
    positions: list[list[float]] = []
    included: list[bool] = []
    for i, item in enumerate(data):
        where = f"entry {i}"
        if not isinstance(item, dict):
            raise NavqInputError(f"{where}: expected an object", path)
        for key in ("image_id", "pose", "included", "unobstructed"):
            if key not in item:
                raise NavqInputError(f"{where}: missing field '{key}'", path)
        pose = item["pose"]
        if not isinstance(pose, list) or len(pose) != POSE_LEN or not all(_is_number(v) for v in pose):
            raise NavqInputError(f"{where} ({item['image_id']}): 'pose' must be {POSE_LEN} finite numbers", path)
        unob = item["unobstructed"]
        if not isinstance(unob, list) or len(unob) != n:
            raise NavqInputError(f"{where}: 'unobstructed' must have one flag per entry ({n})", path)
        ids.append(str(item["image_id"]))
        positions.append([pose[3], pose[7], pose[11]])
        included.append(bool(item["included"]))
    if len(set(ids)) != len(ids):
        raise NavqInputError("duplicate image_id values", path)
    keep = [i for i in range(n) if included[i]]
    edges = []
    for i in keep:
        unob = data[i]["unobstructed"]
        for j in keep:
            if j > i and (unob[j] or data[j]["unobstructed"][i]):
                edges.append((ids[i], ids[j]))
    try:
        return NavGraph(
            [ids[i] for i in keep],
            np.asarray([positions[i] for i in keep], dtype=np.float64).reshape(-1, 3),
            edges,
            directed=False,
            name=scan,
            frame=scan,
        )
    except ValueError as err:
        raise NavqInputError(str(err), path) from None


def connectivity_files(directory: str | Path) -> list[Path]:
    """All ``*_connectivity.json`` files of a folder, sorted by scan name."""
    directory = Path(directory)
    if not directory.is_dir():
        raise NavqInputError("not a directory", directory)
    files = sorted(directory.glob("*" + CONNECTIVITY_SUFFIX))
    if not files:
        raise NavqInputError(f"no *{CONNECTIVITY_SUFFIX} files", directory)
    return files


def load_connectivity_dir(directory: str | Path, scans: list[str] | None = None) -> dict[str, NavGraph]:
    """Load every scan of a connectivity folder (or the named ``scans``), keyed by scan."""
    files = connectivity_files(directory)
    by_scan = {f.name[: -len(CONNECTIVITY_SUFFIX)]: f for f in files}
    if scans is not None:
        missing = [s for s in scans if s not in by_scan]
        if missing:
            raise NavqInputError(f"no connectivity file for scans {missing[:5]}", directory)
        by_scan = {s: by_scan[s] for s in scans}
    return {s: load_connectivity(f, s) for s, f in by_scan.items()}


def _feature_where(k: int, feat: Any) -> str:
    fid = feat.get("properties", {}).get("id") if isinstance(feat, dict) and isinstance(feat.get("properties"), dict) else None
    return f"features[{k}]" + (f" (id {fid})" if fid is not None else "")


def load_geojson(path: str | Path, name: str | None = None) -> NavGraph:
    """Load a Nav2 route-graph GeoJSON.

    Point features are nodes (``properties.id``, optional ``frame`` and ``metadata``);
    LineString features are *directed* edges (``properties.id``, ``startid``, ``endid``,
    optional ``cost``, else the Euclidean length). Coordinates are [x, y] or [x, y, z].
    """
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("features"), list):
        raise NavqInputError("expected a GeoJSON FeatureCollection with a 'features' list", path)
    node_ids: list[str] = []
    positions: list[list[float]] = []
    metadata: dict[str, dict] = {}
    frames: set[str] = set()
    raw_edges: list[tuple[str, Any, Any, Any]] = []
    for k, feat in enumerate(data["features"]):
        where = _feature_where(k, feat)
        if not isinstance(feat, dict) or not isinstance(feat.get("geometry"), dict):
            raise NavqInputError(f"{where}: missing 'geometry'", path)
        props = feat.get("properties")
        if not isinstance(props, dict) or "id" not in props:
            raise NavqInputError(f"{where}: missing 'properties.id'", path)
        gtype = feat["geometry"].get("type")
        coords = feat["geometry"].get("coordinates")
        if gtype == "Point":
            if not isinstance(coords, list) or len(coords) not in (2, 3) or not all(_is_number(c) for c in coords):
                raise NavqInputError(f"{where}: Point coordinates must be 2 or 3 finite numbers, got {coords!r}", path)
            nid = str(props["id"])
            if nid in metadata:
                raise NavqInputError(f"{where}: duplicate node id {nid!r}", path)
            node_ids.append(nid)
            positions.append([float(coords[0]), float(coords[1]), float(coords[2]) if len(coords) == 3 else 0.0])
            meta = props.get("metadata", {})
            if not isinstance(meta, dict):
                raise NavqInputError(f"{where}: 'metadata' must be an object", path)
            metadata[nid] = dict(meta)
            if "frame" in props:
                frames.add(str(props["frame"]))
        elif gtype in ("LineString", "MultiLineString"):
            for key in ("startid", "endid"):
                if key not in props:
                    raise NavqInputError(f"{where}: edge missing 'properties.{key}'", path)
            cost = props.get("cost")
            if cost is not None and (not _is_number(cost) or cost <= 0):
                raise NavqInputError(f"{where}: 'cost' must be a positive number, got {cost!r}", path)
            raw_edges.append((where, props["startid"], props["endid"], cost))
        else:
            raise NavqInputError(f"{where}: unsupported geometry type {gtype!r}", path)
    if len(frames) > 1:
        raise NavqInputError(f"nodes use several frames {sorted(frames)}; one map frame expected", path)
    known = set(node_ids)
    for where, a, b, _ in raw_edges:
        for key, nid in (("startid", a), ("endid", b)):
            if str(nid) not in known:
                raise NavqInputError(f"{where}: {key} {nid!r} is not a node of this map", path)
    edges = _merge_edges(raw_edges, node_ids, positions, path)
    try:
        return NavGraph(
            node_ids,
            np.asarray(positions, dtype=np.float64).reshape(-1, 3),
            edges,
            directed=True,
            name=name or path.stem,
            frame=frames.pop() if frames else "map",
            metadata=metadata,
        )
    except ValueError as err:
        raise NavqInputError(str(err), path) from None


def _merge_edges(raw_edges: list[tuple[str, Any, Any, Any]], node_ids: list[str], positions: list[list[float]],
                 path: Path) -> list[tuple[str, str, float | None]]:
    """One edge per (start, end): self-loops dropped, parallel edges merged into the cheapest.

    A planner on the route graph would never take the dearer of two parallel edges, nor a
    self-loop, so the graph keeps the cheapest edge of each pair; both repairs are logged.
    """
    where_of = {nid: i for i, nid in enumerate(node_ids)}
    loops: list[str] = []
    best: dict[tuple[str, str], tuple[float, float | None, str]] = {}
    merged: list[str] = []
    for where, a, b, cost in raw_edges:
        a, b = str(a), str(b)
        if a == b:
            loops.append(where)
            continue
        length = cost if cost is not None else math.dist(positions[where_of[a]], positions[where_of[b]])
        if (a, b) in best:
            kept = best[(a, b)]
            merged.append(f"{where} ~ {kept[2]}")
            if length >= kept[0]:
                continue
        best[(a, b)] = (length, cost, where)
    for what, items in (("dropped %d self-loop edge(s)", loops), ("merged %d parallel edge(s) into the cheapest of each pair", merged)):
        if items:
            listed = "; ".join(items[:LISTED_FEATURES]) + (" ..." if len(items) > LISTED_FEATURES else "")
            log.warning("%s: " + what + ": %s", path, len(items), listed)
    return [(a, b, cost) for (a, b), (_, cost, _) in best.items()]


TMAP2_SUFFIXES = (".tmap2", ".yaml", ".yml")


def load_graph(path: str | Path) -> NavGraph:
    """Load an MP3D connectivity JSON or a Nav2 route-graph GeoJSON (by content), or an
    LCAS tmap2 YAML map (by its suffix: .tmap2, .yaml, .yml)."""
    path = Path(path)
    if path.suffix.lower() in TMAP2_SUFFIXES:
        from navq_core.graph.tmap2 import load_tmap2

        return load_tmap2(path)
    data = read_json(path)
    if isinstance(data, dict) and data.get("type") == "FeatureCollection":
        return load_geojson(path)
    if isinstance(data, list):
        return load_connectivity(path)
    raise NavqInputError("neither an MP3D connectivity list nor a GeoJSON FeatureCollection", path)


def save_geojson(graph: NavGraph, path: str | Path) -> None:
    """Write a graph as a Nav2 route-graph GeoJSON (both directions of each edge)."""
    feats: list[dict] = []
    for i, nid in enumerate(graph.ids):
        x, y, z = (float(v) for v in graph.positions[i])
        feats.append({
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [x, y, z]},
            "properties": {"id": nid, "frame": graph.frame, "metadata": graph.metadata.get(nid, {})},
        })
    e = graph.edges
    for k in range(len(e.src)):
        a, b = graph.ids[e.src[k]], graph.ids[e.dst[k]]
        pa, pb = graph.positions[e.src[k]], graph.positions[e.dst[k]]
        feats.append({
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": [[float(v) for v in pa], [float(v) for v in pb]]},
            "properties": {"id": f"e{k}", "startid": a, "endid": b, "cost": float(e.length[k])},
        })
    with open(path, "w", encoding="utf-8") as f:
        json.dump({"type": "FeatureCollection", "name": graph.name, "features": feats}, f)
