"""How the stand-in robot moves (fake_robot_node): a point that drives a route at a constant speed.

Pure, so it is tested without ROS::

    motion = RouteMotion(np.zeros(3))
    motion.follow([np.array([2.0, 0.0, 0.0])], final_yaw=math.pi / 2)
    while not motion.advance(0.5):   # 0.5 m per tick
        ...
    motion.position, motion.yaw      # at the waypoint, facing final_yaw
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

STEP_EPS_M = 1e-9  # a move shorter than this horizontally is a vertical step (stairs): the robot keeps its yaw


@dataclass
class RouteMotion:
    """A robot at ``position`` (3,) facing ``yaw`` (ROS: counter-clockwise from +x), driving ``route``."""

    position: np.ndarray
    yaw: float = 0.0
    route: list[np.ndarray] = field(default_factory=list)  # positions still to drive through, in order
    final_yaw: float = 0.0  # the yaw to take once the route is done

    @property
    def driving(self) -> bool:
        return bool(self.route)

    def place(self, position: np.ndarray, yaw: float) -> None:
        """Put the robot somewhere (an initial pose): the route is dropped."""
        self.position, self.yaw, self.route = np.asarray(position, dtype=float).copy(), float(yaw), []

    def follow(self, route: Sequence[np.ndarray], final_yaw: float) -> None:
        """Drive through ``route`` next, then face ``final_yaw``."""
        self.route = [np.asarray(p, dtype=float).copy() for p in route]
        self.final_yaw = float(final_yaw)

    def advance(self, distance: float) -> bool:
        """Drive up to ``distance`` metres along the route, facing the way it drives (not on a
        vertical step); True when the route ended during this call (then it faces final_yaw)."""
        if not self.route or distance <= 0.0:
            return False
        budget = float(distance)
        while self.route and budget > 0.0:
            delta = self.route[0] - self.position
            dist = float(np.linalg.norm(delta))
            if math.hypot(delta[0], delta[1]) > STEP_EPS_M:
                self.yaw = math.atan2(delta[1], delta[0])
            if dist <= budget:
                self.position = self.route.pop(0)
                budget -= dist
            else:
                self.position = self.position + delta * (budget / dist)
                budget = 0.0
        if self.route:
            return False
        self.yaw = self.final_yaw
        return True


__all__ = ["RouteMotion"]
