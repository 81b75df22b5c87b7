"""``navq robot-demo``: the robot path, end to end on this machine.

A fake robot (fake_robot_node) stands in a synthetic unseen house; map_bridge_node loads
that house's map as a Nav2 route-graph GeoJSON and turns the robot's sensors into the
agent's observations; qmodel_node and agent_node are the same processes as on a real
robot. Every move goes out on ``goal_pose`` and ends when the robot's ``amcl_pose``
reaches the waypoint. ``--mode labels`` (default) feeds per-view object labels to the
shipped text agent; ``--mode clip`` renders camera images and encodes them with open_clip
(``--clip-weights PATH``; ``--clip-random`` for a smoke run with random weights, which
only makes sense with an agent trained on CLIP features). ``--compare-sim`` runs the same
episodes through sim_node afterwards and prints both tables. The last line is a short JSON
summary; ``--metrics`` keeps every episode's trajectory and round trips too.

Examples::

    navq robot-demo
    navq robot-demo --episodes 6 --speed 10 --compare-sim --metrics robot.json
    navq robot-demo --mode clip --checkpoint my_clip_agent.pt --clip-weights open_clip_pytorch_model.bin
"""

from __future__ import annotations

import argparse
from pathlib import Path

from navq_ros.commands import require_ros, run_isolated
from navq_ros.isolation import add_arguments as add_isolation_arguments

DEFAULT_EPISODES = 4  # about a minute here (53 s measured), start-up included
DEFAULT_SPEED_MPS = 5.0  # faster than a real robot, so the walkthrough stays short


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robot-demo", help="run the agent on a fake robot through map_bridge_node (goal_pose, arrival)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help=f"number of episodes (default {DEFAULT_EPISODES})")
    p.add_argument("--split", default="val_unseen", help="synthetic split of the houses (default val_unseen)")
    p.add_argument("--checkpoint", type=Path, default=None, help="agent checkpoint (default: the shipped package://navq_ros/checkpoints/synthetic/navq.pt)")
    p.add_argument("--mode", choices=("labels", "clip"), default="labels", help="map_bridge_node's observation mode")
    p.add_argument("--clip-weights", default="", help="clip mode: local open_clip weights file")
    p.add_argument("--clip-random", action="store_true", help="clip mode: random open_clip weights (smoke tests only)")
    p.add_argument("--speed", type=float, default=DEFAULT_SPEED_MPS, help=f"fake robot speed, m/s (default {DEFAULT_SPEED_MPS:g})")
    p.add_argument("--compare-sim", action="store_true", help="also run the same episodes through sim_node and compare")
    p.add_argument("--params", type=Path, default=None, help="ROS params YAML for the nodes (default: navq_ros's config/navq.yaml)")
    p.add_argument("--metrics", type=Path, default=None, help="write the summary JSON here, with every episode's trajectory and round trips")
    p.add_argument("--show-node-output", action="store_true", help="print every line the nodes log (default: warnings and errors)")
    add_isolation_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    require_ros()
    from navq_ros import robot_demo as demo  # rclpy from here on

    bridge = {}
    if args.mode == "clip":
        bridge = {"clip.weights": args.clip_weights, "clip.allow_random": bool(args.clip_random), "panorama_rows": ["level"]}
    return run_isolated("robot-demo", args, lambda tags: demo.run_robot_demo(
        args.episodes, args.checkpoint, args.mode, args.split, speed_mps=args.speed, compare_sim=args.compare_sim,
        metrics=args.metrics, params=args.params, bridge=bridge, verbose=args.show_node_output, tags=tags))
