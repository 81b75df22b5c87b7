"""Rerun recordings of navigation episodes: the graph, the agent's walk and its scores.

:class:`EpisodeRecorder` writes one ``.rrd`` file through its own
:class:`rerun.RecordingStream` (never the global one, and never a viewer or a port), so
several recorders and tests can run in one process. It is plain Python: the ROS demo
driver and ``navq eval --rrd`` feed it the same small dataclasses::

    with EpisodeRecorder(Path("demo.rrd")) as rec:
        rec.begin_episode(EpisodeInfo(0, "1_2_0", "scanA", "go to the sink", "vp0", {"vp5"}, graph, "17"))
        rec.log_step(StepInfo(0, "vp0", ["vp0"], {"vp0"}, {"vp1", "vp2"},
                              [CandidateScore("vp1", fused=2.3, ge=1.1, le=0.9, fe=0.3)],
                              chosen="vp1", fusion_weights=FusionWeights(0.3, 0.3, 0.4)))
        rec.end_episode(EpisodeSummary(success=True, spl=0.8, rgs=False, trajectory_length=4.2, stopped=True))

View it with ``rerun demo.rrd`` (the recording carries its blueprint).

Timelines: ``episode`` (the episode index), ``step`` (a tick that grows over the whole
recording: one per begin/step/end call, so playing ``step`` walks through the episodes
one after the other; the per-episode step number is in the decision text), one timeline
per episode, ``episode_007`` (0 at its begin, then one tick per step: select it and the
views show that episode alone), and ``ros_time`` (ROS stamps, only on the steps that
carry one).

Labels: only the start, the current node, the candidates (``#i id fused``, ``i`` the bar
index) and the goals are labelled in the 3D view (``show_node_labels`` labels every node).

Scores: a ``-inf`` score is a masked candidate (DUET masks logits with ``-inf``; LE scores
only neighbours): drawn as a 0 bar and counted in the decision text, which stays INFO. A
NaN or ``+inf`` score, or a missing (``None``) one where other candidates have that
branch, is drawn as 0 too and makes the step's text WARN (and logs a warning); everything
else (fusion weights, metrics, node ids, step order) is validated and rejected with a
:class:`ValueError`, :class:`TypeError` or, for calls out of order, :class:`RuntimeError`.
"""

from __future__ import annotations

import logging
import math
import threading
import uuid
from collections.abc import Iterable, Sequence, Set
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from navq_core.graph.navgraph import NavGraph

if TYPE_CHECKING:
    from navq_core.eval.metrics import EpisodeResult
    from navq_core.types import Episode

logger = logging.getLogger(__name__)

# ----------------------------------------------------------------------------- timelines
TIMELINE_EPISODE = "episode"
TIMELINE_STEP = "step"
TIMELINE_ROS = "ros_time"
TIMELINE_OF_EPISODE = "episode_{:03d}"  # one per episode: 0 at begin_episode, then one per log_step
RosTimeKind = Literal["timestamp", "duration"]


# ----------------------------------------------------------------------------- entity paths
class Paths:
    """Every entity path the recorder writes (one place; the blueprint uses the same)."""

    WORLD = "world"
    NODES = "world/graph/nodes"  # Points3D: every node, coloured by state at each step
    EDGES = "world/graph/edges"  # LineStrips3D: one 2-point strip per undirected edge
    GOALS = "world/graph/goals"  # Points3D: goal viewpoints, large and translucent
    START = "world/graph/start"  # Points3D
    AGENT = "world/agent"  # per-step entities below; cleared when an episode begins
    TRAJECTORY = "world/agent/trajectory"  # LineStrips3D: the walk so far
    CURRENT = "world/agent/current"  # Points3D
    CANDIDATES = "world/agent/candidates"  # Points3D labelled "#i id fused" (bar index i)
    CHOSEN = "world/agent/chosen"  # Points3D, unlabelled: it is a candidate (cleared on stop)
    DECISION = "world/agent/decision"  # Arrows3D current -> chosen (cleared on stop)

    SCORES = "scores"
    BARS = "scores/bars"  # BarCharts, one bar per candidate in candidate order
    BAR_FUSED = "scores/bars/fused"
    BAR_GE = "scores/bars/ge"
    BAR_LE = "scores/bars/le"
    BAR_FE = "scores/bars/fe"
    FUSION_WEIGHTS = "scores/fusion_weights"  # Scalars .../ge, .../le, .../fe
    HISTORY_ONLY = "scores/history_only"  # Scalars 0/1
    EPISODE_METRICS = "scores/episode"  # Scalars .../success, .../spl, .../rgs, .../trajectory_length

    TEXT = "text"
    INSTRUCTION = "text/instruction"  # TextLog
    DECISIONS = "text/decisions"  # TextLog, one line per step
    CANDIDATE_IDS = "text/candidates"  # TextLog "#0 vp3 | #1 vp7 ...": reads the bars
    SUMMARY = "text/summary"  # TextLog, one line per episode


