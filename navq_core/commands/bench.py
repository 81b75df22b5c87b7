"""``navq bench``: the project's speed benchmarks, printed as JSON."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

from navq_core import bench
from navq_core.errors import NavqInputError

BENCHES = ("qgt", "latency", "ros", "train")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run benchmarks, print JSON", description="Run navq's benchmarks; the last line is JSON.")
    p.add_argument("which", nargs="*", metavar="BENCH", help=f"benchmarks to run, of: {', '.join(BENCHES)} (default: all)")
    p.add_argument("--connectivity-dir", type=Path, default=None, help="qgt: MP3D connectivity folder (default: ../shared/data/reverie/connectivity if present, else synthetic houses)")
    p.add_argument("--no-shared", action="store_true", help="qgt: ignore ../shared and use synthetic houses")
    p.add_argument("--synthetic", type=int, default=50, help="qgt: number of synthetic houses when no connectivity folder is found")
    p.add_argument("--repeat", type=int, default=3, help="qgt: best of this many runs of the fast path")
    p.add_argument("--no-reference", action="store_true", help="qgt: skip the slow per-source Python DP baseline")
    p.add_argument("--checkpoint", type=Path, default=None, help="ros: agent checkpoint (default checkpoints/synthetic/navq.pt if present, else a random-init one)")
    p.add_argument("--ros-episodes", type=int, default=6, help="ros: episodes timed (after one warm-up episode)")
    p.add_argument("--train-iters", type=int, default=10, help="train: iterations timed per stage (default 10)")
    p.add_argument("--device", default="cpu", help="train: torch device (default cpu)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    out: dict = {"command": "bench"}
    which = args.which or list(BENCHES)
    unknown = sorted(set(which) - set(BENCHES))
    if unknown:
        raise NavqInputError(f"unknown benchmark(s) {unknown}; available: {', '.join(BENCHES)}", "navq bench")
    if "qgt" in which:
        source, graphs = bench.qgt_graphs(args.connectivity_dir or (None if args.no_shared else bench.default_connectivity_dir()), args.synthetic)
        out["qgt"] = {"source": source, **bench.bench_qgt(graphs, repeat=args.repeat, reference=not args.no_reference)}
    if "latency" in which:
        out["latency"] = bench.bench_latency()
    if "ros" in which:
        ros_bench = importlib.import_module("navq_ros.bench")  # navq_core never imports ROS itself
        out["ros"] = ros_bench.bench_ros(args.checkpoint, args.ros_episodes)
    if "train" in which:
        out["train"] = bench.bench_train(args.train_iters, args.device)
    return out
