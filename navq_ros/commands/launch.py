"""``navq launch``: bring up sim_node, qmodel_node and agent_node as separate processes.

One params file for all of them (``--ros-args --params-file``), their output streamed
with ``[node]`` prefixes; Ctrl-C stops them cleanly (SIGINT, then SIGTERM after a
timeout, then SIGKILL), and so does the death of any node (then the exit status is non-zero). The same
as ``ros2 launch navq_ros navq.launch.py`` where ros2 launch is installed.

Examples::

    navq launch
    navq launch --checkpoint runs/agent/best.pt --params my_navq.yaml   # paths relative to this directory
    navq launch --nodes sim_node agent_node --checkpoint package://navq_ros/checkpoints/synthetic/baseline.pt
    navq launch --nodes map_bridge_node qmodel_node agent_node --params my_robot.yaml   # on a robot (README)
    navq launch --namespace robot1   # /robot1/instruction, /robot1/start_episode, /robot1/agent_node's parameters, ...

Importing this module is cheap: the launcher (:mod:`navq_ros.launcher`) is loaded only
when the command runs.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from navq_ros.commands import require_ros
from navq_ros.entry_points import BRINGUP, NODES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("launch", help="start the three ROS 2 nodes (Ctrl-C stops them)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--params", type=Path, default=None, help="ROS params YAML (default: navq_ros's config/navq.yaml, package://navq_ros/config/navq.yaml)")
    p.add_argument("--checkpoint", default=None, help="agent checkpoint for agent_node and qmodel_node (also sets sim_node's encoder; default: the params file's, the shipped agent)")
    p.add_argument("--nodes", nargs="+", choices=tuple(NODES), default=list(BRINGUP),
                   help="which nodes to start (default: sim_node qmodel_node agent_node; on a robot: map_bridge_node qmodel_node agent_node)")
    p.add_argument("--namespace", default="", help="ROS namespace of the nodes, e.g. robot1: every topic, service and parameter lands under /robot1 (default: none)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    require_ros()
    from navq_ros import launcher

    with tempfile.TemporaryDirectory(prefix="navq-launch-") as tmp:
        return launcher.run(args.params, args.checkpoint, args.nodes, Path(tmp), namespace=args.namespace)
