"""Headings, elevations and the 36-view index between viewpoints (MP3D conventions).

Heading is measured from +y, clockwise (toward +x): ``heading = atan2(dx, dy)``.
Elevation is ``atan2(dz, horizontal distance)``. View ``k = 12 * row + heading_step``,
row 0 = -30 deg, 1 = 0 deg, 2 = +30 deg; heading step ``k mod 12`` is ``(k mod 12) * 30 deg``.
"""

from __future__ import annotations

import math

import numpy as np

from navq_core.constants import (
    ELEVATION_ROW_OFFSET,
    ELEVATION_STEP,
    HEADING_STEP,
    NUM_ELEVATIONS,
    NUM_HEADINGS,
)


def heading_elevation(src: np.ndarray, dst: np.ndarray) -> tuple[float, float]:
    """Heading in [0, 2pi) and elevation in [-pi/2, pi/2] of the direction src -> dst."""
    dx, dy, dz = (np.asarray(dst, dtype=float) - np.asarray(src, dtype=float))[:3]
    heading = math.atan2(dx, dy) % (2.0 * math.pi)
    elevation = math.atan2(dz, math.hypot(dx, dy))
    return heading, elevation


def view_index(heading: float, elevation: float) -> int:
    """The index (0-35) of the panorama view whose centre is nearest to a direction."""
    step = int(math.floor((heading % (2.0 * math.pi)) / HEADING_STEP + 0.5)) % NUM_HEADINGS
    row = int(math.floor(elevation / ELEVATION_STEP + 0.5)) + ELEVATION_ROW_OFFSET
    row = min(max(row, 0), NUM_ELEVATIONS - 1)
    return NUM_HEADINGS * row + step


def view_angles(k: int) -> tuple[float, float]:
    """(heading, elevation) of the centre of view k."""
    if not 0 <= k < NUM_HEADINGS * NUM_ELEVATIONS:
        raise ValueError(f"view index {k} outside 0..{NUM_HEADINGS * NUM_ELEVATIONS - 1}")
    return (k % NUM_HEADINGS) * HEADING_STEP, (k // NUM_HEADINGS - ELEVATION_ROW_OFFSET) * ELEVATION_STEP


def angle_features(heading: float, elevation: float) -> np.ndarray:
    """DUET's angle encoding: (sin h, cos h, sin e, cos e)."""
    return np.array([math.sin(heading), math.cos(heading), math.sin(elevation), math.cos(elevation)], dtype=np.float32)


def heading_from_yaw(yaw: float) -> float:
    """MP3D heading (from +y, clockwise) of a ROS yaw (from +x, counter-clockwise), in [0, 2pi)."""
    return (math.pi / 2.0 - yaw) % (2.0 * math.pi)


def yaw_from_heading(heading: float) -> float:
    """ROS yaw of an MP3D heading (the inverse of :func:`heading_from_yaw`, in (-pi, pi])."""
    return math.remainder(math.pi / 2.0 - heading, 2.0 * math.pi)
