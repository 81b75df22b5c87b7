"""ros2 launch navq_ros navq.launch.py [params_file:=FILE] [checkpoint:=PATH] [encoder:=SPEC] [observations:=MODEL] [use_qmodel:=false] [namespace:=NS]

sim_node, qmodel_node and agent_node with one params file (the installed
share/navq_ros/config/navq.yaml by default). ``checkpoint`` overrides agent_node's and
qmodel_node's checkpoint; ``encoder`` must then be that checkpoint's text encoder
and ``observations`` its observation model on a REVERIE scene source (``bbox``, or
``sightline:6`` for checkpoints/reverie_sightline; ``navq launch --checkpoint`` sets both
for you). ``use_qmodel:=false`` leaves qmodel_node out (for a history-only
``checkpoint:=`` such as baseline.pt). The arguments come after the params file, so they
win over its values. Where ros2 launch is not installed, ``navq launch`` does the same.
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
    encoder = LaunchConfiguration("encoder")
    observations = LaunchConfiguration("observations")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params, description="ROS params YAML of the three nodes"),
        DeclareLaunchArgument("checkpoint", default_value="package://navq_ros/checkpoints/synthetic/navq.pt",
                              description="agent checkpoint (package://PKG/PATH, or a path relative to the working directory)"),
        DeclareLaunchArgument("encoder", default_value="minilm", description="the checkpoint's text encoder spec"),
        DeclareLaunchArgument("observations", default_value="bbox",
                              description="the checkpoint's observation model on a REVERIE source (bbox, sightline:RANGE[:distance-words])"),
        DeclareLaunchArgument("use_qmodel", default_value="true", description="false: no qmodel_node (a history-only checkpoint, baseline.pt)"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="ROS namespace of the nodes (e.g. robot1): every topic, service and parameter lands under it"),
        Node(package="navq_ros", executable="sim_node", name="sim_node", output="screen", namespace=namespace,
             parameters=[params, {"encoder": encoder, "reverie.observations": observations}]),
        Node(package="navq_ros", executable="qmodel_node", name="qmodel_node", output="screen", namespace=namespace,
             parameters=[params, {"checkpoint": checkpoint}], condition=IfCondition(LaunchConfiguration("use_qmodel"))),
        Node(package="navq_ros", executable="agent_node", name="agent_node", output="screen", namespace=namespace,
             parameters=[params, {"checkpoint": checkpoint}]),
    ])
