"""ros2 launch navq_ros robot.launch.py map:=FILE [params_file:=FILE] [checkpoint:=PATH] [encoder:=SPEC] [mode:=labels|clip] [use_qmodel:=false] [namespace:=NS]

The robot bring-up: map_bridge_node (in sim_node's place) on the robot's map, qmodel_node
and agent_node, with one params file (share/navq_ros/config/navq.yaml by default).
The arguments come after the params file, so they win over its values; the bridge's other
parameters (``sight_range_m`` for a sightline checkpoint) come from ``params_file``.
``use_qmodel:=false`` leaves qmodel_node out (for a history-only baseline.pt). ``goal_pose`` is remapped
to the absolute ``/goal_pose`` that Nav2's bt_navigator reads.
Start an episode with ``ros2 service call /start_episode navq_msgs/srv/StartEpisode "{text: '...'}"``.
Where ros2 launch is not installed: ``navq launch --nodes map_bridge_node qmodel_node agent_node``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory("navq_ros"), "config", "navq.yaml")
    params = LaunchConfiguration("params_file")
    checkpoint = LaunchConfiguration("checkpoint")
    namespace = LaunchConfiguration("namespace")
    return LaunchDescription([
        DeclareLaunchArgument("map", description="the robot's map: Nav2 route-graph GeoJSON or LCAS tmap2 YAML"),
        DeclareLaunchArgument("params_file", default_value=default_params, description="ROS params YAML of the nodes"),
        DeclareLaunchArgument("checkpoint", default_value="package://navq_ros/checkpoints/synthetic/navq.pt",
                              description="agent checkpoint (package://PKG/PATH, or a path relative to the working directory)"),
        DeclareLaunchArgument("encoder", default_value="minilm", description="labels mode: the checkpoint's text encoder"),
        DeclareLaunchArgument("mode", default_value="labels", description="labels (detector labels) or clip (camera images)"),
        DeclareLaunchArgument("use_qmodel", default_value="true", description="false: no qmodel_node (a history-only checkpoint, baseline.pt)"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="ROS namespace of the nodes (e.g. robot1): every topic, service and parameter lands under it"),
        Node(package="navq_ros", executable="map_bridge_node", name="map_bridge_node", output="screen", namespace=namespace,
             parameters=[params, {"map": LaunchConfiguration("map"), "encoder": LaunchConfiguration("encoder"),
                                  "mode": LaunchConfiguration("mode")}],
             remappings=[("goal_pose", "/goal_pose")]),
        Node(package="navq_ros", executable="qmodel_node", name="qmodel_node", output="screen", namespace=namespace,
             parameters=[params, {"checkpoint": checkpoint}], condition=IfCondition(LaunchConfiguration("use_qmodel"))),
        Node(package="navq_ros", executable="agent_node", name="agent_node", output="screen", namespace=namespace,
             parameters=[params, {"checkpoint": checkpoint, "episode_sources": ["map_bridge_node"]}]),
    ])
