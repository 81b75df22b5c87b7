"""map_bridge_node: the robot-side replacement of sim_node (the agent on a real robot's map).

It loads the robot's topological map (a Nav2 route-graph GeoJSON, or an LCAS tmap2 YAML),
serves ``start_episode`` (with the instruction's ``text``) from the waypoint the robot
stands on, and at every waypoint the agent chooses it collects a panorama from the robot's
sensors and publishes an ``observation`` (candidates from the map), exactly the message
sim_node sends. Each ``decision`` is driven for real: every waypoint of the path on the
agent's map goes out as a ``goal_pose`` (map frame, facing along the edge: Nav2's
bt_navigator input), and arrival is read from the robot's pose (``pose_topic``) within
``arrival_tolerance_m``. A leg that takes longer than ``arrival_timeout_s`` marks its edge
blocked: the robot is sent back to the last waypoint it reached and the next observation
tells the agent (``Observation.blocked``), which drops the edge and replans.

Modes (the observation space, which must be the agent checkpoint's):

- ``labels``: per-view object labels (``navq_msgs/ViewDetections`` on ``detections``) become
  the view texts of training (navq_core.observations.labels), encoded with ``encoder``:
  space ``text:<encoder>``. The shipped agents are text agents: use this mode.
- ``clip``: ``sensor_msgs/Image`` frames of the ``cameras`` (yaw offset and pitch each; a
  single camera on a robot that turns in place works too), binned into 12 headings x 3
  elevations by the robot's yaw at each frame's stamp (missing elevations copy the nearest
  covered row), encoded with open_clip (``clip.model``, local ``clip.weights``) in a worker
  thread: space ``image:<clip>``. Only for agents trained on CLIP view features.

    ros2 run navq_ros map_bridge_node --ros-args -p map:=/path/map.geojson -p mode:=labels

Why this file is longer than ~300 lines: it adapts a whole robot (map, pose, detections or
camera frames, Nav2 goals, arrival and blocked edges) to the episode protocol, and its table of
23 declared parameters alone is 46 lines. The rules are the core's (BridgeEpisode's commands,
ArrivalMonitor, the Panorama binning, the labels model, the episode ledger) and the publishing
is navq_ros.episode_pub's and nav2's; what stays is one callback per input and the encoding
worker's hand-off.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from rclpy.node import Node
from rclpy.time import Time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from navq_msgs.msg import Decision, EpisodeResult, ViewDetections
from navq_msgs.srv import StartEpisode
from sensor_msgs.msg import Image
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from navq_core.agent.inputs import StepInput
from navq_core.agent.spaces import IMAGE_SPACE, TEXT_SPACE, image_space, observation_space
from navq_core.observations import BBOX, MAX_SIGHT_RANGE_M, SIGHTLINE, ObservationModel
from navq_core.constants import NUM_HEADINGS, REVERIE_MAX_STEPS
from navq_core.episode import EpisodeLedger, Outcome
from navq_core.errors import NavqInputError
from navq_core.graph.geometry import heading_from_yaw
from navq_core.graph.navgraph import NavGraph
from navq_core.robot.arrival import ArrivalMonitor
from navq_core.robot.bridge import BridgeEpisode, Command, Encode, End, Phase, SendGoal, Sense, ShowPath, Warn
from navq_core.observations.duet import DUET, clip_view_model
from navq_core.observations.labels import waypoint_inputs
from navq_core.observations.panorama import Panorama
from navq_core.walk import KnownMapWalk
from navq_ros import diagnostics, qos, topics
from navq_ros.conversions import detections_from_msg, image_from_msg, pose_stamped, result_to_msg, yaw_of
from navq_ros.episode_pub import EpisodePublisher
from navq_ros.markers import graph_markers, trajectory_path
from navq_ros.nav2 import Nav2Goals
from navq_ros.nodes.common import draining_subscription, spin_node
from navq_ros.params import DIAGNOSTICS_PERIOD, Param, TypedParams
from navq_ros.sources import DECISION_SOURCE

MODES = ("labels", "clip")
POSE_TYPES = {"amcl": PoseWithCovarianceStamped, "odom": Odometry, "pose": PoseStamped}  # pose_type -> message
GOAL_INTERFACES = ("topic", "action")
ROWS = {"down": 0, "level": 1, "up": 2}  # panorama rows by name (-30, 0, +30 deg)
TICK_S = 0.05  # how often legs, panoramas and the decision timeout are checked
POSE_HISTORY = 400  # poses kept to look the robot's yaw up at a camera frame's stamp


def _cameras(specs: tuple[str, ...]) -> str:
    for spec in specs:
        parts = spec.rsplit(":", 2)
        try:
            if len(parts) != 3 or not parts[0] or not all(math.isfinite(float(p)) for p in parts[1:]):
                raise ValueError
        except ValueError:
            return f"camera {spec!r} must be 'topic:yaw_offset_deg:pitch_deg', e.g. 'camera/image_raw:0:0'"
    return "" if specs else "give at least one camera"


def _rows(names: tuple[str, ...]) -> str:
    bad = [n for n in names if n not in ROWS]
    return f"unknown rows {bad}: use {', '.join(ROWS)}" if bad or not names else ""


PARAMS = (
    Param("map", "", "the robot's topological map: Nav2 route-graph GeoJSON (.geojson/.json) or LCAS tmap2 (.tmap2/.yaml)",
          read_only=True),
    Param("frame_id", "", "map frame of goals, poses and markers (\"\" = the map file's frame)", read_only=True),
    Param("mode", "labels", "observation mode: labels (detector labels -> text, for the shipped agents) or clip (camera images)",
          read_only=True, choices=MODES),
    Param("encoder", "minilm", "labels mode: the text encoder of the agent checkpoint (minilm, hash, hash:<dim>)", read_only=True),
    Param("clip.model", "ViT-B-32", "clip mode: the open_clip architecture", read_only=True),
    Param("clip.weights", "", "clip mode: local weights file (.pt/.bin/.safetensors); never downloaded", read_only=True),
    Param("clip.allow_random", False, "clip mode without weights: random weights (tests only)", read_only=True),
    Param("view_text_encoder", "", "clip mode for an image agent (trained on DUET-layout CLIP rows: README, \"Reproduce the paper "
          "with image features\"): also encode the detections' view texts with this text encoder, the agent's Q-space, sent as "
          "Observation.q_data (navq launch --checkpoint sets it for an image checkpoint); \"\" = the views are the agent's own space",
          read_only=True),
    Param("cameras", ("camera/image_raw:0:0",), "clip mode: 'topic:yaw_offset_deg:pitch_deg' per camera (yaw counter-clockwise "
          "from the robot's front, REP 103)", read_only=True, check=_cameras),
    Param("panorama_rows", ("down", "level", "up"), "the rows the sensors cover (down, level, up): a panorama is complete "
          "when every heading of these has a view; clip mode copies covered rows into the others", read_only=True, check=_rows),
    Param("panorama_timeout_s", 5.0, "give up waiting for a complete panorama after this long (missing views: empty in labels "
          "mode, copied in clip mode)", low=0.1, high=3600.0),
    Param("min_score", 0.0, "labels mode: ignore detections with a lower score", low=0.0, high=1.0),
    Param("sight_range_m", 0.0, "labels mode: ignore detections farther than this (metres; unknown distances are kept); "
          "> 0 announces the sightline observation model of that range, as checkpoints/reverie_sightline expects "
          "(navq launch --checkpoint sets it), and writes its texts (bare labels, \"nothing\" for an empty view); "
          "0 = keep all, the synthetic houses' texts (the synthetic agents)", read_only=True, low=0.0, high=MAX_SIGHT_RANGE_M),
    Param("distance_words", False, "labels mode with sight_range_m > 0: name the detections beyond 3 m after \"across the room\" "
          "and announce sightline:RANGE:distance-words, as an agent trained on it expects (navq launch --checkpoint sets it)",
          read_only=True),
    Param("pose_topic", "amcl_pose", "the robot's pose in the map frame (relative names resolve in the node's namespace)",
          read_only=True),
    Param("pose_type", "amcl", "type of pose_topic: amcl (PoseWithCovarianceStamped), odom (nav_msgs/Odometry), pose (PoseStamped)",
          read_only=True, choices=tuple(POSE_TYPES)),
    Param("goal_interface", "topic", "topic: PoseStamped on goal_pose (bt_navigator); action: nav2_msgs NavigateToPose "
          "(needs nav2_msgs, a failed goal blocks its edge at once)", read_only=True, choices=GOAL_INTERFACES),
    Param("arrival_tolerance_m", 0.3, "a waypoint is reached within this horizontal distance (Nav2's xy_goal_tolerance is 0.25)",
          low=0.01, high=100.0),
    Param("match_z", False, "compare heights too (multi-floor maps whose poses carry z; AMCL's 2D poses have z = 0)",
          read_only=True),
    Param("arrival_timeout_s", 60.0, "a leg not reached in this long blocks its edge (0 = wait forever)", low=0.0, high=86_400.0),
    Param("max_steps", REVERIE_MAX_STEPS, "decision budget per episode", low=1, high=1000),
    Param("decision_timeout_s", 60.0, "end the episode when no decision comes for this long (0 = wait forever)",
          low=0.0, high=86_400.0),
    Param("min_listeners", 1, "refuse start_episode while fewer subscribers than this get observation", low=0, high=1000),
    DIAGNOSTICS_PERIOD,
    DECISION_SOURCE,
)


@dataclass(frozen=True)
class BridgeParams:
    """PARAMS as one value (``a.b`` -> ``a_b``), rebuilt after every accepted set."""

    map: str
    frame_id: str
    mode: str
    encoder: str
    clip_model: str
    clip_weights: str
    clip_allow_random: bool
    view_text_encoder: str
    cameras: tuple[str, ...]
    panorama_rows: tuple[str, ...]
    panorama_timeout_s: float
    min_score: float
    sight_range_m: float
    distance_words: bool
    pose_topic: str
    pose_type: str
    goal_interface: str
    arrival_tolerance_m: float
    match_z: bool
    arrival_timeout_s: float
    max_steps: int
    decision_timeout_s: float
    min_listeners: int
    diagnostics_period_s: float
    decision_source: str

    def arrival(self) -> ArrivalMonitor:
        return ArrivalMonitor(self.arrival_tolerance_m, self.arrival_timeout_s, self.match_z)


@dataclass
class _Run:
    """The running episode's robot side (its books are the ledger's, its phases the BridgeEpisode's)."""

    episode_id: str
    start_heading: float
    bridge: BridgeEpisode
    sense_after_ns: int = 0  # ROS time of arrival: sensor frames older than this are of somewhere else
    labels: Panorama = field(default_factory=Panorama)
    images: Panorama = field(default_factory=Panorama)


