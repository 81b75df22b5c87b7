"""A robot's panorama at a waypoint: camera views binned into 12 headings x 3 elevations.

A view goes to the cell whose centre is nearest to its camera direction (the same
:func:`~navq_core.graph.geometry.view_index` as the candidates' views); a newer view of a
cell replaces the older one. :meth:`Panorama.filled` completes a partial panorama for the
image (clip) mode: a missing elevation copies the nearest covered row of the same heading
(a single level camera gives all three rows the level view), and a heading with no view at
all copies the nearest covered heading.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Generic, TypeVar

from navq_core.constants import NUM_ELEVATIONS, NUM_HEADINGS, NUM_VIEWS
from navq_core.graph.geometry import view_index

T = TypeVar("T")


class Panorama(Generic[T]):
    """The latest item (an image, a list of detections) of each view cell."""

    def __init__(self) -> None:
        self.cells: dict[int, T] = {}

    def __len__(self) -> int:
        return len(self.cells)

    def add(self, heading: float, elevation: float, item: T) -> int:
        """Store ``item`` in the cell nearest to (heading, elevation); returns the cell index."""
        k = view_index(heading, elevation)
        self.cells[k] = item
        return k

    def covers(self, rows: Iterable[int]) -> bool:
        """Every heading of each of ``rows`` (0 = -30 deg, 1 = level, 2 = +30 deg) has a view."""
        return all(NUM_HEADINGS * r + h in self.cells for r in rows for h in range(NUM_HEADINGS))

    def filled(self) -> list[T]:
        """All 36 cells, missing ones filled as the module docstring says.

        Raises:
            ValueError: the panorama has no view at all.
        """
        if not self.cells:
            raise ValueError("no camera view in the panorama")
        columns: dict[int, list[T]] = {}
        for h in range(NUM_HEADINGS):
            rows = [r for r in range(NUM_ELEVATIONS) if NUM_HEADINGS * r + h in self.cells]
            if rows:
                columns[h] = [self.cells[NUM_HEADINGS * min(rows, key=lambda r: (abs(r - want), r)) + h]
                              for want in range(NUM_ELEVATIONS)]
        out: list[T | None] = [None] * NUM_VIEWS
        for h in range(NUM_HEADINGS):
            src = h if h in columns else min(columns, key=lambda c: (min((c - h) % NUM_HEADINGS, (h - c) % NUM_HEADINGS), c))
            for r in range(NUM_ELEVATIONS):
                out[NUM_HEADINGS * r + h] = columns[src][r]
        return out  # type: ignore[return-value]