FUSION_BRANCHES = ("ge", "le", "fe")
EPISODE_METRICS_SHOWN = ("success", "spl", "rgs")  # in [0, 1]: one plot; TL is logged too

# ----------------------------------------------------------------------------- style
Rgb = tuple[int, int, int]
COLOR_UNSEEN: Rgb = (140, 140, 140)  # not on the agent's map yet
COLOR_FRONTIER: Rgb = (255, 165, 0)  # on the map, not visited: the global candidates
COLOR_VISITED: Rgb = (66, 135, 245)
COLOR_GOAL: Rgb = (46, 204, 113)
COLOR_START: Rgb = (155, 89, 182)
COLOR_CURRENT: Rgb = (231, 76, 60)
COLOR_CHOSEN: Rgb = (255, 0, 255)
COLOR_EDGE: Rgb = (110, 110, 110)
COLOR_TRAJECTORY: Rgb = COLOR_CURRENT
GOAL_MARKER_ALPHA = 90  # goal markers are drawn around the nodes: keep them see-through
BRANCH_COLORS: dict[str, Rgb] = {
    "fused": (230, 230, 230),
    "ge": (66, 135, 245),
    "le": (46, 204, 113),
    "fe": (255, 165, 0),
}
# Radii in scene units (metres: MP3D viewpoints are ~2 m apart).
RADIUS_NODE = 0.08
RADIUS_CURRENT = 0.2
RADIUS_GOAL_MARKER = 0.3
RADIUS_START = 0.16
RADIUS_CANDIDATE = 0.12
RADIUS_CHOSEN = 0.22
RADIUS_EDGE = 0.015
RADIUS_TRAJECTORY = 0.05
RADIUS_ARROW = 0.04


# ----------------------------------------------------------------------------- inputs
def _as_float(value: object, what: str) -> float:
    try:
        return float(value)  # type: ignore[arg-type]  # numpy / torch scalars convert too
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a number, got {value!r}") from None


def _as_optional_float(value: object, what: str) -> float | None:
    return None if value is None else _as_float(value, what)


def _as_ids(values: Iterable[object], what: str) -> tuple[str, ...]:
    if isinstance(values, str):
        raise TypeError(f"{what} must be a collection of node ids, not the string {values!r}")
    ids = tuple(values)
    bad = [v for v in ids if not isinstance(v, str) or not v]
    if bad:
        raise TypeError(f"{what} must hold non-empty string node ids, got {bad[:3]!r}")
    return ids


