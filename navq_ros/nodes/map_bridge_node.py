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
  the view texts of training (navq_core.robot.labels), encoded with ``encoder``:
  space ``text:<encoder>``. The shipped agents are text agents: use this mode.
- ``clip``: ``sensor_msgs/Image`` frames of the ``cameras`` (yaw offset and pitch each; a
  single camera on a robot that turns in place works too), binned into 12 headings x 3
  elevations by the robot's yaw at each frame's stamp (missing elevations copy the nearest
  covered row), encoded with open_clip (``clip.model``, local ``clip.weights``) in a worker
  thread: space ``image:<clip>``. Only for agents trained on CLIP view features.

    ros2 run navq_ros map_bridge_node --ros-args -p map:=/path/map.geojson -p mode:=labels
"""

from __future__ import annotations

import enum
import math
import secrets
import sys
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from navq_msgs.msg import Decision, EpisodeResult, Instruction, Observation, ViewDetections
from navq_msgs.srv import StartEpisode
from sensor_msgs.msg import Image
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from navq_core.agent.inputs import ObjectInput, StepInput
from navq_core.agent.spaces import IMAGE_SPACE, TEXT_SPACE, observation_space
from navq_core.constants import NUM_HEADINGS, REVERIE_MAX_STEPS
from navq_core.errors import NavqInputError
from navq_core.graph.geometry import heading_from_yaw
from navq_core.graph.navgraph import NavGraph
from navq_core.robot.arrival import ArrivalMonitor, Leg, LegStatus
from navq_core.robot.labels import Detection, floor_cue_of, labels_observation
from navq_core.robot.panorama import Panorama
from navq_core.walk import KnownMapWalk
from navq_ros import diagnostics, qos, topics
from navq_ros.conversions import check_decision, detections_from_msg, floats, pose_stamped, step_to_msg, yaw_of
from navq_ros.markers import graph_markers, trajectory_path
from navq_ros.nodes.common import spin_node
from navq_ros.params import Param, declare_all, value

MODES = ("labels", "clip")
POSE_TYPES = ("amcl", "odom", "pose")  # PoseWithCovarianceStamped (amcl_pose), nav_msgs/Odometry, PoseStamped
GOAL_INTERFACES = ("topic", "action")
ROWS = {"down": 0, "level": 1, "up": 2}  # panorama rows by name (-30, 0, +30 deg)
TICK_S = 0.05  # how often legs, panoramas and the decision timeout are checked
POSE_HISTORY = 400  # poses kept to look the robot's yaw up at a camera frame's stamp
SENSOR_DEPTH = 64  # a turning robot sends a burst of frames: keep them all
IMAGE_ENCODINGS = {"rgb8": False, "bgr8": True}  # supported sensor_msgs/Image encodings -> reverse channels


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
    Param("cameras", ("camera/image_raw:0:0",), "clip mode: 'topic:yaw_offset_deg:pitch_deg' per camera (yaw counter-clockwise "
          "from the robot's front, REP 103)", read_only=True, check=_cameras),
    Param("panorama_rows", ("down", "level", "up"), "the rows the sensors cover (down, level, up): a panorama is complete "
          "when every heading of these has a view; clip mode copies covered rows into the others", read_only=True, check=_rows),
    Param("panorama_timeout_s", 5.0, "give up waiting for a complete panorama after this long (missing views: empty in labels "
          "mode, copied in clip mode)", low=0.1, high=3600.0),
    Param("min_score", 0.0, "labels mode: ignore detections with a lower score", low=0.0, high=1.0),
    Param("pose_topic", "amcl_pose", "the robot's pose in the map frame (relative names resolve in the node's namespace)",
          read_only=True),
    Param("pose_type", "amcl", "type of pose_topic: amcl (PoseWithCovarianceStamped), odom (nav_msgs/Odometry), pose (PoseStamped)",
          read_only=True, choices=POSE_TYPES),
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
    Param("diagnostics_period_s", 1.0, "period of the /diagnostics status", read_only=True, low=0.1, high=3600.0),
)


class Phase(enum.Enum):
    SENSING = "sensing"  # collecting the panorama at the current waypoint
    ENCODING = "encoding"  # the worker encodes it
    DECIDING = "deciding"  # the observation is out, waiting for the agent
    DRIVING = "driving"  # legs of the chosen move
    RETURNING = "returning"  # a leg failed: back to the last waypoint reached
    FINISHING = "finishing"  # the budget ran out: to the agent's fallback waypoint


@dataclass
class _Run:
    """The running episode."""

    episode_id: str
    instr_id: str
    walk: KnownMapWalk
    start_heading: float
    phase: Phase = Phase.SENSING
    since: float = 0.0  # monotonic time the phase began
    sense_after_ns: int = 0  # ROS time of arrival: sensor frames older than this are of somewhere else
    labels: Panorama = field(default_factory=Panorama)
    images: Panorama = field(default_factory=Panorama)
    path: deque = field(default_factory=deque)  # waypoints still to drive
    leg: Leg | None = None
    pred_obj_id: str = ""
    fallback_waypoint: str = ""  # where the agent said to end if the budget runs out, and what to ground there
    fallback_obj_id: str = ""
    started: float = 0.0
    round_trips: list[float] = field(default_factory=list)  # ms, observation out -> decision in, per decision applied


@dataclass(frozen=True)
class _Camera:
    topic: str
    yaw_offset: float  # rad, ROS convention
    pitch: float  # rad, + up


class MapBridgeNode(Node):
    """Runs one episode at a time on the robot (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("map_bridge_node", **kwargs)
        declare_all(self, PARAMS)
        from navq_core.graph.loaders import load_graph

        if not value(self, "map"):
            raise NavqInputError("parameter 'map' is empty: give the robot's map (GeoJSON or tmap2)", "map_bridge_node")
        self.graph: NavGraph = load_graph(value(self, "map"))
        self.frame = value(self, "frame_id") or self.graph.frame
        self.mode = value(self, "mode")
        self.encoder = self._make_encoder()
        kind = TEXT_SPACE if self.mode == "labels" else IMAGE_SPACE
        self.space = observation_space(kind, self.encoder.name)
        self.arrival = ArrivalMonitor(value(self, "arrival_tolerance_m"), value(self, "arrival_timeout_s"), value(self, "match_z"))
        self.rows = sorted({ROWS[r] for r in value(self, "panorama_rows")})
        self._run: _Run | None = None
        self._runs = 0
        self._session = secrets.token_hex(3)
        self._pose: tuple[np.ndarray, float] | None = None  # the latest position and yaw
        self._yaws: deque[tuple[int, float]] = deque(maxlen=POSE_HISTORY)  # (stamp ns, yaw)
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="navq-encode")
        self._encoded: deque[tuple[str, int, Future]] = deque()  # (episode, step, future) done by the worker
        self._wake = self.create_guard_condition(self._on_encoded)
        self._outcomes: dict[str, int] = {}
        self._blocked_total = 0
        self._rejected = 0
        self._nav2 = self._nav2_client() if value(self, "goal_interface") == "action" else None

        self._instruction_pub = self.create_publisher(Instruction, topics.INSTRUCTION, qos.LATCHED)
        self._obs_pub = self.create_publisher(Observation, topics.OBSERVATION, qos.STEP)
        self._result_pub = self.create_publisher(EpisodeResult, topics.EPISODE_RESULT, qos.STEP)
        self._goal_pub = self.create_publisher(PoseStamped, topics.GOAL_POSE, qos.VIEW)
        self._path_pub = self.create_publisher(Path, topics.TRAJECTORY, qos.VIEW)
        self._markers_pub = self.create_publisher(MarkerArray, topics.GRAPH_MARKERS, qos.LATCHED)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.VIEW)
        self.create_subscription(Decision, topics.DECISION, self._on_decision, qos.STEP)
        self._subscribe_pose()
        sensor_qos = QoSProfile(depth=SENSOR_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT)  # takes reliable publishers too
        self.create_subscription(ViewDetections, topics.DETECTIONS, self._on_detections, sensor_qos)
        if self.mode == "clip":
            for cam in self._cameras():
                self.create_subscription(Image, cam.topic, lambda msg, cam=cam: self._on_image(msg, cam), sensor_qos)
        self.create_service(StartEpisode, topics.START_EPISODE, self._on_start)
        self.create_timer(TICK_S, self._tick)
        self.create_timer(value(self, "diagnostics_period_s"), self._publish_diagnostics)
        self.get_logger().info(f"ready: map {self.graph.name} ({len(self.graph)} waypoints, frame {self.frame}), mode {self.mode}, "
                               f"observation space {self.space}")

    # ------------------------------------------------------------------ set-up
    def _make_encoder(self):
        from navq_core.encoders import default_cache_dir, make_text_encoder

        if self.mode == "labels":
            spec = value(self, "encoder")
            if spec.startswith("clip"):
                raise NavqInputError("labels mode takes a text encoder (minilm, hash); for CLIP features use mode clip",
                                     "map_bridge_node encoder")
            return make_text_encoder(spec, cache_dir=default_cache_dir())
        weights = value(self, "clip.weights")
        if not weights and not value(self, "clip.allow_random"):
            raise NavqInputError("clip mode needs clip.weights (a local open_clip weights file)", "map_bridge_node clip.weights")
        spec = f"clip:{value(self, 'clip.model')}:{weights or 'random'}"
        return make_text_encoder(spec, cache_dir=None, allow_random=value(self, "clip.allow_random"))

    def _cameras(self) -> list[_Camera]:
        out = []
        for spec in value(self, "cameras"):
            topic, yaw, pitch = spec.rsplit(":", 2)
            out.append(_Camera(topic, math.radians(float(yaw)), math.radians(float(pitch))))
        return out

    def _subscribe_pose(self) -> None:
        kind, topic = value(self, "pose_type"), value(self, "pose_topic")
        msg_type = {"amcl": PoseWithCovarianceStamped, "odom": Odometry, "pose": PoseStamped}[kind]
        # amcl_pose is latched (transient local) in Nav2; a volatile subscription still gets every new pose.
        self.create_subscription(msg_type, topic, self._on_pose, QoSProfile(depth=SENSOR_DEPTH))

    def _nav2_client(self):
        try:
            from nav2_msgs.action import NavigateToPose
        except ImportError as err:
            raise NavqInputError("goal_interface 'action' needs nav2_msgs (on a ROS 2 install: apt install "
                                 "ros-jazzy-nav2-msgs); use goal_interface 'topic' (goal_pose) otherwise",
                                 "map_bridge_node goal_interface") from err
        from rclpy.action import ActionClient

        return ActionClient(self, NavigateToPose, "navigate_to_pose"), NavigateToPose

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
        self._check_leg()

    def _yaw_at(self, stamp_ns: int) -> float | None:
        """The robot's yaw at a frame's stamp: the latest pose not newer than it."""
        best = None
        for t, yaw in self._yaws:
            if t <= stamp_ns:
                best = yaw
        return best

    def _waypoint_here(self) -> tuple[str, float]:
        """The nearest waypoint to the robot and its distance."""
        k, d = self.arrival.nearest(self._pose[0], self.graph.positions)
        return self.graph.ids[k], d

    # ------------------------------------------------------------------ start
    def _on_start(self, request: StartEpisode.Request, response: StartEpisode.Response) -> StartEpisode.Response:
        response.num_episodes = 1
        if self._run is not None:
            response.message = f"episode {self._run.episode_id} is running ({self._run.phase.value})"
            return response
        if not request.text.strip():
            response.message = "map_bridge_node needs the instruction in 'text'"
            return response
        listeners, needed = self._obs_pub.get_subscription_count(), value(self, "min_listeners")
        if listeners < needed:
            response.message = f"{listeners} of {needed} subscribers of '{self._obs_pub.topic_name}' are up (is agent_node?)"
            return response
        if self._pose is None:
            response.message = f"no robot pose yet on '{value(self, 'pose_topic')}'"
            return response
        start, dist = self._waypoint_here()
        if not self.arrival.at(self._pose[0], self.graph.position(start)):
            response.message = (f"the robot is {dist:.2f} m from the nearest waypoint {start!r} (tolerance "
                                f"{value(self, 'arrival_tolerance_m'):g} m): drive it onto the map first")
            return response
        self._runs += 1
        instr_id = request.instr_id or "robot"
        run = _Run(f"{instr_id}#{self._runs}.{self._session}", instr_id, KnownMapWalk(self.graph, start, value(self, "max_steps")),
                   heading_from_yaw(self._pose[1]), started=time.monotonic())
        self._run = run
        stamp = self.get_clock().now().to_msg()
        self._markers_pub.publish(graph_markers(self.graph, set(), start, self.frame, stamp))
        self._instruction_pub.publish(Instruction(
            header=Header(stamp=stamp, frame_id=self.frame), episode_id=run.episode_id, step=0, instr_id=instr_id,
            scan=self.graph.name, text=request.text, feature_space=self.space, max_steps=run.walk.max_steps))
        self.get_logger().info(f"episode {run.episode_id} from {start}: {request.text!r}")
        self._sense(run)
        response.accepted, response.episode_id, response.instr_id = True, run.episode_id, instr_id
        response.message = f"started at waypoint {start} of {self.graph.name}"
        return response

    # ------------------------------------------------------------------ sensing
    def _enter(self, run: _Run, phase: Phase) -> None:
        run.phase, run.since = phase, time.monotonic()

    def _sense(self, run: _Run) -> None:
        """Start collecting the panorama at the current waypoint (frames from now on)."""
        run.labels, run.images = Panorama(), Panorama()
        run.sense_after_ns = self.get_clock().now().nanoseconds
        self._enter(run, Phase.SENSING)

    def _sensing(self, stamp) -> _Run | None:
        run = self._run
        if run is None or run.phase is not Phase.SENSING:
            return None
        return run if Time.from_msg(stamp).nanoseconds >= run.sense_after_ns else None

    def _on_detections(self, msg: ViewDetections) -> None:
        run = self._sensing(msg.header.stamp)
        if run is None:
            return
        try:
            dets = detections_from_msg(msg, value(self, "min_score"))
        except NavqInputError as err:
            self._reject(str(err))
            return
        run.labels.add(msg.view_heading, msg.view_elevation, dets)
        self._maybe_complete(run)

    def _on_image(self, msg: Image, cam: _Camera) -> None:
        run = self._sensing(msg.header.stamp)
        if run is None:
            return
        yaw = self._yaw_at(Time.from_msg(msg.header.stamp).nanoseconds)
        try:
            image = _image_array(msg, cam.topic)
        except NavqInputError as err:
            self._reject(str(err))
            return
        if yaw is None:
            return  # no pose that old yet
        run.images.add(heading_from_yaw(yaw + cam.yaw_offset), cam.pitch, image)
        self._maybe_complete(run)

    def _maybe_complete(self, run: _Run, timed_out: bool = False) -> None:
        pano = run.labels if self.mode == "labels" else run.images
        if not (timed_out or pano.covers(self.rows)):
            return
        if self.mode == "clip" and len(pano) == 0:
            self._end(run, "timeout", f"no camera image within panorama_timeout_s = {value(self, 'panorama_timeout_s'):g} s")
            return
        if timed_out:
            self.get_logger().warning(f"episode {run.episode_id}: panorama at {run.walk.current} has {len(pano)} of "
                                      f"{len(self.rows) * NUM_HEADINGS} views after {value(self, 'panorama_timeout_s'):g} s; filling the rest")
        self._enter(run, Phase.ENCODING)
        future = self._worker.submit(self._encode, run.walk.current, dict(run.labels.cells),
                                     run.images.filled() if self.mode == "clip" else None)
        key = (run.episode_id, run.walk.steps)
        future.add_done_callback(lambda f: (self._encoded.append((*key, f)), self._wake.trigger()))

    def _encode(self, node: str, labels: dict[int, list[Detection]], images: list[np.ndarray] | None):
        """Worker thread: (views (36, D), objects) of a waypoint."""
        meta = self.graph.metadata.get(node, {})
        obs = labels_observation(node, labels, floor_cue_of(meta), str(meta.get("description", "")))
        if images is None:
            views = self.encoder.encode(list(obs.view_texts))
        else:  # filled cells share their source frame's array: encode each frame once
            distinct = {id(im): im for im in images}
            order = {key: j for j, key in enumerate(distinct)}
            views = self.encoder.encode_images(list(distinct.values()))[[order[id(im)] for im in images]]
        names = self.encoder.encode([o.name for o in obs.objects]) if obs.objects else np.zeros((0, views.shape[1]), np.float32)
        objects = tuple(ObjectInput(o.obj_id, names[j], o.heading, o.elevation, o.size) for j, o in enumerate(obs.objects))
        return np.asarray(views, dtype=np.float32), objects, [o.name for o in obs.objects]

    def _on_encoded(self) -> None:
        while self._encoded:
            episode_id, step, future = self._encoded.popleft()
            run = self._run
            if run is None or run.episode_id != episode_id or run.walk.steps != step or run.phase is not Phase.ENCODING:
                continue
            try:
                views, objects, names = future.result()
            except (NavqInputError, ValueError, RuntimeError) as err:
                self.get_logger().error(f"episode {episode_id}: cannot encode the panorama: {err}")
                self._end(run, "aborted", f"encoding failed: {err}")
                continue
            self._publish_observation(run, views, objects, names)

    def _publish_observation(self, run: _Run, views: np.ndarray, objects: tuple, names: list[str]) -> None:
        walk = run.walk
        step = StepInput(run.episode_id, walk.steps, walk.current, self.graph.position(walk.current).copy(),
                         walk.heading(run.start_heading), views, walk.candidates(), objects, tuple(sorted(walk.blocked)))
        msg = step_to_msg(step, run.episode_id, object_names=names, frame_id=self.frame)
        self._publish_path(run)  # first: the path is not on the observation -> decision critical path
        msg.header.stamp = self.get_clock().now().to_msg()
        self._enter(run, Phase.DECIDING)
        self._obs_pub.publish(msg)

    # ------------------------------------------------------------------ decisions
    def _reject(self, reason: str) -> None:
        self._rejected += 1
        self.get_logger().warning(f"rejected: {reason}", throttle_duration_sec=1.0)

    def _on_decision(self, msg: Decision) -> None:
        run = self._run
        if run is None or msg.episode_id != run.episode_id:
            self._reject(f"decision of stale episode {msg.episode_id!r}")
            return
        if run.phase is not Phase.DECIDING or msg.step != run.walk.steps:
            self._reject(f"episode {run.episode_id}: decision for step {msg.step} while {run.phase.value} step {run.walk.steps}")
            return
        try:
            check_decision(msg)
        except NavqInputError as err:
            self._reject(str(err))
            self._end(run, "rejected", str(err))
            return
        walk = run.walk
        if not msg.stop and msg.waypoint_id not in walk.known_nodes():
            reason = f"unknown waypoint {msg.waypoint_id!r}: not on the agent's map of {self.graph.name}"
            self._reject(reason)
            self._end(run, "rejected", reason)
            return
        walk.steps += 1
        run.round_trips.append(1e3 * (time.monotonic() - run.since))  # since the observation went out (DECIDING)
        if msg.stop:
            run.pred_obj_id = msg.object_id
            self._end(run, "stopped")
            return
        run.fallback_waypoint, run.fallback_obj_id = msg.fallback_waypoint_id, msg.fallback_object_id
        try:
            path = walk.plan(msg.waypoint_id)
        except nx.NetworkXNoPath:  # the agent kept a node that blocked edges cut off: it learns so from the next observation
            self.get_logger().warning(f"episode {run.episode_id}: {msg.waypoint_id} is cut off by blocked edges; staying")
            path = []
        self._drive(run, path, Phase.DRIVING)  # the last move of the budget is driven too, then the fallback (as in sim)

    # ------------------------------------------------------------------ driving
    def _drive(self, run: _Run, path: list[str], phase: Phase) -> None:
        run.path = deque(path)
        self._enter(run, phase)
        self._next_leg(run)

    def _next_leg(self, run: _Run) -> None:
        if not run.path:
            run.leg = None
            self._moved(run)
            return
        target = run.path.popleft()
        source = run.walk.current
        goal = self.graph.position(target)
        run.leg = Leg(source, target, goal, time.monotonic())
        heading = self.graph.heading_elevation(source, target)[0] if source != target else heading_from_yaw(self._pose[1])
        goal_msg = pose_stamped(goal, heading, self.frame, self.get_clock().now().to_msg())
        self._goal_pub.publish(goal_msg)
        if self._nav2 is not None:
            self._send_nav2(run, goal_msg)
        self._check_leg()

    def _send_nav2(self, run: _Run, goal_msg: PoseStamped) -> None:
        client, action = self._nav2
        leg = run.leg
        future = client.send_goal_async(action.Goal(pose=goal_msg))

        def on_result(result_future) -> None:
            from action_msgs.msg import GoalStatus

            if run.leg is leg and result_future.result().status != GoalStatus.STATUS_SUCCEEDED:
                self._leg_failed(run, "Nav2 reported the goal as failed")

        def on_goal(goal_future) -> None:
            handle = goal_future.result()
            if not handle.accepted:
                if run.leg is leg:
                    self._leg_failed(run, "Nav2 rejected the goal")
                return
            handle.get_result_async().add_done_callback(on_result)

        future.add_done_callback(on_goal)

    def _check_leg(self) -> None:
        run = self._run
        if run is None or run.leg is None or run.phase not in (Phase.DRIVING, Phase.RETURNING, Phase.FINISHING):
            return
        status = self.arrival.status(run.leg, None if self._pose is None else self._pose[0], time.monotonic())
        if status is LegStatus.ARRIVED:
            leg, run.leg = run.leg, None
            if leg.target != run.walk.current:
                run.walk.arrive(leg.target)
            self._next_leg(run)
        elif status is LegStatus.TIMED_OUT:
            self._leg_failed(run, f"not within {self.arrival.tolerance_m:g} m of {run.leg.target} after {self.arrival.timeout_s:g} s")

    def _leg_failed(self, run: _Run, why: str) -> None:
        leg, run.leg = run.leg, None
        if leg is None:
            return
        if run.phase is Phase.RETURNING or leg.source == leg.target:
            self.get_logger().warning(f"episode {run.episode_id}: could not return to {leg.target} ({why}); sensing here anyway")
            self._moved(run, returned=True)
            return
        self._blocked_total += 1
        run.walk.block(leg.source, leg.target)
        self.get_logger().warning(f"episode {run.episode_id}: edge {leg.source} -> {leg.target} blocked ({why}); "
                                  f"back to {run.walk.current}, the agent replans")
        if run.phase is Phase.FINISHING:
            self._end(run, "budget")
            return
        self._drive(run, [run.walk.current], Phase.RETURNING)

    def _moved(self, run: _Run, returned: bool = False) -> None:
        """The legs of a move are done (or abandoned): sense, or end when the budget is spent."""
        self._publish_path(run)
        if run.phase is Phase.FINISHING:
            run.pred_obj_id = run.fallback_obj_id
            self._end(run, "budget")
            return
        if run.walk.steps >= run.walk.max_steps:  # the budget ran out: go where the agent said it would end
            target = run.fallback_waypoint or None
            run.pred_obj_id = run.fallback_obj_id
            if target is None or target == run.walk.current:
                self._end(run, "budget")
                return
            try:
                path = run.walk.plan(target)
            except (ValueError, nx.NetworkXNoPath) as err:  # not on the agent's map, or cut off by a blocked edge
                self.get_logger().warning(f"episode {run.episode_id}: fallback {target!r} unreachable ({err}); staying")
                self._end(run, "budget")
                return
            self._drive(run, path, Phase.FINISHING)
            return
        self._sense(run)

    # ------------------------------------------------------------------ timers
    def _tick(self) -> None:
        run = self._run
        if run is None:
            return
        self._check_leg()
        now = time.monotonic()
        if run.phase is Phase.SENSING and now - run.since >= value(self, "panorama_timeout_s"):
            self._maybe_complete(run, timed_out=True)
        limit = value(self, "decision_timeout_s")
        if run.phase is Phase.DECIDING and limit > 0 and now - run.since >= limit:
            reason = f"no decision for step {run.walk.steps} within {limit:g} s"
            self.get_logger().error(f"episode {run.episode_id}: {reason}")
            self._end(run, "timeout", reason)

    # ------------------------------------------------------------------ end
    def _publish_path(self, run: _Run) -> None:
        self._path_pub.publish(trajectory_path(self.graph, run.walk.trajectory, run.start_heading, self.frame,
                                               self.get_clock().now().to_msg()))

    def _end(self, run: _Run, outcome: str, reason: str = "") -> None:
        walk = run.walk
        traj = walk.trajectory
        tl = sum(self.graph.edge_length(a, b) for a, b in zip(traj, traj[1:]))
        msg = EpisodeResult(
            header=Header(stamp=self.get_clock().now().to_msg(), frame_id=self.frame), episode_id=run.episode_id,
            step=walk.steps, instr_id=run.instr_id, scan=self.graph.name, trajectory=list(traj),
            pred_object_id=run.pred_obj_id if outcome in ("stopped", "budget") else "", outcome=outcome,
            reason=reason or "not scored: a robot map has no ground truth (score the trajectory with navq_core.eval)",
            stopped=outcome == "stopped", tl=tl, ne=math.nan, shortest=math.nan, spl=math.nan, rgspl=math.nan,
            round_trip_ms=floats(run.round_trips))
        self._run = None
        self._outcomes[outcome] = self._outcomes.get(outcome, 0) + 1
        self._publish_path(run)
        self._result_pub.publish(msg)
        self.get_logger().info(f"episode {run.episode_id} {outcome}: {len(traj)} waypoints, {tl:.2f} m, object "
                               f"{msg.pred_object_id or '-'} in {time.monotonic() - run.started:.1f} s"
                               + (f" ({reason})" if reason else ""))

    def abort(self, reason: str) -> None:
        if self._run is not None:
            self._end(self._run, "aborted", reason)

    def destroy_node(self) -> None:
        self._worker.shutdown(wait=True, cancel_futures=True)
        super().destroy_node()

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        run = self._run
        values = {
            "map": self.graph.name, "mode": self.mode, "observation_space": self.space,
            "running": run.episode_id if run else "", "phase": run.phase.value if run else "",
            "step": str(run.walk.steps) if run else "", "blocked_edges": str(self._blocked_total),
            "rejected_messages": str(self._rejected), "pose": "yes" if self._pose is not None else "none yet",
            **{f"outcome_{k}": str(v) for k, v in sorted(self._outcomes.items())},
        }
        level = diagnostics.OK if self._pose is not None else diagnostics.WARN
        message = (f"running {run.episode_id} ({run.phase.value})" if run else "idle") if self._pose is not None else "no robot pose"
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: map bridge", "navq", level, message, values)
        self._diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), [status]))


def _image_array(msg: Image, topic: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an rgb8 / bgr8 sensor_msgs/Image; NavqInputError otherwise."""
    if msg.encoding not in IMAGE_ENCODINGS:
        raise NavqInputError(f"image encoding {msg.encoding!r} is not supported (use {', '.join(IMAGE_ENCODINGS)})", topic)
    if msg.height == 0 or msg.width == 0 or msg.step < 3 * msg.width or len(msg.data) < msg.step * msg.height:
        raise NavqInputError(f"image of {msg.width}x{msg.height} (step {msg.step}) has {len(msg.data)} bytes", topic)
    rows = np.frombuffer(bytes(msg.data), dtype=np.uint8)[: msg.step * msg.height].reshape(msg.height, msg.step)
    image = rows[:, : 3 * msg.width].reshape(msg.height, msg.width, 3)
    return np.ascontiguousarray(image[:, :, ::-1] if IMAGE_ENCODINGS[msg.encoding] else image)


def main(args: list[str] | None = None) -> int:
    return spin_node(args, "map_bridge_node", __doc__, PARAMS, MapBridgeNode, lambda node: node.abort("map_bridge_node shutting down"))


if __name__ == "__main__":
    sys.exit(main())
