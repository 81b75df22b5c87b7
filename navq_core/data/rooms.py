"""Matterport3D room labels of REVERIE viewpoints: training supervision, never a test-time input.

``rooms/viewpoint_rooms.json`` (in ``../shared/data/reverie``) gives a region code per
viewpoint of the train scans. Two things read it: the instruction generator (the room an
instruction names, navq_core.data.instructions) and the agent's auxiliary room-type head
(issue #13 item 2: GE's node outputs predict the room of every map node). Neither may read a
dev-unseen scan's labels: :func:`training_room_labels` drops the scans it is told to.

    rooms = training_room_labels("../shared/data/reverie", exclude_scans=cfg.data.dev_scans)
    rooms.targets("17DRP5sb8fy", ["", vp1, vp2])   # -> [IGNORE_INDEX, class, class]
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from navq_core.constants import IGNORE_INDEX
from navq_core.errors import NavqInputError
from navq_core.graph.loaders import read_json

ROOMS_FILE = Path("rooms/viewpoint_rooms.json")
# The room-type head's classes: every Matterport3D region code with a room meaning, in the
# file's order ('-' no label and 'Z' junk are no class: their nodes are not supervised).
ROOM_CLASSES: tuple[str, ...] = tuple("abcdefghijklmnoprstuvwxyzBCDS")
NO_ROOM_CLASS = frozenset({"-", "Z"})
_CLASS_OF = {code: k for k, code in enumerate(ROOM_CLASSES)}


def load_room_labels(data_dir: str | Path) -> dict[str, dict[str, str]]:
    """``rooms/viewpoint_rooms.json`` of a REVERIE-layout folder: scan -> viewpoint -> region code."""
    path = Path(data_dir) / ROOMS_FILE
    if not path.is_file():
        raise NavqInputError("file not found: the per-viewpoint Matterport3D room labels (not part of the REVERIE repository; "
                             "../shared/data/reverie has them, from LAD's vp2room_label.json); navq augment's room words "
                             "and the room head's targets need it", path)
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("scans"), dict):
        raise NavqInputError("expected {'labels': {...}, 'scans': {scan: {viewpoint: [code, index]}}}", path)
    out: dict[str, dict[str, str]] = {}
    for scan, vps in data["scans"].items():
        if not isinstance(vps, dict):
            raise NavqInputError(f"scan {scan}: expected {{viewpoint: [code, index]}}", path)
        out[scan] = {vp: str(v[0]) for vp, v in vps.items() if isinstance(v, list) and v}
    return out


def room_class(code: str | None) -> int:
    """The head's class of a region code; IGNORE_INDEX for no label, junk or an unknown code."""
    return _CLASS_OF.get(code, IGNORE_INDEX) if code is not None else IGNORE_INDEX


class RoomLabels:
    """Room classes per viewpoint of the scans a training run may read."""

    def __init__(self, labels: dict[str, dict[str, str]]) -> None:
        self._classes = {scan: {vp: room_class(code) for vp, code in vps.items()} for scan, vps in labels.items()}

    @property
    def scans(self) -> frozenset[str]:
        return frozenset(self._classes)

    def targets(self, scan: str, slots: Sequence[str]) -> np.ndarray:
        """(len(slots),) long room class per map slot (node id; slot 0's "" is [stop]): IGNORE_INDEX
        where the viewpoint has no class, or the scan no labels."""
        vps = self._classes.get(scan, {})
        return np.array([vps.get(node, IGNORE_INDEX) for node in slots], dtype=np.int64)


def training_room_labels(data_dir: str | Path, exclude_scans: Iterable[str] = ()) -> RoomLabels:
    """The labels of every scan but ``exclude_scans`` (a config's dev-unseen scans)."""
    excluded = set(exclude_scans)
    return RoomLabels({scan: vps for scan, vps in load_room_labels(data_dir).items() if scan not in excluded})


__all__ = ["NO_ROOM_CLASS", "ROOM_CLASSES", "ROOMS_FILE", "RoomLabels", "load_room_labels", "room_class", "training_room_labels"]
