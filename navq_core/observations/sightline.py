"""``sightline``: what a camera at a Matterport3D viewpoint sees, from REVERIE's own files.

REVERIE's BBox files list only the objects within ~3 m of each viewpoint. A camera (or a
captioner over the panorama) sees across the room and through doors. This model rebuilds
that from three facts of the shared files (../shared/DESIGN.md, "Observation models"):

1. **Rays.** View k looks at heading ``(k mod 12) * 30 deg`` and elevation
   ``(k div 12 - 1) * 30 deg`` (MP3D: heading from +y, clockwise); images are 640 x 480
   with a 60 deg vertical field of view, so a box centre (cx, cy) adds
   ``atan((cx - 320) / f)`` to the heading and ``atan((240 - cy) / f)`` to the elevation,
   ``f = 240 / tan 30 deg``. The camera sits at the pose translation.
2. **Positions.** Each object's 3D position is the least-squares point of the rays of its
   unclipped boxes, when those come from at least two viewpoints and the point lies in
   front of every camera. Otherwise (one annotating viewpoint, or only clipped boxes: beds,
   doors, walls) the *fallback*: from each annotating viewpoint, the point
   :data:`FALLBACK_DISTANCE_M` along the mean ray of its boxes; the position is the mean of
   those points. Computed once per scan (:class:`ScanObjects`).
3. **Line of sight.** A viewpoint sees its own BBox objects (their views as annotated) and
   the objects annotated at the viewpoints its connectivity ``visible`` flags name, when
   their position lies within ``sight_range_m``; such an object appears in every view whose
   frustum holds its direction from here. A view's text names its objects nearest first;
   with ``distance_words`` those beyond :data:`NEAR_RANGE_M` come after :data:`FAR_PHRASE`.

Goals and grounding stay REVERIE's: the episode's goal viewpoints are those whose BBox file
lists the target, whatever this model shows.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navq_core.constants import NUM_VIEWS
from navq_core.errors import NavqInputError
from navq_core.graph.geometry import heading_elevation, view_angles
from navq_core.graph.loaders import POSE_LEN, read_json
from navq_core.observations.bbox import EMPTY_VIEW_TEXT, IMAGE_HEIGHT, IMAGE_WIDTH, VIEW_TEXT_SEPARATOR, scene_object
from navq_core.types import NodeObservation, SceneObject

VERTICAL_FOV = math.radians(60.0)  # of those views
FOCAL_PX = (IMAGE_HEIGHT / 2) / math.tan(VERTICAL_FOV / 2)  # 415.7 px
CLIP_MARGIN_PX = 5  # a box within this many pixels of the image border is clipped: its centre is not the object's
# Median distance of a triangulated object to its annotating viewpoints (DESIGN.md: 1.6 m):
# the depth given to objects whose rays cannot be triangulated.
FALLBACK_DISTANCE_M = 1.6
MIN_RAY_SPREAD = 1e-3  # smallest eigenvalue of the normal matrix below which the rays are near parallel
DEFAULT_SIGHT_RANGE_M = 8.0  # an RGB-D camera's reach
# The distance words (``sightline:RANGE:distance-words``): objects farther than REVERIE's BBox radius,
# i.e. those the 3 m views would not list, follow FAR_PHRASE in a view's text ("a sink; across the room: a sofa").
NEAR_RANGE_M = 3.0
FAR_PHRASE = "across the room"
FAR_GROUP_SEPARATOR = "; "  # between a view's near names and its far group


def view_axes(k: int) -> np.ndarray:
    """(3, 3) rows: right, up and forward unit vectors of view k's camera (world frame)."""
    h, e = view_angles(k)
    forward = np.array([math.sin(h) * math.cos(e), math.cos(h) * math.cos(e), math.sin(e)])
    right = np.array([math.cos(h), -math.sin(h), 0.0])
    return np.stack([right, np.cross(right, forward), forward])


VIEW_AXES = np.stack([view_axes(k) for k in range(NUM_VIEWS)])  # (36, 3, 3)


def box_ray(view: int, box: tuple[float, float, float, float]) -> np.ndarray:
    """Unit world direction through the centre of a box (x, y, w, h) of view ``view``."""
    x, y, w, h = box
    right, up, forward = VIEW_AXES[view]
    d = (x + w / 2 - IMAGE_WIDTH / 2) * right + (IMAGE_HEIGHT / 2 - (y + h / 2)) * up + FOCAL_PX * forward
    return d / np.linalg.norm(d)


def is_unclipped(box: tuple[float, float, float, float]) -> bool:
    x, y, w, h = box
    return x > CLIP_MARGIN_PX and x + w < IMAGE_WIDTH - CLIP_MARGIN_PX and y > CLIP_MARGIN_PX and y + h < IMAGE_HEIGHT - CLIP_MARGIN_PX


