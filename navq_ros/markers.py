"""RViz views of a scene: the graph as a MarkerArray and the walked trajectory as a Path."""

from __future__ import annotations

from collections.abc import Sequence, Set

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Vector3
from nav_msgs.msg import Path
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from navq_core.graph.navgraph import NavGraph
from navq_ros.conversions import pose_stamped

NODE_SCALE = 0.15  # metres: sphere diameter
GOAL_SCALE = 0.35
EDGE_WIDTH = 0.03
TEXT_HEIGHT = 0.12
TEXT_LIFT = 0.2  # labels float above their node

GREY = ColorRGBA(r=0.6, g=0.6, b=0.6, a=1.0)
EDGE = ColorRGBA(r=0.45, g=0.45, b=0.45, a=0.8)
GOAL = ColorRGBA(r=0.18, g=0.8, b=0.44, a=0.5)
START = ColorRGBA(r=0.61, g=0.35, b=0.71, a=1.0)
WHITE = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)


def _point(xyz: Sequence[float], lift: float = 0.0) -> Point:
    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]) + lift)


def graph_markers(graph: NavGraph, goals: Set[str], start: str, frame_id: str, stamp: Time) -> MarkerArray:
    """Nodes (SPHERE_LIST), goals and start, edges (LINE_LIST) and node labels (TEXT).

    The first marker is a DELETEALL, so a latched array replaces the previous scene.
    """
    header = Header(stamp=stamp, frame_id=frame_id)
    forever = Duration()
    markers = [Marker(header=header, action=Marker.DELETEALL)]

    def make(ns: str, mid: int, kind: int, scale: Vector3, color: ColorRGBA) -> Marker:
        m = Marker(header=header, ns=ns, id=mid, type=kind, action=Marker.ADD, scale=scale, color=color, lifetime=forever)
        m.pose.orientation.w = 1.0
        return m

    nodes = make("nodes", 0, Marker.SPHERE_LIST, Vector3(x=NODE_SCALE, y=NODE_SCALE, z=NODE_SCALE), GREY)
    nodes.points = [_point(p) for p in graph.positions]
    markers.append(nodes)
    goal = make("goals", 0, Marker.SPHERE_LIST, Vector3(x=GOAL_SCALE, y=GOAL_SCALE, z=GOAL_SCALE), GOAL)
    goal.points = [_point(graph.position(g)) for g in sorted(goals) if g in graph]
    markers.append(goal)
    first = make("start", 0, Marker.SPHERE_LIST, Vector3(x=2 * NODE_SCALE, y=2 * NODE_SCALE, z=2 * NODE_SCALE), START)
    first.points = [_point(graph.position(start))]
    markers.append(first)
    edges = make("edges", 0, Marker.LINE_LIST, Vector3(x=EDGE_WIDTH), EDGE)
    e = graph.edges
    for a, b in sorted({(min(a, b), max(a, b)) for a, b in zip(e.src.tolist(), e.dst.tolist())}):  # each edge once
        edges.points += [_point(graph.positions[a]), _point(graph.positions[b])]
    markers.append(edges)
    for i, node_id in enumerate(graph.ids):
        label = make("labels", i, Marker.TEXT_VIEW_FACING, Vector3(z=TEXT_HEIGHT), WHITE)
        label.pose.position = _point(graph.positions[i], TEXT_LIFT)
        label.text = node_id
        markers.append(label)
    return MarkerArray(markers=markers)


def trajectory_path(graph: NavGraph, trajectory: Sequence[str], start_heading: float, frame_id: str, stamp: Time) -> Path:
    """The viewpoints walked, each oriented along the edge that led there."""
    poses = []
    for k, node in enumerate(trajectory):
        heading = start_heading if k == 0 or trajectory[k - 1] == node else graph.heading_elevation(trajectory[k - 1], node)[0]
        poses.append(pose_stamped(graph.position(node), heading, frame_id, stamp))
    return Path(header=Header(stamp=stamp, frame_id=frame_id), poses=poses)


__all__ = ["graph_markers", "trajectory_path"]
