"""Observation models: how a scene viewpoint becomes its 36 views (text per view and the objects in them).

Which model made an agent's training observations is part of its observation space, like
its encoder: the checkpoint records the model's name (:attr:`ObservationModel.name`, e.g.
``"bbox"`` or ``"sightline:8"``) and ``navq eval`` and the nodes refuse another.

- ``bbox``: REVERIE's BBox objects only (within ~3 m of the viewpoint), each in the views
  its boxes fall in (:mod:`navq_core.data.reverie`).
- ``sightline[:RANGE]``: what a camera sees: the viewpoint's own BBox objects plus those
  annotated at the viewpoints in its line of sight, within RANGE metres (default 8)
  (:mod:`navq_core.observations.sightline`).

A checkpoint written before observation models existed loads as ``bbox``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from navq_core.errors import NavqInputError
from navq_core.observations.sightline import DEFAULT_SIGHT_RANGE_M

BBOX, SIGHTLINE = "bbox", "sightline"
OBSERVATION_KINDS = (BBOX, SIGHTLINE)
MAX_SIGHT_RANGE_M = 50.0  # beyond any Matterport3D house: a larger value is a typo


@dataclass(frozen=True)
class ObservationModel:
    """A named observation model and its parameters."""

    kind: str = BBOX
    sight_range_m: float = DEFAULT_SIGHT_RANGE_M  # sightline only

    def __post_init__(self) -> None:
        if self.kind not in OBSERVATION_KINDS:
            raise NavqInputError(f"unknown observation model {self.kind!r}; choose from {', '.join(OBSERVATION_KINDS)}", "observations")
        if not (math.isfinite(self.sight_range_m) and 0 < self.sight_range_m <= MAX_SIGHT_RANGE_M):
            raise NavqInputError(f"sight range {self.sight_range_m!r} m: must be in (0, {MAX_SIGHT_RANGE_M:g}]", "observations")

    @property
    def name(self) -> str:
        """The canonical spec: ``bbox`` or ``sightline:<range>`` (what checkpoints record)."""
        return BBOX if self.kind == BBOX else f"{SIGHTLINE}:{self.sight_range_m:g}"

    def __str__(self) -> str:
        return self.name


def parse_observations(spec: str | ObservationModel | None) -> ObservationModel:
    """``bbox``, ``sightline`` or ``sightline:RANGE`` (metres) as a model; None or "" is ``bbox``."""
    if isinstance(spec, ObservationModel):
        return spec
    text = (spec or BBOX).strip()
    kind, _, arg = text.partition(":")
    if kind == BBOX and not arg:
        return ObservationModel(BBOX)
    if kind == SIGHTLINE:
        if not arg:
            return ObservationModel(SIGHTLINE)
        try:
            return ObservationModel(SIGHTLINE, float(arg.removesuffix("m")))
        except ValueError:
            raise NavqInputError(f"{text!r}: the sight range must be a number of metres (e.g. sightline:8)", "observations") from None
    raise NavqInputError(f"unknown observation model {text!r}; choose from bbox, sightline, sightline:RANGE", "observations")


__all__ = ["BBOX", "MAX_SIGHT_RANGE_M", "OBSERVATION_KINDS", "SIGHTLINE", "ObservationModel", "parse_observations"]
