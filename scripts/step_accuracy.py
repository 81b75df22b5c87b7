"""Teacher-forced step accuracy of agent checkpoints on their training episodes and on dev.

Do the agents fit what they trained on? For each checkpoint, the offline sampler
(navq_core/train/offline.py) walks the pseudo expert's path of random episodes of the
config's training pool (the real training episodes, stage 3's pool) and of its dev pool, and
the model, in eval mode, scores every decision state: the share of states where each
branch's argmax is the expert's action, and its cross-entropy (the training loss's terms);
``fused_at_step`` splits the fused accuracy by the state's decision step (0 = the start).

    PYTHONPATH=. python scripts/step_accuracy.py --config config/agent_reverie.yaml \\
        checkpoints/reverie_text/navq.pt checkpoints/reverie_text/baseline.pt

Prints one JSON line per checkpoint and pool.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from navq_core.agent.qsource import ModelQSource
from navq_core.checkpoints import load_agent
from navq_core.config import load_config
from navq_core.constants import IGNORE_INDEX, STOP_SLOT
from navq_core.encoders import default_cache_dir, make_text_encoder
from navq_core.models.losses import sap_loss
from navq_core.train.agent_train import AgentTrainConfig, make_pools
from navq_core.train.offline import OfflineSampler

BATCH = 128  # states per scored batch
STEP_BUCKETS = ((0, 0), (1, 2), (3, 5), (6, 99))  # decision steps (0 = the start) of the fused accuracy's split


def score(bundle, pool, encoder, states: int, seed: int) -> dict:
    model = bundle.model  # load_agent's: fp32 modules in eval mode
    q_source = ModelQSource(bundle.qmodel) if bundle.qmodel is not None else None
    sampler = OfflineSampler(pool, q_source, np.random.default_rng(seed), model, encoder, off_path_prob=0.0, cache_walks=1)
    sums: dict[str, list[float]] = {}
    n_batches = max(1, states // BATCH)
    with torch.no_grad():
        for _ in range(n_batches):
            ob = sampler.sample(BATCH, history_only=bundle.history_only)
            out, t = model(ob.batch), ob.targets
            branches = {"fused": (out.fused, t.expert_slot), "global": (out.global_logits, t.expert_slot),
                        "local": (out.local_logits, t.local_target), "og": (out.obj_logits, t.object_target)}
            if out.future_logits is not None:
                branches["future"] = (out.future_logits, t.expert_slot)
            for name, (logits, target) in branches.items():
                real = target != IGNORE_INDEX
                acc = (logits[real].argmax(1) == target[real]).float().mean().item()
                sums.setdefault(name, []).append(acc)
                sums.setdefault(f"{name}_ce", []).append(sap_loss(logits, target).item())  # the loss's cross-entropy
            steps = torch.as_tensor([k for _, k in ob.index])
            pred = out.fused.argmax(1)
            hit = pred == t.expert_slot
            for lo, hi in STEP_BUCKETS:
                at = (steps >= lo) & (steps <= hi)
                sums.setdefault(f"fused_at_step_{lo}-{hi}", []).extend(hit[at].float().tolist())
            stop = t.expert_slot == STOP_SLOT
            if stop.any():  # (a batch without a stop state has no recall)
                sums.setdefault("stop_recall", []).append((pred == STOP_SLOT)[stop].float().mean().item())
    counts = {f"{k}_n": len(v) for k, v in sums.items() if k.startswith("fused_at_step")}
    return {"states": n_batches * BATCH, **{k: round(float(np.mean(v)), 3) for k, v in sums.items()}, **counts}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", help="agent checkpoints (navq.pt, baseline.pt, best.pt)")
    ap.add_argument("--config", required=True, help="the agent training config whose pools to walk")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides")
    ap.add_argument("--states", type=int, default=512, help="decision states scored per pool")
    ap.add_argument("--seed", type=int, default=123, help="episode sampling seed (the same episodes for every checkpoint)")
    args = ap.parse_args()
    cfg = load_config(AgentTrainConfig, args.config, args.set)
    encoder = make_text_encoder(cfg.encoder, cache_dir=default_cache_dir())
    train, dev = make_pools(cfg, encoder)
    for path in args.checkpoints:
        bundle = load_agent(path)
        for name, pool in (("train", train), ("dev", dev)):
            print(json.dumps({"checkpoint": path, "pool": name, "episodes": len(pool.episodes),
                              **score(bundle, pool, encoder, args.states, args.seed)}), flush=True)


if __name__ == "__main__":
    main()
