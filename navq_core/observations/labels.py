"""Labels mode: a detector's labelled views -> the text observation the agent was trained on.

Each camera view brings the objects detected in it, ordered nearest first (unknown distances
after known ones, higher score first). A view's text is then written as the agent's training
observations wrote theirs:

- the synthetic houses' (the default): :func:`navq_core.observations.view_text.view_text`,
  phrases with attributes ("a white sink, a stove", at most 5); a view without detections, or
  one the robot never looked at, shows the floor / a wall / the ceiling. The floor cue comes
  from the map node's ``metadata.floor_cue``, else from its ``metadata.class`` when that is a
  room type of the training houses (``kitchen`` -> "a tiled floor"), else "the floor";
- a ``sightline`` agent's (``observations``, e.g. ``sightline:8:distance-words``):
  :func:`navq_core.observations.sightline.sightline_view_text`, the bare labels nearest first,
  each once ("sink, towel"), "nothing" for an empty view, and with the distance words the
  labels beyond 3 m after "across the room" (a detection without depth never gets the phrase).

The objects the agent may ground are the detections merged by id over the views.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from navq_core.agent.inputs import ObjectInput
from navq_core.constants import NUM_VIEWS
from navq_core.graph.navgraph import NavGraph
from navq_core.observations import SIGHTLINE, ObservationModel
from navq_core.observations.sightline import sightline_view_text
from navq_core.observations.view_text import DEFAULT_FLOOR_CUE, object_phrase, view_text
from navq_core.synth.catalog import ROOM_SPECS
from navq_core.types import NodeObservation, SceneObject


@dataclass(frozen=True)
class Detection:
    """One labelled detection in one view (navq_msgs/LabelledDetection)."""

    obj_id: str
    label: str
    attributes: tuple[str, ...] = ()
    score: float = 1.0
    heading: float = 0.0  # rad, absolute, MP3D convention
    elevation: float = 0.0
    distance: float = 0.0  # metres; 0 = unknown
    size: float = 0.0  # normalised box area

    @property
    def phrase(self) -> str:
        return object_phrase(self.label, self.attributes)

    def order_key(self) -> tuple[float, float]:
        return (self.distance if self.distance > 0 else math.inf, -self.score)


def floor_cue_of(metadata: Mapping[str, object]) -> str:
    """The empty downward view's text at a map node (see the module docstring)."""
    cue = metadata.get("floor_cue")
    if isinstance(cue, str) and cue:
        return cue
    spec = ROOM_SPECS.get(str(metadata.get("class", "")).lower())
    return spec.floor_cue if spec is not None else DEFAULT_FLOOR_CUE


def _id_key(obj_id: str) -> tuple[int, int, str]:
    return (0, int(obj_id), "") if obj_id.isdigit() else (1, 0, obj_id)


def labels_observation(node_id: str, views: Mapping[int, Sequence[Detection]], floor_cue: str = DEFAULT_FLOOR_CUE,
                       description: str = "", observations: ObservationModel | None = None) -> NodeObservation:
    """The NodeObservation of a waypoint from its views' detections (view index -> detections);
    ``observations``: a sightline model writes its texts (the module docstring), None or another
    the synthetic houses'."""
    sightline = observations is not None and observations.kind == SIGHTLINE
    texts = []
    merged: dict[str, list[tuple[int, Detection]]] = {}
    for k in range(NUM_VIEWS):
        seen: set[str] = set()
        ordered = []
        for det in sorted(views.get(k, ()), key=Detection.order_key):  # stable: ties keep the detector's order
            if det.obj_id not in seen:
                seen.add(det.obj_id)
                ordered.append(det)
                merged.setdefault(det.obj_id, []).append((k, det))
        if sightline:
            texts.append(sightline_view_text(((d.distance if d.distance > 0 else math.inf, d.label) for d in ordered),
                                             observations.distance_words))
        else:
            texts.append(view_text(k, [d.phrase for d in ordered], floor_cue))
    objects = []
    for obj_id in sorted(merged, key=_id_key):
        views_of = merged[obj_id]
        best = max((d for _, d in views_of), key=lambda d: d.size)  # its direction from the view that shows it best
        objects.append(SceneObject(obj_id, best.label, tuple(k for k, _ in views_of), best.heading, best.elevation,
                                   best.attributes, max(d.size for _, d in views_of), best.distance))
    return NodeObservation(node_id, tuple(texts), tuple(objects), description=description)


def waypoint_inputs(encoder, graph: NavGraph, node: str, labels: Mapping[int, Sequence[Detection]],
                    images: Sequence[np.ndarray] | None = None,
                    text_encoder=None, observations: ObservationModel | None = None,
                    ) -> tuple[np.ndarray, tuple[ObjectInput, ...], list[str], np.ndarray | None]:
    """A waypoint's (36, D) view features, its objects, their names and (36, Dq) q_views, as
    map_bridge_node's worker encodes them; ``observations`` writes the view texts
    (:func:`labels_observation`).

    The view texts (labels mode) or the filled panorama's ``images`` (clip mode) go through
    ``encoder``; the objects are the labelled detections either way. ``text_encoder`` (an image
    agent's Q-space) also encodes the view texts as the q_views; None leaves them out.
    """
    meta = graph.metadata.get(node, {})
    obs = labels_observation(node, labels, floor_cue_of(meta), str(meta.get("description", "")), observations)
    if images is None:
        views = encoder.encode(list(obs.view_texts))
    else:  # filled cells share their source frame's array: encode each frame once
        distinct = {id(im): im for im in images}
        order = {key: j for j, key in enumerate(distinct)}
        views = encoder.encode_images(list(distinct.values()))[[order[id(im)] for im in images]]
    names = encoder.encode([o.name for o in obs.objects]) if obs.objects else np.zeros((0, views.shape[1]), np.float32)
    objects = tuple(ObjectInput(o.obj_id, names[j], o.heading, o.elevation, o.size) for j, o in enumerate(obs.objects))
    q_views = None if text_encoder is None else np.asarray(text_encoder.encode(list(obs.view_texts)), dtype=np.float32)
    return np.asarray(views, dtype=np.float32), objects, [o.name for o in obs.objects], q_views
