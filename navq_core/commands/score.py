"""``navq score``: REVERIE metrics of a submission file against a split's ground truth.

Example::

    navq score --data-dir ../shared/data/reverie --split val_seen --preds preds.json \\
        --per-episode /tmp/per_episode.json --by-floor
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from navq_core.errors import NavqInputError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "score",
        help="REVERIE metrics (SR, OSR, SPL, RGS, RGSPL, TL, NE) of a predictions file",
        description="Score a submission file ([{instr_id, trajectory, predObjId}]) against a REVERIE split.",
    )
    p.add_argument("--data-dir", type=Path, required=True, help="a REVERIE-layout folder (connectivity/, tasks/REVERIE/...)")
    p.add_argument("--split", required=True, help="split name, e.g. val_seen (file tasks/REVERIE/data_v2/REVERIE_<split>.json)")
    p.add_argument("--preds", type=Path, required=True, help="predictions in the submission format")
    p.add_argument("--per-episode", type=Path, default=None, help="also write per-episode metrics (JSON) here")
    p.add_argument("--allow-missing", action="store_true", help="score only the predicted episodes instead of failing")
    p.add_argument("--by-floor", action="store_true", help="also the metrics of the episodes whose goal is on the start's floor "
                   "and of those whose goal is on another (from the viewpoints' heights; JSON key by_floor)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    from navq_core.data.reverie import ReverieDataset
    from navq_core.eval.metrics import by_floor, format_floor_slices, format_metrics, read_predictions, score_predictions, write_episode_results

    dataset = ReverieDataset(args.data_dir)
    predictions = read_predictions(args.preds)
    episodes = dataset.episodes(args.split)
    if not dataset.has_ground_truth(args.split):
        raise NavqInputError(
            f"split {args.split!r} has no ground truth (items without 'objId'): it cannot be scored",
            dataset.split_path(args.split),
        )
    report = score_predictions(episodes, predictions, dataset.graph, source=args.preds, allow_missing=args.allow_missing)
    print(format_metrics(report.metrics))
    if args.per_episode is not None:
        args.per_episode.parent.mkdir(parents=True, exist_ok=True)
        write_episode_results(args.per_episode, report.episodes)
        log.info("wrote %d per-episode results to %s", len(report.episodes), args.per_episode)
    summary = {"command": "score", "split": args.split, **report.metrics.as_dict()}
    if args.by_floor:
        slices = by_floor(report.episodes, report.missing_floors)
        print(format_floor_slices(slices))
        summary["by_floor"] = {name: m.as_dict() for name, m in slices.items()}
    return summary
