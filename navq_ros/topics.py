"""Topic and service names of navq (relative, so a namespace and remapping apply).

Run the nodes in a namespace (``--ros-args -r __ns:=/robot1``) and every name below
resolves under it; remap one (``-r goal_pose:=/goal_pose``) to plug into Nav2.
``/diagnostics`` is absolute on purpose: the ROS diagnostics aggregator listens there.
"""

from __future__ import annotations

INSTRUCTION = "instruction"  # navq_msgs/Instruction, LATCHED (sim_node -> agent_node, and qmodel_node for FE beside)
OBSERVATION = "observation"  # navq_msgs/Observation, STEP (sim_node -> qmodel_node, agent_node)
Q_FEATURES = "q_features"  # navq_msgs/QFeatures, STEP (qmodel_node -> agent_node)
DECISION = "decision"  # navq_msgs/Decision, STEP (agent_node -> sim_node)
EPISODE_RESULT = "episode_result"  # navq_msgs/EpisodeResult, STEP (sim_node -> anyone)
TRAJECTORY = "trajectory"  # nav_msgs/Path, VIEW (sim_node -> RViz)
GRAPH_MARKERS = "graph_markers"  # visualization_msgs/MarkerArray, LATCHED (sim_node -> RViz)
GOAL_POSE = "goal_pose"  # geometry_msgs/PoseStamped, VIEW (map_bridge_node -> Nav2 / fake_robot_node; agent_node when enabled)
DETECTIONS = "detections"  # navq_msgs/ViewDetections, best effort (robot detector -> map_bridge_node, labels mode)
INITIAL_POSE = "initialpose"  # geometry_msgs/PoseWithCovarianceStamped (RViz "2D Pose Estimate" -> fake_robot_node)
ROBOT_POSE = "amcl_pose"  # geometry_msgs/PoseWithCovarianceStamped, LATCHED (fake_robot_node -> map_bridge_node), as AMCL's
ODOM = "odom"  # nav_msgs/Odometry (fake_robot_node)
CAMERA = "camera/image_raw"  # sensor_msgs/Image (fake_robot_node -> map_bridge_node, clip mode)
DIAGNOSTICS = "/diagnostics"  # diagnostic_msgs/DiagnosticArray, VIEW (every node)

START_EPISODE = "start_episode"  # navq_msgs/srv/StartEpisode (served by sim_node or map_bridge_node)
# A StartEpisode index both servers always refuse, with no side effect: the driver's round trip
# that proves a new server's responses reach it before it asks for a real start.
PROBE_INDEX = -2

__all__ = [
    "CAMERA",
    "DECISION",
    "DETECTIONS",
    "DIAGNOSTICS",
    "EPISODE_RESULT",
    "GOAL_POSE",
    "GRAPH_MARKERS",
    "INITIAL_POSE",
    "INSTRUCTION",
    "OBSERVATION",
    "ODOM",
    "PROBE_INDEX",
    "Q_FEATURES",
    "ROBOT_POSE",
    "START_EPISODE",
    "TRAJECTORY",
]
