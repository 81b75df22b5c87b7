"""Messages <-> navq_core types, with the validation every subscriber relies on.

An Observation message is exactly a :class:`navq_core.agent.inputs.StepInput` (plus the
objects' names); a QFeatures message is the (C, Dq) array of
:meth:`navq_core.agent.qsource.ModelQSource.predict` labelled by candidate id. Angles and
positions travel as float64 and features as float32, so a round trip is exact and the
nodes decide exactly like the in-process evaluator.

Every ``*_from_msg`` raises :class:`navq_core.errors.NavqInputError` naming the topic and
what is wrong (wrong dimension, non-finite values, unknown or duplicate ids); the nodes log
that reason and drop the message.
"""

from __future__ import annotations

import array
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from navq_msgs.msg import Candidate as CandidateMsg
from navq_msgs.msg import Decision, Edge, EpisodeResult, ObservedObject, Observation, QFeatures, ViewDetections
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from navq_core.agent.inputs import ObjectInput, StepInput
from navq_core.constants import NO_SCORE, NUM_VIEWS
from navq_core.episode import AgentDecision, EpisodeEnd
from navq_core.errors import NavqInputError
from navq_core.observations.labels import Detection
from navq_core.types import Action, Candidate
from navq_ros.cdr import StepHead, ViewShape

if TYPE_CHECKING:  # (imports torch: the nodes' --help answers without it)
    from navq_core.agent.future_beside import FutureOutputs
    from navq_core.agent.navq_agent import StepResult

IMAGE_ENCODINGS = {"rgb8": False, "bgr8": True}  # supported sensor_msgs/Image encodings -> reverse channels


# ----------------------------------------------------------------------------- arrays
def floats(x: np.ndarray) -> array.array:
    """float32 ``array.array`` for a float32[] field (assigning numpy element-wise is ~400x slower)."""
    out = array.array("f")
    out.frombytes(np.ascontiguousarray(x, dtype=np.float32).tobytes())
    return out


def matrix(data: Sequence[float], rows: int, cols: int, what: str, source: str) -> np.ndarray:
    """A (rows, cols) float32 copy of a float32[] field; NavqInputError on size or NaN/inf."""
    flat = np.frombuffer(data, dtype=np.float32) if isinstance(data, array.array) else np.asarray(data, dtype=np.float32)
    if flat.size != rows * cols:
        raise NavqInputError(f"wrong dimension: {what} has {flat.size} values, expected {rows} x {cols} = {rows * cols}", source)
    if not np.isfinite(flat).all():
        raise NavqInputError(f"{what} contains NaN or inf ({int((~np.isfinite(flat)).sum())} values)", source)
    return flat.reshape(rows, cols).copy()


def _finite(value: float, what: str, source: str) -> float:
    if not math.isfinite(value):
        raise NavqInputError(f"{what} must be finite, got {value}", source)
    return float(value)


