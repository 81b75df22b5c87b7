"""Small helpers for the nodes' ``/diagnostics``: latency samples, event rates, status messages."""

from __future__ import annotations

import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR

WINDOW = 200  # samples kept for medians and rates


class Stats:
    """Recent durations (ms) of one kind of event, and how often it happens."""

    def __init__(self, window: int = WINDOW) -> None:
        self.count = 0
        self._ms: deque[float] = deque(maxlen=window)
        self._at: deque[float] = deque(maxlen=window)

    def add(self, ms: float) -> None:
        self.count += 1
        self._ms.append(float(ms))
        self._at.append(time.monotonic())

    def median(self) -> float:
        return float(np.median(self._ms)) if self._ms else float("nan")

    def p90(self) -> float:
        return float(np.percentile(self._ms, 90)) if self._ms else float("nan")

    def rate_hz(self) -> float:
        """Events per second over the recent window (0 when fewer than two)."""
        if len(self._at) < 2 or self._at[-1] == self._at[0]:
            return 0.0
        return (len(self._at) - 1) / (self._at[-1] - self._at[0])

    def values(self, prefix: str) -> dict[str, str]:
        return {
            f"{prefix}_count": str(self.count),
            f"{prefix}_rate_hz": f"{self.rate_hz():.2f}",
            f"{prefix}_ms_median": f"{self.median():.2f}",
            f"{prefix}_ms_p90": f"{self.p90():.2f}",
        }


def status(name: str, hardware_id: str, level: int, message: str, values: dict[str, str]) -> DiagnosticStatus:
    level_byte = bytes([level]) if isinstance(level, int) else level
    return DiagnosticStatus(level=level_byte, name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def array(stamp, statuses: list[DiagnosticStatus]) -> DiagnosticArray:
    return DiagnosticArray(header=Header(stamp=stamp), status=statuses)


__all__ = ["ERROR", "OK", "WARN", "Stats", "array", "status"]
