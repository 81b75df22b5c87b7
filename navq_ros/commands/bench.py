"""``navq bench ros``: the ROS-overhead benchmark (:mod:`navq_ros.bench`) as a ``navq.benches`` plugin.

Its options join ``navq bench``'s parser; rclpy loads only when it runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from navq_ros.commands import require_ros, run_isolated
from navq_ros.isolation import add_arguments as add_isolation_arguments

DEFAULT_EPISODES = 6  # = navq_ros.bench.DEFAULT_EPISODES, which imports numpy (tests/ros/test_ros_commands.py keeps them equal)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, default=None, help="ros: agent checkpoint (default: the shipped package://navq_ros/checkpoints/synthetic/navq.pt if installed, else a random-init one)")
    parser.add_argument("--ros-episodes", type=int, default=DEFAULT_EPISODES, help="ros: episodes timed (after one warm-up episode)")
    add_isolation_arguments(parser)  # ros: its nodes' DDS domain (default: a free one, this machine only)


def run(args: argparse.Namespace) -> dict:
    require_ros()
    from navq_ros.bench import bench_ros  # rclpy from here on

    reverie_dir = getattr(args, "reverie_dir", None)  # navq bench's --reverie-dir (also train's)
    return run_isolated("bench ros", args, lambda _tags: bench_ros(args.checkpoint, args.ros_episodes, reverie_dir=reverie_dir))