# ----------------------------------------------------------------------------- poses
def yaw_quaternion(heading: float) -> Quaternion:
    """ROS orientation of an MP3D heading (from +y clockwise) = yaw pi/2 - heading about z."""
    yaw = math.pi / 2.0 - heading
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def yaw_of(q: Quaternion) -> float:
    """The ROS yaw (rad, about z) of an orientation."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def pose(position: Sequence[float], heading: float | None = None) -> Pose:
    p = Pose(position=Point(x=float(position[0]), y=float(position[1]), z=float(position[2])))
    if heading is not None:
        p.orientation = yaw_quaternion(heading)
    return p


def position_of(p: Pose, what: str, source: str) -> np.ndarray:
    xyz = np.array([p.position.x, p.position.y, p.position.z], dtype=np.float64)
    if not np.isfinite(xyz).all():
        raise NavqInputError(f"{what} position must be finite, got {xyz.tolist()}", source)
    return xyz


def pose_stamped(position: Sequence[float], heading: float | None, frame_id: str, stamp: Time) -> PoseStamped:
    return PoseStamped(header=Header(stamp=stamp, frame_id=frame_id), pose=pose(position, heading))


# ----------------------------------------------------------------------------- observation
def step_to_msg(step: StepInput, episode_id: str, *, object_names: Sequence[str] | None = None,
                stamp: Time | None = None, frame_id: str = "map") -> Observation:
    """The Observation message of a StepInput (``object_names`` aligned with ``step.objects``)."""
    names = list(object_names) if object_names is not None else [""] * len(step.objects)
    if len(names) != len(step.objects):
        raise ValueError(f"{len(names)} object names for {len(step.objects)} objects")
    views = np.asarray(step.views, dtype=np.float32)
    return Observation(
        header=Header(stamp=stamp or Time(), frame_id=frame_id),
        episode_id=episode_id,
        step=int(step.step),
        node_id=step.node_id,
        pose=pose(step.position, step.heading),
        heading=float(step.heading),
        num_views=int(views.shape[0]),
        dim=int(views.shape[1]),
        data=floats(views),
        q_dim=0 if step.q_views is None else int(step.q_views.shape[1]),
        q_data=[] if step.q_views is None else floats(np.asarray(step.q_views, dtype=np.float32)),
        candidates=[
            CandidateMsg(id=c.node_id, pose=pose(c.position), heading=float(c.heading), elevation=float(c.elevation),
                         view_index=int(c.view_index), distance=float(c.distance))
            for c in step.candidates
        ],
        objects=[
            ObservedObject(id=o.obj_id, name=name, feature=floats(o.feature), heading=float(o.heading),
                           elevation=float(o.elevation), size=float(o.size))
            for o, name in zip(step.objects, names)
        ],
        blocked=[Edge(source_id=a, target_id=b) for a, b in step.blocked],
    )


def _candidates(msg: Observation, source: str) -> tuple[Candidate, ...]:
    out, seen = [], set()
    for j, c in enumerate(msg.candidates):
        if not c.id:
            raise NavqInputError(f"candidate {j} has an empty id", source)
        if c.id in seen or c.id == msg.node_id:
            raise NavqInputError(f"candidate id {c.id!r} is {'duplicated' if c.id in seen else 'the current node'}", source)
        seen.add(c.id)
        if c.view_index >= NUM_VIEWS:
            raise NavqInputError(f"candidate {c.id!r}: view_index {c.view_index} is not in 0-{NUM_VIEWS - 1}", source)
        where = f"candidate {c.id!r}"
        distance = _finite(c.distance, f"{where} distance", source)
        if distance < 0.0:
            raise NavqInputError(f"{where}: negative distance {distance}", source)
        out.append(Candidate(c.id, tuple(float(v) for v in position_of(c.pose, where, source)),
                             _finite(c.heading, f"{where} heading", source), _finite(c.elevation, f"{where} elevation", source),
                             int(c.view_index), distance))
    return tuple(out)


def observation_where(episode_id: str, step: int, source: str = "observation") -> str:
    """How an error names an observation."""
    return f"{source} (episode {episode_id!r}, step {step})"


def shape_error(shape: ViewShape, expected_dim: int | None = None, expected_q_dim: int | None = None) -> str:
    """Why an observation's sizes are wrong ("" if they are not): what :func:`step_from_msg`
    checks first, and what a node's screen checks on the bytes before reading them."""
    if shape.num_views != NUM_VIEWS:
        return f"wrong dimension: num_views is {shape.num_views}, expected {NUM_VIEWS}"
    if shape.dim == 0 or (expected_dim is not None and shape.dim != expected_dim):
        takes = f"the model takes {expected_dim}-d" if expected_dim is not None else "features need a dimension"
        return f"wrong dimension: features are {shape.dim}-d, {takes}"
    if expected_q_dim is not None and (shape.q_dim or shape.dim) != expected_q_dim:
        if shape.q_dim:
            return (f"wrong dimension: q_data (the views' text features) are {shape.q_dim}-d, the Q-model's text space is "
                    f"{expected_q_dim}-d")
        return (f"wrong dimension: features are {shape.dim}-d, the Q-model's text space is {expected_q_dim}-d "
                "(no q_data: the views must be that space)")
    if shape.data_len != NUM_VIEWS * shape.dim:
        return f"wrong dimension: view features has {shape.data_len} values, expected {NUM_VIEWS} x {shape.dim} = {NUM_VIEWS * shape.dim}"
    if shape.q_dim and shape.q_data_len != NUM_VIEWS * shape.q_dim:
        return f"wrong dimension: q_data has {shape.q_data_len} values, expected {NUM_VIEWS} x {shape.q_dim} = {NUM_VIEWS * shape.q_dim}"
    if not shape.q_dim and shape.q_data_len:
        return f"q_data holds {shape.q_data_len} values with q_dim 0"
    return ""


