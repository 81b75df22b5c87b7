"""``navq train``: the three training stages.

Examples::

    navq train qmodel --config config/qmodel_small.yaml --set out_dir=runs/qmodel        # stage 1
    navq train agent --config config/agent_synthetic.yaml --set qmodel=runs/qmodel/best.pt  # stages 2 + 3
    navq train agent --config config/agent_synthetic.yaml --set model.future=False q_source=none  # baseline
    torchrun --standalone --nproc_per_node=2 -m navq_core.cli train qmodel --config config/qmodel_small.yaml

Defaults come from the config dataclasses, then the YAML file, then ``--set key=value``
overrides (``a.b=value`` for nested keys); unknown keys are errors. Every checkpoint holds
the resolved config.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the Q-model (stage 1) or the agent (stages 2 + 3)", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=["qmodel", "agent"], help="qmodel: stage 1; agent: stages 2 (pre-training) and 3 (DAgger)")
    p.add_argument("--config", type=Path, default=None, help="YAML config (see config/)")
    p.add_argument("--resume", action="store_true", help="continue from out_dir/last.pt")
    p.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE", help="config overrides, e.g. --set iters=100 model.hidden=64")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    from navq_core.config import load_config

    rank0 = int(os.environ.get("RANK", "0")) == 0
    if args.what == "qmodel":
        from navq_core.train.stage1 import Stage1Config, train_qmodel

        cfg = load_config(Stage1Config, args.config, args.overrides)
        ckpt = train_qmodel(cfg, resume=args.resume)
    else:
        from navq_core.train.agent_train import AgentTrainConfig, train_agent

        cfg = load_config(AgentTrainConfig, args.config, args.overrides)
        ckpt = train_agent(cfg, resume=args.resume)
    summary = {"command": "train", "what": args.what, "checkpoint": str(ckpt), "out_dir": cfg.out_dir}
    metrics = Path(cfg.out_dir) / "metrics.jsonl"
    if rank0 and metrics.exists():
        lines = metrics.read_text().strip().splitlines()
        if lines:
            summary["last"] = json.loads(lines[-1])
    return summary if rank0 else None
