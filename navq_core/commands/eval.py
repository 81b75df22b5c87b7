"""``navq eval``: run an agent checkpoint over a split; write the REVERIE submission file.

On a REVERIE-layout folder (``--data-dir DIR --split NAME``) or on synthetic houses
(``--synthetic val_unseen``). Prints OSR / SR / SPL / RGS / RGSPL when the split has
ground truth; ``navq score`` on the written file gives the same numbers. ``--agent``
runs a zero-shot reference agent (text-similarity frontier search, random walk) instead
of a checkpoint.

    navq eval --data-dir ../shared/data/reverie --split val_seen --checkpoint checkpoints/reverie_text/navq.pt --out p.json
    navq eval --synthetic test_unseen --houses 40 --agent text-frontier --out tf.json
    navq eval --data-dir DIR --split val_seen --agent text-frontier --observations checkpoints/reverie_sightline/navq.pt --out tf.json
    navq eval --data-dir DIR --split val_unseen --checkpoint IMAGE_AGENT.pt --view-features V.hdf5 --object-features O.hdf5 --out p.json

A REVERIE checkpoint is run on the observations it was trained on (its observation model,
e.g. ``sightline:8``); ``--observations`` names them for a reference agent, either as a model
(``bbox``, ``sightline``, ``sightline:RANGE[:distance-words]``) or as an agent checkpoint whose model to use. An image agent (trained with ``data.view_features``:
DUET's HDF5 rows) needs the two files; every other agent refuses them.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from navq_core.constants import REVERIE_MAX_STEPS
from navq_core.errors import CommandInterrupted, NavqInputError

if TYPE_CHECKING:  # torch and the agent load in run(), so that `navq --help` stays fast
    from navq_core.agent.qsource import QSource
    from navq_core.checkpoints import AgentBundle
    from navq_core.eval.metrics import Prediction
    from navq_core.observations.duet import ImageObservations
    from navq_core.train.agent_data import EpisodePool

log = logging.getLogger(__name__)

DEFAULT_BATCH = 16
REFERENCE_AGENTS = ("text-frontier", "random-walk")
EVAL_THREADS = 1  # see AgentTrainConfig.threads: tiny per-step ops are fastest single-threaded


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate an agent checkpoint, write predictions", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data-dir", type=Path, help="a REVERIE-layout folder")
    src.add_argument("--synthetic", metavar="SPLIT", help="synthetic houses of a split: val_unseen, test_unseen, val_seen, train")
    p.add_argument("--split", help="REVERIE split name (with --data-dir), e.g. val_seen")
    p.add_argument("--scans", nargs="*", default=None, help="only these scans (REVERIE)")
    p.add_argument("--houses", type=int, default=50, help="synthetic: number of houses (default 50)")
    p.add_argument("--episodes-per-house", type=int, default=2, help="synthetic: episodes per house (default 2)")
    p.add_argument("--max-episodes", type=int, default=0, help="a seeded subset of this many episodes (0 = all)")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", help="an agent checkpoint (navq.pt or baseline.pt): a path or a package:// URI "
                     "(kept a string: a Path would fold its \"//\" in the echoed summary)")
    who.add_argument("--agent", choices=sorted(REFERENCE_AGENTS), help="a reference agent instead of a checkpoint: the zero-shot "
                     "text-similarity frontier search or a random walk (seed 0)")
    p.add_argument("--encoder", default="minilm", help="--agent text-frontier: text encoder spec (default minilm)")
    p.add_argument("--observations", default=None, metavar="MODEL|CKPT",
                   help="REVERIE: the observation model of the views: bbox (REVERIE's 3 m boxes), sightline or sightline:RANGE "
                        "(what a camera sees within RANGE m, default 8; sightline:RANGE:distance-words names the objects "
                        "beyond 3 m after 'across the room'), or an agent checkpoint whose model to use "
                        "(default: the checkpoint's own; bbox for --agent); a checkpoint refuses another")
    p.add_argument("--view-features", type=Path, default=None, metavar="HDF5",
                   help="an image agent (trained with data.view_features): DUET-layout view features of the split's scans")
    p.add_argument("--object-features", type=Path, default=None, metavar="HDF5",
                   help="an image agent: DUET-layout object features (attributes directions, sizes, obj_ids)")
    p.add_argument("--out", type=Path, required=True, help="predictions JSON (REVERIE submission format)")
    p.add_argument("--per-episode", type=Path, default=None, help="also write each episode's metrics (JSON, as navq score --per-episode) here")
    p.add_argument("--by-floor", action="store_true", help="also the metrics of the same-floor and other-floor episodes (as navq score --by-floor)")
    p.add_argument("--batch-size", type=int, default=DEFAULT_BATCH, help=f"episodes run side by side (default {DEFAULT_BATCH})")
    p.add_argument("--max-steps", type=int, default=REVERIE_MAX_STEPS, help=f"decision budget (default {REVERIE_MAX_STEPS})")
    p.add_argument("--q-source", choices=["checkpoint", "gt", "observed"], default="checkpoint", help="override where Q-features come from (gt = the upper bound)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.set_defaults(func=run)


def q_source_for(bundle: AgentBundle, pool: EpisodePool, which: str) -> QSource | None:
    """The Q-feature source the checkpoint names (or the --q-source override)."""
    from navq_core.agent.qsource import make_q_source

    if not bundle.model.config.uses_future_batch:
        return None
    kind = bundle.q_source if which == "checkpoint" else which
    try:
        return make_q_source(kind, qmodel=bundle.qmodel, graphs=pool.graphs(), features=pool.features, episodes=pool.episodes, gamma=bundle.gamma)
    except ValueError as err:
        raise NavqInputError(str(err), bundle.source) from None


def observations_for(spec: str | None, bundle: AgentBundle | None) -> str:
    """The observation model of a REVERIE evaluation: ``--observations`` (a model, or an agent
    checkpoint whose model to take), else the checkpoint's own, else bbox. A checkpoint run on
    observations other than its own is refused, naming both."""
    from navq_core.observations import BBOX, parse_observations

    if spec is not None and (spec.endswith(".pt") or spec.startswith("package://")):
        from navq_core.checkpoints import agent_observations

        spec = agent_observations(spec)  # load_checkpoint applies navq_core.paths' rule
    if spec is None:
        return bundle.observations if bundle is not None else BBOX
    model = parse_observations(spec).name
    if bundle is not None and model != bundle.observations:
        raise NavqInputError(f"--observations {model}: this checkpoint was trained on {bundle.observations} observations "
                             "(leave --observations out to use them)", bundle.source)
    return model


def image_for(args: argparse.Namespace, bundle: AgentBundle | None) -> ImageObservations | None:
    """An image agent's observations from ``--view-features`` / ``--object-features`` (both, and
    only for an image checkpoint: each other case is refused, naming the checkpoint or the flag)."""
    given = args.view_features is not None or args.object_features is not None
    if bundle is None or not bundle.image_observations:
        if given:
            who = f"this checkpoint is a text agent ({bundle.observation_space})" if bundle else "the reference agents read text observations"
            raise NavqInputError(f"--view-features / --object-features: {who}; image features need an agent trained with "
                                 "data.view_features", bundle.source if bundle else "navq eval")
        return None
    if args.data_dir is None:
        raise NavqInputError(f"an image agent ({bundle.image_observations}) runs on REVERIE folders (--data-dir) with "
                             "--view-features and --object-features", bundle.source)
    missing = [flag for flag, v in (("--view-features", args.view_features), ("--object-features", args.object_features)) if v is None]
    if missing:
        raise NavqInputError(f"this checkpoint is an image agent ({bundle.image_observations}): give {' and '.join(missing)} "
                             "(DUET-layout HDF5 files of the split's scans)", bundle.source)
    return bundle.image(args.view_features, args.object_features)


def _prediction(episode, trajectory: tuple[str, ...], obj: str | None, graph) -> Prediction:
    from navq_core.eval.metrics import Prediction, TrajectoryStep

    steps = []
    for k, vp in enumerate(trajectory):
        heading = episode.heading if k == 0 else graph.heading_elevation(trajectory[k - 1], vp)[0]
        steps.append(TrajectoryStep(vp, float(heading), 0.0))
    obj_id = int(obj) if obj is not None and str(obj).lstrip("-").isdigit() else None
    return Prediction(episode.instr_id, tuple(steps), obj_id)


def run(args: argparse.Namespace) -> dict:
    import torch

    from navq_core.checkpoints import load_agent
    from navq_core.encoders import default_cache_dir, make_text_encoder
    from navq_core.eval.metrics import by_floor, format_floor_slices, format_metrics, score_results, write_episode_results, write_predictions
    from navq_core.store import FeatureStore
    from navq_core.train.agent_data import reverie_pool, synthetic_pool

    if args.data_dir is not None and not args.split:
        raise NavqInputError("--data-dir needs --split", "navq eval")
    if args.batch_size < 1 or args.max_steps < 1:
        raise NavqInputError("--batch-size and --max-steps must be >= 1", "navq eval")
    torch.set_num_threads(EVAL_THREADS)
    bundle = load_agent(args.checkpoint, args.device) if args.checkpoint is not None else None
    encoder = make_text_encoder(bundle.encoder if bundle else args.encoder, cache_dir=default_cache_dir())
    max_len = bundle.model.config.max_text_len if bundle else 0
    pool_encoder = encoder if bundle else None  # the reference agents read raw observations
    store = FeatureStore(encoder) if bundle else None  # every string encoded once, read back memory-mapped
    if args.data_dir is not None:
        from navq_core.data.reverie import ReverieDataset

        observations = observations_for(args.observations, bundle)
        ds = ReverieDataset(args.data_dir, observations)
        if args.split not in ds.splits():
            raise NavqInputError(f"no split {args.split!r}; available: {ds.splits()}", args.data_dir)
        pool = reverie_pool(ds, args.split, args.scans, pool_encoder, max_len, args.max_episodes or None, store=store, image=image_for(args, bundle))
        has_gt, split = ds.has_ground_truth(args.split), args.split
    else:
        if args.observations is not None:
            raise NavqInputError("--observations applies to REVERIE folders (--data-dir): synthetic houses have their own", "navq eval")
        image_for(args, bundle)  # an image agent, or image files, on synthetic houses: refused
        observations = None
        from navq_core.synth import split_seeds
        from navq_core.synth.episodes import SPLIT_EPISODE_SEEDS

        if args.synthetic not in SPLIT_EPISODE_SEEDS:
            raise NavqInputError(f"unknown synthetic split {args.synthetic!r}; choose from {sorted(SPLIT_EPISODE_SEEDS)}", "--synthetic")
        seeds = split_seeds(args.synthetic)[: args.houses]
        pool = synthetic_pool(seeds, args.episodes_per_house, SPLIT_EPISODE_SEEDS[args.synthetic], pool_encoder, max_len, store)
        if args.max_episodes:
            pool.episodes = pool.episodes[: args.max_episodes]
        has_gt, split = True, f"synthetic:{args.synthetic}"
    graphs = pool.graphs()
    preds, triples = [], []
    runs: list[tuple] = []
    interrupted = False
    try:  # Ctrl-C: the episodes that ended are written and scored as usual, then navq exits 130
        if bundle:
            _run_checkpoint(bundle, pool, encoder, args, runs)
        else:
            _run_reference(args.agent, pool, encoder, args.max_steps, runs)
    except KeyboardInterrupt:
        interrupted = True
        if not runs:
            raise CommandInterrupted({"command": "eval", "split": split, "episodes": 0}) from None
    for episode, trajectory, obj in runs:
        preds.append(_prediction(episode, trajectory, obj, graphs[episode.scan]))
        triples.append((episode, trajectory, obj))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_predictions(args.out, preds)
    summary: dict = {"command": "eval", "split": split, "checkpoint": str(args.checkpoint) if bundle else None, "agent": args.agent or "checkpoint",
                     "out": str(args.out), "episodes": len(preds), "observations": observations}
    if bundle is not None and bundle.image_observations:
        summary["image_observations"] = bundle.image_observations
    if has_gt:
        report = score_results(triples, graphs)
        print(format_metrics(report.metrics))
        summary.update(report.metrics.as_dict())
        if args.by_floor:
            slices = by_floor(report.episodes)
            print(format_floor_slices(slices))
            summary["by_floor"] = {name: m.as_dict() for name, m in slices.items()}
        if args.per_episode is not None:
            args.per_episode.parent.mkdir(parents=True, exist_ok=True)
            write_episode_results(args.per_episode, report.episodes)
    elif args.per_episode is not None:
        log.warning("split %s has no ground truth: no per-episode metrics written to %s", split, args.per_episode)
    if interrupted:
        print(f"interrupted after {len(preds)} of {len(pool.episodes)} episodes (their predictions: {args.out})", flush=True)
        raise CommandInterrupted(summary)
    return summary


def _run_checkpoint(bundle: AgentBundle, pool: EpisodePool, encoder, args: argparse.Namespace, out: list[tuple]) -> None:
    """(episode, trajectory, object) of every episode into ``out``, greedy, ``--batch-size`` at a time."""
    import torch
    from tqdm import tqdm

    from navq_core.agent.batch_runner import RolloutMode, run_batch
    from navq_core.agent.navq_agent import NavQAgent

    agent = NavQAgent(bundle.model, args.device)
    q_source = q_source_for(bundle, pool, args.q_source)
    with torch.no_grad():
        for k in tqdm(range(0, len(pool.episodes), args.batch_size), desc="eval", unit="batch"):
            specs = pool.specs(pool.episodes[k : k + args.batch_size])
            runs, _ = run_batch(agent, specs, q_source, encoder, RolloutMode.GREEDY, args.max_steps)
            out += [(spec.episode, r.trajectory, r.pred_obj_id) for spec, r in zip(specs, runs)]


def _run_reference(name: str, pool: EpisodePool, encoder, max_steps: int, out: list[tuple]) -> None:
    """The zero-shot reference agents, one episode at a time, into ``out``."""
    from tqdm import tqdm

    from navq_core.agent import RandomWalkAgent, TextFrontierAgent, run_episode
    from navq_core.sim import NavEnv

    agent = TextFrontierAgent(encoder) if name == "text-frontier" else RandomWalkAgent(seed=0)
    for episode in tqdm(pool.episodes, desc=name, unit="ep"):
        result = run_episode(agent, NavEnv(pool.scenes[episode.scan], episode, max_steps))
        out.append((episode, result.trajectory, result.pred_obj_id))
