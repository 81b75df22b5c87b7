"""``bbox``: REVERIE's own views: a viewpoint sees the objects of its BBox file (within ~3 m).

A view's text names the objects whose boxes fall in it (first-seen order, each name once), or
:data:`EMPTY_VIEW_TEXT`; the objects to ground are those with at least one visible view.
:mod:`navq_core.data.reverie` reads the files; this module turns one viewpoint's boxes into
its observation, and :mod:`navq_core.observations.sightline` builds on it.
"""

from __future__ import annotations

import math
from typing import Any

from navq_core.constants import NUM_VIEWS
from navq_core.graph.geometry import view_angles
from navq_core.types import NodeObservation, SceneObject

EMPTY_VIEW_TEXT = "nothing"  # the text of a view in which no annotated object is visible
VIEW_TEXT_SEPARATOR = ", "  # joins the object names visible in one view
IMAGE_WIDTH, IMAGE_HEIGHT = 640, 480  # MP3D skybox views, the pixel frame of the bbox2d boxes

BoxedObject = Any  # navq_core.data.reverie.BoxedObject: obj_id, name, view_indices, boxes (not imported: data imports this module)


def view_texts(objects: tuple[BoxedObject, ...]) -> tuple[str, ...]:
    """The 36 view texts of a viewpoint: the names visible in each view (deduplicated,
    first-seen order), or :data:`EMPTY_VIEW_TEXT` for a view that shows no object."""
    names: list[list[str]] = [[] for _ in range(NUM_VIEWS)]
    for obj in objects:
        for k in obj.view_indices:
            if obj.name not in names[k]:
                names[k].append(obj.name)
    return tuple(VIEW_TEXT_SEPARATOR.join(n) if n else EMPTY_VIEW_TEXT for n in names)


def object_direction(view_indices: tuple[int, ...]) -> tuple[float, float]:
    """Direction of an object seen in some views: the circular mean of their centre
    headings (in [0, 2pi)) and the mean of their centre elevations."""
    assert view_indices, "an object needs at least one visible view"
    angles = [view_angles(k) for k in view_indices]
    heading = math.atan2(sum(math.sin(h) for h, _ in angles), sum(math.cos(h) for h, _ in angles)) % (2.0 * math.pi)
    elevation = sum(e for _, e in angles) / len(angles)
    return heading, elevation


def scene_object(obj: BoxedObject) -> SceneObject:
    """A visible BBox object as a SceneObject (size: area of its largest box / image area)."""
    heading, elevation = object_direction(obj.view_indices)
    largest = max((w * h for _, _, w, h in obj.boxes), default=0.0)
    return SceneObject(
        obj_id=obj.obj_id,
        name=obj.name,
        view_indices=obj.view_indices,
        heading=heading,
        elevation=elevation,
        size=largest / (IMAGE_WIDTH * IMAGE_HEIGHT),
    )


def observation_from_boxes(node_id: str, objects: tuple[BoxedObject, ...]) -> NodeObservation:
    """The text observation of a viewpoint from its BBox objects (invisible ones dropped)."""
    visible = tuple(o for o in objects if o.view_indices)
    unique_names = list(dict.fromkeys(o.name for o in visible))
    return NodeObservation(
        node_id=node_id,
        view_texts=view_texts(visible),
        objects=tuple(scene_object(o) for o in visible),
        description=VIEW_TEXT_SEPARATOR.join(unique_names),
    )