def views_holding(direction: np.ndarray) -> tuple[int, ...]:
    """The views whose 640 x 480 frustum holds a world direction (possibly none)."""
    cam = VIEW_AXES @ direction  # (36, 3): right, up, forward components
    z = cam[:, 2]
    ok = (z > 0) & (np.abs(cam[:, 0]) * FOCAL_PX < IMAGE_WIDTH / 2 * z) & (np.abs(cam[:, 1]) * FOCAL_PX < IMAGE_HEIGHT / 2 * z)
    return tuple(int(k) for k in np.flatnonzero(ok))


def least_squares_point(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray | None:
    """The point nearest (in summed squared distance) to rays ``origins + t * dirs``, or
    None when the rays are near parallel or the point is behind one of them."""
    eye = np.eye(3)
    proj = eye[None] - dirs[:, :, None] * dirs[:, None, :]  # (R, 3, 3)
    a, b = proj.sum(0), np.einsum("rij,rj->i", proj, origins)
    if np.linalg.eigvalsh(a)[0] < MIN_RAY_SPREAD:
        return None
    p = np.linalg.solve(a, b)
    if np.any(np.einsum("ri,ri->r", p[None] - origins, dirs) <= 0):
        return None
    return p


def sightline_view_text(entries: Iterable[tuple[float, str]], distance_words: bool = False) -> str:
    """One view's text from its (distance, name) entries, nearest first, each name once (at its
    nearest); :data:`EMPTY_VIEW_TEXT` without any. With ``distance_words`` the names beyond
    :data:`NEAR_RANGE_M` follow :data:`FAR_PHRASE`. A distance of ``math.inf`` is unknown (a
    detection without depth, on the robot path): such names come last and never get the phrase.
    The texts of :class:`SightlineScan` and of the labels bridge for a sightline agent
    (:func:`navq_core.observations.labels.labels_observation`) both come from here."""
    nearest: dict[str, float] = {}
    for dist, name in sorted(entries, key=lambda e: e[0]):
        nearest.setdefault(name, dist)
    if not nearest:
        return EMPTY_VIEW_TEXT
    if not distance_words:
        return VIEW_TEXT_SEPARATOR.join(nearest)
    far_names = {n for n, d in nearest.items() if NEAR_RANGE_M < d < math.inf}
    near = VIEW_TEXT_SEPARATOR.join(n for n in nearest if n not in far_names)
    far = VIEW_TEXT_SEPARATOR.join(n for n in nearest if n in far_names)
    return FAR_GROUP_SEPARATOR.join(filter(None, (near, f"{FAR_PHRASE}: {far}" if far else "")))


@dataclass(frozen=True)
class PlacedObject:
    """One object of a scan with its estimated 3D position."""

    obj_id: str
    name: str
    position: np.ndarray  # (3,) world metres
    triangulated: bool  # False: the one-viewpoint / clipped-box fallback
    size: float  # largest box area / image area at an annotating viewpoint
    size_distance: float  # distance from that viewpoint's camera to ``position``
    annotated_at: tuple[str, ...]  # the viewpoints whose BBox file lists it (visible)


@dataclass(frozen=True)
class _Box:
    vp: str
    view: int
    box: tuple[float, float, float, float]


def place_objects(cameras: dict[str, np.ndarray], boxed: dict[str, tuple[Any, ...]]) -> dict[str, PlacedObject]:
    """Every visible object of a scan, placed (see the module docstring, fact 2).

    Args:
        cameras: viewpoint -> (3,) camera position.
        boxed: viewpoint -> its BBox objects (:class:`navq_core.data.reverie.BoxedObject`).
    """
    boxes: dict[str, list[_Box]] = {}
    names: dict[str, str] = {}
    for vp in sorted(boxed):
        if vp not in cameras:
            continue
        for obj in boxed[vp]:
            names.setdefault(obj.obj_id, obj.name)
            boxes.setdefault(obj.obj_id, []).extend(_Box(vp, k, b) for k, b in zip(obj.view_indices, obj.boxes))
    placed = {}
    for oid, obj_boxes in boxes.items():
        if not obj_boxes:
            continue
        good = [b for b in obj_boxes if is_unclipped(b.box)]
        p = None
        if len({b.vp for b in good}) >= 2:
            p = least_squares_point(np.stack([cameras[b.vp] for b in good]), np.stack([box_ray(b.view, b.box) for b in good]))
        triangulated = p is not None
        vps = tuple(sorted({b.vp for b in obj_boxes}))
        if p is None:
            points = []
            for vp in vps:
                mean = np.sum([box_ray(b.view, b.box) for b in obj_boxes if b.vp == vp], axis=0)
                points.append(cameras[vp] + FALLBACK_DISTANCE_M * mean / np.linalg.norm(mean))
            p = np.mean(points, axis=0)
        best = max(obj_boxes, key=lambda b: b.box[2] * b.box[3])
        placed[oid] = PlacedObject(
            obj_id=oid, name=names[oid], position=p, triangulated=triangulated,
            size=best.box[2] * best.box[3] / (IMAGE_WIDTH * IMAGE_HEIGHT),
            size_distance=max(float(np.linalg.norm(p - cameras[best.vp])), 1e-3),
            annotated_at=vps,
        )
    return placed


def read_sight_lines(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, tuple[str, ...]]]:
    """Camera positions and line-of-sight neighbours (the ``visible`` flags) of a
    ``<scan>_connectivity.json``, included viewpoints only."""
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, list):
        raise NavqInputError("expected a list of viewpoint entries", path)
    n = len(data)
    for i, item in enumerate(data):
        if not isinstance(item, dict):
            raise NavqInputError(f"entry {i}: expected an object", path)
        for key in ("image_id", "pose", "included", "visible"):
            if key not in item:
                raise NavqInputError(f"entry {i}: missing field '{key}' (the sightline observations need it)", path)
        pose, vis = item["pose"], item["visible"]
        if not isinstance(pose, list) or len(pose) != POSE_LEN or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in pose):
            raise NavqInputError(f"entry {i} ({item['image_id']}): 'pose' must be {POSE_LEN} finite numbers", path)
        if not isinstance(vis, list) or len(vis) != n:
            raise NavqInputError(f"entry {i} ({item['image_id']}): 'visible' must have one flag per entry ({n})", path)
    keep = [i for i, item in enumerate(data) if item["included"]]
    ids = [str(data[i]["image_id"]) for i in keep]
    cameras = {ids[a]: np.array([data[i]["pose"][3], data[i]["pose"][7], data[i]["pose"][11]], dtype=float) for a, i in enumerate(keep)}
    sees = {ids[a]: tuple(ids[b] for b, j in enumerate(keep) if j != i and data[i]["visible"][j]) for a, i in enumerate(keep)}
    return cameras, sees