def _as_index(value: object, what: str) -> int:
    """A non-negative int (numpy ints too; bools are not indices)."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 0:
        raise ValueError(f"{what} must be an int >= 0, got {value!r}")
    return int(value)


def _require_finite(value: float, what: str) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value}")


@dataclass(frozen=True)
class EpisodeInfo:
    """What an episode starts with; its ``graph`` is drawn once per episode."""

    episode_index: int  # the ``episode`` timeline value; unique within a recording
    instr_id: str
    scan: str
    instruction: str
    start: str
    goal_viewpoints: Set[str]  # stored as a frozenset
    graph: NavGraph
    target_obj_id: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "episode_index", _as_index(self.episode_index, "episode_index"))
        if not isinstance(self.graph, NavGraph):
            raise TypeError(f"graph must be a NavGraph, got {type(self.graph).__name__}")
        object.__setattr__(self, "start", _as_ids([self.start], "start")[0])
        object.__setattr__(self, "goal_viewpoints", frozenset(_as_ids(self.goal_viewpoints, "goal_viewpoints")))
        if self.target_obj_id is not None:
            object.__setattr__(self, "target_obj_id", str(self.target_obj_id))

    @classmethod
    def from_episode(cls, episode_index: int, episode: Episode, graph: NavGraph) -> EpisodeInfo:
        """Build it from a dataset :class:`navq_core.types.Episode` and its scan graph."""
        return cls(
            episode_index=episode_index,
            instr_id=episode.instr_id,
            scan=episode.scan,
            instruction=episode.instruction,
            start=episode.start,
            goal_viewpoints=episode.goal_viewpoints,
            graph=graph,
            target_obj_id=episode.target_obj_id,
        )


@dataclass(frozen=True)
class CandidateScore:
    """The scores of one candidate node; ``fe`` is None without a future branch."""

    node_id: str
    fused: float
    ge: float
    le: float
    fe: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "node_id", _as_ids([self.node_id], "candidate node_id")[0])
        for name in ("fused", "ge", "le"):
            object.__setattr__(self, name, _as_float(getattr(self, name), f"candidate {self.node_id} {name}"))
        object.__setattr__(self, "fe", _as_optional_float(self.fe, f"candidate {self.node_id} fe"))

    def score(self, branch: str) -> float | None:
        """The score of a branch: ``fused``, ``ge``, ``le`` or ``fe``."""
        return getattr(self, branch)


class FusionWeights(NamedTuple):
    """The fusion softmax's weights of the GE, LE and FE logits at one step."""

    ge: float
    le: float
    fe: float


@dataclass(frozen=True)
class StepInfo:
    """One decision. ``trajectory`` ends at ``node_id``; ``chosen`` None means stop.

    Sequences and sets are stored as tuples and frozensets; ``candidates`` keep their
    order (the bar order of every chart).
    """

    step: int  # the decision index within the episode: >= 0, strictly increasing
    node_id: str
    trajectory: Sequence[str]
    visited: Set[str]
    frontier: Set[str]
    candidates: Sequence[CandidateScore]
    chosen: str | None = None
    grounded_obj_id: str | None = None
    fusion_weights: FusionWeights | None = None
    history_only: bool = False
    ros_time_ns: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "step", _as_index(self.step, "step"))
        object.__setattr__(self, "node_id", _as_ids([self.node_id], "node_id")[0])
        trajectory = _as_ids(self.trajectory, "trajectory")
        if not trajectory or trajectory[-1] != self.node_id:
            tail = list(trajectory[-3:])
            raise ValueError(f"step {self.step}: trajectory must end at the current node {self.node_id!r}, got ...{tail}")
        object.__setattr__(self, "trajectory", trajectory)
        object.__setattr__(self, "visited", frozenset(_as_ids(self.visited, "visited")))
        object.__setattr__(self, "frontier", frozenset(_as_ids(self.frontier, "frontier")))
        self._normalise_candidates()
        if self.chosen is not None:
            object.__setattr__(self, "chosen", _as_ids([self.chosen], "chosen")[0])
        if self.grounded_obj_id is not None:
            object.__setattr__(self, "grounded_obj_id", str(self.grounded_obj_id))
        self._normalise_weights()
        if self.ros_time_ns is not None:
            if not isinstance(self.ros_time_ns, (int, np.integer)) or isinstance(self.ros_time_ns, bool):
                raise TypeError(f"ros_time_ns must be an int (nanoseconds), got {self.ros_time_ns!r}")
            object.__setattr__(self, "ros_time_ns", int(self.ros_time_ns))

    def _normalise_candidates(self) -> None:
        candidates = tuple(self.candidates)
        bad = [c for c in candidates if not isinstance(c, CandidateScore)]
        if bad:
            raise TypeError(f"candidates must be CandidateScore objects, got {type(bad[0]).__name__}")
        ids = [c.node_id for c in candidates]
        if len(set(ids)) != len(ids):
            raise ValueError(f"step {self.step}: duplicate candidate ids {sorted({i for i in ids if ids.count(i) > 1})}")
        object.__setattr__(self, "candidates", candidates)

    def _normalise_weights(self) -> None:
        if self.fusion_weights is None:
            return
        values = tuple(self.fusion_weights)
        if len(values) != len(FUSION_BRANCHES):
            raise ValueError(f"fusion_weights must be (w_ge, w_le, w_fe), got {values!r}")
        weights = FusionWeights(*(_as_float(v, f"fusion weight {b}") for v, b in zip(values, FUSION_BRANCHES)))
        for b, v in zip(FUSION_BRANCHES, weights):
            _require_finite(v, f"fusion weight {b}")
        object.__setattr__(self, "fusion_weights", weights)

    def candidate(self, node_id: str) -> CandidateScore | None:
        return next((c for c in self.candidates if c.node_id == node_id), None)


