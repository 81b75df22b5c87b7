"""Small helpers for the nodes' ``/diagnostics``: latency samples, event rates, rejection counts, status messages."""

from __future__ import annotations

import re
import time
from collections import Counter, deque
from collections.abc import Callable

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


REJECTION_PERIOD_S = 5.0  # a flood of rejected messages costs at most two log lines per kind of reason this often
_VARIABLE = re.compile(r"'[^']*'|\[[^\]]*\]|-?\d+(?:\.\d+)?")  # ids, lists and numbers: what differs within one reason


def reason_kind(reason: str) -> str:
    """``reason`` without its ids and numbers: the rejections a flood repeats share it."""
    return _VARIABLE.sub("#", reason)


class RejectionLog:
    """Per-message rejections: counted by kind (of message), logged throttled.

    The first rejection of a kind for a reason (:func:`reason_kind`: the reason without its ids
    and numbers) in a period is logged in full; the rest of that period are counted, and the
    next :meth:`flush` (the node's diagnostics timer) logs one line for them with how many
    there were and the last reason. :meth:`values` gives the counts since start
    (``rejected_<kind>`` and ``rejected_messages`` in all) for ``/diagnostics``.

        log = RejectionLog(node.get_logger().warning)
        log.reject("observation", "stale episode id 'x'")   # logged
        log.reject("observation", "stale episode id 'y'")   # counted
        log.flush()   # "rejected 1 more observation in the last 5 s (last: stale episode id 'y')"
    """

    def __init__(self, warn: Callable[[str], object], period_s: float = REJECTION_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._warn, self._period_s, self._clock = warn, period_s, clock
        self.counts: Counter[str] = Counter()
        self._logged_at: dict[tuple[str, str], float] = {}  # (kind, reason kind) -> when its last full line was logged
        self._held: Counter[tuple[str, str]] = Counter()  # ... -> rejections counted, not logged, since then
        self._last: dict[tuple[str, str], str] = {}

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def count(self, kind: str) -> None:
        """A rejection the caller logs its own way (e.g. once per source): counted only."""
        self.counts[kind] += 1

    def reject(self, kind: str, reason: str) -> None:
        self.counts[kind] += 1
        key, now = (kind, reason_kind(reason)), self._clock()
        if key in self._logged_at and now - self._logged_at[key] < self._period_s:
            self._held[key] += 1
            self._last[key] = reason
            return
        self._flush_key(key)
        self._logged_at[key] = now
        self._warn(f"rejected {kind}: {reason}")

    def flush(self) -> None:
        """Log the held counts whose period has passed."""
        now = self._clock()
        for key in [k for k, n in self._held.items() if n and now - self._logged_at[k] >= self._period_s]:
            self._flush_key(key)
            self._logged_at.pop(key)  # the next one is logged in full again
        for key in [k for k, t in self._logged_at.items() if now - t >= self._period_s and not self._held[k]]:
            self._logged_at.pop(key)  # (bounded: a reason kind that stopped coming is forgotten)

    def _flush_key(self, key: tuple[str, str]) -> None:
        n = self._held.pop(key, 0)
        if n:
            self._warn(f"rejected {n} more {key[0]} in the last {self._period_s:g} s (last: {self._last.pop(key)})")

    def values(self) -> dict[str, str]:
        return {"rejected_messages": str(self.total), **{f"rejected_{k}": str(n) for k, n in sorted(self.counts.items())}}


def status(name: str, hardware_id: str, level: int, message: str, values: dict[str, str]) -> DiagnosticStatus:
    level_byte = bytes([level]) if isinstance(level, int) else level
    return DiagnosticStatus(level=level_byte, name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def array(stamp, statuses: list[DiagnosticStatus]) -> DiagnosticArray:
    return DiagnosticArray(header=Header(stamp=stamp), status=statuses)


__all__ = ["ERROR", "OK", "WARN", "RejectionLog", "Stats", "array", "status"]
