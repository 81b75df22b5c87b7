"""A synthetic house as a robot would know it: its map, and what its sensors see.

``house_map`` is the topological map a robot would carry (the house's viewpoint graph, each
node's room type as ``metadata.class``), saved as a Nav2 route-graph GeoJSON by
:func:`save_house_map`. ``view_detections`` is an ideal detector's output per view (the
labels mode), and ``render_view`` a simple camera image of one view (the clip mode):
rooms in their floor-plan colours, objects as labelled boxes. fake_robot_node serves both,
so the whole robot path runs here, end to end, on houses the agent never saw.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np

from navq_core.constants import ELEVATION_STEP, HEADING_STEP, NUM_HEADINGS, NUM_VIEWS
from navq_core.graph.geometry import view_index
from navq_core.graph.loaders import save_geojson
from navq_core.graph.navgraph import NavGraph
from navq_core.observations.labels import Detection
from navq_core.synth.draw import ROOM_COLOURS
from navq_core.synth.house import House

IMAGE_SIZE = 96  # px, square: open_clip's preprocessing resizes to 224 and centre-crops a square
CAMERA_FOV = 2.0 * HEADING_STEP  # horizontal field of view of a rendered view (rad): a view shows its neighbours' edges
FLOOR_SHADE = 0.6  # floor and ceiling bands are the room colour darkened / lightened by this factor
LABEL_INK = (0, 0, 0)
OBJECT_MIN_PX = 4  # an object is at least this wide / tall in an image


def house_map(house: House) -> NavGraph:
    """The house graph with each node's room type as ``metadata.class`` (what a robot map would label)."""
    g = house.graph
    e = g.edges
    metadata = {n: {**g.metadata.get(n, {}), "class": house.room_of(n).room_type} for n in g.ids}
    edges = [(g.ids[s], g.ids[d], float(w)) for s, d, w in zip(e.src, e.dst, e.length)]
    return NavGraph(g.ids, g.positions, edges, directed=True, name=g.name, frame=g.frame, metadata=metadata)


def save_house_map(house: House, path: str | Path) -> Path:
    """Write the house's map as a Nav2 route-graph GeoJSON; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_geojson(house_map(house), path)
    return path


def view_detections(house: House, node_id: str) -> list[list[Detection]]:
    """What an ideal detector reports in each of the 36 views at a viewpoint (detections in object order)."""
    p = house.graph.position(node_id)
    views: list[list[Detection]] = [[] for _ in range(NUM_VIEWS)]
    for obj in house.scene.observation(node_id).objects:
        spec = house.object(obj.obj_id)
        det = Detection(obj.obj_id, obj.name, obj.attributes, 1.0, obj.heading, obj.elevation,
                        float(np.linalg.norm(np.asarray(spec.position) - p)), obj.size)
        for k in obj.view_indices:
            views[k].append(det)
    return views


def _rgb(hex_colour: str) -> np.ndarray:
    return np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)], dtype=np.float64)


def _object_colour(name: str, attributes: tuple[str, ...]) -> tuple[int, int, int]:
    from matplotlib import colors

    for word in attributes:
        if colors.is_color_like(word):
            return tuple(int(255 * c) for c in colors.to_rgb(word))
    digest = hashlib.sha1(name.encode()).digest()  # a stable colour per object name
    return digest[0], digest[1], digest[2]


def render_view(house: House, node_id: str, heading: float, elevation: float, size: int = IMAGE_SIZE) -> np.ndarray:
    """An RGB (size, size, 3) uint8 image of the view at ``node_id`` facing (heading, elevation)."""
    from PIL import Image, ImageDraw

    k = view_index(heading, elevation)
    p = house.graph.position(node_id)
    room = _rgb(ROOM_COLOURS.get(house.room_of(node_id).room_type, "#cccccc"))
    centre_h = (k % NUM_HEADINGS) * HEADING_STEP
    centre_e = (k // NUM_HEADINGS - 1) * ELEVATION_STEP
    image = np.empty((size, size, 3), dtype=np.float64)
    rows = (centre_e + CAMERA_FOV / 2 - (np.arange(size) + 0.5) / size * CAMERA_FOV)  # elevation of each pixel row
    image[:] = room
    image[rows < -math.radians(10)] = room * FLOOR_SHADE  # the floor
    image[rows > math.radians(25)] = 255 - (255 - room) * FLOOR_SHADE  # the ceiling
    canvas = Image.fromarray(image.astype(np.uint8))
    draw = ImageDraw.Draw(canvas)
    for det in sorted(view_detections(house, node_id)[k], key=lambda d: -d.distance):  # far objects first
        obj = house.object(det.obj_id)
        dh = (det.heading - centre_h + math.pi) % (2 * math.pi) - math.pi
        half_w = math.atan2(obj.radius, max(det.distance, 0.1))
        dist_xy = max(math.hypot(*(np.asarray(obj.position)[:2] - p[:2])), 0.1)
        top, bottom = (math.atan2(z - p[2], dist_xy) for z in (obj.z_range[1], obj.z_range[0]))

        def px(angle: float) -> float:
            return (angle / CAMERA_FOV + 0.5) * size

        x0, x1 = px(dh - half_w), px(dh + half_w)
        y0, y1 = px(centre_e - top), px(centre_e - bottom)
        x1, y1 = max(x1, x0 + OBJECT_MIN_PX), max(y1, y0 + OBJECT_MIN_PX)
        draw.rectangle((x0, y0, x1, y1), fill=_object_colour(obj.name, obj.attributes), outline=LABEL_INK)
        draw.text((x0 + 1, y0 + 1), obj.name, fill=LABEL_INK)
    return np.asarray(canvas, dtype=np.uint8)
