"""map_bridge_node's episode as a pure state machine: events in, commands out (no ROS, no clock).

One robot episode goes through six phases over its :class:`~navq_core.walk.KnownMapWalk`::

    SENSING -> ENCODING -> DECIDING -> DRIVING -> SENSING ...      (a move, leg by leg)
                                       DRIVING -> RETURNING        (a leg failed: its edge is blocked)
                                       DRIVING -> FINISHING        (the budget ran out: the agent's fallback)

The node feeds events (the panorama is complete, the worker encoded it, the agent decided,
the robot's pose moved, the timer ticked, Nav2 failed a goal) with the time ``now``
(monotonic seconds), and carries out the commands it gets back: :class:`Sense` (collect a
panorama here), :class:`Encode`, :class:`SendGoal`, :class:`ShowPath`, :class:`Warn` and
:class:`End`. The decision checks and the books are :class:`navq_core.episode.EpisodeLedger`'s;
this class applies an accepted decision.

Arrival is read from the robot's latest position (None while the pose is silent: then a leg
can only time out). A leg that times out blocks its edge and the robot goes back to the last
waypoint it reached; the next observation tells the agent, which replans. When no pose came
during the leg at all, the warning says so: a stuck robot (AMCL publishes only when it moves),
or a dead robot driver or localisation; either way every leg then times out and the budget
ends the episode. The last move of
the budget is driven too, then the fallback, as in simulation.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass

import numpy as np

from navq_core.episode import Outcome
from navq_core.robot.arrival import ArrivalMonitor, Leg, LegStatus
from navq_core.types import Action
from navq_core.walk import KnownMapWalk


class Phase(enum.Enum):
    SENSING = "sensing"  # collecting the panorama at the current waypoint
    ENCODING = "encoding"  # the worker encodes it
    DECIDING = "deciding"  # the observation is out, waiting for the agent
    DRIVING = "driving"  # legs of the chosen move
    RETURNING = "returning"  # a leg failed: back to the last waypoint reached
    FINISHING = "finishing"  # the budget ran out: to the agent's fallback waypoint
    ENDED = "ended"  # an End went out; every later event is ignored


@dataclass(frozen=True)
class Sense:
    """Collect a panorama at ``node``, from sensor frames newer than now."""

    node: str


@dataclass(frozen=True)
class Encode:
    """The panorama of ``node`` is complete (or ``timed_out``): encode it for decision ``step``."""

    node: str
    step: int
    timed_out: bool


@dataclass(frozen=True)
class SendGoal:
    """Send the robot to ``leg.target`` (an in-place leg, source == target: keep the robot's yaw)."""

    leg: Leg


@dataclass(frozen=True)
class ShowPath:
    """The trajectory changed: publish it."""


@dataclass(frozen=True)
class Warn:
    text: str


@dataclass(frozen=True)
class End:
    outcome: Outcome
    reason: str = ""


Command = Sense | Encode | SendGoal | ShowPath | Warn | End


class BridgeEpisode:
    """One robot episode's phases over ``walk``; ``position`` is the robot's latest (None: no pose yet)."""

    def __init__(self, walk: KnownMapWalk, arrival: ArrivalMonitor, position: np.ndarray | None = None) -> None:
        self.walk = walk
        self.arrival = arrival
        self.position = position
        self.pose_at: float | None = None  # when the latest pose came (None: none during this episode)
        self.phase = Phase.SENSING
        self.since = 0.0  # when the phase began
        self.leg: Leg | None = None  # the goal the robot drives to now
        self._path: deque[str] = deque()  # waypoints still to drive after the leg
        self._fallback = Action()  # the agent's last word on where to end, and what to ground there

    # ------------------------------------------------------------------ events
    def start(self, now: float) -> list[Command]:
        return self._sense(now)

    def panorama_complete(self, now: float) -> list[Command]:
        """Every view of the rows the sensors cover came in."""
        return self._encode(now, timed_out=False) if self.phase is Phase.SENSING else []

    def encoded(self, step: int, now: float) -> bool:
        """The worker's panorama for ``step`` is ready: True when it is this episode's current one (publish it)."""
        if self.phase is not Phase.ENCODING or step != self.walk.steps:
            return False
        self._enter(Phase.DECIDING, now)
        return True

    def decide(self, action: Action, fallback: Action, now: float) -> list[Command]:
        """Apply a decision the ledger accepted: stop, or drive the move's path (``fallback``: for the budget's end)."""
        assert self.phase is Phase.DECIDING, f"a decision while {self.phase.value}"
        self.walk.decide(action)
        if action.is_stop:
            return self._end(Outcome.STOPPED)
        self._fallback = fallback
        return self._drive(self.walk.plan(action.target), Phase.DRIVING, now)

    def pose(self, position: np.ndarray, now: float) -> list[Command]:
        """The robot's pose moved."""
        self.position, self.pose_at = position, now
        return self._check_leg(now)

    def tick(self, now: float, panorama_timeout_s: float) -> list[Command]:
        """The timer: legs time out (also while the pose is silent), panoramas give up waiting."""
        out = self._check_leg(now)
        if self.phase is Phase.SENSING and now - self.since >= panorama_timeout_s:
            out += self._encode(now, timed_out=True)
        return out

    def leg_failed(self, leg: Leg, why: str, now: float) -> list[Command]:
        """Nav2 failed or refused ``leg`` (ignored unless it is still the current one)."""
        return self._leg_failed(why, now) if leg is self.leg and self.phase is not Phase.ENDED else []

    def fail(self, outcome: Outcome, reason: str) -> list[Command]:
        """The node ends the episode (decision timeout, no camera image, encoding failed, shutdown)."""
        return [] if self.phase is Phase.ENDED else self._end(outcome, reason)

    # ------------------------------------------------------------------ phases
    def _enter(self, phase: Phase, now: float) -> None:
        self.phase, self.since = phase, now

    def _sense(self, now: float) -> list[Command]:
        self._enter(Phase.SENSING, now)
        return [Sense(self.walk.current)]

    def _encode(self, now: float, timed_out: bool) -> list[Command]:
        self._enter(Phase.ENCODING, now)
        return [Encode(self.walk.current, self.walk.steps, timed_out)]

    def _end(self, outcome: Outcome, reason: str = "") -> list[Command]:
        self.phase, self.leg = Phase.ENDED, None
        return [End(outcome, reason)]

    def _drive(self, path: list[str], phase: Phase, now: float) -> list[Command]:
        self._path = deque(path)
        self._enter(phase, now)
        return self._next_leg(now)

    def _next_leg(self, now: float) -> list[Command]:
        if not self._path:
            self.leg = None
            return self._moved(now)
        target = self._path.popleft()
        self.leg = Leg(self.walk.current, target, self.walk.graph.position(target), now)
        return [SendGoal(self.leg), *self._check_leg(now)]  # it may be there already

    def _check_leg(self, now: float) -> list[Command]:
        if self.leg is None or self.phase not in (Phase.DRIVING, Phase.RETURNING, Phase.FINISHING):
            return []
        status = self.arrival.status(self.leg, self.position, now)
        if status is LegStatus.ARRIVED:
            leg, self.leg = self.leg, None
            if leg.target != self.walk.current:
                self.walk.arrive(leg.target)
            return self._next_leg(now)
        if status is LegStatus.TIMED_OUT:
            a = self.arrival
            why = f"not within {a.tolerance_m:g} m of {self.leg.target} after {a.timeout_s:g} s"
            if self.pose_at is None or self.pose_at < self.leg.started:
                why += "; no pose message since the leg began"
            return self._leg_failed(why, now)
        return []

    def _leg_failed(self, why: str, now: float) -> list[Command]:
        leg, self.leg = self.leg, None
        if leg is None:
            return []
        if self.phase is Phase.RETURNING or leg.source == leg.target:
            return [Warn(f"could not return to {leg.target} ({why}); sensing here anyway"), *self._moved(now)]
        self.walk.block(leg.source, leg.target)
        out: list[Command] = [Warn(f"edge {leg.source} -> {leg.target} blocked ({why}); back to {self.walk.current}, "
                                   "the agent replans")]
        if self.phase is Phase.FINISHING:
            return out + self._end(Outcome.BUDGET)
        return out + self._drive([self.walk.current], Phase.RETURNING, now)

    def _moved(self, now: float) -> list[Command]:
        """The legs of a move are done (or abandoned): sense, or end when the budget is spent."""
        out: list[Command] = [ShowPath()]
        if self.phase is Phase.FINISHING:
            return out + self._end(Outcome.BUDGET)
        if self.walk.budget_spent:  # go where the agent said it would end (the walk grounds its object)
            path, warning = self.walk.end_at_budget(self._fallback)
            if warning:
                out.append(Warn(warning))
            return out + (self._drive(path, Phase.FINISHING, now) if path else self._end(Outcome.BUDGET))
        return out + self._sense(now)


__all__ = ["BridgeEpisode", "Command", "Encode", "End", "Phase", "SendGoal", "Sense", "ShowPath", "Warn"]