class MapBridgeNode(Node):
    """Runs one episode at a time on the robot (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("map_bridge_node", **kwargs)
        self.params = TypedParams(self, PARAMS, BridgeParams)
        from navq_core.graph.loaders import load_graph

        p = self.params.current
        if not p.map:
            raise NavqInputError("parameter 'map' is empty: give the robot's map (GeoJSON or tmap2)", "map_bridge_node")
        self.graph: NavGraph = load_graph(p.map)
        self.frame = p.frame_id or self.graph.frame
        self.encoder = self._make_encoder(p)
        self.text_encoder = self._make_text_encoder(p)  # an image agent's Q-space (None: the views are the agent's space)
        self.texts = self._texts(p)  # how the view texts are written: a sightline agent's, or (None) the synthetic houses'
        self.space = self._space(p)
        self.rows = sorted({ROWS[r] for r in p.panorama_rows})
        self.ledger = EpisodeLedger()
        self._run: _Run | None = None  # set exactly while the ledger has an episode running
        self._pose: tuple[np.ndarray, float] | None = None  # the latest position and yaw
        self._yaws: deque[tuple[int, float]] = deque(maxlen=POSE_HISTORY)  # (stamp ns, yaw)
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="navq-encode")
        self._encoded: deque[tuple[str, int, Future]] = deque()  # (episode, step, future) done by the worker
        self._wake = self.create_guard_condition(self._on_encoded)
        self._blocked_total = 0  # edges blocked in the episodes that ended
        self._rejections = diagnostics.RejectionLog(self.get_logger().warning)  # malformed sensor messages, foreign decisions
        self._nav2 = Nav2Goals(self) if p.goal_interface == "action" else None

        self._episode_pub = EpisodePublisher(self, self.ledger)  # instruction + observations (navq_ros/episode_pub.py)
        self._result_pub = self.create_publisher(EpisodeResult, topics.EPISODE_RESULT, qos.STEP)
        self._goal_pub = self.create_publisher(PoseStamped, topics.GOAL_POSE, qos.VIEW)
        self._path_pub = self.create_publisher(Path, topics.TRAJECTORY, qos.VIEW)
        self._markers_pub = self.create_publisher(MarkerArray, topics.GRAPH_MARKERS, qos.LATCHED)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.VIEW)
        screen = self._episode_pub.decision_screen(lambda: self.params.current.decision_source, self._rejections)
        draining_subscription(self, Decision, topics.DECISION, self._on_decision, qos.STEP_IN, screen=screen)
        self.create_subscription(POSE_TYPES[p.pose_type], p.pose_topic, self._on_pose, qos.POSE)
        self.create_subscription(ViewDetections, topics.DETECTIONS, self._on_detections, qos.SENSOR_BURST)
        if p.mode == "clip":
            for spec in p.cameras:
                topic, yaw, pitch = spec.rsplit(":", 2)
                self.create_subscription(Image, topic, lambda msg, t=topic, y=math.radians(float(yaw)), e=math.radians(float(pitch)):
                                         self._on_image(msg, t, y, e), qos.SENSOR_BURST)
        self.create_service(StartEpisode, topics.START_EPISODE, self._on_start)
        self.create_timer(TICK_S, self._tick)
        self.create_timer(p.diagnostics_period_s, self._publish_diagnostics)
        self.get_logger().info(f"ready: map {self.graph.name} ({len(self.graph)} waypoints, frame {self.frame}), mode {p.mode}, "
                               f"observation space {self.space}")

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _make_encoder(p: BridgeParams):
        from navq_core.encoders import default_cache_dir, make_text_encoder

        if p.mode == "labels":
            if p.encoder.startswith("clip"):
                raise NavqInputError("labels mode takes a text encoder (minilm, hash); for CLIP features use mode clip",
                                     "map_bridge_node encoder")
            return make_text_encoder(p.encoder, cache_dir=default_cache_dir())
        if not p.clip_weights and not p.clip_allow_random:
            raise NavqInputError("clip mode needs clip.weights (a local open_clip weights file)", "map_bridge_node clip.weights")
        return make_text_encoder(f"clip:{p.clip_model}:{p.clip_weights or 'random'}", cache_dir=None, allow_random=p.clip_allow_random)

    @staticmethod
    def _make_text_encoder(p: BridgeParams):
        if not p.view_text_encoder:
            return None
        if p.mode != "clip":
            raise NavqInputError("view_text_encoder is for clip mode (an image agent); labels mode encodes the texts with encoder",
                                 "map_bridge_node view_text_encoder")
        from navq_core.encoders import default_cache_dir, make_text_encoder

        return make_text_encoder(p.view_text_encoder, cache_dir=default_cache_dir())

    @staticmethod
    def _texts(p: BridgeParams) -> ObservationModel | None:
        if p.sight_range_m > 0:
            return ObservationModel(SIGHTLINE, p.sight_range_m, distance_words=p.distance_words)
        if p.distance_words:
            raise NavqInputError("distance_words is a sightline option: set sight_range_m (> 0) to the agent's range too",
                                 "map_bridge_node distance_words")
        return None

    def _space(self, p: BridgeParams) -> str:
        """The announced observation space: text (labels), CLIP's (clip), or an image agent's DUET-layout rows
        beside the texts' space (clip with view_text_encoder)."""
        texts = self.texts.name if self.texts is not None else BBOX
        if p.mode == "labels":
            return observation_space(TEXT_SPACE, self.encoder.name, texts)
        if self.text_encoder is None:
            return observation_space(IMAGE_SPACE, self.encoder.name)
        rows = f"{DUET}:{clip_view_model(p.clip_model)}:{self.encoder.dim}"
        return image_space(rows, observation_space(TEXT_SPACE, self.text_encoder.name, texts))

    # ------------------------------------------------------------------ robot state
    def _on_pose(self, msg) -> None:
        p = msg.pose.pose if isinstance(msg, (PoseWithCovarianceStamped, Odometry)) else msg.pose
        if msg.header.frame_id and msg.header.frame_id != self.frame and not isinstance(msg, Odometry):
            self.get_logger().warning(f"ignoring pose in frame {msg.header.frame_id!r}: the map frame is {self.frame!r} "
                                      "(no TF here: publish the pose in the map frame)", throttle_duration_sec=5.0)
            return
        xyz = np.array([p.position.x, p.position.y, p.position.z], dtype=np.float64)
        yaw = yaw_of(p.orientation)
        if not (np.isfinite(xyz).all() and math.isfinite(yaw)):
            self.get_logger().warning("ignoring a pose with NaN/inf values", throttle_duration_sec=5.0)
            return
        self._pose = (xyz, yaw)
        self._yaws.append((Time.from_msg(msg.header.stamp).nanoseconds, yaw))
        if self._run is not None:
            self._apply(self._run.bridge.pose(xyz, time.monotonic()))

    def _yaw_at(self, stamp_ns: int) -> float | None:
        """The robot's yaw at a frame's stamp: the latest pose not newer than it."""
        return next((yaw for t, yaw in reversed(self._yaws) if t <= stamp_ns), None)

    # ------------------------------------------------------------------ start
    def _on_start(self, request: StartEpisode.Request, response: StartEpisode.Response) -> StartEpisode.Response:
        response.num_episodes = 1
        p = self.params.current
        response.message = self._refusal(request, p)
        if response.message:
            return response
        arrival = p.arrival()
        k, _ = arrival.nearest(self._pose[0], self.graph.positions)
        start = self.graph.ids[k]
        instr_id = request.instr_id or "robot"
        walk = KnownMapWalk(self.graph, start, p.max_steps)
        entry = self.ledger.begin(instr_id, walk, time.monotonic())
        run = self._run = _Run(entry.episode_id, heading_from_yaw(self._pose[1]), BridgeEpisode(walk, arrival, self._pose[0]))
        stamp = self.get_clock().now().to_msg()
        self._markers_pub.publish(graph_markers(self.graph, set(), start, self.frame, stamp))
        self._episode_pub.instruction(run.episode_id, instr_id, self.graph.name, request.text, self.space, walk.max_steps,
                                      self.frame, stamp)
        self.get_logger().info(f"episode {run.episode_id} from {start}: {request.text!r}")
        self._apply(run.bridge.start(time.monotonic()))
        response.accepted, response.episode_id, response.instr_id = True, run.episode_id, instr_id
        response.message = f"started at waypoint {start} of {self.graph.name}"
        return response

    def _refusal(self, request: StartEpisode.Request, p: BridgeParams) -> str:
        if request.index < -1:  # topics.PROBE_INDEX among them: always refused, as by sim_node
            return f"episode index {request.index} is not -1 (map_bridge_node runs the one episode it is given)"
        if self.ledger.running is None and not request.text.strip():  # a running episode is the first reason
            return "map_bridge_node needs the instruction in 'text'"
        refusal = self.ledger.refusal(self._episode_pub.listeners, p.min_listeners, self._episode_pub.observation_topic)
        if refusal or self._pose is None:
            return refusal or f"no robot pose yet on '{p.pose_topic}'"
        arrival = p.arrival()
        k, dist = arrival.nearest(self._pose[0], self.graph.positions)
        if dist > arrival.tolerance_m:
            return (f"the robot is {dist:.2f} m from the nearest waypoint {self.graph.ids[k]!r} (tolerance "
                    f"{arrival.tolerance_m:g} m): drive it onto the map first")
        return ""

    # ------------------------------------------------------------------ commands of the phase machine
    def _apply(self, commands: list[Command]) -> None:
        run = self._run
        for c in commands:
            if isinstance(c, Sense):
                run.labels, run.images = Panorama(), Panorama()
                run.sense_after_ns = self.get_clock().now().nanoseconds
            elif isinstance(c, Encode):
                self._encode(run, c)
            elif isinstance(c, SendGoal):
                self._send_goal(run, c)
            elif isinstance(c, ShowPath):
                self._publish_path(run)
            elif isinstance(c, Warn):
                self.get_logger().warning(f"episode {run.episode_id}: {c.text}")
            elif isinstance(c, End):
                self._end(run, c.outcome, c.reason)

    # ------------------------------------------------------------------ sensing
    def _sensing(self, stamp) -> _Run | None:
        run = self._run
        if run is None or run.bridge.phase is not Phase.SENSING:
            return None
        return run if Time.from_msg(stamp).nanoseconds >= run.sense_after_ns else None

    def _on_detections(self, msg: ViewDetections) -> None:
        run = self._sensing(msg.header.stamp)
        if run is None:
            return
        try:
            dets = detections_from_msg(msg, self.params.current.min_score, max_distance=self.params.current.sight_range_m)
        except NavqInputError as err:
            self._rejections.reject("detections", str(err))
            return
        run.labels.add(msg.view_heading, msg.view_elevation, dets)
        if self.params.current.mode == "labels" and run.labels.covers(self.rows):
            self._apply(run.bridge.panorama_complete(time.monotonic()))

    def _on_image(self, msg: Image, topic: str, yaw_offset: float, pitch: float) -> None:
        run = self._sensing(msg.header.stamp)
        if run is None:
            return
        yaw = self._yaw_at(Time.from_msg(msg.header.stamp).nanoseconds)
        try:
            image = image_from_msg(msg, topic)
        except NavqInputError as err:
            self._rejections.reject("image", str(err))
            return
        if yaw is None:
            return  # no pose that old yet
        run.images.add(heading_from_yaw(yaw + yaw_offset), pitch, image)
        if run.images.covers(self.rows):
            self._apply(run.bridge.panorama_complete(time.monotonic()))

    def _encode(self, run: _Run, c: Encode) -> None:
        p = self.params.current
        pano = run.labels if p.mode == "labels" else run.images
        if p.mode == "clip" and len(pano) == 0:
            self._apply(run.bridge.fail(Outcome.TIMEOUT, f"no camera image within panorama_timeout_s = {p.panorama_timeout_s:g} s"))
            return
        if c.timed_out:
            self.get_logger().warning(f"episode {run.episode_id}: panorama at {c.node} has {len(pano)} of "
                                      f"{len(self.rows) * NUM_HEADINGS} views after {p.panorama_timeout_s:g} s; filling the rest")
        future = self._worker.submit(waypoint_inputs, self.encoder, self.graph, c.node, dict(run.labels.cells),
                                     run.images.filled() if p.mode == "clip" else None, self.text_encoder, self.texts)
        key = (run.episode_id, c.step)
        future.add_done_callback(lambda f: (self._encoded.append((*key, f)), self._wake.trigger()))

    def _on_encoded(self) -> None:
        while self._encoded:
            episode_id, step, future = self._encoded.popleft()
            run = self._run
            if run is None or run.episode_id != episode_id or not run.bridge.encoded(step, time.monotonic()):
                continue
            try:
                views, objects, names, q_views = future.result()
            except (NavqInputError, ValueError, RuntimeError) as err:
                self.get_logger().error(f"episode {episode_id}: cannot encode the panorama: {err}")
                self._apply(run.bridge.fail(Outcome.ABORTED, f"encoding failed: {err}"))
                continue
            walk = run.bridge.walk
            step_in = StepInput(run.episode_id, walk.steps, walk.current, self.graph.position(walk.current).copy(),
                                walk.heading(run.start_heading), views, walk.candidates(), objects, tuple(sorted(walk.blocked)), q_views)
            self._publish_path(run)  # first: the path is not on the observation -> decision critical path
            self._episode_pub.observation(step_in, run.episode_id, names, self.frame)

    # ------------------------------------------------------------------ decisions and driving
    def _on_decision(self, msg: Decision) -> None:
        taken = self._episode_pub.take_decision(msg, self.params.current.decision_source, self._rejections)
        if taken is None:
            return
        decision, verdict = taken
        run = self._run
        if not verdict.accepted:
            if verdict.ends:
                self._apply(run.bridge.fail(Outcome.REJECTED, verdict.end_reason))
            return
        self._apply(run.bridge.decide(decision.action, decision.fallback, time.monotonic()))

    def _send_goal(self, run: _Run, c: SendGoal) -> None:
        leg = c.leg
        heading = self.graph.heading_elevation(leg.source, leg.target)[0] if leg.source != leg.target else heading_from_yaw(self._pose[1])
        goal_msg = pose_stamped(leg.goal, heading, self.frame, self.get_clock().now().to_msg())
        self._goal_pub.publish(goal_msg)
        if self._nav2 is not None:
            self._nav2.send(goal_msg, lambda why: self._apply(run.bridge.leg_failed(leg, why, time.monotonic()))
                            if self._run is run else None)

    def _tick(self) -> None:
        run = self._run
        if run is None:
            return
        now = time.monotonic()
        self._apply(run.bridge.tick(now, self.params.current.panorama_timeout_s))
        reason = self.ledger.overdue(now, self.params.current.decision_timeout_s)
        if reason and self._run is run:
            self.get_logger().error(f"episode {run.episode_id}: {reason}")
            self._apply(run.bridge.fail(Outcome.TIMEOUT, reason))

    # ------------------------------------------------------------------ end
    def _publish_path(self, run: _Run) -> None:
        self._path_pub.publish(trajectory_path(self.graph, run.bridge.walk.trajectory, run.start_heading, self.frame,
                                               self.get_clock().now().to_msg()))

    def _end(self, run: _Run, outcome: Outcome, reason: str = "") -> None:
        end = self.ledger.end(outcome, time.monotonic(), reason)
        self._run = None
        self._blocked_total += len(run.bridge.walk.blocked)
        self._publish_path(run)
        self._result_pub.publish(result_to_msg(end, Header(stamp=self.get_clock().now().to_msg(), frame_id=self.frame)))
        self.get_logger().info(f"episode {run.episode_id} {outcome}: {len(end.trajectory)} waypoints, {end.tl:.2f} m, object "
                               f"{end.pred_obj_id or '-'} in {end.elapsed_s:.1f} s" + (f" ({reason})" if reason else ""))

    def abort(self, reason: str) -> None:
        if self._run is not None:
            self._apply(self._run.bridge.fail(Outcome.ABORTED, reason))

    def destroy_node(self) -> None:
        self._worker.shutdown(wait=True, cancel_futures=True)
        super().destroy_node()

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        self._rejections.flush()
        run, posed = self._run, self._pose is not None
        phase = run.bridge.phase.value if run else ""
        values = {
            "map": self.graph.name, "mode": self.params.current.mode, "observation_space": self.space,
            "running": run.episode_id if run else "", "phase": phase, "step": str(run.bridge.walk.steps) if run else "",
            "blocked_edges": str(self._blocked_total + (len(run.bridge.walk.blocked) if run else 0)),
            "pose": "yes" if posed else "none yet", **self._rejections.values(), **self.ledger.outcome_values(),
        }
        message = (f"running {run.episode_id} ({phase})" if run else "idle") if posed else "no robot pose"
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: map bridge", "navq", diagnostics.OK if posed else diagnostics.WARN,
                                    message, values)
        self._diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), [status]))


def main(args: list[str] | None = None) -> int:
    return spin_node(args, "map_bridge_node", __doc__, PARAMS, MapBridgeNode, lambda node: node.abort("map_bridge_node shutting down"))


if __name__ == "__main__":
    sys.exit(main())
