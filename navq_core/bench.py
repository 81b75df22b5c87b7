"""Benchmarks behind ``navq bench`` (JSON out; ratios measured side by side in one run)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from navq_core.constants import DEFAULT_GAMMA
from navq_core.graph import NavGraph, load_connectivity_dir
from navq_core.qgt import q_features, q_features_reference

if TYPE_CHECKING:  # the model modules import torch, deferred at run time (``navq --help`` does not pay for it)
    from navq_core.models.navq import NavQConfig
    from navq_core.models.qmodel import QModelConfig

log = logging.getLogger(__name__)

QGT_DIM = 512  # DESIGN.md's benchmark: 512-d node descriptors (CLIP-sized)
SECONDS_DIGITS = 6  # bench qgt: a 4 ms fast path at 4 digits rounded the speedup it reports off by >1 % (measured)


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
        "fast_s": round(fast_s, SECONDS_DIGITS),
    }
    if reference:
        t = time.perf_counter()
        diff = 0.0
        for s, g in tqdm(graphs.items(), desc="reference DP", unit="scan"):
            diff = max(diff, float(np.abs(q_features_reference(g, feats[s], gamma) - fast[s].q).max(initial=0.0)))
        ref_s = time.perf_counter() - t
        out.update(reference_s=round(ref_s, SECONDS_DIGITS), speedup=round(ref_s / fast_s, 2), max_abs_diff=diff)
    return out


QGE_RUN = "q_into_ge"  # bench latency: the "QM without FE" agent's run and output key
TRAIN_HOUSES = "(0,20)"  # bench train: training houses (the small configs' sizes, hash text features)
AGENT_BATCH = 8  # bench train: today's episodes per agent iteration (config/agent_synthetic.yaml), the reference
OFFLINE_BATCH = 256  # bench train: states per offline stage-2 batch
DAGGER_BATCH = 32  # bench train: episodes per fast DAgger iteration
REVERIE_SCANS = 2  # bench train: REVERIE train scans trained on (a subset: the store and the pools stay small)
REVERIE_CONFIG = "config/agent_reverie.yaml"  # the REVERIE agent's sizes; its Q-model is the shipped one
REVERIE_QMODEL = "checkpoints/reverie_text/qmodel.pt"
LATENCY_AGENT = "checkpoints/reverie_text/navq.pt"  # bench latency: the architecture timed by default (the shipped REVERIE NavQ)


def reverie_bench_files() -> tuple[Path, Path]:
    """The shipped config and Q-model that ``bench train`` trains with on REVERIE, as absolute
    paths: the checkout's, or the installed copies (``navq`` run from any directory)."""
    from navq_core.paths import resolve

    return resolve(REVERIE_CONFIG).resolve(), resolve(REVERIE_QMODEL).resolve()


def default_reverie_dir() -> Path | None:
    """``../shared/data/reverie`` next to a source checkout, when present."""
    conn = default_connectivity_dir()
    return conn.parent if conn is not None else None


def store_build_main(argv: list[str]) -> None:
    """``python -c`` entry of bench train's store build: CONFIG ('' for none) CACHE_DIR OVERRIDE...; prints JSON."""
    import json

    from navq_core.config import load_config
    from navq_core.train.agent_train import AgentTrainConfig

    config, cache_dir, *overrides = argv
    print(json.dumps(_store_build(load_config(AgentTrainConfig, Path(config) if config else None, overrides), cache_dir)))


def _store_build(cfg, cache_dir: str) -> dict:
    """Build ``cfg``'s train and dev pools through a cold feature store under ``cache_dir``.
    Seconds in the store (encoder load included) and in the whole pool build."""
    from navq_core.encoders import make_text_encoder
    from navq_core.store import FeatureStore
    from navq_core.train.agent_train import make_pools

    class TimedStore(FeatureStore):
        seconds, strings = 0.0, 0

        def tables(self, sentences, tokens=()):
            t = time.perf_counter()
            out = super().tables(sentences, tokens)
            self.seconds += time.perf_counter() - t
            self.strings += len(set(sentences))
            return out

    import resource

    t = time.perf_counter()
    encoder = make_text_encoder(cfg.encoder, cache_dir=Path(cache_dir))
    store = TimedStore(encoder, Path(cache_dir) / "store")
    train, dev = make_pools(cfg, encoder, store)
    return {"build_s": round(store.seconds, 2), "pools_s": round(time.perf_counter() - t, 2), "strings": store.strings,
            "train_episodes": len(train.episodes), "dev_episodes": len(dev.episodes), "encoder": encoder.name,
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}