@dataclass(frozen=True)
class EpisodeSummary:
    """How an episode ended (the metrics of :func:`navq_core.eval.score_episode`)."""

    success: bool
    spl: float
    rgs: bool
    trajectory_length: float  # metres walked
    stopped: bool  # the agent chose stop (False: the step budget ran out)

    def __post_init__(self) -> None:
        spl = _as_float(self.spl, "spl")
        if not 0.0 <= spl <= 1.0:
            raise ValueError(f"spl must be in [0, 1], got {spl}")
        length = _as_float(self.trajectory_length, "trajectory_length")
        if not (math.isfinite(length) and length >= 0.0):
            raise ValueError(f"trajectory_length must be finite and >= 0, got {length}")
        object.__setattr__(self, "spl", spl)
        object.__setattr__(self, "trajectory_length", length)
        for name in ("success", "rgs", "stopped"):
            object.__setattr__(self, name, bool(getattr(self, name)))

    @classmethod
    def from_result(cls, result: EpisodeResult, stopped: bool) -> EpisodeSummary:
        """Build it from a scored :class:`navq_core.eval.EpisodeResult` (TL 0 when invalid)."""
        length = result.tl or 0.0
        return cls(success=result.success, spl=result.spl, rgs=result.rgs, trajectory_length=length, stopped=stopped)


# ----------------------------------------------------------------------------- blueprint
def default_blueprint() -> rrb.Blueprint:
    """3D graph view and decision log | score bar charts | fusion weights, metrics, candidate ids."""
    bars = [
        rrb.BarChartView(origin=f"{Paths.BARS}/{branch}", name=title)
        for branch, title in (
            ("fused", "fused score"),
            ("ge", "GE (global)"),
            ("le", "LE (local)"),
            ("fe", "FE (future)"),
        )
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin=Paths.WORLD, name="graph"),
                rrb.TextLogView(
                    origin=Paths.TEXT, contents=[f"+ {Paths.TEXT}/**", f"- {Paths.CANDIDATE_IDS}"], name="decisions"
                ),
                row_shares=[3, 1],
            ),
            rrb.Vertical(*bars, name="candidate scores"),
            rrb.Vertical(
                rrb.TimeSeriesView(
                    origin=Paths.SCORES,
                    contents=[f"+ {Paths.FUSION_WEIGHTS}/**", f"+ {Paths.HISTORY_ONLY}"],
                    name="fusion weights",
                ),
                rrb.TimeSeriesView(
                    origin=Paths.EPISODE_METRICS,
                    contents=[f"+ {Paths.EPISODE_METRICS}/{m}" for m in EPISODE_METRICS_SHOWN],
                    name="episode metrics",
                ),
                rrb.TextLogView(origin=Paths.CANDIDATE_IDS, name="candidate ids (bar order)"),
            ),
            column_shares=[3, 2, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE_STEP),
    )


# ----------------------------------------------------------------------------- recorder
class BarCounts(NamedTuple):
    """The scores of a step drawn as 0 bars: masked (``-inf``, normal) and invalid (NaN, ``+inf``, missing)."""

    masked: int = 0
    invalid: int = 0

    def __add__(self, other: tuple) -> BarCounts:  # type: ignore[override]
        return BarCounts(self.masked + other[0], self.invalid + other[1])


