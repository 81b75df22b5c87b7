"""``navq augment``: templated REVERIE-style instructions on the training scans.

Writes a REVERIE-format JSON file (``REVERIE_train.json``'s entries, path_ids from
1,000,000 up) of generated instruction-path pairs for the target objects of the scans of
``--split`` (the 60 REVERIE train scans), never for the dev-unseen scans (``data.dev_scans``
of ``--exclude-scans-from`` plus ``--exclude-scans``; naming one in ``--scans`` is an error)
and never for the target objects of ``--holdout-split`` (val_seen's, evaluated on the same
scans). See navq_core/data/instructions.py for the ingredients and the templates.

Examples::

    navq augment --out runs/augment/reverie_aug.json
    navq augment --data-dir ../shared/data/reverie --exclude-scans-from config/agent_reverie.yaml \\
        --per-object 2 --seed 1 --out runs/augment/reverie_aug_x2.json
    navq train agent --config config/agent_reverie.yaml --set "data.extra_train_files=['runs/augment/reverie_aug.json']"
"""

from __future__ import annotations

import argparse
from pathlib import Path

from navq_core.errors import NavqInputError
from navq_core.paths import resolve

DEFAULT_DATA_DIR = "../shared/data/reverie"
DEFAULT_EXCLUDE_FROM = "config/agent_reverie.yaml"  # the installed copy from outside a checkout (navq_core.paths)
NO_FILE = "none"  # --exclude-scans-from / --holdout-split value that turns them off
SUMMARY_SAMPLES = 5  # instructions shown in the printed summary by default


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("augment", help="generate REVERIE-style instructions on the training scans",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-dir", default=DEFAULT_DATA_DIR, metavar="DIR",
                        help=f"REVERIE-layout folder with rooms/viewpoint_rooms.json (default {DEFAULT_DATA_DIR})")
    parser.add_argument("--split", default="train", help="generate for the scans of this split (default train)")
    parser.add_argument("--exclude-scans-from", default=DEFAULT_EXCLUDE_FROM, metavar="CONFIG",
                        help=f"agent config whose data.dev_scans are never generated for (default {DEFAULT_EXCLUDE_FROM}; "
                             f"'{NO_FILE}': none)")
    parser.add_argument("--exclude-scans", nargs="*", default=[], metavar="SCAN", help="more scans never generated for")
    parser.add_argument("--holdout-split", default="val_seen",
                        help=f"never use this split's target objects (default val_seen; '{NO_FILE}': none)")
    parser.add_argument("--scans", nargs="*", default=None, metavar="SCAN",
                        help="only these scans (default: all of --split but the excluded ones; an excluded one is an error)")
    parser.add_argument("--per-object", type=int, default=1, metavar="N", help="paths per target object, each from another start (default 1)")
    parser.add_argument("--instructions-per-path", type=int, default=3, metavar="K",
                        help="instructions per path, from different templates (default 3, REVERIE's usual count)")
    parser.add_argument("--min-hops", type=int, default=4, help="fewest hops from start to goal (default 4)")
    parser.add_argument("--max-hops", type=int, default=7, help="most hops from start to goal (default 7)")
    parser.add_argument("--seed", type=int, default=0, help="seed; the same seed and data give the same file (default 0)")
    parser.add_argument("--samples", type=int, default=SUMMARY_SAMPLES, metavar="N",
                        help=f"sample instructions in the printed summary (default {SUMMARY_SAMPLES})")
    parser.add_argument("--out", required=True, metavar="FILE", help="the REVERIE-format JSON file to write")
    parser.set_defaults(func=run)
    return parser


def dev_scans_of(config: str | Path) -> list[str]:
    """``data.dev_scans`` of an agent config YAML."""
    import yaml

    path = resolve(config)
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise NavqInputError(f"cannot read the config ({type(e).__name__}: {e})", path) from e
    scans = (raw or {}).get("data", {}).get("dev_scans") if isinstance(raw, dict) else None
    if not isinstance(scans, list) or not all(isinstance(s, str) for s in scans):
        raise NavqInputError("needs data.dev_scans, a list of scan ids", path)
    return scans


def run(args: argparse.Namespace) -> dict:
    import json
    import random
    import time

    from tqdm import tqdm

    from navq_core.data.instructions import AugmentConfig, InstructionGenerator, number, summary
    from navq_core.data.rooms import load_room_labels
    from navq_core.data.reverie import ReverieDataset

    try:
        cfg = AugmentConfig(per_object=args.per_object, instructions_per_path=args.instructions_per_path,
                            min_hops=args.min_hops, max_hops=args.max_hops, seed=args.seed)
    except ValueError as e:
        raise NavqInputError(str(e)) from e
    t0 = time.perf_counter()
    ds = ReverieDataset(args.data_dir)
    excluded = set(args.exclude_scans)
    if args.exclude_scans_from != NO_FILE:
        excluded.update(dev_scans_of(args.exclude_scans_from))
    split_scans = sorted({e.scan for e in ds.episodes(args.split)})
    if args.scans is not None:
        unknown = sorted(set(args.scans) - set(split_scans))
        if unknown:
            raise NavqInputError(f"--scans {unknown[:5]} are not scans of split {args.split!r}")
        refused = sorted(set(args.scans) & excluded)
        if refused:
            raise NavqInputError(f"--scans {refused[:5]} are excluded (dev-unseen scans): no instructions are generated for them")
    scans = [s for s in (args.scans if args.scans is not None else split_scans) if s not in excluded]
    holdout = set()
    if args.holdout_split != NO_FILE:
        holdout = {(e.scan, e.target_obj_id) for e in ds.episodes(args.holdout_split) if e.target_obj_id is not None}
    gen = InstructionGenerator(ds, load_room_labels(ds.root), exclude_scans=excluded, exclude_targets=holdout)
    paths = []
    for scan in tqdm(scans, desc="augment", unit="scan"):
        paths.extend(gen.generate_scan(scan, cfg))
    number(paths, cfg.path_id_offset)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps([p.entry for p in paths]))
    texts = [t for p in paths for t in p.entry["instructions"]]
    sample = random.Random(args.seed).sample(texts, min(args.samples, len(texts)))
    return {"out": str(out), **summary(paths), "excluded_scans": len(excluded), "holdout_targets": len(holdout),
            "seed": args.seed, "seconds": round(time.perf_counter() - t0, 1), "sample": sample}
