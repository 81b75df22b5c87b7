"""Topic and service names of navq (relative, so a namespace and remapping apply).

Run the nodes in a namespace (``--ros-args -r __ns:=/robot1``) and every name below
resolves under it; remap one (``-r goal_pose:=/goal_pose``) to plug into Nav2.
``/diagnostics`` is absolute on purpose: the ROS diagnostics aggregator listens there.
"""

from __future__ import annotations

INSTRUCTION = "instruction"  # navq_msgs/Instruction, LATCHED (sim_node -> agent_node)
OBSERVATION = "observation"  # navq_msgs/Observation, STEP (sim_node -> qmodel_node, agent_node)
Q_FEATURES = "q_features"  # navq_msgs/QFeatures, STEP (qmodel_node -> agent_node)
DECISION = "decision"  # navq_msgs/Decision, STEP (agent_node -> sim_node)
EPISODE_RESULT = "episode_result"  # navq_msgs/EpisodeResult, STEP (sim_node -> anyone)
TRAJECTORY = "trajectory"  # nav_msgs/Path, VIEW (sim_node -> RViz)
GRAPH_MARKERS = "graph_markers"  # visualization_msgs/MarkerArray, LATCHED (sim_node -> RViz)
GOAL_POSE = "goal_pose"  # geometry_msgs/PoseStamped, VIEW (agent_node -> Nav2, when enabled)
DIAGNOSTICS = "/diagnostics"  # diagnostic_msgs/DiagnosticArray, VIEW (every node)

START_EPISODE = "start_episode"  # navq_msgs/srv/StartEpisode (served by sim_node)

__all__ = [
    "DECISION",
    "DIAGNOSTICS",
    "EPISODE_RESULT",
    "GOAL_POSE",
    "GRAPH_MARKERS",
    "INSTRUCTION",
    "OBSERVATION",
    "Q_FEATURES",
    "START_EPISODE",
    "TRAJECTORY",
]
