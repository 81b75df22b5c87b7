"""start_episode refusals and malformed sensor input over real DDS: sim_node and map_bridge_node say why, and keep working.

This process plays the driver and, for map_bridge_node, the robot: it publishes the robot's
pose and the detector's ``ViewDetections``. map_bridge_node runs in the namespace ``/robot``
so that its ``start_episode`` does not meet sim_node's.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

import rclpy  # noqa: E402
from geometry_msgs.msg import Point, Pose, PoseWithCovariance, PoseWithCovarianceStamped  # noqa: E402
from navq_msgs.msg import LabelledDetection, Observation, ViewDetections  # noqa: E402
from navq_msgs.srv import StartEpisode  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from conftest import STARTUP_S, LineLog, sim_overrides  # noqa: E402
from navq_core.constants import NUM_HEADINGS  # noqa: E402
from navq_core.process import Bringup  # noqa: E402
from navq_ros import qos, topics  # noqa: E402
from navq_ros.driver import EpisodeDriver  # noqa: E402
from navq_ros.launcher import default_params_file, node_specs, overlay_params  # noqa: E402

NS = "/robot"  # map_bridge_node's namespace
WAIT_S = 15.0
THROTTLE_S = 1.1  # the bridge logs a rejected sensor message at most once a second
# Three waypoints 2 m apart on a line: 1 - 2 - 3.
MAP = {"type": "FeatureCollection", "features": [
    *({"type": "Feature", "geometry": {"type": "Point", "coordinates": [2.0 * k, 0.0]}, "properties": {"id": k + 1}}
      for k in range(3)),
    *({"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[2.0 * k, 0.0], [2.0 * k + 2.0, 0.0]]},
       "properties": {"id": 10 + k, "startid": k + 1, "endid": k + 2}} for k in range(2))]}


@pytest.fixture(scope="module")
def graph(ros_env, overlay_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimpleNamespace]:
    map_path = tmp_path_factory.mktemp("map") / "line.geojson"
    map_path.write_text(json.dumps(MAP))
    overlay = overlay_params(overlay_dir / "refusals.yaml", {
        "sim_node": sim_overrides(min_listeners=0),  # no agent here: only the refusals matter
        f"{NS}/map_bridge_node": {"map": str(map_path), "frame_id": "map", "mode": "labels", "encoder": "hash", "min_listeners": 1,
                            "panorama_rows": ["level"], "panorama_timeout_s": 30.0, "decision_timeout_s": 0.0},
    })
    files = [default_params_file(), overlay]
    specs = node_specs(["sim_node"], files) + node_specs(["map_bridge_node"], files, ["-r", f"__ns:={NS}"])
    log = LineLog()
    bringup = Bringup(specs, sink=log, env=ros_env).start()
    rclpy.init()
    node = EpisodeDriver("test_refusals")
    observations: list[Observation] = []
    g = SimpleNamespace(
        bringup=bringup, node=node, log=log, observations=observations,
        sim=node.create_client(StartEpisode, f"/{topics.START_EPISODE}"),
        bridge=node.create_client(StartEpisode, f"{NS}/{topics.START_EPISODE}"),
        pose=node.create_publisher(PoseWithCovarianceStamped, f"{NS}/{topics.ROBOT_POSE}", qos.POSE),
        detections=node.create_publisher(ViewDetections, f"{NS}/{topics.DETECTIONS}", qos.SENSOR_BURST),
    )
    node.create_subscription(Observation, f"{NS}/{topics.OBSERVATION}", observations.append, qos.STEP)
    try:
        def ready() -> bool:
            assert bringup.failed() is None, bringup.failed()
            return (g.sim.service_is_ready() and g.bridge.service_is_ready() and g.pose.get_subscription_count() >= 1
                    and g.detections.get_subscription_count() >= 1)
        assert node.spin_until(ready, STARTUP_S), "sim_node / map_bridge_node did not come up"
        node.spin_for(1.0)
        yield g
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        bringup.stop()


def _call(g: SimpleNamespace, client, **request) -> StartEpisode.Response:
    future = client.call_async(StartEpisode.Request(**request))
    assert g.node.spin_until(future.done, WAIT_S), "start_episode did not answer"
    return future.result()


def _logged(g: SimpleNamespace, name: str, text: str) -> bool:
    return g.node.spin_until(lambda: any(text in ln for ln in g.log.of(name)), WAIT_S)


def _place(g: SimpleNamespace, x: float, y: float) -> None:
    """Publish the robot's pose (AMCL's message) until the bridge has surely got it."""
    msg = PoseWithCovarianceStamped(header=Header(frame_id="map"), pose=PoseWithCovariance(pose=Pose(position=Point(x=x, y=y))))
    for _ in range(5):
        msg.header.stamp = g.node.get_clock().now().to_msg()
        g.pose.publish(msg)
        g.node.spin_for(0.1)


def _view(g: SimpleNamespace, heading: float, *detections: LabelledDetection, elevation: float = 0.0) -> None:
    g.detections.publish(ViewDetections(header=Header(stamp=g.node.get_clock().now().to_msg(), frame_id="map"),
                                        view_heading=heading, view_elevation=elevation, detections=list(detections)))


def test_sim_node_refuses_a_bad_index_or_instr_id_and_still_serves(graph) -> None:
    r = _call(graph, graph.sim, index=99)
    assert not r.accepted and r.num_episodes == 4 and "episode index 99 out of range (0-3)" in r.message
    r = _call(graph, graph.sim, instr_id="no-such-episode")
    assert not r.accepted and "no episode with instr_id 'no-such-episode'" in r.message
    r = _call(graph, graph.sim, index=topics.PROBE_INDEX, instr_id="synth100000_0_0")  # the driver's probe: refused, whatever else it says
    assert not r.accepted and "episode index -2 is not -1 (the next) or 0-3" in r.message
    r = _call(graph, graph.sim, index=1)  # still serving
    assert r.accepted and r.index == 1 and r.episode_id


def test_map_bridge_node_refuses_no_pose_empty_text_and_a_robot_off_the_map(graph) -> None:
    r = _call(graph, graph.bridge, index=topics.PROBE_INDEX, text="go to the sink")
    assert not r.accepted and r.message.startswith("episode index -2 is not -1")
    r = _call(graph, graph.bridge, text="go to the sink")
    assert not r.accepted and "no robot pose yet on 'amcl_pose'" in r.message
    for text in ("", "   "):
        r = _call(graph, graph.bridge, text=text)
        assert not r.accepted and r.message == "map_bridge_node needs the instruction in 'text'", text
    _place(graph, 2.0, 1.5)  # 1.5 m beside waypoint 2
    r = _call(graph, graph.bridge, text="go to the sink")
    assert not r.accepted
    assert "the robot is 1.50 m from the nearest waypoint '2' (tolerance 0.3 m): drive it onto the map first" in r.message
    assert not graph.observations  # nothing started


def test_malformed_view_detections_are_rejected_and_a_good_panorama_goes_through(graph) -> None:
    _place(graph, 0.0, 0.0)  # on waypoint 1
    r = _call(graph, graph.bridge, text="go to the sink")
    assert r.accepted, r.message
    sink = LabelledDetection(id="obj-1", label="sink", score=0.9, heading=0.0, elevation=0.0, distance=1.0, size=0.1)
    bad = [
        (lambda: _view(graph, math.nan, sink), "view_heading must be finite, got nan"),
        (lambda: _view(graph, 0.0, sink, elevation=math.inf), "view_elevation must be finite, got inf"),
        (lambda: _view(graph, 0.0, LabelledDetection(id="obj-2", label=" ", score=0.9)), "detection 0 (' '): empty id or label"),
        (lambda: _view(graph, 0.0, LabelledDetection(id="obj-3", label="lamp", score=math.nan)), "detection 0 ('lamp') score must be finite"),
        (lambda: _view(graph, 0.0, LabelledDetection(id="obj-4", label="lamp", score=0.9, distance=-1.0)),
         "distance must be >= 0 and size in [0, 1], got -1.0, 0.0"),
    ]
    for publish, reason in bad:
        publish()
        assert _logged(graph, "map_bridge_node", reason), reason
        graph.node.spin_for(THROTTLE_S)
    assert not graph.observations  # a rejected view fills no heading
    for h in range(NUM_HEADINGS):  # a full level row: the panorama is complete
        _view(graph, 2 * math.pi * h / NUM_HEADINGS, *([sink] if h == 0 else []))
    assert graph.node.spin_until(lambda: bool(graph.observations), 45.0), "map_bridge_node published no observation"
    obs = graph.observations[0]
    assert obs.episode_id == r.episode_id and obs.step == 0 and obs.node_id == "1"
    assert [c.id for c in obs.candidates] == ["2"] and [o.id for o in obs.objects] == ["obj-1"]
    assert graph.bringup.failed() is None
