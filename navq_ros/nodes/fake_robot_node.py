"""fake_robot_node: a small stand-in robot in a synthetic house, for tests and the walkthrough.

It drives to each ``goal_pose`` along the edges of its map at ``speed_mps`` (0: it never
moves, the stuck robot of the timeout tests), publishes its pose as AMCL does (latched
``amcl_pose``, PoseWithCovarianceStamped in the map frame) and as ``odom``, and while it
stands on a waypoint publishes what its sensors see there every ``sensor_period_s``:

- ``labels``: the 36 views' object labels as ``navq_msgs/ViewDetections`` on ``detections``
  (an ideal detector: the house's visible objects per view);
- ``camera``: a turn in place in 30 deg steps with one level camera, a simple rendered
  ``sensor_msgs/Image`` (rgb8) per step on ``camera/image_raw``, each stamped with the pose of
  that step.

``initialpose`` (RViz's "2D Pose Estimate") puts it anywhere; it starts on ``start_node``
(default: the map's first waypoint).

    ros2 run navq_ros fake_robot_node --ros-args -p map:=house.geojson -p house_seed:=1000
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np
from rclpy.time import Time
from rclpy.node import Node

from geometry_msgs.msg import PoseStamped, PoseWithCovariance, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from navq_msgs.msg import LabelledDetection, ViewDetections
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from navq_core.constants import HEADING_STEP, NUM_HEADINGS
from navq_core.errors import NavqInputError
from navq_core.graph.geometry import heading_from_yaw, view_angles, view_index, yaw_from_heading
from navq_core.robot.motion import RouteMotion
from navq_ros import qos, topics
from navq_ros.conversions import pose, yaw_of
from navq_ros.nodes.common import spin_node
from navq_ros.params import Param, TypedParams


def _edges(specs: tuple[str, ...]) -> str:
    bad = [e for e in specs if len(e.split(">")) != 2 or not all(e.split(">"))]
    return f"edges must be 'a>b' (two waypoint ids), got {bad}" if bad else ""


NODE_SNAP_M = 0.05  # a goal this close to a waypoint is that waypoint
STAMP_STEP_NS = 1_000_000  # 1 ms between the stamps of one turn's steps (each image has its own pose)

PARAMS = (
    Param("map", "", "the map it drives on (the GeoJSON the bridge loads)", read_only=True),
    Param("house_seed", -1, "the synthetic house it is in (its seed; the map must be that house's)", read_only=True,
          low=-1, high=10_000_000),
    Param("start_node", "", "the waypoint it starts on (\"\" = the map's first)", read_only=True),
    Param("speed_mps", 2.0, "driving speed along the edges (0 = never moves: a stuck robot)", low=0.0, high=1000.0),
    Param("rate_hz", 20.0, "pose publishing and motion update rate", read_only=True, low=1.0, high=1000.0),
    Param("sensor_period_s", 0.5, "while standing on a waypoint, publish its sensor data this often", read_only=True,
          low=0.01, high=3600.0),
    Param("labels", True, "publish per-view object labels (labels mode)", read_only=True),
    Param("camera", False, "turn in place and publish rendered camera images (clip mode)", read_only=True),
    Param("image_size", 96, "rendered image width = height, pixels", read_only=True, low=16, high=1024),
    Param("frame_id", "map", "frame of the poses it publishes", read_only=True),
    Param("refuse_edges", (), "edges 'a>b' it will not drive (either way), like a closed door: a goal whose path starts "
          "with one is ignored, so the bridge's arrival timeout fires", read_only=True, check=_edges),
)


@dataclass(frozen=True)
class FakeRobotParams:
    """PARAMS as one value, rebuilt after every accepted set."""

    map: str
    house_seed: int
    start_node: str
    speed_mps: float
    rate_hz: float
    sensor_period_s: float
    labels: bool
    camera: bool
    image_size: int
    frame_id: str
    refuse_edges: tuple[str, ...]


class FakeRobotNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("fake_robot_node", **kwargs)
        self.params = TypedParams(self, PARAMS, FakeRobotParams)
        from navq_core.graph.loaders import load_graph
        from navq_core.synth import generate_house

        p = self.params.current
        if not p.map or p.house_seed < 0:
            raise NavqInputError("give the map and the house_seed of its synthetic house", "fake_robot_node")
        self.graph = load_graph(p.map)
        self.house = generate_house(p.house_seed)
        if set(self.house.graph.ids) != set(self.graph.ids):
            raise NavqInputError(f"the map is not house {self.house.name}'s", p.map)
        start = p.start_node or self.graph.ids[0]
        if start not in self.graph:
            raise NavqInputError(f"start_node {start!r} is not a waypoint of the map", "fake_robot_node")
        self.frame = p.frame_id
        self.motion = RouteMotion(self.graph.position(start).copy())  # navq_core/robot/motion.py
        self.node: str | None = start  # the waypoint it stands on (None while driving)
        self._images: dict[tuple[str, int], np.ndarray] = {}
        self._labels: dict[str, list[list[LabelledDetection]]] = {}  # waypoint -> each view's detections
        self.refused = {frozenset(e.split(">", 1)) for e in p.refuse_edges}
        self._last_sensed = 0.0
        self._pose_pub = self.create_publisher(PoseWithCovarianceStamped, topics.ROBOT_POSE, qos.LATCHED)
        self._odom_pub = self.create_publisher(Odometry, topics.ODOM, qos.VIEW)
        self._det_pub = self.create_publisher(ViewDetections, topics.DETECTIONS, qos.STEP)
        self._image_pub = self.create_publisher(Image, topics.CAMERA, qos.STEP)
        self.create_subscription(PoseStamped, topics.GOAL_POSE, self._on_goal, qos.VIEW)
        self.create_subscription(PoseWithCovarianceStamped, topics.INITIAL_POSE, self._on_initial_pose, qos.VIEW)
        self._dt = 1.0 / p.rate_hz
        self.create_timer(self._dt, self._tick)
        self.get_logger().info(f"in {self.house.name} at {start}; speed {p.speed_mps:g} m/s")

    # ------------------------------------------------------------------ commands
    def _snap(self, xyz: np.ndarray) -> str | None:
        d = np.linalg.norm(self.graph.positions - xyz[:3], axis=1)  # 3D: a waypoint right above another is another
        k = int(np.argmin(d))
        return self.graph.ids[k] if d[k] <= NODE_SNAP_M else None

    def _on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        p = msg.pose.pose
        xyz = np.array([p.position.x, p.position.y, p.position.z])
        node = self._snap(xyz)
        self.motion.place(self.graph.position(node) if node else xyz, yaw_of(p.orientation))
        self.node = node
        self._publish_pose()
        self.get_logger().info(f"placed at {node or xyz.round(2).tolist()}")

    def _on_goal(self, msg: PoseStamped) -> None:
        goal = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])
        target = self._snap(goal)
        here = self.node or self._snap(self.motion.position)
        if target is not None and here is not None:
            path = self.graph.shortest_path(here, target)
            if len(path) > 1 and frozenset(path[:2]) in self.refused:
                self.get_logger().info(f"not driving {path[0]} -> {path[1]} (refuse_edges)")
                return
            route = [self.graph.position(n) for n in path[1:]]
        else:
            route = [goal]
        self.motion.follow(route, yaw_of(msg.pose.orientation))
        if self.motion.driving:
            self.node = None

    # ------------------------------------------------------------------ motion and sensing
    def _tick(self) -> None:
        p = self.params.current
        if self.motion.advance(p.speed_mps * self._dt):
            self.node = self._snap(self.motion.position)
        self._publish_pose()
        now = time.monotonic()
        if self.node is not None and not self.motion.driving and now - self._last_sensed >= p.sensor_period_s:
            self._last_sensed = now
            if p.labels:
                self._publish_labels(self.node)
            if p.camera:
                self._publish_turn(self.node)

    def _publish_pose(self, yaw: float | None = None, stamp=None) -> None:
        stamp = stamp or self.get_clock().now().to_msg()
        header = Header(stamp=stamp, frame_id=self.frame)
        p = pose(self.motion.position, heading_from_yaw(self.motion.yaw if yaw is None else yaw))
        self._pose_pub.publish(PoseWithCovarianceStamped(header=header, pose=PoseWithCovariance(pose=p)))
        self._odom_pub.publish(Odometry(header=header, child_frame_id="base_link", pose=PoseWithCovariance(pose=p)))

    def _publish_labels(self, node: str) -> None:
        from navq_core.robot.house_map import view_detections

        views = self._labels.get(node)
        if views is None:  # what the detector sees at a waypoint never changes: build the messages once
            views = self._labels[node] = [
                [LabelledDetection(id=d.obj_id, label=d.label, attributes=list(d.attributes), score=float(d.score),
                                   heading=d.heading, elevation=d.elevation, distance=d.distance, size=d.size) for d in dets]
                for dets in view_detections(self.house, node)]
        stamp = self.get_clock().now().to_msg()
        for k, dets in enumerate(views):
            heading, elevation = view_angles(k)
            self._det_pub.publish(ViewDetections(header=Header(stamp=stamp, frame_id=self.frame), view_heading=heading,
                                                 view_elevation=elevation, detections=dets))

    def _publish_turn(self, node: str) -> None:
        """Turn in place through the 12 headings: a pose, then the level camera's image, per step."""
        from navq_core.robot.house_map import render_view

        size = self.params.current.image_size
        base = self.get_clock().now().nanoseconds
        start_heading = heading_from_yaw(self.motion.yaw)
        for i in range(NUM_HEADINGS):
            heading = (start_heading + i * HEADING_STEP) % (2 * math.pi)
            k = view_index(heading, 0.0)  # the level row
            stamp = Time(nanoseconds=base + i * STAMP_STEP_NS).to_msg()
            self._publish_pose(yaw_from_heading(heading), stamp)
            image = self._images.get((node, k))
            if image is None:
                image = self._images[(node, k)] = render_view(self.house, node, heading, 0.0, size)
            self._image_pub.publish(Image(header=Header(stamp=stamp, frame_id="camera"), height=size, width=size,
                                          encoding="rgb8", is_bigendian=0, step=3 * size, data=image.tobytes()))
        self._publish_pose()


def main(args: list[str] | None = None) -> int:
    return spin_node(args, "fake_robot_node", __doc__, PARAMS, FakeRobotNode)


if __name__ == "__main__":
    sys.exit(main())
