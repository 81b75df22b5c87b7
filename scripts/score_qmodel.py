"""Score saved Q-models on a stage-1 config's held-out walks, as its training run would.

    PYTHONPATH=. python scripts/score_qmodel.py --config config/qmodel_small.yaml \\
        --set gamma=0.3 data.max_len=10 data.val_samples=1024 -- runs/syn4/qlong/best.pt

Prints one JSON line per row: the baselines (mean training Q, R(A), the observed view), then
each checkpoint: val MSE, cosine, and candidate discrimination (centred cosine, match, chance;
see navq_core.train.stage1.QScore). The targets are exact Q at the config's gamma, so pass the
gamma the Q-model was trained for.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import torch

from navq_core.errors import NavqInputError
from navq_core.train.stage1 import load_config, score_checkpoints


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=None, help="stage-1 YAML (config/qmodel_*.yaml; default: Stage1Config's defaults)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides, as navq train")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("checkpoints", nargs="*", help="Q-model checkpoints (best.pt, qmodel.pt)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        scores = score_checkpoints(load_config(args.config, args.set), args.checkpoints)
    except NavqInputError as err:
        print(f"score_qmodel: {err}", file=sys.stderr)
        return 2
    for name, s in scores.items():
        print(json.dumps({"model": name, **{k: float(f"{v:.6g}") for k, v in dataclasses.asdict(s).items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
