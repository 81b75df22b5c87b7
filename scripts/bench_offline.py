"""States/s of stage 2: teacher-forced rollouts vs offline sampled states, side by side (issue #12).

    PYTHONPATH=. python scripts/bench_offline.py --iters 3 --threads 1

Synthetic houses, the hash text encoder, the agent at config/agent_synthetic.yaml's size and
the shipped synthetic Q-model (q_source=model). One training step = batch building + forward +
backward + AdamW step; a state is one decision step of one episode. Prints one JSON line per
configuration, then the profile of one offline configuration (where its time goes).
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import json
import pstats
import time
from pathlib import Path

import numpy as np
import torch

from navq_core.agent.batch_runner import RolloutMode, run_batch
from navq_core.agent.navq_agent import NavQAgent
from navq_core.agent.qsource import ModelQSource
from navq_core.checkpoints import load_qmodel
from navq_core.config import load_config
from navq_core.encoders import HashTextEncoder
from navq_core.models.navq import NavQModel
from navq_core.train.agent_data import synthetic_pool
from navq_core.train.agent_train import AgentTrainConfig, rollout_loss
from navq_core.train.offline import OfflineSampler, offline_loss

REPO = Path(__file__).resolve().parents[1]


def _autocast(bf16: bool):
    return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iters", type=int, default=3, help="timed steps per configuration (after one warm-up)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--houses", type=int, default=20)
    ap.add_argument("--offline", default="8,64,128,256", help="offline batch sizes (fp32)")
    ap.add_argument("--bf16", default="128,256", help="offline batch sizes under bf16 autocast")
    ap.add_argument("--profile", type=int, default=128, help="offline batch size to profile (0: none)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = load_config(AgentTrainConfig, REPO / "config/agent_synthetic.yaml", ["encoder=hash"])
    enc = HashTextEncoder()
    pool = synthetic_pool(range(args.houses), 5, 0, enc, cfg.model.max_text_len)
    q_source = ModelQSource(load_qmodel(cfg.qmodel, torch.device("cpu")).eval())
    model = NavQModel(cfg.model)
    optim = torch.optim.AdamW(model.parameters(), lr=cfg.lr)
    agent = NavQAgent(model)
    rng = np.random.default_rng(0)
    sampler = OfflineSampler(pool, q_source, rng, model, enc, max_steps=cfg.max_steps)

    def rollout_step(batch_size: int, bf16: bool) -> int:
        specs = pool.specs([pool.episodes[i] for i in rng.choice(len(pool.episodes), batch_size)])
        with _autocast(bf16):
            _, records = run_batch(agent, specs, q_source, enc, RolloutMode.TEACHER, cfg.max_steps, record=True)
            loss = rollout_loss(records, cfg, torch.device("cpu"))
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        return sum(len(r.active) for r in records)

    def offline_step(batch_size: int, bf16: bool) -> int:
        with _autocast(bf16):
            loss = offline_loss(model, sampler.sample(batch_size), cfg.og_weight, cfg.progress_weight)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        return batch_size

    def timed(name: str, fn, batch_size: int, bf16: bool) -> float:
        model.train()
        fn(batch_size, bf16)  # warm-up (and the expert-walk cache)
        t, states = time.perf_counter(), 0
        for _ in range(args.iters):
            states += fn(batch_size, bf16)
        rate = states / (time.perf_counter() - t)
        print(json.dumps({"path": name, "batch": batch_size, "bf16": bf16, "threads": args.threads, "states_per_s": round(rate, 1)}), flush=True)
        return rate

    base = timed("rollout", rollout_step, 8, False)
    for b in [int(x) for x in args.offline.split(",") if x]:
        print(json.dumps({"ratio_vs_rollout_b8": round(timed("offline", offline_step, b, False) / base, 2)}), flush=True)
    for b in [int(x) for x in args.bf16.split(",") if x]:
        print(json.dumps({"ratio_vs_rollout_b8": round(timed("offline", offline_step, b, True) / base, 2)}), flush=True)
    if args.profile:
        _profile(model, sampler, cfg, optim, args.profile, args.iters)


def _profile(model, sampler, cfg, optim, batch_size: int, iters: int) -> None:
    """Wall time of the offline step's parts (fp32): walks, encoders, collation, GE/LE/FE, backward."""
    parts = {"walks": 0.0, "build (TE+PE+Q-model+collate)": 0.0, "forward (GE/LE/FE+heads+loss)": 0.0, "backward": 0.0, "optimizer": 0.0}
    prof = cProfile.Profile()
    for _ in range(iters):
        t = time.perf_counter()
        walks, index = [], []
        while len(index) < batch_size:
            walk = sampler.sample_walk()
            index += [(len(walks), k) for k in range(len(walk.states))][: batch_size - len(index)]
            walks.append(walk)
        t1 = time.perf_counter()
        prof.enable()
        ob = sampler.build(walks, index)
        prof.disable()
        t2 = time.perf_counter()
        loss = offline_loss(model, ob, cfg.og_weight, cfg.progress_weight)
        t3 = time.perf_counter()
        optim.zero_grad(set_to_none=True)
        loss.backward()
        t4 = time.perf_counter()
        optim.step()
        t5 = time.perf_counter()
        for key, dt in zip(parts, (t1 - t, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
            parts[key] += dt / iters
    total = sum(parts.values())
    print(json.dumps({"profile_batch": batch_size, "ms": {k: round(v * 1e3, 1) for k, v in parts.items()},
                      "share": {k: round(v / total, 3) for k, v in parts.items()}}))
    stats = pstats.Stats(prof)
    wanted = ("encode_text", "encode_panorama", "panorama_batch", "_graph", "_future", "_q_features", "predict_batch", "text_batch", "_targets")
    rows = {f[2]: round(v[3] / iters * 1e3, 1) for f, v in stats.stats.items() if f[2] in wanted}
    print(json.dumps({"build_ms_cumulative": rows}))


if __name__ == "__main__":
    main()
