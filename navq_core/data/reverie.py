"""REVERIE: episodes, goal viewpoints and text observations from a REVERIE-layout folder.

The folder is laid out like the public REVERIE repository (a clone of it works unchanged)::

    connectivity/<scan>_connectivity.json
    tasks/REVERIE/data_v2/REVERIE_<split>.json
    tasks/REVERIE/data/BBox/<scan>_<viewpoint>.json

Example::

    ds = ReverieDataset("../shared/data/reverie")
    episodes = ds.episodes("val_seen")          # one Episode per instruction
    scene = ds.scene(episodes[0].scan)          # text observations from the BBox files

BBox files are read per scan, only for the scans a caller needs, and cached.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navq_core.constants import NUM_VIEWS
from navq_core.errors import NavqInputError
from navq_core.graph.loaders import CONNECTIVITY_SUFFIX, read_json, load_connectivity
from navq_core.graph.navgraph import NavGraph
from navq_core.observations import SIGHTLINE, ObservationModel, parse_observations
from navq_core.observations.bbox import (  # noqa: F401 (re-exported: the REVERIE reader's names)
    EMPTY_VIEW_TEXT, IMAGE_HEIGHT, IMAGE_WIDTH, VIEW_TEXT_SEPARATOR, object_direction, observation_from_boxes, scene_object, view_texts,
)
from navq_core.observations.sightline import SightlineScan, read_sight_lines
from navq_core.paths import relative_hint
from navq_core.scene import Scene
from navq_core.types import Episode, NodeObservation

logger = logging.getLogger(__name__)

CONNECTIVITY_DIR = Path("connectivity")
SPLITS_DIR = Path("tasks/REVERIE/data_v2")
BBOX_DIR = Path("tasks/REVERIE/data/BBox")
SPLIT_PREFIX, SPLIT_SUFFIX = "REVERIE_", ".json"

NAME_WORD_JOINER = "#"  # REVERIE writes multi-word names as "dining#chair"

BOX_LEN = 4  # bbox2d entries are [x, y, w, h]


@dataclass(frozen=True)
class BoxedObject:
    """One object of a REVERIE BBox file: an object within 3 m of a viewpoint."""

    obj_id: str
    name: str  # words separated by spaces ('#' replaced)
    view_indices: tuple[int, ...]  # panorama views (0-35) it is visible in; may be empty
    boxes: tuple[tuple[float, float, float, float], ...]  # (x, y, w, h) in pixels, one per view


@dataclass(frozen=True)
class _ScanBoxes:
    """The BBox files of one scan: raw entries per viewpoint and the goal index."""

    raw: dict[str, tuple[Path, dict[str, Any]]]  # viewpoint -> (file, {objId: entry})
    goals: dict[str, frozenset[str]]  # obj_id -> viewpoints where it is visible


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _parse_bbox_object(obj_id: str, raw: Any, path: Path, vp: str) -> BoxedObject:
    where = f"viewpoint {vp}, object {obj_id}"
    if not isinstance(raw, dict):
        raise NavqInputError(f"{where}: expected an object", path)
    name, views, boxes = raw.get("name"), raw.get("visible_pos"), raw.get("bbox2d", [])
    if not isinstance(name, str):
        raise NavqInputError(f"{where}: 'name' must be a string", path)
    if not isinstance(views, list) or not all(type(k) is int and 0 <= k < NUM_VIEWS for k in views):
        raise NavqInputError(f"{where}: 'visible_pos' must be a list of view indices 0-{NUM_VIEWS - 1}", path)
    if not isinstance(boxes, list) or len(boxes) != len(views):
        raise NavqInputError(f"{where}: 'bbox2d' must hold one box per visible view ({len(views)})", path)
    for box in boxes:
        if not isinstance(box, list) or len(box) != BOX_LEN or not all(_is_number(v) for v in box):
            raise NavqInputError(f"{where}: each 'bbox2d' box must be {BOX_LEN} numbers [x, y, w, h]", path)
    return BoxedObject(
        obj_id=obj_id,
        name=name.replace(NAME_WORD_JOINER, " ").strip(),
        view_indices=tuple(views),
        boxes=tuple(tuple(float(v) for v in box) for box in boxes),
    )


def _read_bbox_raw(path: Path) -> dict[str, dict[str, Any]]:
    """The raw ``{vp: {objId: entry}}`` of a BBox file, with its structure checked."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise NavqInputError("expected {viewpoint: {objId: {...}}}", path)
    for vp, objs in data.items():
        if not isinstance(objs, dict):
            raise NavqInputError(f"viewpoint {vp}: expected {{objId: {{...}}}}", path)
        for oid, raw in objs.items():
            if not isinstance(raw, dict) or not isinstance(raw.get("visible_pos"), list):
                raise NavqInputError(f"viewpoint {vp}, object {oid}: expected an object with a 'visible_pos' list", path)
    return data


