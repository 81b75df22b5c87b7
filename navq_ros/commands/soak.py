"""``navq soak``: N episodes through sim_node, qmodel_node and agent_node, for leaks and lost results.

Brings up the three processes with the trained agent (``checkpoints/synthetic/navq.pt``, or
``--checkpoint``), runs N episodes on synthetic houses of ``--split`` (cycling over them, so
N can be 1,000), checks that every accepted ``start_episode`` gets exactly one
``episode_result`` and samples each node's resident memory after every episode. The last
line is the JSON summary: ``episodes``, ``lost`` (starts without exactly one result),
``rss_growth_pct`` per node (mean RSS of the last 10% of the episodes after the warm-up,
two passes over the houses, vs the first 10%), ``episodes_per_min``; ``--metrics`` also
gets every RSS sample. A progress bar goes to stderr.

Examples::

    navq soak --episodes 1000 --metrics soak.json
    navq soak --episodes 30 --checkpoint checkpoints/synthetic/baseline.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

from navq_core.errors import NavqInputError
from navq_ros.commands import require_ros, run_isolated
from navq_ros.isolation import add_arguments as add_isolation_arguments

DEFAULT_EPISODES = 100


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("soak", help="run many episodes through the ROS 2 nodes; report lost results and memory growth",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help=f"number of episodes (default {DEFAULT_EPISODES})")
    p.add_argument("--split", default="val_unseen", help="synthetic split of the houses (default val_unseen)")
    p.add_argument("--houses", type=int, default=None, help="houses to cycle over (default: N/10 with 2 episodes each, 1 to 50)")
    p.add_argument("--warmup", type=int, default=None, help="episodes left out of rss_growth_pct (default: two passes over the houses, at most N/2)")
    p.add_argument("--checkpoint", type=Path, default=None, help="agent checkpoint (default checkpoints/synthetic/navq.pt)")
    p.add_argument("--params", type=Path, default=None, help="ROS params YAML for the nodes (default config/navq.yaml)")
    p.add_argument("--metrics", type=Path, default=None, help="write the summary JSON with every RSS sample here")
    p.add_argument("--show-node-output", action="store_true", help="print every line the nodes log (default: warnings and errors)")
    add_isolation_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    if args.episodes < 1:
        raise NavqInputError(f"must be >= 1, got {args.episodes}", "--episodes")
    require_ros()
    from navq_ros import soak  # rclpy from here on

    return run_isolated("soak", args, lambda tags: soak.run_soak(args.episodes, args.checkpoint, args.split, args.houses, warmup=args.warmup,
                                                                 params=args.params, metrics=args.metrics, verbose=args.show_node_output,
                                                                 tags=tags))