class SightlineScan:
    """The sightline observations of one scan (objects placed once, at construction).

    Args:
        cameras, sees: from :func:`read_sight_lines`.
        boxed: viewpoint -> its BBox objects.
        sight_range_m: how far a viewpoint sees objects annotated elsewhere.
        distance_words: name the objects beyond :data:`NEAR_RANGE_M` after :data:`FAR_PHRASE` in the view texts.
    """

    def __init__(self, cameras: dict[str, np.ndarray], sees: dict[str, tuple[str, ...]], boxed: dict[str, tuple[Any, ...]],
                 sight_range_m: float = DEFAULT_SIGHT_RANGE_M, distance_words: bool = False) -> None:
        self.cameras, self.sees, self.boxed, self.sight_range_m = cameras, sees, boxed, float(sight_range_m)
        self.distance_words = bool(distance_words)
        self.objects = place_objects(cameras, boxed)
        self._annotated: dict[str, list[str]] = {}
        for oid, obj in self.objects.items():
            for vp in obj.annotated_at:
                self._annotated.setdefault(vp, []).append(oid)

    def observation(self, vp: str) -> NodeObservation:
        """What viewpoint ``vp`` sees: its own visible BBox objects first (file order, their
        annotated views), then the others in sight, nearest first."""
        own = tuple(o for o in self.boxed.get(vp, ()) if o.view_indices)
        cam = self.cameras.get(vp)
        seen = [dataclasses.replace(scene_object(o), distance=self._distance(o.obj_id, cam)) for o in own]
        if cam is not None:
            mine = {o.obj_id for o in own}
            others = []
            for oid in sorted({oid for u in self.sees.get(vp, ()) for oid in self._annotated.get(u, ()) if oid not in mine}):
                placed = self.objects[oid]
                offset = placed.position - cam
                dist = float(np.linalg.norm(offset))
                if dist > self.sight_range_m or dist <= 0:
                    continue
                views = views_holding(offset / dist)
                if not views:
                    continue
                heading, elevation = heading_elevation(cam, placed.position)
                size = min(1.0, placed.size * (placed.size_distance / dist) ** 2)
                others.append(SceneObject(oid, placed.name, views, heading, elevation, size=size, distance=dist))
            seen += sorted(others, key=lambda o: (o.distance, o.obj_id))
        by_view: list[list[tuple[float, str]]] = [[] for _ in range(NUM_VIEWS)]
        for o in seen:
            for k in o.view_indices:
                by_view[k].append((o.distance, o.name))
        texts = tuple(sightline_view_text(entries, self.distance_words) for entries in by_view)
        return NodeObservation(
            node_id=vp,
            view_texts=texts,
            objects=tuple(seen),
            description=VIEW_TEXT_SEPARATOR.join(dict.fromkeys(o.name for o in seen)),
        )

    def _distance(self, oid: str, cam: np.ndarray | None) -> float:
        placed = self.objects.get(oid)
        if placed is None or cam is None:
            return FALLBACK_DISTANCE_M
        return float(np.linalg.norm(placed.position - cam))