def shape_refusal(head: StepHead, expected_dim: int | None = None, expected_q_dim: int | None = None) -> str:
    """A screen's refusal of an observation by the sizes its bytes declare ("" if they fit), in
    the words :func:`step_from_msg` would raise."""
    wrong = shape_error(head.shape, expected_dim, expected_q_dim)
    return f"{observation_where(head.episode_id, head.step)}: {wrong}" if wrong else ""


def step_from_msg(msg: Observation, expected_dim: int | None = None, source: str = "observation",
                  expected_q_dim: int | None = None) -> StepInput:
    """Rebuild the StepInput; NavqInputError when anything is malformed.

    ``expected_dim`` is the model's feature size (a mismatch means sim_node encodes in
    another observation space than the checkpoint was trained in); ``expected_q_dim`` the size
    of the Q-model's text space, which ``q_data`` holds for image views (else the views do).
    """
    where = observation_where(msg.episode_id, msg.step, source)
    if not msg.episode_id or not msg.node_id:
        raise NavqInputError("empty episode_id or node_id", where)
    wrong = shape_error(ViewShape(msg.num_views, msg.dim, len(msg.data), msg.q_dim, len(msg.q_data)), expected_dim, expected_q_dim)
    if wrong:
        raise NavqInputError(wrong, where)
    views = matrix(msg.data, NUM_VIEWS, msg.dim, "view features", where)
    q_views = matrix(msg.q_data, NUM_VIEWS, msg.q_dim, "q_data", where) if msg.q_dim else None
    objects = []
    for j, o in enumerate(msg.objects):
        if not o.id:
            raise NavqInputError(f"object {j} has an empty id", where)
        feature = matrix(o.feature, 1, msg.dim, f"object {o.id!r} feature", where)[0]
        objects.append(ObjectInput(o.id, feature, _finite(o.heading, f"object {o.id!r} heading", where),
                                   _finite(o.elevation, f"object {o.id!r} elevation", where), _finite(o.size, f"object {o.id!r} size", where)))
    return StepInput(
        instr_id=msg.episode_id,
        step=int(msg.step),
        node_id=msg.node_id,
        position=position_of(msg.pose, "agent", where),
        heading=_finite(msg.heading, "heading", where),
        views=views,
        candidates=_candidates(msg, where),
        objects=tuple(objects),
        blocked=_blocked(msg, where),
        q_views=q_views,
    )


def _blocked(msg: Observation, source: str) -> tuple[tuple[str, str], ...]:
    for j, e in enumerate(msg.blocked):
        if not e.source_id or not e.target_id:
            raise NavqInputError(f"blocked edge {j} has an empty node id", source)
    return tuple((e.source_id, e.target_id) for e in msg.blocked)


# ----------------------------------------------------------------------------- detections
def detections_from_msg(msg: ViewDetections, min_score: float = 0.0, source: str = "detections", max_distance: float = 0.0) -> list[Detection]:
    """The labelled detections of one view with score >= ``min_score`` and, when ``max_distance``
    > 0, a known distance within it (unknown distances, 0, are kept); NavqInputError when malformed."""
    _finite(msg.view_heading, "view_heading", source)
    _finite(msg.view_elevation, "view_elevation", source)
    out = []
    for j, d in enumerate(msg.detections):
        where = f"detection {j} ({d.label!r})"
        if not d.id or not d.label.strip():
            raise NavqInputError(f"{where}: empty id or label", source)
        values = [_finite(v, f"{where} {name}", source) for name, v in
                  (("score", d.score), ("heading", d.heading), ("elevation", d.elevation), ("distance", d.distance), ("size", d.size))]
        if values[3] < 0.0 or not 0.0 <= values[4] <= 1.0:
            raise NavqInputError(f"{where}: distance must be >= 0 and size in [0, 1], got {values[3]}, {values[4]}", source)
        if values[0] >= min_score and not (max_distance > 0 and values[3] > max_distance):
            out.append(Detection(d.id, d.label.strip(), tuple(d.attributes), *values))
    return out


