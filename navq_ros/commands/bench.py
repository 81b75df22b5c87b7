"""``navq bench ros`` (the ROS-overhead benchmark, :mod:`navq_ros.bench`) and ``navq bench flood``
(serving an episode under a flood, :mod:`navq_ros.flood`) as ``navq.benches`` plugins.

Their options join ``navq bench``'s parser (``flood`` shares ``ros``'s ``--checkpoint``,
``--ros-episodes`` and domain options); rclpy loads only when one runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from navq_ros.commands import require_ros, run_isolated
from navq_ros.isolation import add_arguments as add_isolation_arguments

DEFAULT_EPISODES = 6  # = navq_ros.bench.DEFAULT_EPISODES, which imports numpy (tests/ros/test_ros_commands.py keeps them equal)
FLOOD_EPISODES = 3  # = navq_ros.flood.DEFAULT_EPISODES
FLOOD_MESSAGES = 10_000  # = navq_ros.flood.FLOOD_MESSAGES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, default=None, help="ros, flood: agent checkpoint (default: the shipped package://navq_ros/checkpoints/synthetic/navq.pt if installed, else a random-init one)")
    parser.add_argument("--ros-episodes", type=int, default=None, metavar="N",
                        help=f"ros: episodes timed after one warm-up (default {DEFAULT_EPISODES}); "
                             f"flood: episode pairs (alone, flooded) after one warm-up pair (default {FLOOD_EPISODES})")
    add_isolation_arguments(parser)  # ros, flood: their nodes' DDS domain (default: a free one, this machine only)


def run(args: argparse.Namespace) -> dict:
    require_ros()
    from navq_ros.bench import bench_ros  # rclpy from here on

    reverie_dir = getattr(args, "reverie_dir", None)  # navq bench's --reverie-dir (also train's)
    return run_isolated("bench ros", args, lambda _tags: bench_ros(args.checkpoint, _episodes(args, DEFAULT_EPISODES),
                                                                      reverie_dir=reverie_dir))


def _episodes(args: argparse.Namespace, default: int) -> int:
    return default if args.ros_episodes is None else args.ros_episodes


class FloodBench:
    """``navq bench flood``: the ``navq.benches`` plugin of :func:`navq_ros.flood.bench_flood`."""

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--flood-messages", type=int, default=FLOOD_MESSAGES, metavar="N",
                            help=f"flood: observations and as many decisions per flood (default {FLOOD_MESSAGES:,})")

    def run(self, args: argparse.Namespace) -> dict:
        require_ros()
        from navq_ros.flood import bench_flood  # rclpy from here on

        reverie_dir = getattr(args, "reverie_dir", None)
        return run_isolated("bench flood", args, lambda _tags: bench_flood(args.checkpoint, _episodes(args, FLOOD_EPISODES),
                                                                          args.flood_messages, reverie_dir=reverie_dir))


FLOOD = FloodBench()
