"""Benchmarks behind ``navq bench`` (JSON out; ratios measured side by side in one run)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from navq_core.constants import DEFAULT_GAMMA
from navq_core.graph import NavGraph, load_connectivity_dir
from navq_core.qgt import q_features, q_features_reference

log = logging.getLogger(__name__)

QGT_DIM = 512  # DESIGN.md's benchmark: 512-d node descriptors (CLIP-sized)


def _best_of(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_qgt(graphs: dict[str, NavGraph], repeat: int = 3, reference: bool = True, dim: int = QGT_DIM, gamma: float = DEFAULT_GAMMA) -> dict:
    """Vectorised GT-Q for every directed edge vs the per-source Python DP, same inputs.

    Shortest paths are precomputed for both (they are a property of the graph, cached on it),
    so the timings compare the Q computation alone.
    """
    rng = np.random.default_rng(0)
    feats = {s: rng.standard_normal((len(g), dim), dtype=np.float32) for s, g in graphs.items()}
    for g in graphs.values():
        g.distances  # noqa: B018 - warm the APSP cache outside the timed region
    fast = {}

    def run_fast() -> None:
        for s, g in graphs.items():
            fast[s] = q_features(g, feats[s], gamma)

    fast_s = _best_of(run_fast, repeat)
    out = {
        "graphs": len(graphs),
        "nodes": sum(len(g) for g in graphs.values()),
        "directed_edges": sum(len(g.edges.src) for g in graphs.values()),
        "dim": dim,
        "fast_s": round(fast_s, 4),
    }
    if reference:
        t = time.perf_counter()
        diff = 0.0
        for s, g in tqdm(graphs.items(), desc="reference DP", unit="scan"):
            diff = max(diff, float(np.abs(q_features_reference(g, feats[s], gamma) - fast[s].q).max(initial=0.0)))
        ref_s = time.perf_counter() - t
        out.update(reference_s=round(ref_s, 4), speedup=round(ref_s / fast_s, 2), max_abs_diff=diff)
    return out


TRAIN_HOUSES = "(0,20)"  # bench train: training houses (the small configs' sizes, hash text features)
AGENT_BATCH = 8  # bench train: episodes per agent iteration (config/agent_synthetic.yaml)


def bench_train(iters: int = 10, device: str = "cpu") -> dict:
    """Training throughput and peak memory of each stage: ``navq train`` on 20 synthetic houses
    with the default (small CPU) model sizes and hash text features, one fresh process per
    stage so each peak is its own. Stage 1 reports walks/s of its MAE and Q phases; stages
    2 and 3 report training episodes/s (evaluation excluded; a DAgger iteration rolls each
    episode out twice) and seconds per iteration."""
    import json
    import subprocess
    import sys
    import tempfile

    from navq_core.errors import NavqInputError

    if iters < 1:
        raise NavqInputError(f"must be >= 1, got {iters}", "--train-iters")

    def train(what: str, out: Path, overrides: list[str]) -> list[dict]:
        argv = [sys.executable, "-m", "navq_core.cli", "train", what, "--set", *overrides, f"out_dir={out}", f"device={device}"]
        proc = subprocess.run(argv, capture_output=True, text=True)
        if proc.returncode != 0:
            raise NavqInputError(f"navq train {what} failed: {proc.stderr.strip().splitlines()[-1:]}", "bench train")
        return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if line.strip()]

    out: dict = {"iters": iters, "device": device, "houses": 20}
    with tempfile.TemporaryDirectory(prefix="navq-bench-train-") as tmp:
        tmp = Path(tmp)
        q = train("qmodel", tmp / "q", ["encoder=hash", f"data.train_seeds={TRAIN_HOUSES}", "data.val_seeds=(100000,100002)",
                                        "data.val_samples=32", "data.max_len=10", "batch_size=16", f"mae_iters={iters}",
                                        f"iters={iters}", f"eval_every={iters}", "warmup_iters=1", f"cache_dir={tmp / 'cache'}"])
        out["stage1_mae"] = {"walks_per_s": round(q[0]["samples_per_s"], 2), "batch_size": 16}
        out["stage1_q"] = {"walks_per_s": round(q[-1]["samples_per_s"], 2), "batch_size": 16}
        out["stage1_peak_rss_mb"] = round(q[-1]["peak_rss_mb"], 1)
        agent = ["encoder=hash", "q_source=model", f"qmodel={tmp / 'q' / 'best.pt'}", f"data.train_seeds={TRAIN_HOUSES}",
                 "data.dev_seeds=(100000,100001)", "data.max_dev_episodes=2", f"batch_size={AGENT_BATCH}", f"eval_every={iters}"]
        for name, budget in (("stage2", [f"pretrain_iters={iters}", "dagger_iters=0"]), ("stage3", ["pretrain_iters=0", f"dagger_iters={iters}"])):
            row = train("agent", tmp / name, agent + budget)[-1]
            out[name] = {"episodes_per_s": row["episodes_per_s"], "s_per_iter": round(AGENT_BATCH / row["episodes_per_s"], 3),
                         "batch_size": AGENT_BATCH, "peak_rss_mb": row["peak_rss_mb"]}
    return out


def default_connectivity_dir() -> Path | None:
    """``../shared/data/reverie/connectivity`` next to a source checkout, when present."""
    here = Path(__file__).resolve().parents[1]
    cand = here.parent / "shared" / "data" / "reverie" / "connectivity"
    return cand if cand.is_dir() else None


def qgt_graphs(connectivity_dir: Path | None, synthetic: int) -> tuple[str, dict[str, NavGraph]]:
    """The graphs to benchmark: a connectivity folder, else synthetic houses."""
    if connectivity_dir is not None:
        return str(connectivity_dir), load_connectivity_dir(connectivity_dir)
    from navq_core.synth import generate_house, split_seeds

    houses = [generate_house(seed) for seed in split_seeds("train")[:synthetic]]
    return f"synthetic:{synthetic}", {h.graph.name: h.graph for h in houses}


def bench_latency(episodes: int = 6, repeat: int = 2, seed: int = 0) -> dict:
    """Per-decision latency at batch 1 on CPU: NavQ (Q-model + FE) vs the history-only agent.

    The same small-config models (random weights: latency does not depend on them), the same
    episodes, interleaved so that machine noise hits both alike; medians over all decisions.
    A NavQ decision is NavQAgent.observe, the Q-model's predict and NavQAgent.act (one
    thread, in turn: see NavQAgent on why a worker thread does not help); in the ROS system
    the Q-model runs in its own process while the agent's history branch runs (``navq bench ros``).
    """
    import torch  # deferred, as every heavy import of this module: ``navq --help`` does not pay for it

    from navq_core.agent.batch_runner import run_batch
    from navq_core.agent.navq_agent import NavQAgent
    from navq_core.agent.qsource import ModelQSource
    from navq_core.encoders import HashTextEncoder
    from navq_core.models.navq import NavQConfig, NavQModel
    from navq_core.models.qmodel import QModel, QModelConfig
    from navq_core.synth import split_seeds
    from navq_core.train.agent_data import synthetic_pool

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    encoder = HashTextEncoder()
    pool = synthetic_pool(split_seeds("val_unseen")[:episodes], 1, 2, encoder, NavQConfig().max_text_len)
    navq = NavQAgent(NavQModel(NavQConfig()).eval())
    base = NavQAgent(NavQModel(NavQConfig(future=False)).eval())
    qsource = TimedQSource(ModelQSource(QModel(QModelConfig()).eval()))
    runs = (("navq", navq, qsource), ("baseline", base, None))
    times: dict[str, list[float]] = {name: [] for name, *_ in runs}
    q_times: list[float] = []
    with torch.no_grad():
        for _ in range(repeat):
            for spec in pool.specs():
                for name, agent, q in runs:
                    timed = TimedAgent(agent)
                    qsource.seconds = []
                    run_batch(timed, [spec], q, encoder)
                    q_s = qsource.seconds if q is not None else [0.0] * len(timed.step_s)
                    times[name] += [a + b for a, b in zip(timed.step_s, q_s, strict=True)]
                    q_times += qsource.seconds
    ms = {name: 1000 * float(np.median(t)) for name, t in times.items()}
    return {"navq_ms": round(ms["navq"], 3), "baseline_ms": round(ms["baseline"], 3), "ratio": round(ms["navq"] / ms["baseline"], 3),
            "qmodel_ms": round(1000 * float(np.median(q_times)), 3), "decisions": sum(len(t) for t in times.values())}


class TimedAgent:
    """A NavQAgent with its verbs timed, for run_batch (which calls the same verbs).

    ``step_s``: per decision, ``observe`` plus ``act`` (what runs between them, the
    Q-model's predict, is not counted); ``reset_s``: the last ``reset`` (encoding the
    instructions); ``idle_s``: an untimed sleep before each ``observe``, as a node sleeps
    between its messages.
    """

    def __init__(self, agent, idle_s: float = 0.0) -> None:
        self.agent, self.idle_s = agent, idle_s
        self.step_s: list[float] = []
        self.reset_s = 0.0
        self._observe_s = 0.0

    def __getattr__(self, name: str):
        return getattr(self.agent, name)

    def reset(self, instructions) -> None:
        t = time.perf_counter()
        self.agent.reset(instructions)
        self.reset_s = time.perf_counter() - t

    def observe(self, steps, rows=None) -> None:
        if self.idle_s:
            time.sleep(self.idle_s)
        t = time.perf_counter()
        self.agent.observe(steps, rows)
        self._observe_s = time.perf_counter() - t

    def act(self, q_feats=None, sample: bool = False, generator=None):
        t = time.perf_counter()
        out = self.agent.act(q_feats, sample, generator)
        self.step_s.append(self._observe_s + time.perf_counter() - t)
        return out


class TimedQSource:
    """A Q-feature source with each prediction timed (``seconds``; part of NavQ's decision latency)."""

    def __init__(self, source) -> None:
        self.source = source
        self.seconds: list[float] = []

    def reset(self, key: str) -> None:
        self.source.reset(key)

    def predict(self, key: str, step):
        t = time.perf_counter()
        out = self.source.predict(key, step)
        self.seconds.append(time.perf_counter() - t)
        return out