# ----------------------------------------------------------------------------- Q-features
def q_to_msg(episode_id: str, step: int, candidate_ids: Sequence[str], q: np.ndarray, *, history_nodes: int,
             inference_ms: float, stamp: Time | None = None, frame_id: str = "map",
             fe: FutureOutputs | None = None, fe_model: str = "", fe_ms: float = 0.0) -> QFeatures:
    """A QFeatures message; with ``fe`` (FutureBeside's outputs) also FE's outputs over the map."""
    q = np.asarray(q, dtype=np.float32).reshape(len(candidate_ids), -1)
    msg = QFeatures(header=Header(stamp=stamp or Time(), frame_id=frame_id), episode_id=episode_id, step=int(step),
                    candidate_ids=list(candidate_ids), dim=int(q.shape[1]), data=floats(q),
                    history_nodes=int(history_nodes), inference_ms=float(inference_ms))
    if fe is not None:
        msg.fe_model, msg.map_node_ids, msg.fe_dim = fe_model, list(fe.slots), int(fe.fe_out.shape[1])
        msg.fe_data, msg.fe_ms = floats(fe.fe_out), float(fe_ms)
    return msg


def fe_from_msg(msg: QFeatures, slot_ids: Sequence[str], expected_dim: int, source: str = "q_features") -> np.ndarray:
    """(G, H) FE outputs over the agent's map (``slot_ids``, slot 0 = "").

    Raises NavqInputError for a wrong dimension, NaN, or a map whose slots are not ``slot_ids``
    (qmodel_node saw another trajectory, e.g. it joined the episode late).
    """
    where = f"{source} (episode {msg.episode_id!r}, step {msg.step})"
    if msg.fe_dim != expected_dim:
        raise NavqInputError(f"wrong dimension: FE outputs are {msg.fe_dim}-d, the model's hidden size is {expected_dim}", where)
    if list(msg.map_node_ids) != list(slot_ids):
        raise NavqInputError(f"FE ran over another map ({len(msg.map_node_ids)} slots, this agent's has {len(slot_ids)})", where)
    return matrix(msg.fe_data, len(msg.map_node_ids), msg.fe_dim, "FE outputs", where)


def q_from_msg(msg: QFeatures, candidate_ids: Sequence[str], expected_dim: int, source: str = "q_features") -> np.ndarray:
    """(C, Dq) Q-features in the order of the observation's ``candidate_ids``.

    Raises NavqInputError for a wrong dimension, NaN, or ids that are unknown, duplicated
    or missing.
    """
    where = f"{source} (episode {msg.episode_id!r}, step {msg.step})"
    if msg.dim != expected_dim:
        raise NavqInputError(f"wrong dimension: Q-features are {msg.dim}-d, the model takes {expected_dim}-d", where)
    rows = matrix(msg.data, len(msg.candidate_ids), msg.dim, "Q-features", where)
    index = {c: j for j, c in enumerate(msg.candidate_ids)}
    if len(index) != len(msg.candidate_ids):
        raise NavqInputError("duplicate candidate ids", where)
    unknown = sorted(set(index) - set(candidate_ids))
    if unknown:
        raise NavqInputError(f"unknown candidate id(s) {unknown[:5]}: not candidates of the observation", where)
    missing = [c for c in candidate_ids if c not in index]
    if missing:
        raise NavqInputError(f"no Q-feature for candidate(s) {missing[:5]}", where)
    return rows[[index[c] for c in candidate_ids]] if candidate_ids else np.zeros((0, expected_dim), np.float32)


# ----------------------------------------------------------------------------- decisions
def slot_scores(values: np.ndarray | None, n_slots: int) -> array.array:
    """A per-slot float32[] (empty when the branch is absent)."""
    return floats(np.zeros(0, np.float32) if values is None else np.asarray(values, dtype=np.float32)[:n_slots])


def decision_to_msg(result: "StepResult", fallback: Action, episode_id: str, step: int, source: str, header: Header,
                    observation_stamp: Time) -> Decision:
    """The Decision of a batch-1 ``NavQAgent.act`` result: its action, the fallback (where to end
    if the budget runs out) and each branch's scores on the map's slots (the timings are the node's)."""
    action, scores = result.actions[0], result.slot_scores(0)
    slots = result.slots[0]
    n = len(slots)
    return Decision(
        header=header, episode_id=episode_id, step=step, source=source, observation_stamp=observation_stamp,
        stop=action.is_stop, waypoint_id=action.target or "", object_id=(action.obj_id or "") if action.is_stop else "",
        fallback_waypoint_id=fallback.target or "", fallback_object_id=fallback.obj_id or "",
        history_only=result.history_only, slot_ids=slots,
        fused_scores=slot_scores(scores.fused, n), global_scores=slot_scores(scores.global_, n),
        local_scores=slot_scores(scores.local, n), future_scores=slot_scores(scores.future, n),
        fusion_weights=scores.fusion_weights.astype(np.float32))


