"""The head of a serialized per-step message, read without deserializing it.

Every per-step message of navq (Observation, Decision, QFeatures, EpisodeResult, Instruction)
starts ``std_msgs/Header header, string episode_id, uint32 step``; a Decision goes on with
``string source``, an Observation with ``node_id``, ``pose``, ``heading`` and then its sizes
(``num_views``, ``dim``, ``data``'s length, ``q_dim``, ``q_data``'s length). Those fields decide whether a node takes the message at all (a stale
episode, a step already served, a stranger's decision), so a node reads them from the bytes the
middleware hands over (``create_subscription(..., raw=True)``) and deserializes only what it
takes. Measured here: taking a small flood Observation deserialized costs ~34 us in rclpy, taken
raw ~8 us, so a flood of foreign or stale messages is turned away ~4x cheaper.

The bytes are CDR (OMG DDS-XTypes 1.3, 7.4.3): a 4-byte encapsulation header (the second byte:
0x00 big-, 0x01 little-endian; 0x00/0x01 plain CDR, 0x06/0x07 plain CDR2), then the fields, each
aligned to its size relative to the first byte after the header, strings as a uint32 length
(with the terminating NUL) and the bytes, an array as a uint32 count and the values. XCDR1 aligns
a float64 to 8 bytes, plain XCDR2 to 4; a final struct has no DHEADER in either. Anything
else (another encapsulation, a message that ends early) peeks as None: the caller then
deserializes the message and its own checks decide, so a peek never turns away what a full
read would take.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

ENCAPSULATION_BYTES = 4  # the header before the first field
# CDR_BE, CDR_LE, PLAIN_CDR2_BE, PLAIN_CDR2_LE -> byte order and the largest alignment (XCDR1 aligns
# float64 to 8, XCDR2 to 4)
PLAIN_KINDS = {0x00: (">", 8), 0x01: ("<", 8), 0x06: (">", 4), 0x07: ("<", 4)}
TIME_BYTES = 8  # builtin_interfaces/Time: int32 sec, uint32 nanosec
POSE_BYTES = 7 * 8  # geometry_msgs/Pose: position (3 float64) and orientation (4 float64)
_UINT32 = {"<": struct.Struct("<I"), ">": struct.Struct(">I")}


@dataclass(frozen=True)
class ViewShape:
    """An Observation's declared sizes (``num_views``, ``dim``, ``q_dim``) and how many values it
    carries (``len(data)``, ``len(q_data)``)."""

    num_views: int
    dim: int
    data_len: int
    q_dim: int
    q_data_len: int


@dataclass(frozen=True)
class StepHead:
    """What a node needs to know of a per-step message before it reads the rest."""

    episode_id: str
    step: int
    source: str | None = None  # Decision.source (None where not asked for)
    shape: ViewShape | None = None  # an Observation's (None where not asked for)


class _Reader:
    """Aligned reads of uint32 and strings from CDR bytes; ValueError past the end."""

    def __init__(self, data: bytes, order: str, max_align: int) -> None:
        self.data, self.u32, self.max_align = data, _UINT32[order], max_align
        self.pos = ENCAPSULATION_BYTES

    def skip(self, n: int, align: int = 1) -> None:
        """``n`` bytes of a field aligned to ``align`` (capped at the encoding's largest alignment)."""
        a = min(align, self.max_align)
        self.pos = ENCAPSULATION_BYTES + ((self.pos - ENCAPSULATION_BYTES + a - 1) & ~(a - 1)) + n
        if self.pos > len(self.data):
            raise ValueError("truncated")

    def uint32(self) -> int:
        start = ENCAPSULATION_BYTES + ((self.pos - ENCAPSULATION_BYTES + 3) & ~3)
        end = start + 4
        if end > len(self.data):
            raise ValueError("truncated")
        self.pos = end
        return self.u32.unpack_from(self.data, start)[0]

    def string(self) -> str:
        """A string as rclpy reads it: up to the first NUL (a C string: "ep\\0x" reads as "ep"; one
        without its NUL keeps every byte), invalid UTF-8 replaced (U+FFFD)."""
        n = self.uint32()  # with the NUL
        end = self.pos + n
        if end > len(self.data):
            raise ValueError("truncated")
        raw = self.data[self.pos:end]
        self.pos = end
        nul = raw.find(0)
        return (raw if nul < 0 else raw[:nul]).decode("utf-8", "replace")

    def skip_string(self) -> None:
        self.skip(self.uint32())


def peek_step_head(data: bytes, with_source: bool = False, with_shape: bool = False) -> StepHead | None:
    """``episode_id``, ``step`` (``with_source``: a Decision's ``source``; ``with_shape``: an
    Observation's :class:`ViewShape`) of a serialized per-step message; None where the bytes are
    not plain CDR or end early."""
    if len(data) < ENCAPSULATION_BYTES or data[0] != 0 or data[1] not in PLAIN_KINDS:
        return None
    order, max_align = PLAIN_KINDS[data[1]]
    reader = _Reader(data, order, max_align)
    try:
        reader.skip(TIME_BYTES, 4)  # header.stamp
        reader.skip_string()  # header.frame_id
        episode_id = reader.string()
        step = reader.uint32()
        source = reader.string() if with_source else None
        shape = _view_shape(reader) if with_shape else None
    except ValueError:
        return None
    return StepHead(episode_id, step, source, shape)


def _view_shape(reader: _Reader) -> ViewShape:
    """An Observation's fields after ``step``: node_id, pose, heading, then the sizes and arrays."""
    reader.skip_string()  # node_id
    reader.skip(POSE_BYTES, 8)  # geometry_msgs/Pose: 7 float64
    reader.skip(8, 8)  # heading
    num_views, dim = reader.uint32(), reader.uint32()
    data_len = reader.uint32()
    reader.skip(4 * data_len, 4)  # float32[] data
    q_dim = reader.uint32()
    return ViewShape(num_views, dim, data_len, q_dim, reader.uint32())


__all__ = ["StepHead", "ViewShape", "peek_step_head"]
