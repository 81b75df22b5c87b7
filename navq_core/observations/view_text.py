"""The text observation space: how a view's objects become its description.

One definition for every source, so a robot's detector labels give exactly the texts the
agent was trained on in synthetic houses: a view names its objects nearest first, at most
:data:`MAX_NAMES_PER_VIEW` of them ("a white ceramic sink, a red stove"); an empty view
shows the floor (downward row), a wall (level row) or the ceiling (upward row).
"""

from __future__ import annotations

from collections.abc import Sequence

from navq_core.constants import ELEVATION_ROW_OFFSET, NUM_HEADINGS

MAX_NAMES_PER_VIEW = 5  # nearest objects named in one view text; more would drown the cue
CEILING_CUE = "the ceiling"  # empty upward view
WALL_CUE = "a wall"  # empty level view
DEFAULT_FLOOR_CUE = "the floor"  # empty downward view where the room type is unknown
SEPARATOR = ", "


def object_phrase(label: str, attributes: Sequence[str] = ()) -> str:
    """'a white ceramic sink' for ("sink", ["white", "ceramic"])."""
    words = " ".join((*attributes, label))
    return ("an " if words[:1] in tuple("aeiou") else "a ") + words


def view_text(view: int, phrases: Sequence[str], floor_cue: str = DEFAULT_FLOOR_CUE) -> str:
    """The description of view ``view`` (0-35) given its object phrases, nearest first."""
    if phrases:
        return SEPARATOR.join(phrases[:MAX_NAMES_PER_VIEW])
    row = view // NUM_HEADINGS
    if row < ELEVATION_ROW_OFFSET:
        return floor_cue
    return WALL_CUE if row == ELEVATION_ROW_OFFSET else CEILING_CUE