def bench_train(iters: int = 3, device: str = "cpu", reverie_dir: Path | None = None, threads: int = 0,
                reverie_scans: int = REVERIE_SCANS) -> dict:
    """Training throughput and peak memory of each stage, side by side in one run.

    Stage 1: ``navq train qmodel`` on 20 synthetic houses (hash text features), walks/s of its
    MAE and Q phases. Stages 2 and 3, on those houses with that Q-model and, when
    ``reverie_dir`` is given, on ``reverie_scans`` REVERIE train scans (MiniLM, the shipped
    Q-model, config/agent_reverie.yaml's sizes): today's paths at batch 8, fp32, 1 thread (the
    references) and the fast ones (offline stage 2 at OFFLINE_BATCH states, bf16; DAgger at
    DAGGER_BATCH episodes, bf16, its teacher-forced half from the offline sampler; both fp32
    where the device has no native bf16 kernels), each run ``threads`` intra-op threads
    (0 = auto). A state is one decision step the loss trains on (a teacher-forced rollout
    trains on each of its steps), counted alike on both paths; the
    fast DAgger's teacher half takes as many states as a teacher-forced rollout of its
    episodes would (the reference's states per episode). Each run is a fresh ``navq train``
    process (its peak RSS its own); evaluation is excluded from the rates. The feature store
    is built cold in a temp cache dir first (its time includes loading the encoder)."""
    import json
    import os
    import subprocess
    import sys
    import tempfile

    import torch

    from navq_core.config import load_config
    from navq_core.errors import NavqInputError
    from navq_core.train.agent_train import AgentTrainConfig
    from navq_core.train.precision import bf16_is_native

    if iters < 1:
        raise NavqInputError(f"must be >= 1, got {iters}", "--train-iters")

    def train(what: str, out: Path, cache: Path, overrides: list[str], config: Path | None = None) -> list[dict]:
        argv = [sys.executable, "-m", "navq_core.cli", "train", what, *(["--config", str(config)] if config else []),
                "--set", *overrides, f"out_dir={out}", f"device={device}"]
        env = {**os.environ, "NAVQ_CACHE_DIR": str(cache)}  # the store built above (warm), nothing from the user's cache
        proc = subprocess.run(argv, capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            raise NavqInputError(f"navq train {what} failed: {proc.stderr.strip().splitlines()[-1:]}", "bench train")
        return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if line.strip()]

    def stages(tmp: Path, base: list[str], config: Path | None) -> dict:
        """The store, then stage 2 and stage 3 as today and fast, on one data set."""
        cache = tmp / "cache"
        base = [*base, f"eval_every={iters}", "data.max_dev_episodes=2"]
        code = "import sys; from navq_core.bench import store_build_main; store_build_main(sys.argv[1:])"
        proc = subprocess.run([sys.executable, "-c", code, str(config or ""), str(cache), *base], capture_output=True, text=True)  # its own peak
        if proc.returncode != 0:
            raise NavqInputError(f"the store build failed: {proc.stderr.strip().splitlines()[-1:]}", "bench train")
        res = {"store": json.loads(proc.stdout.strip().splitlines()[-1])}

        def run(name: str, batch: int, precision: str, n_threads: int, extra: list[str]) -> dict:
            row = train("agent", tmp / name, cache, [*base, f"batch_size={batch}", f"precision={precision}", f"threads={n_threads}", *extra], config)[-1]
            return {"states_per_s": row["states_per_s"], "episodes_per_s": row["episodes_per_s"], "batch_size": batch, "precision": precision,
                    "threads": n_threads, "peak_rss_mb": row["peak_rss_mb"]}

        fast = "bf16" if bf16_is_native(torch.device(device)) else "fp32"  # bf16 without native kernels is the slow path
        stage2 = [f"pretrain_iters={iters}", "dagger_iters=0"]
        stage3 = ["pretrain_iters=0", f"dagger_iters={iters}"]
        res["rollout"] = run("rollout", AGENT_BATCH, "fp32", 1, [*stage2, "pretrain_mode=rollout"])
        res["offline"] = run("offline", AGENT_BATCH, fast, threads, [*stage2, "pretrain_mode=offline", f"offline_batch_size={OFFLINE_BATCH}"])
        res["offline"]["batch_size"] = OFFLINE_BATCH  # states a batch (batch_size plays no part)
        res["dagger_reference"] = run("dagger_ref", AGENT_BATCH, "fp32", 1, [*stage3, "dagger_teacher=rollout"])
        per_episode = res["rollout"]["states_per_s"] / res["rollout"]["episodes_per_s"]  # a teacher-forced rollout's steps
        teacher_states = max(1, round(DAGGER_BATCH * per_episode))
        res["dagger"] = run("dagger", DAGGER_BATCH, fast, threads, [*stage3, "dagger_teacher=offline", f"offline_batch_size={teacher_states}"])
        res["dagger"]["teacher_states"] = teacher_states
        res.update(offline_states_per_s=res["offline"]["states_per_s"], rollout_states_per_s=res["rollout"]["states_per_s"],
                   dagger_episodes_per_s=res["dagger"]["episodes_per_s"],
                   offline_vs_rollout=round(res["offline"]["states_per_s"] / res["rollout"]["states_per_s"], 2),
                   dagger_vs_reference=round(res["dagger"]["episodes_per_s"] / res["dagger_reference"]["episodes_per_s"], 2),
                   peak_rss_mb=max(r["peak_rss_mb"] for r in res.values() if isinstance(r, dict)))
        return res

    out: dict = {"iters": iters, "device": device, "threads": threads}
    with tempfile.TemporaryDirectory(prefix="navq-bench-train-") as tmp:
        tmp = Path(tmp)
        q = train("qmodel", tmp / "q", tmp / "cache-q", ["encoder=hash", f"data.train_seeds={TRAIN_HOUSES}", "data.val_seeds=(100000,100002)",
                                                         "data.val_samples=32", "data.max_len=10", "batch_size=16", f"mae_iters={iters}",
                                                         f"iters={iters}", f"eval_every={iters}", "warmup_iters=1", f"cache_dir={tmp / 'cache-q'}"])
        out["stage1_mae"] = {"walks_per_s": round(q[0]["samples_per_s"], 2), "batch_size": 16}
        out["stage1_q"] = {"walks_per_s": round(q[-1]["samples_per_s"], 2), "batch_size": 16}
        out["stage1_peak_rss_mb"] = round(q[-1]["peak_rss_mb"], 1)
        synthetic = ["encoder=hash", "q_source=model", f"qmodel={tmp / 'q' / 'best.pt'}", f"data.train_seeds={TRAIN_HOUSES}",
                     "data.dev_seeds=(100000,100001)"]
        out["synthetic"] = {"data": "synthetic houses (0,20), hash encoder", **stages(tmp / "synthetic", synthetic, None)}
        if reverie_dir is not None:
            from navq_core.data.reverie import ReverieDataset

            config, qmodel = reverie_bench_files()
            dev = set(load_config(AgentTrainConfig, config, []).data.dev_scans)
            scans = sorted({e.scan for e in ReverieDataset(reverie_dir).episodes("train")} - dev)[:reverie_scans]
            reverie = [f"data.data_dir={reverie_dir}", f"qmodel={qmodel}", f"data.train_scans={list(scans)!r}",
                       f"data.dev_scans={[sorted(dev)[0]]!r}"]
            out["reverie"] = {"data": f"{reverie_dir}: {len(scans)} of the train scans (a subset), MiniLM", "train_scans": scans,
                              **stages(tmp / "reverie", reverie, config)}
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


