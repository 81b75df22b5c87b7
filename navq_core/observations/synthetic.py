"""What a viewpoint of a synthetic house sees: the 36 view texts and the visible objects.

An object is visible from a viewpoint when it is within range and either in the same room
or in a neighbouring room seen through the door between them (walls block everything
else). It appears in view k when its horizontal extent reaches within +-15 deg of the
view's heading and its vertical extent overlaps the view's elevation band.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from navq_core.constants import ELEVATION_ROW_OFFSET, ELEVATION_STEP, HEADING_STEP, NUM_ELEVATIONS, NUM_HEADINGS, NUM_VIEWS
from navq_core.graph.navgraph import NavGraph
from navq_core.observations.view_text import view_text
from navq_core.synth import catalog as cat
from navq_core.types import NodeObservation, SceneObject

if TYPE_CHECKING:
    from navq_core.synth.house import Door, HouseObject, Room

MIN_RANGE_M = 0.05  # horizontal distance floor, so an object right above a viewpoint has a direction
VIEW_AREA = HEADING_STEP * ELEVATION_STEP  # angular area of one view cell (for SceneObject.size)

# Elevation band of each row: the outer rows extend to straight down / straight up.
_ROW_CENTRES = (np.arange(NUM_ELEVATIONS) - ELEVATION_ROW_OFFSET) * ELEVATION_STEP
_ROW_LO = np.where(np.arange(NUM_ELEVATIONS) == 0, -np.inf, _ROW_CENTRES - ELEVATION_STEP / 2)
_ROW_HI = np.where(np.arange(NUM_ELEVATIONS) == NUM_ELEVATIONS - 1, np.inf, _ROW_CENTRES + ELEVATION_STEP / 2)
_HEADING_CENTRES = np.arange(NUM_HEADINGS) * HEADING_STEP


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def crosses(p: np.ndarray, q: np.ndarray, start: Sequence[float], end: Sequence[float]) -> np.ndarray:
    """Whether the segments p -> q[i] (q: (M, 2)) intersect the segment start -> end."""
    s, d = np.asarray(start, dtype=float), np.asarray(end, dtype=float) - np.asarray(start, dtype=float)
    r = q - p  # (M, 2)
    denom = _cross(r, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(s - p, d) / denom
        u = _cross(s - p, r) / denom
    return (denom != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)


class HouseVision:
    """Computes :class:`NodeObservation` for the viewpoints of one house."""

    def __init__(self, graph: NavGraph, rooms: Sequence[Room], doors: Sequence[Door],
                 objects: Sequence[HouseObject], node_room: Mapping[str, str], visibility_range: float) -> None:
        self.graph = graph
        self.node_room = node_room
        self.objects = list(objects)
        self.range = visibility_range
        self.floor_cue = {r.room_id: cat.ROOM_SPECS[r.room_type].floor_cue for r in rooms}
        self.doors_of: dict[str, list[tuple[Door, str]]] = {r.room_id: [] for r in rooms}
        for door in doors:
            a, b = door.room_ids
            self.doors_of[a].append((door, b))
            self.doors_of[b].append((door, a))
        self.obj_room = np.array([o.room_id for o in objects])
        self.obj_pos = np.array([o.position for o in objects], dtype=float).reshape(-1, 3)
        self.obj_z = np.array([o.z_range for o in objects], dtype=float).reshape(-1, 2)
        self.obj_radius = np.array([o.radius for o in objects], dtype=float)

    def visible(self, node_id: str) -> np.ndarray:
        """Indices of the objects visible from a viewpoint (in range, line of sight)."""
        p = self.graph.position(node_id)
        room = self.node_room[node_id]
        seen = self.obj_room == room
        for door, other in self.doors_of[room]:
            seen |= (self.obj_room == other) & crosses(p[:2], self.obj_pos[:, :2], door.start, door.end)
        in_range = np.linalg.norm(self.obj_pos - p, axis=1) <= self.range
        return np.flatnonzero(seen & in_range)

    def observe(self, node_id: str) -> NodeObservation:
        p = self.graph.position(node_id)
        idx = self.visible(node_id)
        delta = self.obj_pos[idx] - p  # (M, 3)
        dist_xy = np.maximum(np.hypot(delta[:, 0], delta[:, 1]), MIN_RANGE_M)
        heading = np.arctan2(delta[:, 0], delta[:, 1]) % (2 * math.pi)
        elevation = np.arctan2(delta[:, 2], dist_xy)
        half_width = np.arctan2(self.obj_radius[idx], dist_xy)
        elev_lo = np.arctan2(self.obj_z[idx, 0] - p[2], dist_xy)
        elev_hi = np.arctan2(self.obj_z[idx, 1] - p[2], dist_xy)
        dh = (heading[:, None] - _HEADING_CENTRES[None, :] + math.pi) % (2 * math.pi) - math.pi  # (M, 12)
        in_col = np.abs(dh) <= HEADING_STEP / 2 + half_width[:, None]
        in_row = (elev_hi[:, None] > _ROW_LO[None, :]) & (elev_lo[:, None] < _ROW_HI[None, :])  # (M, 3)
        in_view = (in_row[:, :, None] & in_col[:, None, :]).reshape(len(idx), NUM_VIEWS)  # (M, 36), k = 12 row + step
        size = np.minimum(1.0, 2 * half_width * (elev_hi - elev_lo) / VIEW_AREA)
        order = np.argsort(np.linalg.norm(delta, axis=1), kind="stable")  # nearest first
        floor_cue = self.floor_cue[self.node_room[node_id]]
        texts = [view_text(k, [self.objects[idx[m]].phrase for m in order if in_view[m, k]], floor_cue) for k in range(NUM_VIEWS)]
        scene_objects = tuple(
            SceneObject(o.obj_id, o.name, tuple(int(k) for k in np.flatnonzero(in_view[m])), float(heading[m]),
                        float(elevation[m]), o.attributes, float(size[m]))
            for m, o in ((m, self.objects[idx[m]]) for m in range(len(idx))))
        return NodeObservation(node_id, tuple(texts), scene_objects)