def _bar_values(candidates: Sequence[CandidateScore], branch: str) -> tuple[np.ndarray, BarCounts]:
    """(C,) bar heights of a branch (0 where not finite) and how many were masked / invalid."""
    raw = np.array([np.nan if (s := c.score(branch)) is None else s for c in candidates], dtype=np.float64)
    masked = np.isneginf(raw)
    invalid = ~np.isfinite(raw) & ~masked
    return np.where(masked | invalid, 0.0, raw), BarCounts(int(masked.sum()), int(invalid.sum()))


def _undirected_edges(graph: NavGraph) -> np.ndarray:
    """(E, 2) node index pairs, one per undirected edge (a directed-only edge counts once)."""
    e = graph.edges
    if len(e.src) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = np.sort(np.stack([e.src, e.dst], axis=1), axis=1)
    return np.unique(pairs, axis=0)


class EpisodeRecorder:
    """Writes navigation episodes to an ``.rrd`` file (see the module docstring).

    Calls go ``begin_episode``, ``log_step`` ..., ``end_episode``, repeated, then
    ``close`` (or use it as a context manager). Thread-safe: calls are serialised and
    every call sets its own timeline values (Rerun's time context is per thread).

    Args:
        path: the ``.rrd`` file to write (its folder is created).
        app_id: the Rerun application id (the viewer keys blueprints on it).
        show_node_labels: label every node in the 3D view (default: only start, current, candidates, goals).
        ros_time: how ``StepInfo.ros_time_ns`` is shown: ``"timestamp"`` (ns since the
            epoch, ROS wall time) or ``"duration"`` (simulated time starting near 0).
    """

    def __init__(
        self,
        path: str | Path,
        app_id: str = "navq",
        *,
        show_node_labels: bool = False,
        ros_time: RosTimeKind = "timestamp",
    ) -> None:
        if ros_time not in ("timestamp", "duration"):
            raise ValueError(f"ros_time must be 'timestamp' or 'duration', got {ros_time!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._show_labels = show_node_labels
        self._ros_time_kind = ros_time
        self._lock = threading.Lock()
        self._tick = 0
        self._episode_tick = 0  # the open episode's own timeline
        self._episode: EpisodeInfo | None = None
        self._last_step: int | None = None
        self._used_indices: set[int] = set()
        self._closed = False
        self._rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4())
        self._rec.save(self.path)
        self._rec.send_blueprint(default_blueprint())
        self._log_series_styles()
        logger.info("recording navigation episodes to %s", self.path)

    # ------------------------------------------------------------------ public verbs
    def begin_episode(self, info: EpisodeInfo) -> None:
        """Draw the episode's graph, goals and start, and log its instruction.

        Raises:
            RuntimeError: an episode is still open, or the recorder is closed.
            ValueError: the start or a goal is not in the graph, or the index was used.
        """
        with self._lock:
            self._check_open()
            if self._episode is not None:
                open_index = self._episode.episode_index
                raise RuntimeError(f"begin_episode: episode {open_index} is still open (call end_episode first)")
            self._check_nodes(info.graph, [info.start, *sorted(info.goal_viewpoints)], "episode start/goals")
            if info.episode_index in self._used_indices:
                raise ValueError(f"begin_episode: episode_index {info.episode_index} was already recorded")
            self._used_indices.add(info.episode_index)
            self._episode, self._last_step, self._episode_tick = info, None, 0
            self._set_time(info.episode_index, None, self._episode_tick)
            self._rec.log(Paths.AGENT, rr.Clear(recursive=True))
            self._rec.log(Paths.BARS, rr.Clear(recursive=True))
            self._log_graph(info)
            self._rec.log(Paths.INSTRUCTION, rr.TextLog(self._instruction_text(info), level=rr.TextLogLevel.INFO))

    def log_step(self, step: StepInfo) -> None:
        """Log one decision: node states, walk, candidates, scores, weights and text.

        Raises:
            RuntimeError: no episode is open, or the recorder is closed.
            ValueError: a node id is not in the episode's graph, or ``step`` did not increase.
        """
        with self._lock:
            info = self._require_episode("log_step")
            if self._last_step is not None and step.step <= self._last_step:
                raise ValueError(f"log_step: step {step.step} does not follow step {self._last_step}")
            self._check_step_nodes(info.graph, step)
            self._last_step = step.step
            self._episode_tick += 1
            self._set_time(info.episode_index, step.ros_time_ns, self._episode_tick)
            self._log_node_states(info, step)
            self._log_agent(info.graph, step)
            counts = self._log_scores(step)
            self._log_decision_text(info, step, counts)

    def end_episode(self, summary: EpisodeSummary) -> None:
        """Log the episode's outcome (text and metric scalars) and close the episode.

        Raises:
            RuntimeError: no episode is open, or the recorder is closed.
        """
        with self._lock:
            info = self._require_episode("end_episode")
            self._episode_tick += 1
            self._set_time(info.episode_index, None, self._episode_tick)
            values = {
                "success": float(summary.success),
                "spl": summary.spl,
                "rgs": float(summary.rgs),
                "trajectory_length": summary.trajectory_length,
            }
            for name, value in values.items():
                self._rec.log(f"{Paths.EPISODE_METRICS}/{name}", rr.Scalars(value))
            self._rec.log(Paths.SUMMARY, rr.TextLog(self._summary_text(info, summary), level=rr.TextLogLevel.INFO))
            self._episode = None

    def close(self) -> None:
        """Flush and close the file (idempotent). An open episode is left without a summary."""
        with self._lock:
            if self._closed:
                return
            if self._episode is not None:
                logger.warning("closing %s with episode %d still open", self.path, self._episode.episode_index)
            self._rec.flush()
            self._rec.disconnect()
            self._closed = True
            logger.info("wrote %s", self.path)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # ------------------------------------------------------------------ checks
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"recorder for {self.path} is closed")

    def _require_episode(self, verb: str) -> EpisodeInfo:
        self._check_open()
        if self._episode is None:
            raise RuntimeError(f"{verb} called with no open episode: call begin_episode first")
        return self._episode

    @staticmethod
    def _check_nodes(graph: NavGraph, ids: Iterable[str], what: str) -> None:
        unknown = sorted({i for i in ids if i not in graph})
        if unknown:
            raise ValueError(f"{what}: node ids not in graph {graph.name!r}: {unknown[:5]}")

    def _check_step_nodes(self, graph: NavGraph, step: StepInfo) -> None:
        ids = [*step.trajectory, *step.visited, *step.frontier, *(c.node_id for c in step.candidates)]
        if step.chosen is not None:
            ids.append(step.chosen)
        self._check_nodes(graph, ids, f"step {step.step}")
        if step.chosen is not None and step.candidates and step.candidate(step.chosen) is None:
            logger.warning("step %d: chosen node %s is not among the candidates", step.step, step.chosen)

    # ------------------------------------------------------------------ timelines
    def _set_time(self, episode_index: int, ros_time_ns: int | None, episode_tick: int) -> None:
        """Advance the tick and set every timeline afresh (no stale ros_time, no other episode's timeline)."""
        self._tick += 1
        self._rec.reset_time()
        self._rec.set_time(TIMELINE_EPISODE, sequence=episode_index)
        self._rec.set_time(TIMELINE_STEP, sequence=self._tick)
        self._rec.set_time(TIMELINE_OF_EPISODE.format(episode_index), sequence=episode_tick)
        if ros_time_ns is None:
            return
        if self._ros_time_kind == "timestamp":
            self._rec.set_time(TIMELINE_ROS, timestamp=np.datetime64(ros_time_ns, "ns"))
        else:
            self._rec.set_time(TIMELINE_ROS, duration=np.timedelta64(ros_time_ns, "ns"))

    # ------------------------------------------------------------------ logging pieces
    def _log_series_styles(self) -> None:
        """Static names and colours of the time series."""
        for branch in FUSION_BRANCHES:
            style = rr.SeriesLines(names=f"w_{branch}", colors=[BRANCH_COLORS[branch]])
            self._rec.log(f"{Paths.FUSION_WEIGHTS}/{branch}", style, static=True)
        self._rec.log(Paths.HISTORY_ONLY, rr.SeriesLines(names="history only", colors=[COLOR_UNSEEN]), static=True)
        for name in (*EPISODE_METRICS_SHOWN, "trajectory_length"):
            self._rec.log(f"{Paths.EPISODE_METRICS}/{name}", rr.SeriesPoints(names=name, markers="circle"), static=True)

    def _log_graph(self, info: EpisodeInfo) -> None:
        graph = info.graph
        colors = np.tile(np.array(COLOR_UNSEEN, dtype=np.uint8), (len(graph), 1))
        self._rec.log(
            Paths.NODES,
            rr.Points3D(
                graph.positions,
                colors=colors,
                radii=np.full(len(graph), RADIUS_NODE, dtype=np.float32),
                labels=list(graph.ids) if self._show_labels else None,  # the labelled few are below and in world/agent
                show_labels=True if self._show_labels else None,
            ),
        )
        strips = graph.positions[_undirected_edges(graph)]  # (E, 2, 3)
        self._rec.log(Paths.EDGES, rr.LineStrips3D(strips, colors=[COLOR_EDGE], radii=RADIUS_EDGE))
        goals = sorted(info.goal_viewpoints)
        goal_label = "goal" if info.target_obj_id is None else f"goal (object {info.target_obj_id})"
        self._rec.log(
            Paths.GOALS,
            rr.Points3D(
                graph.positions[[graph.idx(g) for g in goals]].reshape(-1, 3),
                colors=[(*COLOR_GOAL, GOAL_MARKER_ALPHA)],
                radii=RADIUS_GOAL_MARKER,
                labels=[goal_label] * len(goals),
                show_labels=True,
            ),
        )
        start = rr.Points3D([graph.position(info.start)], colors=[COLOR_START], radii=RADIUS_START, labels=["start"],
                            show_labels=True)
        self._rec.log(Paths.START, start)

    def _log_node_states(self, info: EpisodeInfo, step: StepInfo) -> None:
        """Recolour every node (a partial update: positions and labels stay)."""
        graph = info.graph
        colors = np.tile(np.array(COLOR_UNSEEN, dtype=np.uint8), (len(graph), 1))
        radii = np.full(len(graph), RADIUS_NODE, dtype=np.float32)
        # Later layers win: current > goal > visited > frontier > unseen.
        layers = ((step.frontier, COLOR_FRONTIER), (step.visited, COLOR_VISITED), (info.goal_viewpoints, COLOR_GOAL))
        for ids, color in layers:
            colors[[graph.idx(n) for n in ids]] = color
        current = graph.idx(step.node_id)
        colors[current], radii[current] = COLOR_CURRENT, RADIUS_CURRENT
        self._rec.log(Paths.NODES, rr.Points3D.from_fields(colors=colors, radii=radii))

    def _log_agent(self, graph: NavGraph, step: StepInfo) -> None:
        here = graph.position(step.node_id)
        walk = graph.positions[[graph.idx(n) for n in step.trajectory]]  # (T, 3)
        self._rec.log(Paths.TRAJECTORY, rr.LineStrips3D([walk], colors=[COLOR_TRAJECTORY], radii=RADIUS_TRAJECTORY))
        current = rr.Points3D([here], colors=[COLOR_CURRENT], radii=RADIUS_CURRENT, labels=[step.node_id], show_labels=True)
        self._rec.log(Paths.CURRENT, current)
        if step.candidates:
            cand = graph.positions[[graph.idx(c.node_id) for c in step.candidates]]  # (C, 3)
            labels = [f"#{i} {c.node_id} {c.fused:.2f}" for i, c in enumerate(step.candidates)]
            points = rr.Points3D(cand, colors=[COLOR_FRONTIER], radii=RADIUS_CANDIDATE, labels=labels, show_labels=True)
            self._rec.log(Paths.CANDIDATES, points)
        else:
            self._rec.log(Paths.CANDIDATES, rr.Clear(recursive=False))
        if step.chosen is None or step.chosen == step.node_id:
            self._rec.log(Paths.CHOSEN, rr.Clear(recursive=False))
            self._rec.log(Paths.DECISION, rr.Clear(recursive=False))
            return
        target = graph.position(step.chosen)
        self._rec.log(Paths.CHOSEN, rr.Points3D([target], colors=[COLOR_CHOSEN], radii=RADIUS_CHOSEN))
        arrow = rr.Arrows3D(origins=[here], vectors=[target - here], colors=[COLOR_CHOSEN], radii=RADIUS_ARROW)
        self._rec.log(Paths.DECISION, arrow)

    def _log_scores(self, step: StepInfo) -> BarCounts:
        """Bar charts, fusion weights and the history-only flag; returns the 0-drawn bar counts."""
        counts = BarCounts()
        for branch, path in (("fused", Paths.BAR_FUSED), ("ge", Paths.BAR_GE), ("le", Paths.BAR_LE), ("fe", Paths.BAR_FE)):
            if not step.candidates or (branch == "fe" and all(c.fe is None for c in step.candidates)):
                self._rec.log(path, rr.Clear(recursive=False))  # no such branch at this step
                continue
            values, drawn_0 = _bar_values(step.candidates, branch)
            counts += drawn_0
            self._rec.log(path, rr.BarChart(values, color=BRANCH_COLORS[branch]))
        ids = " | ".join(f"#{i} {c.node_id}" for i, c in enumerate(step.candidates)) or "(no candidates)"
        self._rec.log(Paths.CANDIDATE_IDS, rr.TextLog(f"step {step.step}: {ids}", level=rr.TextLogLevel.DEBUG))
        if step.fusion_weights is not None:
            for branch, weight in zip(FUSION_BRANCHES, step.fusion_weights):
                self._rec.log(f"{Paths.FUSION_WEIGHTS}/{branch}", rr.Scalars(weight))
        self._rec.log(Paths.HISTORY_ONLY, rr.Scalars(float(step.history_only)))
        if counts.invalid:
            logger.warning("step %d: %d NaN, +inf or missing candidate scores drawn as 0", step.step, counts.invalid)
        return counts

    def _log_decision_text(self, info: EpisodeInfo, step: StepInfo, counts: BarCounts) -> None:
        text = f"ep {info.episode_index} step {step.step}: {self._decision_phrase(step)}"
        if step.history_only:
            text += " [history only]"
        drawn_0 = [f"{n} {what}" for n, what in ((counts.masked, "masked"), (counts.invalid, "NaN/+inf/missing")) if n]
        if drawn_0:
            text += f" ({', '.join(drawn_0)} scores drawn as 0)"
        level = rr.TextLogLevel.WARN if counts.invalid else rr.TextLogLevel.INFO  # masking is normal
        self._rec.log(Paths.DECISIONS, rr.TextLog(text, level=level))

    # ------------------------------------------------------------------ text
    @staticmethod
    def _decision_phrase(step: StepInfo) -> str:
        if step.chosen is None:
            obj = "no object" if step.grounded_obj_id is None else f"object {step.grounded_obj_id}"
            return f"stop at {step.node_id}, {obj}"
        details = []
        cand = step.candidate(step.chosen)
        if cand is not None:
            details.append(f"fused {cand.fused:.2f}")
        if step.fusion_weights is not None:
            details.append(f"FE weight {step.fusion_weights.fe:.2f}")
        return f"go to {step.chosen}" + (f" ({', '.join(details)})" if details else "")

    @staticmethod
    def _instruction_text(info: EpisodeInfo) -> str:
        target = "" if info.target_obj_id is None else f", target object {info.target_obj_id}"
        return f"ep {info.episode_index} [{info.instr_id}, scan {info.scan}{target}]: {info.instruction}"

    @staticmethod
    def _summary_text(info: EpisodeInfo, summary: EpisodeSummary) -> str:
        outcome = "success" if summary.success else "failure"
        ending = "stopped" if summary.stopped else "step budget spent"
        return (
            f"ep {info.episode_index} [{info.instr_id}]: {outcome}, SPL {summary.spl:.2f}, RGS {int(summary.rgs)}, "
            f"TL {summary.trajectory_length:.2f} m, {ending}"
        )
