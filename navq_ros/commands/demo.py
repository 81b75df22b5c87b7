"""``navq demo``: navq's main job on the embedded default (synthetic unseen houses).

By default it brings up sim_node, qmodel_node and agent_node as separate ROS 2
processes with the shipped trained agent (``package://navq_ros/checkpoints/synthetic/navq.pt``,
installed in share/navq_ros; or ``--checkpoint``),
runs N REVERIE-style episodes on procedurally generated houses that no training uses
through the ``start_episode`` service, prints the metrics table (scored exactly like the
REVERIE scorer), and writes a Rerun recording of every decision (``runs/demo.rrd``, or
``--rrd FILE``, ``--no-rrd`` for none; view it with ``rerun FILE``) and the metrics JSON
(``--metrics``).

``--baselines`` runs, without ROS and without a checkpoint, the zero-shot
text-similarity frontier agent and a random walk side by side instead.

Examples::

    navq demo --episodes 10 --rrd demo.rrd --metrics demo.json
    navq demo --checkpoint package://navq_ros/checkpoints/synthetic/baseline.pt   # the shipped history-only agent
    navq demo --baselines --encoder hash
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from navq_core.errors import NavqInputError
from navq_ros.commands import require_ros, run_isolated
from navq_ros.isolation import add_arguments as add_isolation_arguments

log = logging.getLogger(__name__)

DEFAULT_EPISODES = 20  # about two minutes through the ROS nodes on 2 cores, start-up included
DEFAULT_RRD = Path("runs/demo.rrd")  # the recording a plain ``navq demo`` (``make demo``) writes
EPISODES_PER_HOUSE = 2  # spread the demo's episodes over several houses


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the agent through the ROS 2 nodes on synthetic unseen houses, print metrics", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help=f"number of episodes (default {DEFAULT_EPISODES})")
    p.add_argument("--split", default="val_unseen", help="synthetic split: val_unseen (default), test_unseen, val_seen, train")
    p.add_argument("--checkpoint", type=Path, default=None, help="agent checkpoint (default: the shipped package://navq_ros/checkpoints/synthetic/navq.pt)")
    p.add_argument("--params", type=Path, default=None, help="ROS params YAML for the nodes (default: navq_ros's config/navq.yaml)")
    p.add_argument("--rrd", type=Path, default=DEFAULT_RRD, help=f"write the Rerun recording of every step here (default {DEFAULT_RRD})")
    p.add_argument("--no-rrd", action="store_true", help="write no recording")
    p.add_argument("--metrics", type=Path, default=None, help="also write the metrics JSON here")
    p.add_argument("--show-node-output", action="store_true", help="print every line the nodes log (default: warnings and errors)")
    p.add_argument("--baselines", action="store_true", help="no ROS: the zero-shot text-frontier agent and a random walk instead")
    p.add_argument("--encoder", default="minilm", help="--baselines: text encoder spec (default minilm; 'hash' needs no model)")
    add_isolation_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    if args.episodes < 1:
        raise NavqInputError(f"must be >= 1, got {args.episodes}", "--episodes")
    if not args.baselines:
        require_ros()
        from navq_ros import demo  # rclpy from here on

        rrd = None if args.no_rrd else args.rrd
        return run_isolated("demo", args, lambda tags: demo.run_demo(args.episodes, args.checkpoint, rrd, args.metrics, args.params, args.split,
                                                                     EPISODES_PER_HOUSE, verbose=args.show_node_output, tags=tags))
    return run_baselines(args)


def run_baselines(args: argparse.Namespace) -> dict:
    """The zero-shot baselines in process (no ROS, no checkpoint)."""
    from tqdm import tqdm

    from navq_core.agent import RandomWalkAgent, TextFrontierAgent, run_episode
    from navq_core.encoders import default_cache_dir, make_text_encoder
    from navq_core.eval.metrics import format_metrics, score_results
    from navq_core.sim import NavEnv
    from navq_core.synth import iter_split

    encoder = make_text_encoder(args.encoder, cache_dir=default_cache_dir())
    agents = {"text_frontier": TextFrontierAgent(encoder), "random_walk": RandomWalkAgent(seed=0)}
    houses = []
    for house, episodes in iter_split(args.split, EPISODES_PER_HOUSE):
        houses.append((house, episodes))
        if sum(len(e) for _, e in houses) >= args.episodes:
            break
    todo = [(h, ep) for h, eps in houses for ep in eps][: args.episodes]
    graphs = {h.graph.name: h.graph for h, _ in houses}
    summary: dict = {"command": "demo", "split": args.split, "episodes": len(todo)}
    for name, agent in agents.items():
        triples = []
        for house, ep in tqdm(todo, desc=name, unit="ep"):
            result = run_episode(agent, NavEnv(house.scene, ep))
            triples.append((ep, result.trajectory, result.pred_obj_id))
        report = score_results(triples, graphs)
        print(f"\n{name} on {len(todo)} {args.split} synthetic episodes\n{format_metrics(report.metrics)}")
        summary[name] = report.metrics.as_dict()
    if args.metrics is not None:
        args.metrics.parent.mkdir(parents=True, exist_ok=True)
        args.metrics.write_text(json.dumps(summary, indent=1))
    return summary
