"""``navq qgt``: ground-truth Q-features for every directed edge of one or many graphs."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from typing import TYPE_CHECKING

from navq_core.constants import DEFAULT_GAMMA, DEFAULT_SAMPLES
from navq_core.errors import NavqInputError

if TYPE_CHECKING:
    from navq_core.graph import NavGraph

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "qgt",
        help="ground-truth Q-features for every directed edge",
        description="Compute NavQ's ground-truth Q-features (paper Eq. 4) for every directed edge.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--graph", type=Path, help="one MP3D connectivity JSON or Nav2 route-graph GeoJSON")
    src.add_argument("--connectivity-dir", type=Path, help="a folder of <scan>_connectivity.json files")
    p.add_argument("--features", required=True, help="node descriptors: an npz with 'ids' and 'feats', or random:D[:SEED]")
    p.add_argument("--gamma", type=float, default=DEFAULT_GAMMA, help=f"decay in [0, 1] (default {DEFAULT_GAMMA})")
    p.add_argument("--policy", choices=["shortest", "random"], default="shortest", help="rollout policy (random: the ablation)")
    p.add_argument("--samples", type=int, default=DEFAULT_SAMPLES, help="rollouts per edge for --policy random")
    p.add_argument("--seed", type=int, default=0, help="seed of the random policy's rollouts")
    p.add_argument("--out", type=Path, required=True, help="output npz: scan, src, dst, q")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from navq_core.graph import load_connectivity_dir, load_graph
    from navq_core.qgt import q_features, q_features_random
    from navq_core.qgt.io import load_node_features, save_edge_q

    if not 0.0 <= args.gamma <= 1.0:
        raise NavqInputError(f"must lie in [0, 1], got {args.gamma}", "--gamma")
    graphs: dict[str, NavGraph]
    if args.graph is not None:
        g = load_graph(args.graph)
        graphs = {g.name: g}
    else:
        graphs = load_connectivity_dir(args.connectivity_dir)
    feats = load_node_features(args.features, list(graphs.values()))
    start = time.perf_counter()
    results = []
    for g in tqdm(graphs.values(), desc="qgt", unit="scan", disable=len(graphs) < 2):
        r = feats.for_graph(g)
        if args.policy == "shortest":
            results.append(q_features(g, r, args.gamma))
        else:
            results.append(q_features_random(g, r, args.gamma, args.samples, args.seed))
    seconds = time.perf_counter() - start
    args.out.parent.mkdir(parents=True, exist_ok=True)
    n_edges = save_edge_q(results, graphs, args.out)
    log.info("wrote %d edge Q-features of %d graphs to %s", n_edges, len(graphs), args.out)
    return {
        "command": "qgt",
        "graphs": len(graphs),
        "nodes": sum(len(g) for g in graphs.values()),
        "edges": n_edges,
        "dim": feats.dim,
        "gamma": args.gamma,
        "policy": args.policy,
        "seconds": round(seconds, 4),
        "out": str(args.out),
    }
