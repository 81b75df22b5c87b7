"""``navq bench``: the project's speed benchmarks, printed as JSON.

qgt, latency and train are the core's. A package adds more through the ``navq.benches``
entry points (navq's ROS 2 package adds ``ros``): a module with the :class:`Bench` functions,
whose options join this parser.
"""

from __future__ import annotations

import argparse
import functools
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Protocol

from navq_core.errors import NavqInputError

log = logging.getLogger(__name__)

BENCHES = ("qgt", "latency", "train")  # the core's; plugin benchmarks run between latency and train


class Bench(Protocol):
    """A benchmark from a plugin (``navq bench NAME``)."""

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def run(self, args: argparse.Namespace) -> dict: ...


def register(sub: argparse._SubParsersAction, plugins: Mapping[str, Bench], missing: Mapping[str, str]) -> None:
    """Add ``navq bench``: the core's benchmarks, ``plugins``, and ``missing`` ({name: why not here}) as errors."""
    names = (*BENCHES, *plugins)
    p = sub.add_parser("bench", help="run benchmarks, print JSON", description="Run navq's benchmarks; the last line is JSON.")
    p.add_argument("which", nargs="*", metavar="BENCH", help=f"benchmarks to run, of: {', '.join(names)} (default: all)")
    p.add_argument("--connectivity-dir", type=Path, default=None, help="qgt: MP3D connectivity folder (default: ../shared/data/reverie/connectivity if present, else synthetic houses)")
    p.add_argument("--no-shared", action="store_true", help="qgt, train: ignore ../shared and use synthetic houses only")
    p.add_argument("--synthetic", type=int, default=50, help="qgt: number of synthetic houses when no connectivity folder is found")
    p.add_argument("--repeat", type=int, default=3, help="qgt: best of this many runs of the fast path")
    p.add_argument("--no-reference", action="store_true", help="qgt: skip the slow per-source Python DP baseline")
    p.add_argument("--latency-episodes", type=int, default=6, metavar="N", help="latency: episodes (one per val_unseen house), each run twice (default 6)")
    p.add_argument("--q-into-ge", action="store_true",
                   help="latency: also time the 'QM without FE' agent (model.q_into_ge: Q-features into GE, no FE) in the same run (key q_into_ge)")
    p.add_argument("--fe-layers", type=int, nargs="+", default=[], metavar="N", help="latency: also time NavQ agents with these FE depths, in the same run (rows of `variants`)")
    p.add_argument("--latency-agent", default=None, metavar="CKPT",
                   help="latency: the NavQ checkpoint whose architecture is timed (random weights), against its history-only twin "
                        "(default checkpoints/reverie_text/navq.pt: the shipped REVERIE NavQ; 'defaults': NavQConfig's, a 4-layer FE)")
    for plugin in plugins.values():
        plugin.add_arguments(p)
    p.add_argument("--train-iters", type=int, default=3, help="train: iterations timed per stage and path (default 3)")
    p.add_argument("--train-threads", type=int, default=0, help="train: intra-op threads of the fast paths (default 0 = auto; the references run 1)")
    p.add_argument("--reverie-dir", type=Path, default=None, help="train: REVERIE-layout folder (default: ../shared/data/reverie if present); "
                   "ros: time the checkpoint on this folder's val_seen episodes through its observation model (needed for a sightline checkpoint)")
    p.add_argument("--reverie-scans", type=int, default=2, help="train: REVERIE train scans to train on (a subset; default 2)")
    p.add_argument("--device", default="cpu", help="train: torch device (default cpu)")
    p.set_defaults(func=functools.partial(run, plugins=dict(plugins), missing=dict(missing)))


def run(args: argparse.Namespace, *, plugins: Mapping[str, Bench], missing: Mapping[str, str]) -> dict:
    from navq_core import bench

    out: dict = {"command": "bench"}
    names = (*BENCHES, *plugins)
    which = args.which or list(names)
    unavailable = [name for name in which if name in missing]
    if unavailable:
        raise NavqInputError(f"benchmark {unavailable[0]!r} {missing[unavailable[0]]}")
    unknown = sorted(set(which) - set(names))
    if unknown:
        raise NavqInputError(f"unknown benchmark(s) {unknown}; available: {', '.join(names)}", "navq bench")
    if not args.which and missing:
        log.info("skipping benchmark(s) %s: %s", ", ".join(missing), " / ".join(sorted(set(missing.values()))))
    if "qgt" in which:
        source, graphs = bench.qgt_graphs(args.connectivity_dir or (None if args.no_shared else bench.default_connectivity_dir()), args.synthetic)
        out["qgt"] = {"source": source, **bench.bench_qgt(graphs, repeat=args.repeat, reference=not args.no_reference)}
    if "latency" in which:
        if any(n < 1 for n in args.fe_layers):
            raise NavqInputError(f"--fe-layers must be >= 1, got {args.fe_layers}", "navq bench latency")
        if args.latency_episodes < 1:
            raise NavqInputError(f"must be >= 1, got {args.latency_episodes}", "--latency-episodes")
        agent = {None: bench.LATENCY_AGENT, "defaults": None}.get(args.latency_agent, args.latency_agent)
        out["latency"] = bench.bench_latency(episodes=args.latency_episodes, fe_layers=args.fe_layers, q_into_ge=args.q_into_ge, agent=agent)
    for name, plugin in plugins.items():
        if name in which:
            out[name] = plugin.run(args)
    if "train" in which:
        reverie_dir = args.reverie_dir or (None if args.no_shared else bench.default_reverie_dir())
        out["train"] = bench.bench_train(args.train_iters, args.device, reverie_dir, args.train_threads, args.reverie_scans)
    return out
