"""SOON annotations (jsonl) as Episodes with success by radius.

Each line is one path::

    {"path_id": ..., "scan": str, "path": [viewpoints],
     "instructions": [{"full", "attr", "relation", "region", "nb_region"}],
     "bboxes": [{"image_id": vp, "obj_name": str, "target": {"center": {"heading", "elevation"}, ...}}]}

One Episode per instruction (``instr_id = f"{path_id}_{k}"``); success is the final node
within :data:`~navq_core.constants.SOON_SUCCESS_RADIUS_M` of the path end, or at an
annotated bbox viewpoint. ``bboxes`` may also be a mapping ``{image_id: bbox}`` (DUET's
preprocessed files); test files without bboxes get the path end as their goal.

Example::

    episodes = load_soon_episodes("SOON/val_unseen_house.jsonl", graph_of=dataset.graph)
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navq_core.constants import SOON_SUCCESS_RADIUS_M
from navq_core.errors import NavqInputError
from navq_core.graph.navgraph import NavGraph
from navq_core.types import Episode

logger = logging.getLogger(__name__)

SOON_START_HEADING = 1.52  # radians; DUET evaluates SOON from this fixed start heading
INSTRUCTION_PARTS = ("attr", "relation", "region", "nb_region")  # besides the "full" text


@dataclass(frozen=True)
class SoonInstruction:
    """A SOON instruction: the full text and its annotated parts."""

    full: str
    attr: str = ""
    relation: str = ""
    region: str = ""
    nb_region: str = ""


@dataclass(frozen=True)
class SoonTarget:
    """The target object as seen from one goal viewpoint (direction of its box centre)."""

    image_id: str
    heading: float
    elevation: float
    obj_name: str = ""


@dataclass(frozen=True)
class SoonEpisode:
    """A SOON episode: the Episode plus SOON's instruction parts and target boxes."""

    episode: Episode
    instruction: SoonInstruction
    targets: tuple[SoonTarget, ...]


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _read_records(path: Path) -> list[tuple[str, Any]]:
    """(where, record) pairs from a jsonl file (or a JSON list, for ``.json`` files)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise NavqInputError("file not found", path) from None
    except UnicodeDecodeError as err:
        raise NavqInputError(f"not UTF-8 text ({err})", path) from None
    if path.suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise NavqInputError(f"not valid JSON ({err})", path) from None
        if not isinstance(data, list):
            raise NavqInputError("expected a list of SOON items", path)
        return [(f"item {i}", rec) for i, rec in enumerate(data)]
    records = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            records.append((f"line {lineno}", json.loads(line)))
        except json.JSONDecodeError as err:
            raise NavqInputError(f"line {lineno}: not valid JSON ({err})", path) from None
    return records


def _text(value: Any, where: str, path: Path) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return ", ".join(value)
    raise NavqInputError(f"{where}: expected a string", path)


def _instruction(raw: Any, where: str, path: Path) -> SoonInstruction:
    if isinstance(raw, str):
        return SoonInstruction(full=raw)
    if not isinstance(raw, dict) or "full" not in raw:
        raise NavqInputError(f"{where}: an instruction must be an object with a 'full' text", path)
    parts = {k: _text(raw.get(k, ""), f"{where}.{k}", path) for k in INSTRUCTION_PARTS}
    return SoonInstruction(full=_text(raw["full"], f"{where}.full", path), **parts)


def _target(raw: Any, image_id: Any, where: str, path: Path) -> SoonTarget:
    if not isinstance(raw, dict):
        raise NavqInputError(f"{where}: a bbox must be an object", path)
    image_id = raw.get("image_id", image_id)
    if not isinstance(image_id, str):
        raise NavqInputError(f"{where}: missing 'image_id' (the goal viewpoint)", path)
    center = raw.get("target", {}).get("center") if isinstance(raw.get("target"), dict) else None
    if not isinstance(center, dict) or not _is_number(center.get("heading")) or not _is_number(center.get("elevation")):
        raise NavqInputError(f"{where}: 'target.center' must have numeric 'heading' and 'elevation'", path)
    name = raw.get("obj_name", "")
    return SoonTarget(image_id, float(center["heading"]), float(center["elevation"]), name if isinstance(name, str) else "")


def _targets(raw: Any, where: str, path: Path) -> tuple[SoonTarget, ...]:
    if raw is None:
        return ()
    if isinstance(raw, dict):  # DUET's preprocessed form: {image_id: bbox}
        return tuple(_target(b, vp, f"{where} bboxes[{vp!r}]", path) for vp, b in raw.items())
    if isinstance(raw, list):
        return tuple(_target(b, None, f"{where} bboxes[{j}]", path) for j, b in enumerate(raw))
    raise NavqInputError(f"{where}: 'bboxes' must be a list", path)


def _record_episodes(rec: Any, where: str, path: Path, graph_of: Callable[[str], NavGraph] | None) -> list[SoonEpisode]:
    if not isinstance(rec, dict):
        raise NavqInputError(f"{where}: expected an object", path)
    for key in ("path_id", "scan", "path", "instructions"):
        if key not in rec:
            raise NavqInputError(f"{where}: missing field '{key}'", path)
    path_id, scan, vps, instructions = rec["path_id"], rec["scan"], rec["path"], rec["instructions"]
    where = f"{where} (path_id {path_id})"
    if not isinstance(scan, str):
        raise NavqInputError(f"{where}: 'scan' must be a string", path)
    if not isinstance(vps, list) or not vps or not all(isinstance(v, str) for v in vps):
        raise NavqInputError(f"{where}: 'path' must be a non-empty list of viewpoint ids", path)
    if not isinstance(instructions, list):
        raise NavqInputError(f"{where}: 'instructions' must be a list", path)
    heading = rec.get("heading", SOON_START_HEADING)
    if not _is_number(heading):
        raise NavqInputError(f"{where}: 'heading' must be a finite number", path)
    targets = _targets(rec.get("bboxes"), where, path)
    goals = frozenset(t.image_id for t in targets) or frozenset([vps[-1]])
    if graph_of is not None:
        graph = graph_of(scan)
        unknown = [v for v in dict.fromkeys((*vps, *sorted(goals))) if v not in graph]
        if unknown:
            raise NavqInputError(f"{where}: viewpoints {unknown[:3]} are not in scan {scan!r}", path)
    out = []
    for k, raw in enumerate(instructions):
        instr = _instruction(raw, f"{where} instructions[{k}]", path)
        episode = Episode(
            instr_id=f"{path_id}_{k}",
            scan=scan,
            start=vps[0],
            heading=float(heading),
            instruction=instr.full,
            path=tuple(vps),
            goal_viewpoints=goals,
            target_obj_id=None,  # SOON grounds by direction (targets), not by object id
            success_radius=SOON_SUCCESS_RADIUS_M,
        )
        out.append(SoonEpisode(episode, instr, targets))
    return out


def load_soon(path: str | Path, graph_of: Callable[[str], NavGraph] | None = None) -> list[SoonEpisode]:
    """Read a SOON jsonl file: one SoonEpisode per instruction, in file order.

    Args:
        path: the jsonl file (or a JSON list when the name ends in ``.json``).
        graph_of: scan -> NavGraph (e.g. ``ReverieDataset.graph``); when given, the path
            and goal viewpoints are checked against the scan's graph.
    """
    path = Path(path)
    episodes: list[SoonEpisode] = []
    for where, rec in _read_records(path):
        episodes.extend(_record_episodes(rec, where, path, graph_of))
    counts = Counter(e.episode.instr_id for e in episodes)
    dup = sorted(i for i, c in counts.items() if c > 1)
    if dup:
        raise NavqInputError(f"duplicate instruction ids {dup[:5]}", path)
    logger.info("%s: %d SOON episodes", path.name, len(episodes))
    return episodes


def load_soon_episodes(path: str | Path, graph_of: Callable[[str], NavGraph] | None = None) -> list[Episode]:
    """The Episodes of a SOON jsonl file (see :func:`load_soon`)."""
    return [e.episode for e in load_soon(path, graph_of)]