def latency_configs(agent: str | Path | None) -> tuple[NavQConfig, QModelConfig]:
    """The (NavQConfig, QModelConfig) ``bench latency`` times: a NavQ checkpoint's model and
    embedded Q-model configs (its weights are not used), or, for ``agent`` None, the defaults.

    Raises NavqInputError naming the file when it is no NavQ checkpoint with an embedded Q-model.
    """
    from navq_core.checkpoints import AGENT_KIND, config_from_dict, load_checkpoint
    from navq_core.errors import NavqInputError
    from navq_core.models.navq import NavQConfig
    from navq_core.models.qmodel import QModelConfig
    from navq_core.paths import resolve

    if agent is None:
        return NavQConfig(), QModelConfig()
    path = resolve(agent)
    ckpt = load_checkpoint(path, AGENT_KIND)
    cfg = config_from_dict(NavQConfig, ckpt.config, path)
    q = (ckpt.extra or {}).get("qmodel")
    if not cfg.future or not q:
        raise NavqInputError("bench latency times a NavQ agent against its history-only twin: this checkpoint has "
                             f"{'no FE' if not cfg.future else 'no embedded Q-model'}", path)
    return cfg, config_from_dict(QModelConfig, q["config"], path)


def bench_latency(episodes: int = 6, repeat: int = 2, seed: int = 0, fe_layers: Sequence[int] = (), q_into_ge: bool = False,
                  agent: str | Path | None = LATENCY_AGENT) -> dict:
    """Per-decision latency at batch 1 on CPU: NavQ (Q-model + FE) vs the history-only agent.

    The architecture of ``agent`` (a NavQ checkpoint: by default the shipped REVERIE NavQ;
    None: NavQConfig's defaults, a 4-layer FE) and its history-only twin (the same config,
    ``future=False``), with random weights (latency does not depend on them), the same
    episodes, interleaved so that machine noise hits both alike; medians over all decisions.
    Every agent walks the expert's path (teacher forcing: it decides, the expert's move is
    taken), so all of them decide on the same states and maps: agents with random weights
    would otherwise wander to maps of different sizes, and the ratio would compare those.
    A NavQ decision is NavQAgent.observe, the Q-model's predict and NavQAgent.act (one
    thread, in turn: see NavQAgent on why a worker thread does not help); in the ROS system
    the Q-model runs in its own process while the agent's history branch runs (``navq bench ros``).

    The breakdown: ``qmodel_ms`` (the Q-model's predict), ``fe_ms`` (the future branch, FE),
    ``ratio_qmodel_off`` (NavQ without the Q-model's time over history-only: the ratio when
    the Q-model runs beside the agent, off the critical path), ``ratio_overlapped`` (each
    decision as max(observe, the Q-model's predict) + act over history-only: the Q-model in
    its own process on another core, running while ``observe`` does, as agent_node and
    qmodel_node do; exact for the "QM without FE" agent, whose GE waits in ``act`` for the
    Q-features, where ``ratio_qmodel_off`` is a lower bound), ``ratio_fe_beside`` (each
    decision as max(observe, Q-model + FE) + the rest of act: FE too on the Q-model's core,
    as qmodel_node runs it with ``future_beside``, navq_core.agent.future_beside).
    ``fe_layers`` adds NavQ agents with other FE depths to the same interleaved run
    (``variants``, one row each): what a lighter FE would cost, before one is trained.
    ``q_into_ge`` adds the "QM without FE" agent (``model.q_into_ge``: the Q-features into GE,
    no FE) to the same run (key ``q_into_ge``).
    """
    import torch  # deferred, as every heavy import of this module: ``navq --help`` does not pay for it

    from navq_core.agent.batch_runner import RolloutMode, run_batch
    from navq_core.agent.navq_agent import NavQAgent
    from navq_core.agent.qsource import ModelQSource
    from navq_core.encoders import HashTextEncoder
    from navq_core.models.navq import NavQModel
    from navq_core.models.qmodel import QModel
    from navq_core.synth import split_seeds
    from navq_core.train.agent_data import synthetic_pool

    cfg, q_cfg = latency_configs(agent)
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    encoder = HashTextEncoder(cfg.text_dim)
    default_layers = cfg.fe_layers
    layers = [default_layers, *(n for n in dict.fromkeys(fe_layers) if n != default_layers)]
    pool = synthetic_pool(split_seeds("val_unseen")[:episodes], 1, 2, encoder, cfg.max_text_len)
    qsource = TimedQSource(ModelQSource(QModel(q_cfg).eval()))
    navqs = {n: TimedFuture(NavQAgent(NavQModel(replace(cfg, fe_layers=n)).eval())) for n in layers}  # its depth first
    base = NavQAgent(NavQModel(replace(cfg, future=False)).eval())
    qge = [(QGE_RUN, NavQAgent(NavQModel(replace(cfg, future=False, q_into_ge=True)).eval()), qsource)] if q_into_ge else []
    runs = [*((f"navq_fe{n}", t.agent, qsource) for n, t in navqs.items()), *qge, ("baseline", base, None)]
    times: dict[str, list[float]] = {name: [] for name, *_ in runs}
    q_times: dict[str, list[float]] = {name: [] for name, *_ in runs}
    overlapped: dict[str, list[float]] = {name: [] for name, *_ in runs}  # max(observe, Q-model) + act
    fe_timers = {f"navq_fe{n}": t for n, t in navqs.items()}
    fe_beside: dict[str, list[float]] = {name: [] for name in fe_timers}  # max(observe, Q-model + FE) + act - FE
    with torch.no_grad():
        for _ in range(repeat):
            for spec in pool.specs():
                for name, runner, q in runs:
                    timed = TimedAgent(runner)
                    qsource.seconds = []
                    fe_from = len(fe_timers[name].seconds) if name in fe_timers else 0
                    run_batch(timed, [spec], q, encoder, mode=RolloutMode.TEACHER)  # every agent decides on the same states
                    q_s = qsource.seconds if q is not None else [0.0] * len(timed.act_s)
                    times[name] += [a + b for a, b in zip(timed.step_s, q_s, strict=True)]
                    q_times[name] += q_s
                    overlapped[name] += [max(o, q) + a for o, q, a in zip(timed.observe_s, q_s, timed.act_s, strict=True)]
                    if name in fe_timers:  # one FE call per act
                        fe_s = fe_timers[name].seconds[fe_from:]
                        fe_beside[name] += [max(o, q + f) + a - f for o, q, a, f in zip(timed.observe_s, q_s, timed.act_s, fe_s, strict=True)]
    med = {name: 1000 * float(np.median(t)) for name, t in times.items()}
    base_ms = med["baseline"]

    def timing(name: str) -> dict:
        without_q = [t - q for t, q in zip(times[name], q_times[name], strict=True)]
        return {"navq_ms": round(med[name], 3), "ratio": round(med[name] / base_ms, 3),
                "ratio_qmodel_off": round(1000 * float(np.median(without_q)) / base_ms, 3),
                "ratio_overlapped": round(1000 * float(np.median(overlapped[name])) / base_ms, 3)}

    def variant(n: int, fe_timer: TimedFuture) -> dict:
        return {"fe_layers": n, **timing(f"navq_fe{n}"), "fe_ms": round(1000 * float(np.median(fe_timer.seconds)), 3),
                "ratio_fe_beside": round(1000 * float(np.median(fe_beside[f"navq_fe{n}"])) / base_ms, 3)}

    variants = [variant(n, t) for n, t in navqs.items()]
    first = variants[0]
    out = {"agent": "defaults" if agent is None else str(agent), "navq_ms": first["navq_ms"], "baseline_ms": round(base_ms, 3), "ratio": first["ratio"],
           "qmodel_ms": round(1000 * float(np.median(q_times[f"navq_fe{default_layers}"])), 3), "fe_ms": first["fe_ms"],
           "ratio_qmodel_off": first["ratio_qmodel_off"], "ratio_overlapped": first["ratio_overlapped"],
           "ratio_fe_beside": first["ratio_fe_beside"], "fe_layers": first["fe_layers"],
           "decisions": sum(len(t) for t in times.values())}
    if len(variants) > 1:
        out["variants"] = variants
    if q_into_ge:
        out[QGE_RUN] = timing(QGE_RUN)
    return out


