"""Arrival detection: is the robot at its goal waypoint yet, or has the leg timed out?"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np


class LegStatus(enum.Enum):
    MOVING = "moving"
    ARRIVED = "arrived"
    TIMED_OUT = "timed_out"


@dataclass
class Leg:
    """One goal sent to the robot: drive from waypoint ``source`` to waypoint ``target``."""

    source: str
    target: str
    goal: np.ndarray  # (3,) the target's map position
    started: float  # seconds (any monotonic clock)


@dataclass(frozen=True)
class ArrivalMonitor:
    """Arrival within ``tolerance_m``, failure after ``timeout_s``.

    Distances are horizontal unless ``use_z`` (2D localisation such as AMCL reports z = 0;
    a multi-floor map whose poses carry heights needs z, or the node above is "here").
    ``timeout_s = 0`` waits forever (not advised on a robot: a stuck robot then hangs the episode).
    """

    tolerance_m: float
    timeout_s: float
    use_z: bool = False

    def __post_init__(self) -> None:
        if not (self.tolerance_m > 0 and math.isfinite(self.tolerance_m)):
            raise ValueError(f"tolerance_m must be a positive number, got {self.tolerance_m}")
        if not (self.timeout_s >= 0 and math.isfinite(self.timeout_s)):
            raise ValueError(f"timeout_s must be >= 0, got {self.timeout_s}")

    def distance(self, position: np.ndarray, goal: np.ndarray) -> float:
        d = np.asarray(position, dtype=float)[:3] - np.asarray(goal, dtype=float)[:3]
        return float(np.linalg.norm(d if self.use_z else d[:2]))

    def at(self, position: np.ndarray, goal: np.ndarray) -> bool:
        return self.distance(position, goal) <= self.tolerance_m

    def nearest(self, position: np.ndarray, points: np.ndarray) -> tuple[int, float]:
        """Index and distance of the point (rows of ``points``) nearest to ``position``."""
        d = [self.distance(position, p) for p in points]
        k = int(np.argmin(d))
        return k, float(d[k])

    def status(self, leg: Leg, position: np.ndarray | None, now: float) -> LegStatus:
        """MOVING, ARRIVED (``position`` within tolerance) or TIMED_OUT; ``position`` None = no pose yet."""
        if position is not None and self.at(position, leg.goal):
            return LegStatus.ARRIVED
        if self.timeout_s > 0 and now - leg.started >= self.timeout_s:
            return LegStatus.TIMED_OUT
        return LegStatus.MOVING
