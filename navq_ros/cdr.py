"""The head of a serialized per-step message, read without deserializing it.

Every per-step message of navq (Observation, Decision, QFeatures, EpisodeResult, Instruction)
starts ``std_msgs/Header header, string episode_id, uint32 step``; a Decision goes on with
``string source``. Those fields decide whether a node takes the message at all (a stale
episode, a step already served, a stranger's decision), so a node reads them from the bytes the
middleware hands over (``create_subscription(..., raw=True)``) and deserializes only what it
takes. Measured here: taking a small flood Observation deserialized costs ~34 us in rclpy, taken
raw ~8 us, so a flood of foreign or stale messages is turned away ~4x cheaper.

The bytes are CDR (OMG DDS-XTypes 1.3, 7.4.3): a 4-byte encapsulation header (the second byte:
0x00 big-, 0x01 little-endian; 0x00/0x01 plain CDR, 0x06/0x07 plain CDR2), then the fields, each
aligned to its size relative to the first byte after the header, strings as a uint32 length
(with the terminating NUL) and the bytes. These leading fields lay out the same in XCDR1 and in
plain XCDR2 (a final struct has no DHEADER, and none of them is wider than 4 bytes). Anything
else (another encapsulation, a truncated or garbled message) peeks as None: the caller then
deserializes the message and its own checks decide, so a peek never turns away what a full
read would take.
"""

from __future__ import annotations

from dataclasses import dataclass

ENCAPSULATION_BYTES = 4  # the header before the first field
PLAIN_KINDS = {0x00: ">", 0x01: "<", 0x06: ">", 0x07: "<"}  # CDR_BE, CDR_LE, PLAIN_CDR2_BE, PLAIN_CDR2_LE -> byte order
TIME_BYTES = 8  # builtin_interfaces/Time: int32 sec, uint32 nanosec


@dataclass(frozen=True)
class StepHead:
    """What a node needs to know of a per-step message before it reads the rest."""

    episode_id: str
    step: int
    source: str | None = None  # Decision.source (None where not asked for)


class _Reader:
    """Aligned reads of uint32 and strings from CDR bytes; ValueError past the end."""

    def __init__(self, data: bytes, order: str) -> None:
        self.data, self.little = data, order == "<"
        self.pos = ENCAPSULATION_BYTES

    def skip(self, n: int) -> None:
        self.pos += n

    def uint32(self) -> int:
        start = ENCAPSULATION_BYTES + ((self.pos - ENCAPSULATION_BYTES + 3) & ~3)
        end = start + 4
        if end > len(self.data):
            raise ValueError("truncated")
        self.pos = end
        return int.from_bytes(self.data[start:end], "little" if self.little else "big")

    def string(self) -> str:
        n = self.uint32()  # with the NUL
        end = self.pos + n
        if n == 0 or end > len(self.data) or self.data[end - 1] != 0:
            raise ValueError("not a CDR string")
        # up to the first NUL, as rclpy reads it (a C string: "ep\0x" deserializes as "ep"); a
        # UnicodeDecodeError is a ValueError
        text = self.data[self.pos:self.data.index(0, self.pos, end)].decode("utf-8")
        self.pos = end
        return text


def peek_step_head(data: bytes, with_source: bool = False) -> StepHead | None:
    """``episode_id``, ``step`` (and, ``with_source``, a Decision's ``source``) of a serialized
    per-step message; None where the bytes are not plain CDR or end early."""
    if len(data) < ENCAPSULATION_BYTES or data[0] != 0 or data[1] not in PLAIN_KINDS:
        return None
    reader = _Reader(data, PLAIN_KINDS[data[1]])
    try:
        reader.skip(TIME_BYTES)  # header.stamp
        reader.string()  # header.frame_id
        episode_id = reader.string()
        step = reader.uint32()
        source = reader.string() if with_source else None
    except ValueError:
        return None
    return StepHead(episode_id, step, source)


__all__ = ["StepHead", "peek_step_head"]
