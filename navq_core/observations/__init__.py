"""Observation models: how a scene viewpoint becomes its 36 views (text per view and the objects in them).

Which model made an agent's training observations is part of its observation space, like
its encoder: the checkpoint records the model's name (:attr:`ObservationModel.name`, e.g.
``"bbox"`` or ``"sightline:8"``) and ``navq eval`` and the nodes refuse another.

- ``bbox``: REVERIE's BBox objects only (within ~3 m of the viewpoint), each in the views
  its boxes fall in (:mod:`navq_core.data.reverie`).
- ``sightline[:RANGE]``: what a camera sees: the viewpoint's own BBox objects plus those
  annotated at the viewpoints in its line of sight, within RANGE metres (default 8)
  (:mod:`navq_core.observations.sightline`). ``sightline:RANGE:distance-words`` adds a coarse
  distance word: a view names the objects beyond 3 m after "across the room".

A checkpoint written before observation models existed loads as ``bbox``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from navq_core.errors import NavqInputError
from navq_core.observations.sightline import DEFAULT_SIGHT_RANGE_M

BBOX, SIGHTLINE = "bbox", "sightline"
DISTANCE_WORDS = "distance-words"  # the sightline option of a coarse distance word in the view texts
OBSERVATION_KINDS = (BBOX, SIGHTLINE)
MAX_SIGHT_RANGE_M = 50.0  # beyond any Matterport3D house: a larger value is a typo


@dataclass(frozen=True)
class ObservationModel:
    """A named observation model and its parameters."""

    kind: str = BBOX
    sight_range_m: float = DEFAULT_SIGHT_RANGE_M  # sightline only
    distance_words: bool = False  # sightline only: "across the room" before the objects beyond 3 m

    def __post_init__(self) -> None:
        if self.kind not in OBSERVATION_KINDS:
            raise NavqInputError(f"unknown observation model {self.kind!r}; choose from {', '.join(OBSERVATION_KINDS)}", "observations")
        if self.distance_words and self.kind != SIGHTLINE:
            raise NavqInputError(f"{DISTANCE_WORDS} is a sightline option, not one of {self.kind!r}", "observations")
        if not (math.isfinite(self.sight_range_m) and 0 < self.sight_range_m <= MAX_SIGHT_RANGE_M):
            raise NavqInputError(f"sight range {self.sight_range_m!r} m: must be in (0, {MAX_SIGHT_RANGE_M:g}]", "observations")

    @property
    def name(self) -> str:
        """The canonical spec: ``bbox``, ``sightline:<range>`` or ``sightline:<range>:distance-words``
        (what checkpoints and feature-store keys record)."""
        if self.kind == BBOX:
            return BBOX
        return f"{SIGHTLINE}:{self.sight_range_m:g}" + (f":{DISTANCE_WORDS}" if self.distance_words else "")

    def __str__(self) -> str:
        return self.name


def parse_observations(spec: str | ObservationModel | None) -> ObservationModel:
    """``bbox``, ``sightline``, ``sightline:RANGE`` (metres) or ``sightline:RANGE:distance-words`` as a
    model; None or "" is ``bbox``."""
    if isinstance(spec, ObservationModel):
        return spec
    text = (spec or BBOX).strip()
    kind, _, arg = text.partition(":")
    if kind == BBOX and not arg:
        return ObservationModel(BBOX)
    if kind == SIGHTLINE:
        arg, _, option = arg.partition(":")
        if option and option != DISTANCE_WORDS:
            raise NavqInputError(f"{text!r}: unknown sightline option {option!r} (the one option is {DISTANCE_WORDS})", "observations")
        if not arg:
            return ObservationModel(SIGHTLINE, distance_words=bool(option))
        try:
            return ObservationModel(SIGHTLINE, float(arg.removesuffix("m")), distance_words=bool(option))
        except ValueError:
            raise NavqInputError(f"{text!r}: the sight range must be a number of metres (e.g. sightline:8)", "observations") from None
    raise NavqInputError(f"unknown observation model {text!r}; choose from bbox, sightline, sightline:RANGE[:{DISTANCE_WORDS}]", "observations")


__all__ = ["BBOX", "DISTANCE_WORDS", "MAX_SIGHT_RANGE_M", "OBSERVATION_KINDS", "SIGHTLINE", "ObservationModel", "parse_observations"]
