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
    """
    import torch

    from navq_core.agent.batch_runner import run_batch
    from navq_core.agent.policy import NavQPolicy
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
    navq = NavQPolicy(NavQModel(NavQConfig()).eval())
    base = NavQPolicy(NavQModel(NavQConfig(future=False)).eval())
    qsource = _TimedQSource(ModelQSource(QModel(QModelConfig()).eval()))
    times: dict[str, list[float]] = {"navq": [], "baseline": []}
    with torch.no_grad():
        for _ in range(repeat):
            for spec in pool.specs():
                for name, policy, q in (("navq", navq, qsource), ("baseline", base, None)):
                    timed = _TimedPolicy(policy)
                    run_batch(timed, [spec], q, encoder)
                    times[name] += [s + (qsource.pop() if q is not None else 0.0) for s in timed.seconds]
    navq_ms = 1000 * float(np.median(times["navq"]))
    base_ms = 1000 * float(np.median(times["baseline"]))
    return {"navq_ms": round(navq_ms, 3), "baseline_ms": round(base_ms, 3), "ratio": round(navq_ms / base_ms, 3), "decisions": len(times["navq"]) + len(times["baseline"])}


class _TimedPolicy:
    """Times NavQPolicy.step (the decision) for each step of a batch-1 rollout."""

    def __init__(self, policy) -> None:
        self.policy, self.seconds = policy, []

    def __getattr__(self, name: str):
        return getattr(self.policy, name)

    def step(self, *args, **kwargs):
        t = time.perf_counter()
        out = self.policy.step(*args, **kwargs)
        self.seconds.append(time.perf_counter() - t)
        return out


class _TimedQSource:
    """Times the Q-model's prediction of each step (part of NavQ's decision latency)."""

    def __init__(self, source) -> None:
        self.source, self._pending = source, []

    def reset(self, key: str) -> None:
        self.source.reset(key)

    def predict(self, key: str, step):
        t = time.perf_counter()
        out = self.source.predict(key, step)
        self._pending.append(time.perf_counter() - t)
        return out

    def pop(self) -> float:
        return self._pending.pop(0)
