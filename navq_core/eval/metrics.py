"""REVERIE / SOON navigation metrics, as the official scorer defines them.

Per episode, the trajectory is every viewpoint walked through, start included:

- SR: final viewpoint in the goal viewpoints (SOON-style episodes with ``success_radius``:
  that, or NE < radius). OSR: any trajectory viewpoint would have succeeded.
- TL: the sum of the edge lengths walked. L*: shortest distance start -> path end.
- SPL = SR * L* / max(TL, L*). RGS: SR and the predicted object id is the target's.
  RGSPL = RGS * L* / max(TL, L*). NE: shortest distance final -> path end.
- goal floor: the path end's storey relative to the start, height difference / STOREY_M
  rounded (0 = within half a storey); :func:`by_floor` summarises the same-floor and the
  other-floor episodes apart.

An *invalid* trajectory (empty, not starting at the episode start, naming a viewpoint
outside the scan, or jumping between non-adjacent viewpoints) fails every metric and is
counted; staying in place (consecutive duplicates) is allowed. TL and NE are averaged over
valid trajectories only. Rates are reported as means x 100.

Predictions use the official submission format::

    [{"instr_id": str, "trajectory": [[viewpoint, heading, elevation], ...], "predObjId": int}]

Example::

    report = score_predictions(dataset.episodes("val_seen"), read_predictions("preds.json"),
                               dataset.graph, source="preds.json")
    print(format_metrics(report.metrics))
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

from navq_core.constants import STOREY_M
from navq_core.errors import NavqInputError
from navq_core.graph.loaders import read_json
from navq_core.graph.navgraph import NavGraph
from navq_core.types import Episode

logger = logging.getLogger(__name__)

PERCENT = 100.0  # success rates and SPL are reported as percentages
STEP_LEN = 3  # a trajectory step is [viewpoint, heading, elevation]
MAX_IDS_IN_ERROR = 5  # how many offending ids an error message lists

GraphLookup = Callable[[str], NavGraph] | Mapping[str, NavGraph]
ObjId = int | str | None


# ----------------------------------------------------------------------------- predictions
@dataclass(frozen=True)
class TrajectoryStep:
    """One entry of a submitted trajectory."""

    viewpoint: str
    heading: float = 0.0
    elevation: float = 0.0


@dataclass(frozen=True)
class Prediction:
    """One submitted episode: the trajectory walked and the grounded object (None: none)."""

    instr_id: str
    trajectory: tuple[TrajectoryStep, ...]
    pred_obj_id: int | None = None

    @property
    def viewpoints(self) -> tuple[str, ...]:
        return tuple(s.viewpoint for s in self.trajectory)

    @classmethod
    def from_viewpoints(cls, instr_id: str, viewpoints: Sequence[str], pred_obj_id: int | None = None) -> Prediction:
        """A prediction whose steps all look straight ahead (heading and elevation 0)."""
        obj = None if pred_obj_id is None else int(pred_obj_id)
        return cls(instr_id, tuple(TrajectoryStep(v) for v in viewpoints), obj)


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _parse_prediction(item: Any, i: int, path: Path) -> Prediction:
    where = f"entry {i}"
    if not isinstance(item, dict):
        raise NavqInputError(f"{where}: expected an object with 'instr_id', 'trajectory', 'predObjId'", path)
    for key in ("instr_id", "trajectory", "predObjId"):
        if key not in item:
            raise NavqInputError(f"{where}: missing field '{key}'", path)
    instr_id, traj, obj = item["instr_id"], item["trajectory"], item["predObjId"]
    if not isinstance(instr_id, str):
        raise NavqInputError(f"{where}: 'instr_id' must be a string, got {instr_id!r}", path)
    where = f"entry {i} (instr_id {instr_id})"
    if not isinstance(traj, list):
        raise NavqInputError(f"{where}: 'trajectory' must be a list of [viewpoint, heading, elevation]", path)
    steps = []
    for j, step in enumerate(traj):
        if (
            not isinstance(step, list) or len(step) != STEP_LEN or not isinstance(step[0], str)
            or not _is_number(step[1]) or not _is_number(step[2])
        ):
            raise NavqInputError(f"{where}: trajectory[{j}] must be [viewpoint (str), heading, elevation], got {step!r}", path)
        steps.append(TrajectoryStep(step[0], float(step[1]), float(step[2])))
    if obj is not None and (isinstance(obj, bool) or not isinstance(obj, int)):
        raise NavqInputError(f"{where}: 'predObjId' must be an integer (or null), got {obj!r}", path)
    return Prediction(instr_id, tuple(steps), obj)


def read_predictions(path: str | Path) -> list[Prediction]:
    """Read a submission file; NavqInputError naming the file and entry for any bad field."""
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, list):
        raise NavqInputError("expected a list of predictions", path)
    preds = [_parse_prediction(item, i, path) for i, item in enumerate(data)]
    seen: set[str] = set()
    dup = []
    for p in preds:
        if p.instr_id in seen:
            dup.append(p.instr_id)
        seen.add(p.instr_id)
    if dup:
        raise NavqInputError(f"duplicate instr_id values {dup[:MAX_IDS_IN_ERROR]}", path)
    return preds


def write_predictions(path: str | Path, predictions: Iterable[Prediction]) -> None:
    """Write predictions in the submission format (``predObjId`` null when none)."""
    data = [
        {
            "instr_id": p.instr_id,
            "trajectory": [[s.viewpoint, s.heading, s.elevation] for s in p.trajectory],
            "predObjId": p.pred_obj_id,
        }
        for p in predictions
    ]
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f)


# ----------------------------------------------------------------------------- scoring
@dataclass(frozen=True)
class EpisodeResult:
    """The metrics of one episode (``invalid_reason`` is empty for a valid trajectory)."""

    instr_id: str
    scan: str
    valid: bool
    invalid_reason: str
    success: bool
    oracle_success: bool
    spl: float
    rgs: bool
    rgspl: float
    tl: float | None  # metres walked; None for an invalid trajectory
    ne: float | None  # metres from the final node to the path end; None when invalid
    shortest: float  # L*: metres from the start to the path end
    steps: int  # moves between distinct consecutive viewpoints
    goal_floor: int = 0  # the path end's storey relative to the start's (0 = the same floor)


@dataclass(frozen=True)
class Metrics:
    """Summary over scored episodes: rates x 100, ``tl``/``ne`` mean metres over valid ones."""

    sr: float
    osr: float
    spl: float
    rgs: float
    rgspl: float
    tl: float | None
    ne: float | None
    n: int  # episodes scored
    invalid: int  # of which had an invalid trajectory
    missing: int = 0  # episodes of the split without a prediction (only with allow_missing)

    def as_dict(self) -> dict[str, float | int | None]:
        """The JSON summary (``navq score`` prints this)."""
        return asdict(self)


class ScoreReport(NamedTuple):
    metrics: Metrics
    episodes: list[EpisodeResult]
    missing_floors: tuple[int, ...] = ()  # goal_floor of each episode without a prediction (score_predictions' allow_missing)


def _lookup(graphs: GraphLookup) -> Callable[[str], NavGraph]:
    return graphs.__getitem__ if isinstance(graphs, Mapping) else graphs


def trajectory_error(graph: NavGraph, start: str, trajectory: Sequence[str]) -> str:
    """Why a trajectory is invalid for an episode starting at ``start`` ("" if valid)."""
    if not trajectory:
        return "empty trajectory"
    for k, vp in enumerate(trajectory):
        if vp not in graph:
            return f"step {k}: viewpoint {vp!r} is not in scan {graph.name!r}"
    if trajectory[0] != start:
        return f"starts at {trajectory[0]!r}, not at the episode start {start!r}"
    for k in range(1, len(trajectory)):
        a, b = trajectory[k - 1], trajectory[k]
        if a != b and not graph.has_edge(a, b):
            return f"step {k}: jumps from {a!r} to {b!r}, which are not adjacent"
    return ""


def _check_ground_truth(episode: Episode, graph: NavGraph) -> float:
    """L* of an episode, after checking it can be scored at all."""
    if episode.success_radius is None and not episode.goal_viewpoints:
        raise NavqInputError(
            f"episode {episode.instr_id}: no goal viewpoints (no ground truth, or no BBox file lists "
            f"object {episode.target_obj_id} as visible)"
        )
    for vp in (episode.start, episode.path[-1]):
        if vp not in graph:
            raise NavqInputError(f"episode {episode.instr_id}: viewpoint {vp!r} is not in scan {episode.scan!r}")
    shortest = graph.distance(episode.start, episode.path[-1])
    if not math.isfinite(shortest):
        raise NavqInputError(f"episode {episode.instr_id}: the path end is unreachable from the start")
    return shortest


def _reaches_goal(episode: Episode, graph: NavGraph, vp: str) -> bool:
    if vp in episode.goal_viewpoints:
        return True
    radius = episode.success_radius
    return radius is not None and graph.distance(vp, episode.path[-1]) < radius


def _path_weight(shortest: float, tl: float) -> float:
    # L* / max(TL, L*); when both are 0 the agent started on the goal and stayed: weight 1.
    longest = max(tl, shortest)
    return 1.0 if longest == 0.0 else shortest / longest


def goal_floor(episode: Episode, graph: NavGraph) -> int:
    """The storey of the episode's path end relative to its start: dz / STOREY_M rounded, halves away
    from zero (so 0 means within half a storey)."""
    dz = float(graph.position(episode.path[-1])[2] - graph.position(episode.start)[2])
    return int(math.copysign(math.floor(abs(dz) / STOREY_M + 0.5), dz))


def score_episode(episode: Episode, graph: NavGraph, trajectory: Sequence[str], pred_obj_id: ObjId = None) -> EpisodeResult:
    """The metrics of one episode for the viewpoints walked and the grounded object id."""
    shortest = _check_ground_truth(episode, graph)
    reason = trajectory_error(graph, episode.start, trajectory)
    if reason:
        return EpisodeResult(
            instr_id=episode.instr_id, scan=episode.scan, valid=False, invalid_reason=reason, success=False,
            oracle_success=False, spl=0.0, rgs=False, rgspl=0.0, tl=None, ne=None, shortest=shortest, steps=0,
            goal_floor=goal_floor(episode, graph),
        )
    moves = [(a, b) for a, b in zip(trajectory[:-1], trajectory[1:]) if a != b]
    tl = sum(graph.edge_length(a, b) for a, b in moves)
    final = trajectory[-1]
    success = _reaches_goal(episode, graph, final)
    oracle = success or any(_reaches_goal(episode, graph, vp) for vp in trajectory)
    grounded = pred_obj_id is not None and episode.target_obj_id is not None and str(pred_obj_id) == episode.target_obj_id
    rgs = success and grounded
    weight = _path_weight(shortest, tl)
    return EpisodeResult(
        instr_id=episode.instr_id,
        scan=episode.scan,
        valid=True,
        invalid_reason="",
        success=success,
        oracle_success=oracle,
        spl=weight if success else 0.0,
        rgs=rgs,
        rgspl=weight if rgs else 0.0,
        tl=tl,
        ne=graph.distance(final, episode.path[-1]),
        shortest=shortest,
        steps=len(moves),
        goal_floor=goal_floor(episode, graph),
    )


def summarize(results: Sequence[EpisodeResult], missing: int = 0) -> Metrics:
    """Means over episodes (rates x 100; TL and NE over valid trajectories only)."""
    n = len(results)
    if n == 0:
        raise NavqInputError("no episodes to score")
    valid = [r for r in results if r.valid]

    def rate(values: Iterable[float]) -> float:
        return PERCENT * sum(values) / n

    return Metrics(
        sr=rate(r.success for r in results),
        osr=rate(r.oracle_success for r in results),
        spl=rate(r.spl for r in results),
        rgs=rate(r.rgs for r in results),
        rgspl=rate(r.rgspl for r in results),
        tl=sum(r.tl for r in valid) / len(valid) if valid else None,
        ne=sum(r.ne for r in valid) / len(valid) if valid else None,
        n=n,
        invalid=n - len(valid),
        missing=missing,
    )


SAME_FLOOR, OTHER_FLOOR = "same floor", "other floor"  # by_floor's slices


def by_floor(results: Sequence[EpisodeResult], missing_floors: Sequence[int] = ()) -> dict[str, Metrics]:
    """The summary of the episodes whose goal is on the start's floor and of those whose goal is
    on another (goal_floor != 0), each counting the episodes of its floor that have no prediction
    (``missing_floors``: their goal floors); a slice without episodes is left out."""
    same = lambda floor: floor == 0  # noqa: E731
    slices = {SAME_FLOOR: (True, [r for r in results if same(r.goal_floor)]), OTHER_FLOOR: (False, [r for r in results if not same(r.goal_floor)])}
    return {name: summarize(rs, sum(1 for f in missing_floors if same(f) == want)) for name, (want, rs) in slices.items() if rs}


def format_floor_slices(slices: Mapping[str, Metrics]) -> str:
    """format_metrics of each slice under its name."""
    return "\n".join(f"{name}:\n{format_metrics(m)}" for name, m in slices.items())


def score_results(
    results: Iterable[tuple[Episode, Sequence[str], ObjId]], graphs: GraphLookup, missing: int = 0
) -> ScoreReport:
    """Score in-process results: (episode, viewpoints walked, predicted object id) triples.

    ``graphs`` maps a scan to its NavGraph (a mapping, or a callable such as
    ``ReverieDataset.graph``); its cached shortest paths give L* and NE.
    """
    graph_of = _lookup(graphs)
    scored = [score_episode(ep, graph_of(ep.scan), traj, obj) for ep, traj, obj in results]
    invalid = [r for r in scored if not r.valid]
    if invalid:
        first = invalid[0]
        logger.warning(
            "%d of %d trajectories are invalid (first: %s: %s)", len(invalid), len(scored), first.instr_id, first.invalid_reason
        )
    return ScoreReport(summarize(scored, missing), scored)


def score_predictions(
    episodes: Sequence[Episode],
    predictions: Sequence[Prediction],
    graphs: GraphLookup,
    *,
    source: str | Path | None = None,
    allow_missing: bool = False,
) -> ScoreReport:
    """Score submitted predictions against a split's episodes.

    Every prediction must name an episode of the split (NavqInputError naming ``source``
    and a few ids otherwise); every episode needs a prediction unless ``allow_missing``,
    in which case the metrics cover the predicted episodes and ``missing`` counts the rest.
    """
    by_id = {p.instr_id: p for p in predictions}
    if len(by_id) != len(predictions):
        raise NavqInputError("duplicate instr_id values in predictions", source)
    known = {e.instr_id for e in episodes}
    unknown = [p.instr_id for p in predictions if p.instr_id not in known]
    if unknown:
        raise NavqInputError(
            f"{len(unknown)} instr_id values are not episodes of this split, e.g. {unknown[:MAX_IDS_IN_ERROR]}", source
        )
    missing = [e.instr_id for e in episodes if e.instr_id not in by_id]
    if missing and not allow_missing:
        raise NavqInputError(
            f"no predictions for {len(missing)} of {len(episodes)} episodes, e.g. {missing[:MAX_IDS_IN_ERROR]} "
            "(--allow-missing scores the episodes it has and counts the rest as missing)", source
        )
    triples = [(e, by_id[e.instr_id].viewpoints, by_id[e.instr_id].pred_obj_id) for e in episodes if e.instr_id in by_id]
    report = score_results(triples, graphs, missing=len(missing))
    graph_of = _lookup(graphs)
    floors = tuple(goal_floor(e, graph_of(e.scan)) for e in episodes if e.instr_id not in by_id)
    return report._replace(missing_floors=floors)


def write_episode_results(path: str | Path, results: Iterable[EpisodeResult]) -> None:
    """Write per-episode metrics as a JSON list (one object per episode)."""
    with open(path, "w", encoding="utf-8") as f:
        json.dump([asdict(r) for r in results], f, indent=1)


def format_metrics(m: Metrics) -> str:
    """A small human-readable table of the summary."""
    tl = "-" if m.tl is None else f"{m.tl:.2f}"
    ne = "-" if m.ne is None else f"{m.ne:.2f}"
    header = (
        f"{'n':>6} {'invalid':>7} {'missing':>7} {'SR':>6} {'OSR':>6} {'SPL':>6} "
        f"{'RGS':>6} {'RGSPL':>6} {'TL(m)':>6} {'NE(m)':>6}"
    )
    row = (
        f"{m.n:>6} {m.invalid:>7} {m.missing:>7} {m.sr:>6.2f} {m.osr:>6.2f} {m.spl:>6.2f} "
        f"{m.rgs:>6.2f} {m.rgspl:>6.2f} {tl:>6} {ne:>6}"
    )
    return f"{header}\n{row}"