def _parse_objects(objs: dict[str, Any], path: Path, vp: str) -> tuple[BoxedObject, ...]:
    return tuple(_parse_bbox_object(str(oid), raw, path, vp) for oid, raw in objs.items())


def read_bbox_file(path: str | Path) -> dict[str, tuple[BoxedObject, ...]]:
    """Parse one ``<scan>_<vp>.json`` BBox file: viewpoint -> its objects (file order)."""
    path = Path(path)
    return {str(vp): _parse_objects(objs, path, str(vp)) for vp, objs in _read_bbox_raw(path).items()}


class ReverieDataset:
    """A REVERIE-layout folder: splits, episodes, graphs, goal viewpoints and scenes.

    Args:
        data_dir: the folder (see the module docstring for its layout).
        observations: the observation model of :meth:`observation` and :meth:`scene`
            (:mod:`navq_core.observations`: ``bbox``, the default, or ``sightline[:RANGE[:distance-words]]``).
    """

    def __init__(self, data_dir: str | Path, observations: str | ObservationModel | None = None) -> None:
        self.root = Path(data_dir)
        self.observations = parse_observations(observations)
        if not self.root.is_dir():
            raise NavqInputError(f"REVERIE data folder not found{relative_hint(self.root)}", self.root)
        self._graphs: dict[str, NavGraph] = {}
        self._scenes: dict[str, Scene] = {}
        self._boxes: dict[str, _ScanBoxes] = {}
        self._bbox_files: dict[str, list[Path]] | None = None
        self._episodes: dict[str, list[Episode]] = {}
        self._sightlines: dict[str, SightlineScan] = {}

    def __repr__(self) -> str:
        return f"ReverieDataset({str(self.root)!r}, observations={self.observations.name!r})"

    # ------------------------------------------------------------------ splits
    def splits(self) -> list[str]:
        """Names of the available splits (files ``REVERIE_<split>.json``), sorted."""
        folder = self.root / SPLITS_DIR
        if not folder.is_dir():
            return []
        return sorted(
            p.name[len(SPLIT_PREFIX) : -len(SPLIT_SUFFIX)]
            for p in folder.iterdir()
            if p.name.startswith(SPLIT_PREFIX) and p.name.endswith(SPLIT_SUFFIX)
        )

    def split_path(self, split: str) -> Path:
        """The annotation file of a split (NavqInputError if it does not exist)."""
        path = self.root / SPLITS_DIR / f"{SPLIT_PREFIX}{split}{SPLIT_SUFFIX}"
        if not path.is_file():
            have = self.splits()
            raise NavqInputError(f"no split {split!r} (available: {', '.join(have) or 'none'})", path)
        return path

    def episodes(self, split: str, scans: set[str] | None = None, max_episodes: int = 0, seed: int = 0) -> list[Episode]:
        """One Episode per instruction of a split (``instr_id = f"{id}_{k}"``), in file order,
        optionally only those of ``scans`` and, with ``max_episodes``, a seeded subset of that
        many (still in file order: the one subset rule of training, ``navq eval`` and sim_node).
        Validates scans and path viewpoints against the connectivity graphs."""
        if split not in self._episodes:
            self._episodes[split] = self._read_split(split)
        eps = self._episodes[split]
        eps = list(eps) if scans is None else [e for e in eps if e.scan in scans]
        if max_episodes and len(eps) > max_episodes:
            pick = np.random.default_rng(seed).choice(len(eps), max_episodes, replace=False)
            eps = [eps[i] for i in sorted(pick)]
        return eps

    def has_ground_truth(self, split: str) -> bool:
        """Whether every episode of a split names its target object (test splits do not)."""
        return all(e.target_obj_id is not None for e in self.episodes(split))

    def _read_split(self, split: str) -> list[Episode]:
        return self.episodes_from_file(self.split_path(split))

    def episodes_from_file(self, path: str | Path) -> list[Episode]:
        """The episodes of a REVERIE-format file anywhere (e.g. generated instructions,
        ``navq augment``), validated against this folder's graphs like a split; not cached."""
        path = Path(path)
        data = read_json(path)
        if not isinstance(data, list):
            raise NavqInputError("expected a list of REVERIE items", path)
        episodes: list[Episode] = []
        for i, item in enumerate(data):
            episodes.extend(self._item_episodes(item, i, path))
        logger.info("%s: %d items, %d episodes", path.name, len(data), len(episodes))
        return episodes

    def _item_episodes(self, item: Any, i: int, path: Path) -> list[Episode]:
        where = f"item {i}"
        if not isinstance(item, dict):
            raise NavqInputError(f"{where}: expected an object", path)
        for key in ("scan", "path", "heading", "instructions"):
            if key not in item:
                raise NavqInputError(f"{where}: missing field '{key}'", path)
        if "id" not in item and "path_id" not in item:
            raise NavqInputError(f"{where}: missing field 'id'", path)
        item_id = str(item["id"] if "id" in item else item["path_id"])
        where = f"item {i} (id {item_id})"
        scan, vps, heading, instructions = item["scan"], item["path"], item["heading"], item["instructions"]
        if not isinstance(scan, str):
            raise NavqInputError(f"{where}: 'scan' must be a string", path)
        if not isinstance(vps, list) or not vps or not all(isinstance(v, str) for v in vps):
            raise NavqInputError(f"{where}: 'path' must be a non-empty list of viewpoint ids", path)
        if not _is_number(heading):
            raise NavqInputError(f"{where}: 'heading' must be a finite number", path)
        if not isinstance(instructions, list) or not all(isinstance(s, str) for s in instructions):
            raise NavqInputError(f"{where}: 'instructions' must be a list of strings", path)
        obj_id = item.get("objId")
        if obj_id is not None and (isinstance(obj_id, bool) or not isinstance(obj_id, (int, str))):
            raise NavqInputError(f"{where}: 'objId' must be an integer", path)
        if not self.connectivity_path(scan).is_file():
            raise NavqInputError(f"{where}: scan {scan!r} has no connectivity file in {self.root / CONNECTIVITY_DIR}", path)
        graph = self.graph(scan)
        unknown = [v for v in vps if v not in graph]
        if unknown:
            raise NavqInputError(f"{where}: path viewpoints {unknown[:3]} are not in scan {scan!r}", path)
        target = None if obj_id is None else str(obj_id)
        goals = frozenset() if target is None else self.goal_viewpoints(scan, target)
        return [
            Episode(
                instr_id=f"{item_id}_{k}",
                scan=scan,
                start=vps[0],
                heading=float(heading),
                instruction=text,
                path=tuple(vps),
                goal_viewpoints=goals,
                target_obj_id=target,
            )
            for k, text in enumerate(instructions)
        ]

    # ------------------------------------------------------------------ graphs
    def connectivity_path(self, scan: str) -> Path:
        return self.root / CONNECTIVITY_DIR / f"{scan}{CONNECTIVITY_SUFFIX}"

    def graph(self, scan: str) -> NavGraph:
        """The navigation graph of a scan (loaded once, cached with its shortest paths)."""
        graph = self._graphs.get(scan)
        if graph is None:
            graph = self._graphs[scan] = load_connectivity(self.connectivity_path(scan), scan)
        return graph

    # ------------------------------------------------------------------ boxes
    def _files_by_scan(self) -> dict[str, list[Path]]:
        # One listing of the (large) BBox folder, grouped by scan, so a scan reads only its own files.
        if self._bbox_files is None:
            folder = self.root / BBOX_DIR
            self._bbox_files = {}
            if folder.is_dir():
                with os.scandir(folder) as it:
                    for entry in it:
                        if entry.name.endswith(".json") and "_" in entry.name:
                            self._bbox_files.setdefault(entry.name.partition("_")[0], []).append(Path(entry.path))
            else:
                logger.warning("%s: no BBox folder; goal viewpoints and objects will be empty", folder)
        return self._bbox_files

    def _scan_boxes(self, scan: str) -> _ScanBoxes:
        # Only the goal index is built here; objects are parsed (and fully validated) when a
        # viewpoint is observed, so reading a split stays cheap.
        boxes = self._boxes.get(scan)
        if boxes is None:
            raw: dict[str, tuple[Path, dict[str, Any]]] = {}
            goals: dict[str, set[str]] = {}
            for path in sorted(self._files_by_scan().get(scan, [])):
                for vp, objs in _read_bbox_raw(path).items():
                    if vp in raw:
                        raise NavqInputError(f"viewpoint {vp} is also described by {raw[vp][0].name}", path)
                    raw[vp] = (path, objs)
                    for oid, entry in objs.items():
                        if entry["visible_pos"]:
                            goals.setdefault(str(oid), set()).add(vp)
            boxes = self._boxes[scan] = _ScanBoxes(raw, {k: frozenset(v) for k, v in goals.items()})
            logger.debug("scan %s: %d BBox viewpoints", scan, len(raw))
        return boxes

    def goal_viewpoints(self, scan: str, obj_id: str | int) -> frozenset[str]:
        """Viewpoints whose BBox file lists ``obj_id`` with at least one visible view."""
        return self._scan_boxes(scan).goals.get(str(obj_id), frozenset())

    def bbox_objects(self, scan: str, viewpoint: str) -> tuple[BoxedObject, ...]:
        """The BBox objects of a viewpoint (empty when it has no BBox file)."""
        entry = self._scan_boxes(scan).raw.get(viewpoint)
        return () if entry is None else _parse_objects(entry[1], entry[0], viewpoint)

    def scan_bbox_objects(self, scan: str) -> dict[str, tuple[BoxedObject, ...]]:
        """Every BBox viewpoint of a scan with its objects (parsed and validated)."""
        return {vp: _parse_objects(objs, path, vp) for vp, (path, objs) in self._scan_boxes(scan).raw.items()}

    def sightline(self, scan: str) -> SightlineScan:
        """The scan's sightline model at this dataset's sight range (objects placed once, cached)."""
        model = self._sightlines.get(scan)
        if model is None:
            cameras, sees = read_sight_lines(self.connectivity_path(scan))
            model = self._sightlines[scan] = SightlineScan(cameras, sees, self.scan_bbox_objects(scan), self.observations.sight_range_m,
                                                         self.observations.distance_words)
        return model

    # ------------------------------------------------------------------ scenes
    def observation(self, scan: str, viewpoint: str) -> NodeObservation:
        """The text observation at a viewpoint under this dataset's observation model
        (``bbox``: :func:`observation_from_boxes`; ``sightline``: :class:`SightlineScan`)."""
        if self.observations.kind == SIGHTLINE:
            return self.sightline(scan).observation(viewpoint)
        return observation_from_boxes(viewpoint, self.bbox_objects(scan, viewpoint))

    def scene(self, scan: str) -> Scene:
        """The scan as a Scene with text observations (cached per scan)."""
        scene = self._scenes.get(scan)
        if scene is None:
            scene = self._scenes[scan] = Scene(self.graph(scan), lambda vp: self.observation(scan, vp))
        return scene
