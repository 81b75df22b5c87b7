"""Which episodes a model node serves, and what becomes of a message of any episode.

agent_node serves one episode at a time (the one whose instruction it took last); qmodel_node
serves several at once (one Q-model session each). Both must turn away messages of ended
episodes, of episodes refused, and repeated steps, and hold what comes early, with bounded
memory. One rule for both, pure (tested without ROS)::

    gate = EpisodeGate()
    gate.admit("ep#1", 0)                 # Verdict(NEW): not started here yet (agent: hold it)
    gate.start("ep#1")                    # its instruction came: it is current
    gate.admit("ep#1", 0)                 # Verdict(TAKE)
    gate.served("ep#1", 0)
    gate.admit("ep#1", 0)                 # Verdict(REJECT, "episode 'ep#1': step 0 again ...")
    gate.end("ep#1"); gate.admit("ep#1", 1)   # Verdict(REJECT, "stale episode id 'ep#1': the episode has ended")

agent_node ends its current episode when the next one's instruction starts; qmodel_node keeps
``max_open`` sessions and closes the least recently served.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass
from enum import StrEnum
from typing import Generic, TypeVar

ENDED_KEPT = 64  # ids of ended episodes remembered to spot stale messages
HELD_KEPT = 16  # episodes whose early message is held (before their instruction), and refusals remembered

M = TypeVar("M")


class Admission(StrEnum):
    TAKE = "take"  # a step of an episode this node serves
    NEW = "new"  # an episode this node has not started (agent_node: hold it for its instruction; qmodel_node: open a session)
    REJECT = "reject"  # ended, refused, or a step already served: the reason says which


@dataclass(frozen=True)
class Verdict:
    admission: Admission
    reason: str = ""


def remember(buffer: OrderedDict, key, item, limit: int) -> None:
    """Put ``key`` last in ``buffer`` (the newest) and drop the oldest beyond ``limit``."""
    buffer[key] = item
    buffer.move_to_end(key)
    while len(buffer) > limit:
        buffer.popitem(last=False)


class EpisodeGate(Generic[M]):
    """Ended, refused and open episodes (each open one with its last step served), and the early
    messages held for episodes not started yet; all bounded (``ENDED_KEPT``, ``HELD_KEPT``,
    ``max_open``: the oldest open episode is closed first)."""

    def __init__(self, max_open: int = 1, ended_kept: int = ENDED_KEPT, held_kept: int = HELD_KEPT) -> None:
        self.max_open, self.held_kept = max_open, held_kept
        self._ended: deque[str] = deque(maxlen=ended_kept)
        self._refused: OrderedDict[str, str] = OrderedDict()  # episode -> why this node will not serve it
        self._open: OrderedDict[str, int] = OrderedDict()  # episode -> last step served (-1: none yet), oldest first
        self._held: OrderedDict[str, M] = OrderedDict()  # episode -> a message that came before its start

    # ------------------------------------------------------------------ what it knows
    @property
    def current(self) -> str | None:
        """The newest open episode (agent_node's one)."""
        return next(reversed(self._open)) if self._open else None

    @property
    def open_episodes(self) -> list[str]:
        return list(self._open)

    def ended(self, episode_id: str) -> bool:
        return episode_id in self._ended

    def seen(self, episode_id: str) -> bool:
        """Open, ended or refused: a latched copy of its instruction changes nothing."""
        return episode_id in self._open or episode_id in self._ended or episode_id in self._refused

    def last_step(self, episode_id: str) -> int | None:
        return self._open.get(episode_id)

    # ------------------------------------------------------------------ verdicts
    def admit(self, episode_id: str, step: int) -> Verdict:
        """What to do with step ``step`` of ``episode_id``."""
        if episode_id in self._refused:
            return Verdict(Admission.REJECT, f"episode {episode_id} was refused: {self._refused[episode_id]}")
        if episode_id in self._ended:
            return Verdict(Admission.REJECT, f"stale episode id {episode_id!r}: the episode has ended")
        if episode_id not in self._open:
            return Verdict(Admission.NEW)
        last = self._open[episode_id]
        if step <= last:
            return Verdict(Admission.REJECT, f"episode {episode_id}: step {step} again (already served step {last})")
        return Verdict(Admission.TAKE)

    # ------------------------------------------------------------------ changes
    def start(self, episode_id: str) -> list[str]:
        """Open ``episode_id`` (newest); returns the least recently served episodes closed (not
        ended: their later steps are NEW again) to keep ``max_open``."""
        self._open[episode_id] = -1
        self._open.move_to_end(episode_id)
        closed = []
        while len(self._open) > self.max_open:
            closed.append(self._open.popitem(last=False)[0])
        return closed

    def served(self, episode_id: str, step: int) -> None:
        """Step ``step`` of an open episode was answered (and the episode is the most recently used)."""
        if episode_id in self._open:
            self._open[episode_id] = step
            self._open.move_to_end(episode_id)

    def end(self, episode_id: str) -> bool:
        """The episode ended (its result came); False if it was not open here."""
        was_open = self._open.pop(episode_id, None) is not None
        self._held.pop(episode_id, None)
        if episode_id not in self._ended:
            self._ended.append(episode_id)
        return was_open

    def close(self, episode_id: str) -> None:
        """Forget an open episode without ending it (a session dropped): its steps are NEW again."""
        self._open.pop(episode_id, None)

    def refuse(self, episode_id: str, why: str) -> None:
        remember(self._refused, episode_id, why, self.held_kept)

    def hold(self, episode_id: str, message: M) -> None:
        """Keep the newest early message of an episode not started yet (bounded)."""
        remember(self._held, episode_id, message, self.held_kept)

    def take_held(self, episode_id: str) -> M | None:
        return self._held.pop(episode_id, None)

    def clear(self) -> None:
        """Forget the open episodes and held messages (a node's cleanup); ended and refused stay."""
        self._open.clear()
        self._held.clear()


__all__ = ["ENDED_KEPT", "HELD_KEPT", "Admission", "EpisodeGate", "Verdict", "remember"]