def candidate_scores(msg: Decision, candidate_ids: Sequence[str]) -> list[tuple[str, float, float, float, float | None]]:
    """(id, fused, GE, LE, FE or None) of each candidate, read from a Decision's slots."""
    where = {s: k for k, s in enumerate(msg.slot_ids)}
    fe = np.asarray(msg.future_scores) if len(msg.future_scores) else None
    out = []
    for c in candidate_ids:
        k = where.get(c)
        if k is None:
            continue
        out.append((c, float(msg.fused_scores[k]), float(msg.global_scores[k]), float(msg.local_scores[k]),
                    None if fe is None else float(fe[k])))
    return out


def check_decision(msg: Decision, source: str = "decision") -> None:
    """Structural checks of a Decision (sim_node then checks the waypoint against its map)."""
    where = f"{source} (episode {msg.episode_id!r}, step {msg.step})"
    if msg.stop and msg.waypoint_id:
        raise NavqInputError(f"stop with a waypoint {msg.waypoint_id!r}", where)
    if not msg.stop and not msg.waypoint_id:
        raise NavqInputError("neither stop nor a waypoint", where)
    n = len(msg.slot_ids)
    for name in ("fused_scores", "global_scores", "local_scores"):
        if len(getattr(msg, name)) not in (0, n):
            raise NavqInputError(f"wrong dimension: {name} has {len(getattr(msg, name))} values for {n} slots", where)



def image_from_msg(msg: Image, topic: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an rgb8 / bgr8 sensor_msgs/Image; NavqInputError otherwise."""
    if msg.encoding not in IMAGE_ENCODINGS:
        raise NavqInputError(f"image encoding {msg.encoding!r} is not supported (use {', '.join(IMAGE_ENCODINGS)})", topic)
    if msg.height == 0 or msg.width == 0 or msg.step < 3 * msg.width or len(msg.data) < msg.step * msg.height:
        raise NavqInputError(f"image of {msg.width}x{msg.height} (step {msg.step}) has {len(msg.data)} bytes", topic)
    rows = np.frombuffer(bytes(msg.data), dtype=np.uint8)[: msg.step * msg.height].reshape(msg.height, msg.step)
    image = rows[:, : 3 * msg.width].reshape(msg.height, msg.width, 3)
    return np.ascontiguousarray(image[:, :, ::-1] if IMAGE_ENCODINGS[msg.encoding] else image)

def decision_from_msg(msg: Decision) -> AgentDecision:
    """What an episode server checks of a Decision (its structural problem, if any, in ``malformed``)."""
    try:
        check_decision(msg)
        malformed = ""
    except NavqInputError as err:
        malformed = str(err)
    action = Action(None, msg.object_id or None) if msg.stop else Action(msg.waypoint_id)
    return AgentDecision(msg.episode_id, msg.step, action, Action(msg.fallback_waypoint_id or None, msg.fallback_object_id or None),
                         malformed)


def result_to_msg(end: EpisodeEnd, header: Header) -> EpisodeResult:
    """The EpisodeResult of an ended episode (navq_core.episode.EpisodeLedger.end)."""
    return EpisodeResult(
        header=header, episode_id=end.episode_id, step=end.step, instr_id=end.instr_id, scan=end.scan,
        trajectory=list(end.trajectory), pred_object_id=end.pred_obj_id, outcome=end.outcome.value, reason=end.reason,
        stopped=end.stopped, success=end.success, oracle_success=end.oracle_success, rgs=end.rgs, spl=end.spl,
        rgspl=end.rgspl, tl=end.tl, ne=end.ne, shortest=end.shortest, round_trip_ms=floats(end.round_trip_ms))

__all__ = [
    "NO_SCORE",
    "candidate_scores",
    "check_decision",
    "decision_from_msg",
    "decision_to_msg",
    "detections_from_msg",
    "floats",
    "image_from_msg",
    "matrix",
    "pose",
    "pose_stamped",
    "position_of",
    "q_from_msg",
    "q_to_msg",
    "observation_where",
    "result_to_msg",
    "shape_error",
    "shape_refusal",
    "slot_scores",
    "step_from_msg",
    "step_to_msg",
    "yaw_of",
    "yaw_quaternion",
]
