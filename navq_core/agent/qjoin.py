"""QJoin: each observation joined with its Q-features, which come from another process.

agent_node runs an observation's history branch at once and waits for the step's
Q-features (qmodel_node's answer to the same observation) up to a deadline. This class
keeps that bookkeeping, without ROS and without a clock of its own (times are passed in,
seconds on any monotonic clock):

- the **pending** step: observed, waiting for its Q-features (one at a time; a newer
  observation replaces it);
- the **deadline**: ``deadline_s`` after the wait began; past it the step is decided
  history-only and the join is **degraded**: later steps do not wait (a dead Q-model
  costs one deadline per episode, not one per step);
- **recovery**: the first Q-features to arrive again (or the next episode) end degraded mode;
- Q-features that come **early** (before their observation) are kept for it; **late** ones
  (for a step already decided) are dropped; those of another episode or step never satisfy
  the pending step.

A sketch of the node's use::

    join.start(episode_id)                       # a new instruction
    early = join.take_early(key)                 # an observation, after its history branch
    if early is None and not (why := join.wait(key, item, now)):
        arm a timer at join.deadline_at          # -> join.expire(): (item, reason)
    join.arrival(key)                            # Q-features: JOINED / LATE / EARLY
"""

from __future__ import annotations

import enum
from collections import OrderedDict
from typing import Generic, NamedTuple, TypeVar

EARLY_KEPT = 16  # Q-features held for steps that have not been observed yet

T = TypeVar("T")  # what the caller keeps with the pending step (its observation)
P = TypeVar("P")  # an early Q-feature payload (the message, converted once its step is known)


class StepKey(NamedTuple):
    episode_id: str
    step: int


class Arrival(enum.Enum):
    JOINED = "joined"  # the pending step's Q-features: decide with them now
    LATE = "late"  # for a step of this episode already decided: drop them
    EARLY = "early"  # for a step not observed yet (or another episode): keep them for it


class QJoin(Generic[T, P]):
    """The pending step, its deadline, degraded mode and early Q-features of one agent."""

    def __init__(self, deadline_s: float, kept: int = EARLY_KEPT) -> None:
        self.deadline_s = deadline_s  # <= 0: never wait
        self.episode_id: str | None = None
        self.next_step = 0  # steps of the episode below it are decided
        self.degraded = False
        self.deadline_at: float | None = None
        self._pending: tuple[StepKey, T] | None = None
        self._early: OrderedDict[StepKey, P] = OrderedDict()
        self._kept = kept

    @property
    def pending(self) -> StepKey | None:
        return None if self._pending is None else self._pending[0]

    @property
    def pending_item(self) -> T | None:
        return None if self._pending is None else self._pending[1]

    def start(self, episode_id: str) -> None:
        """A new episode: nothing pending, and the Q-model gets a fresh chance (not degraded)."""
        self.episode_id, self.next_step, self.degraded = episode_id, 0, False
        self.cancel()

    def end(self) -> None:
        """The episode ended: nothing to decide any more."""
        self.episode_id = None
        self.cancel()

    def cancel(self) -> None:
        """Forget the pending step (superseded, or its episode is gone)."""
        self._pending, self.deadline_at = None, None

    def decided(self, key: StepKey) -> None:
        """``key`` got its decision: Q-features for it or an earlier step are late from now on."""
        if key.episode_id == self.episode_id:
            self.next_step = max(self.next_step, key.step + 1)

    def take_early(self, key: StepKey) -> P | None:
        """The Q-features that arrived for ``key`` before its observation, if any."""
        return self._early.pop(key, None)

    def wait(self, key: StepKey, item: T, now: float) -> str:
        """Wait for ``key``'s Q-features until ``deadline_at``; returns "" when waiting, else
        why the step is to be decided history-only at once."""
        if self.degraded:
            return "Q-features missed before (degraded)"
        if self.deadline_s <= 0.0:
            return "the Q-feature deadline is 0"
        self._pending, self.deadline_at = (key, item), now + self.deadline_s
        return ""

    def arrival(self, key: StepKey) -> Arrival:
        """What Q-features for ``key`` are (the caller validates them, then calls
        :meth:`joined`, drops them or :meth:`keep` s them)."""
        if key == self.pending:
            return Arrival.JOINED
        if key.episode_id == self.episode_id and key.step < self.next_step:
            return Arrival.LATE
        return Arrival.EARLY

    def joined(self) -> T:
        """The pending step's Q-features came (and were valid): its item, no longer pending."""
        assert self._pending is not None, "joined() with no pending step"
        item = self._pending[1]
        self.cancel()
        return item

    def recover(self) -> bool:
        """Valid Q-features arrived: leave degraded mode; True when it was degraded."""
        was, self.degraded = self.degraded, False
        return was

    def keep(self, key: StepKey, payload: P) -> None:
        """Hold early Q-features for their observation (the oldest of ``kept`` is dropped)."""
        self._early[key] = payload
        self._early.move_to_end(key)
        while len(self._early) > self._kept:
            self._early.popitem(last=False)

    def expire(self, now: float | None = None) -> T | None:
        """The deadline passed (``now`` None: the caller's timer says so): the pending item,
        to be decided history-only; the join is degraded from now on. None if nothing is due."""
        if self._pending is None or (now is not None and now < self.deadline_at):
            return None
        item = self._pending[1]
        self.cancel()
        self.degraded = True
        return item