class TimedFuture:
    """A NavQAgent whose model's future branch (FE) is timed (``seconds``, one per call)."""

    def __init__(self, agent) -> None:
        self.agent = agent
        self.seconds: list[float] = []
        model = agent.model
        branch = model.future_branch

        def timed(batch):
            t = time.perf_counter()
            out = branch(batch)
            self.seconds.append(time.perf_counter() - t)
            return out

        model.future_branch = timed  # an instance attribute: this one model, for this benchmark


class TimedAgent:
    """A NavQAgent with its verbs timed, for run_batch (which calls the same verbs).

    ``step_s``: per decision, ``observe`` plus ``act`` (what runs between them, the
    Q-model's predict, is not counted), and each part apart (``observe_s``, ``act_s``);
    ``reset_s``: the last ``reset`` (encoding the instructions); ``idle_s``: an untimed
    sleep before each ``observe``, as a node sleeps between its messages.
    """

    def __init__(self, agent, idle_s: float = 0.0) -> None:
        self.agent, self.idle_s = agent, idle_s
        self.observe_s: list[float] = []  # per decision: the observe it decided (the last before its act)
        self.act_s: list[float] = []
        self.reset_s = 0.0
        self._observe_s = 0.0

    @property
    def step_s(self) -> list[float]:
        return [o + a for o, a in zip(self.observe_s, self.act_s, strict=True)]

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
        self.act_s.append(time.perf_counter() - t)
        self.observe_s.append(self._observe_s)
        return out


class TimedQSource:
    """A Q-feature source with each prediction timed (``seconds``; part of NavQ's decision latency)."""

    def __init__(self, source) -> None:
        self.source = source
        self.seconds: list[float] = []

    def reset(self, key: str) -> None:
        self.source.reset(key)

    def release(self, key: str) -> None:
        self.source.release(key)

    def predict(self, key: str, step):
        t = time.perf_counter()
        out = self.source.predict(key, step)
        self.seconds.append(time.perf_counter() - t)
        return out
