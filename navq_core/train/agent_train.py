"""Training stages 2 and 3 of the NavQ agent (paper 3.4; DESIGN.md "Training").

Stage 2 (pre-training): teacher-forced rollouts along the pseudo expert's moves with SAP
on the fused, global, local and future logits, OG at the goal and the two progress
tasks (``pretrain_mode=offline``: the same states, sampled and batched by train/offline.py).
Stage 3 (DAgger): a teacher-forced rollout (weight 0.2) plus a rollout sampled from
the agent's own policy (weight 1.0), every visited state labelled by the pseudo expert
(``dagger_teacher=offline``: the teacher-forced half from the offline sampler).
The Q-model is frozen throughout; it only provides Q-features.

Single process::

    navq train agent --config config/agent_synthetic.yaml --set qmodel=checkpoints/synthetic/qmodel.pt out_dir=runs/navq

DDP on CPU (gloo) or GPU (nccl)::

    torchrun --nproc_per_node=2 -m navq_core.cli train agent --config config/agent_synthetic.yaml --set out_dir=runs/navq
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import random
import resource
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from tqdm import tqdm

from navq_core.agent.batch_runner import RolloutMode, StepRecord, run_batch
from navq_core.agent.navq_agent import NavQAgent
from navq_core.agent.qsource import ModelQSource, QSource, make_q_source
from navq_core.agent.spaces import TEXT_SPACE, observation_space
from navq_core.constants import DEFAULT_GAMMA, REVERIE_MAX_STEPS
from navq_core.encoders import default_cache_dir, make_text_encoder
from navq_core.encoders.base import TextEncoder
from navq_core.eval.metrics import Metrics, score_results
from navq_core.models.losses import step_loss
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.store import FeatureStore
from navq_core.train import distributed
from navq_core.train.agent_data import EpisodePool, reverie_pool, synthetic_pool
from navq_core.train.offline import OfflineSampler, offline_loss
from navq_core.train.schedule import warmup_cosine

log = logging.getLogger(__name__)
KIB_PER_MIB = 1024  # ru_maxrss is in KiB on Linux
PRETRAIN_MODES = ("rollout", "offline")
DAGGER_TEACHERS = ("rollout", "offline")
PRECISIONS = ("fp32", "bf16")
# threads=0 (auto): a second intra-op thread pays off only from this many episodes per step
# (ENV.md: 2 threads gain nothing at batch 8, 1.3x at 64, 1.4x at 256 fp32); below it, 1.
AUTO_THREADS_MIN_BATCH = 64


@dataclass
class AgentDataConfig:
    source: str = "synthetic"  # synthetic | reverie
    train_seeds: tuple[int, int] = (0, 300)  # synthetic: house seeds [start, stop)
    dev_seeds: tuple[int, int] = (100_000, 100_030)  # synthetic unseen houses for model selection
    dev_episode_seed: int = 2  # synthetic: episode seed of the dev houses (2 = val_unseen's; train's is 0)
    episodes_per_house: int = 5
    data_dir: str = ""  # reverie: a REVERIE-layout folder
    train_split: str = "train"
    dev_scans: tuple[str, ...] = ()  # reverie: train scans held out as dev-unseen (never trained on)
    train_scans: tuple[str, ...] = ()  # reverie: train only on these scans (a subset, e.g. ``navq bench train``); () = all but dev_scans
    max_train_episodes: int = 0  # 0 = all
    max_dev_episodes: int = 200


@dataclass
class AgentTrainConfig:
    model: NavQConfig = field(default_factory=NavQConfig)
    data: AgentDataConfig = field(default_factory=AgentDataConfig)
    encoder: str = "minilm"  # text encoder spec (navq_core.encoders.make_text_encoder)
    q_source: str = "model"  # model (the Q-model) | gt (exact Q, the upper bound) | observed (FE w/o QM) | none
    qmodel: str = ""  # Q-model checkpoint for q_source=model
    gamma: float = DEFAULT_GAMMA  # decay of the ground-truth Q-features for q_source=gt
    pretrain_iters: int = 600  # stage 2: teacher-forced batches
    pretrain_mode: str = "rollout"  # stage 2: rollout (teacher-forced rollouts) | offline (sampled states, train/offline.py)
    offline_batch_size: int = 128  # pretrain_mode=offline: states per batch
    offline_off_path: float = 0.5  # pretrain_mode=offline: share of walks that stray from the expert and recover
    dagger_iters: int = 600  # stage 3: DAgger batches
    dagger_teacher: str = "rollout"  # stage 3's teacher-forced half: rollout (of the batch's episodes) | offline (offline_batch_size sampled states)
    batch_size: int = 16
    lr: float = 5e-4
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    teacher_weight: float = 0.2  # stage 3: the teacher-forced rollout's loss weight (paper)
    sample_weight: float = 1.0  # stage 3: the sampled rollout's loss weight (paper)
    og_weight: float = 1.0
    progress_weight: float = 1.0  # 0 = the "without progress losses" ablation
    max_steps: int = REVERIE_MAX_STEPS
    eval_every: int = 200
    seed: int = 0
    out_dir: str = "runs/agent"
    device: str = "cpu"
    threads: int = 0  # torch intra-op threads, 0 = auto (threads_for); small per-step ops run ~20x slower on oversubscribed cores
    precision: str = "fp32"  # fp32 | bf16: forward/backward under bfloat16 autocast (AMX); weights and optimizer stay fp32
    warmup_iters: int = 0  # linear lr warm-up over the first iterations
    min_lr_ratio: float = 1.0  # cosine decay from lr to lr * min_lr_ratio over the run; 1.0 = a constant lr
    # Fields newer than the first checkpoints: absent from an old train_config, their
    # defaults are the old behaviour (fp32, constant lr).
    ADDED_LATER: ClassVar[tuple[str, ...]] = ("precision", "warmup_iters", "min_lr_ratio", "pretrain_mode", "offline_batch_size",
                                              "offline_off_path", "dagger_teacher")

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.pretrain_mode not in PRETRAIN_MODES:
            raise ValueError(f"pretrain_mode must be one of {PRETRAIN_MODES}, got {self.pretrain_mode!r}")
        if self.dagger_teacher not in DAGGER_TEACHERS:
            raise ValueError(f"dagger_teacher must be one of {DAGGER_TEACHERS}, got {self.dagger_teacher!r}")
        if self.offline_batch_size < 1 or not 0.0 <= self.offline_off_path <= 1.0:
            raise ValueError(f"need offline_batch_size >= 1 and 0 <= offline_off_path <= 1, got {self.offline_batch_size}, {self.offline_off_path}")
        if self.threads < 0 or self.warmup_iters < 0 or not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValueError(f"need threads >= 0, warmup_iters >= 0 and 0 <= min_lr_ratio <= 1, got {self.threads}, {self.warmup_iters}, {self.min_lr_ratio}")


# ----------------------------------------------------------------------------- numerics
def threads_for(cfg: AgentTrainConfig, world_size: int = 1) -> int:
    """cfg.threads, or for 0 (auto) this process's share of the cores from AUTO_THREADS_MIN_BATCH
    rows a step (episodes, or the offline sampler's states when it is used), else 1."""
    if cfg.threads > 0:
        return cfg.threads
    cores = max(1, len(os.sched_getaffinity(0)) // max(world_size, 1))
    rows = max(cfg.batch_size, cfg.offline_batch_size if "offline" in (cfg.pretrain_mode, cfg.dagger_teacher) else 0)
    return cores if rows >= AUTO_THREADS_MIN_BATCH else 1


def autocast(cfg: AgentTrainConfig, device: torch.device) -> contextlib.AbstractContextManager:
    """bfloat16 autocast for precision=bf16 (a no-op context for fp32)."""
    if cfg.precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def lr_at(it: int, cfg: AgentTrainConfig) -> float:
    """Linear warm-up, then cosine decay to lr * min_lr_ratio over stages 2 + 3 (stage 1's schedule)."""
    return warmup_cosine(it, cfg.pretrain_iters + cfg.dagger_iters, cfg.lr, cfg.warmup_iters, cfg.min_lr_ratio)


def make_optimizer(model: torch.nn.Module, cfg: AgentTrainConfig) -> torch.optim.Optimizer:
    """AdamW with weight decay on weight matrices only: not on biases, norms or embeddings (stage 1, nanoGPT)."""
    embeddings = {id(m.weight) for m in model.modules() if isinstance(m, torch.nn.Embedding)}
    params = [p for p in model.parameters() if p.requires_grad]
    decay = [p for p in params if p.dim() >= 2 and id(p) not in embeddings]
    rest = [p for p in params if p.dim() < 2 or id(p) in embeddings]
    return torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay}, {"params": rest, "weight_decay": 0.0}], lr=cfg.lr)


def load_optimizer_state(optim: torch.optim.Optimizer, state: dict, model: torch.nn.Module) -> None:
    """Load ``state``; one written before the decay groups (a single group over
    model.parameters()) has its per-parameter moments moved to the new groups."""
    if len(state["param_groups"]) == 1 and len(optim.param_groups) > 1:
        position = {id(p): k for k, p in enumerate(model.parameters())}  # the old single group's order
        new_index = {position[id(p)]: k for k, p in enumerate(p for g in optim.param_groups for p in g["params"])}
        groups = optim.state_dict()["param_groups"]
        state = {"state": {new_index[int(i)]: v for i, v in state["state"].items()}, "param_groups": groups}
        log.info("optimizer state from before the weight-decay groups: moments moved to the new groups")
    optim.load_state_dict(state)


def rng_states(rng: np.random.Generator, gen: torch.Generator) -> dict:
    """Every random stream the loop draws from (saved in last.pt so a resumed run repeats an uninterrupted one)."""
    return {"numpy": rng.bit_generator.state, "generator": gen.get_state(), "torch": torch.get_rng_state(), "python": random.getstate()}


def set_rng_states(states: dict, rng: np.random.Generator, gen: torch.Generator) -> None:
    rng.bit_generator.state = states["numpy"]
    gen.set_state(states["generator"])
    torch.set_rng_state(states["torch"])
    random.setstate(states["python"])


# ----------------------------------------------------------------------------- losses
def rollout_loss(records: list[StepRecord], cfg: AgentTrainConfig, device: torch.device) -> torch.Tensor:
    """Mean over steps of SAP (fused + global + local + future) + OG + progress losses."""
    total = torch.zeros((), device=device)
    for rec in records:
        total = total + step_loss(rec.result.output, rec.result.batch, rec.targets(device), cfg.og_weight, cfg.progress_weight)
    return total / max(len(records), 1)


# ----------------------------------------------------------------------------- set-up
def q_source_for(cfg: AgentTrainConfig, pools: list[EpisodePool], device: torch.device) -> QSource | None:
    """The configured Q-feature source (q_source=model loads cfg.qmodel)."""
    qmodel = None
    if cfg.q_source == "model":
        from navq_core.checkpoints import load_qmodel

        if not cfg.qmodel:
            raise ValueError("q_source=model needs qmodel=<path to a Q-model checkpoint>")
        qmodel = load_qmodel(cfg.qmodel, device)
    return make_q_source(cfg.q_source, qmodel=qmodel, graphs={s: g for p in pools for s, g in p.graphs().items()},
                         features={s: f for p in pools for s, f in p.features.items()},
                         episodes=[e for p in pools for e in p.episodes], gamma=cfg.gamma)


def make_pools(cfg: AgentTrainConfig, encoder: TextEncoder, store: FeatureStore | None = None) -> tuple[EpisodePool, EpisodePool]:
    """Train and dev pools, encoded through ``store`` (default: the feature store under the cache dir)."""
    d = cfg.data
    max_len = cfg.model.max_text_len
    store = store or FeatureStore(encoder)
    if d.source == "synthetic":
        from navq_core.synth.episodes import SPLIT_EPISODE_SEEDS

        train = synthetic_pool(range(*d.train_seeds), d.episodes_per_house, SPLIT_EPISODE_SEEDS["train"], encoder, max_len, store)
        per_house = max(1, d.max_dev_episodes // max(1, d.dev_seeds[1] - d.dev_seeds[0]))
        dev = synthetic_pool(range(*d.dev_seeds), per_house, d.dev_episode_seed, encoder, max_len, store)
        return train, dev
    if d.source == "reverie":
        from navq_core.data.reverie import ReverieDataset

        scans = sorted({e.scan for e in ReverieDataset(d.data_dir).episodes(d.train_split)})
        dev_scans = [s for s in scans if s in set(d.dev_scans)]
        train_scans = [s for s in scans if s not in set(d.dev_scans) and (not d.train_scans or s in set(d.train_scans))]
        train = reverie_pool(d.data_dir, d.train_split, train_scans, encoder, max_len, d.max_train_episodes or None, cfg.seed, store)
        dev = reverie_pool(d.data_dir, d.train_split, dev_scans, encoder, max_len, d.max_dev_episodes or None, cfg.seed, store)
        return train, dev
    raise ValueError(f"data.source must be 'synthetic' or 'reverie', got {d.source!r}")


def evaluate(agent: NavQAgent, pool: EpisodePool, q_source: QSource | None, encoder: TextEncoder, batch_size: int, max_steps: int) -> Metrics:
    """Greedy rollouts over a pool, scored like the REVERIE scorer."""
    was_training = agent.model.training
    agent.model.eval()
    triples = []
    with torch.no_grad():
        for k in range(0, len(pool.episodes), batch_size):
            specs = pool.specs(pool.episodes[k : k + batch_size])
            runs, _ = run_batch(agent, specs, q_source, encoder, RolloutMode.GREEDY, max_steps)
            triples += [(s.episode, r.trajectory, r.pred_obj_id) for s, r in zip(specs, runs)]
    agent.model.train(was_training)
    return score_results(triples, pool.graphs()).metrics


# ----------------------------------------------------------------------------- loop
def train_agent(cfg: AgentTrainConfig, resume: bool = False, stop_after: int | None = None) -> Path:
    """Run stage 2 then stage 3; returns the path of the best checkpoint (by dev SPL).

    ``stop_after``: stop (resumably, at an evaluation) after that many iterations.
    """
    from navq_core.checkpoints import AGENT_KIND, agent_checkpoint, load_checkpoint, save_checkpoint

    dist = distributed.init_distributed(torch.device(cfg.device).type)
    torch.set_num_threads(threads_for(cfg, dist.world_size))
    device = distributed.device_for(dist, cfg.device)
    torch.manual_seed(cfg.seed + dist.rank)
    rng = np.random.default_rng([cfg.seed, dist.rank])
    out = Path(cfg.out_dir)
    if dist.is_main:
        out.mkdir(parents=True, exist_ok=True)
    encoder = make_text_encoder(cfg.encoder, cache_dir=default_cache_dir())
    train_pool, dev_pool = make_pools(cfg, encoder)
    q_source = q_source_for(cfg, [train_pool, dev_pool], device)
    model = NavQModel(cfg.model).to(device)
    optim = make_optimizer(model, cfg)
    gen = torch.Generator().manual_seed(cfg.seed + dist.rank)
    start_iter, best = 0, -1.0
    if resume and (out / "last.pt").exists():
        last = load_checkpoint(out / "last.pt", AGENT_KIND, map_location=device)
        model.load_state_dict(last.model)
        load_optimizer_state(optim, last.optimizer, model)
        start_iter, best = last.iter, last.best_val if last.best_val is not None else -1.0
        saved = (last.extra or {}).get("rng")
        if saved is not None and dist.world_size == 1:
            set_rng_states(saved, rng, gen)
        else:  # a checkpoint from before the saved RNG, or ranks that only rank 0's state was saved for
            torch.manual_seed(cfg.seed + dist.rank + start_iter)
            rng = np.random.default_rng([cfg.seed, dist.rank, start_iter])
            gen.manual_seed(cfg.seed + dist.rank + start_iter)
        log.info("resumed from %s at iteration %d", out / "last.pt", start_iter)
    distributed.broadcast_parameters(model, dist)
    agent = NavQAgent(model, device)
    total = cfg.pretrain_iters + cfg.dagger_iters
    qmodel = q_source.model if isinstance(q_source, ModelQSource) else None
    sampler = None
    if "offline" in (cfg.pretrain_mode, cfg.dagger_teacher):
        sampler = OfflineSampler(train_pool, q_source, rng, model, encoder, max_steps=cfg.max_steps,
                                 off_path_prob=cfg.offline_off_path, device=device)

    def checkpoint(iteration: int, with_optimizer: bool, best_val: float):
        ckpt = agent_checkpoint(model, encoder=cfg.encoder, observation_space=observation_space(TEXT_SPACE, encoder.name), q_source=cfg.q_source,
                                qmodel=qmodel, gamma=cfg.gamma, train_config=dataclasses.asdict(cfg), iteration=iteration,
                                optimizer=optim if with_optimizer else None, best_val=best_val)
        if with_optimizer:
            ckpt.extra["rng"] = rng_states(rng, gen)
        return ckpt

    log_file = out / "metrics.jsonl"
    t0 = time.perf_counter()
    window_s, window_episodes, window_states = 0.0, 0, 0  # training time (evaluations excluded), episodes and states since the last record
    end = total if stop_after is None else min(total, stop_after)
    bar = tqdm(range(start_iter, end), desc="agent", unit="it", disable=not dist.is_main, initial=start_iter, total=total)
    for it in bar:
        t_iter = time.perf_counter()
        model.train()
        for group in optim.param_groups:
            group["lr"] = lr_at(it, cfg)
        pick = rng.choice(len(train_pool.episodes), cfg.batch_size, replace=len(train_pool.episodes) < cfg.batch_size)
        specs = train_pool.specs([train_pool.episodes[i] for i in pick])
        stage = "pretrain" if it < cfg.pretrain_iters else "dagger"
        hist = agent.uses_future and rng.random() < cfg.model.future_dropout  # trains the fallback gate
        episodes = len(specs)
        offline_teacher = (cfg.pretrain_mode if stage == "pretrain" else cfg.dagger_teacher) == "offline"
        with autocast(cfg, device):  # forward under autocast; backward follows the forward's dtypes
            if offline_teacher:
                ob = sampler.sample(cfg.offline_batch_size, history_only=hist)
                loss = offline_loss(model, ob, cfg.og_weight, cfg.progress_weight)
                states = len(ob.index)
                if stage == "pretrain":
                    episodes = len(ob.walks)
            else:
                _, teacher = run_batch(agent, specs, q_source, encoder, RolloutMode.TEACHER, cfg.max_steps, record=True, history_only=hist)
                loss = rollout_loss(teacher, cfg, device)
                states = sum(len(r.active) for r in teacher)
            if stage == "dagger":
                _, sampled = run_batch(agent, specs, q_source, encoder, RolloutMode.SAMPLE, cfg.max_steps, record=True, generator=gen, history_only=hist)
                loss = cfg.teacher_weight * loss + cfg.sample_weight * rollout_loss(sampled, cfg, device)
                states += sum(len(r.active) for r in sampled)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        distributed.all_reduce_grads(model, dist)
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        optim.step()
        bar.set_postfix(loss=f"{loss.item():.3f}", stage=stage)
        window_s += time.perf_counter() - t_iter
        window_episodes += episodes * dist.world_size
        window_states += states * dist.world_size
        if dist.is_main and ((it + 1) % cfg.eval_every == 0 or it + 1 in (total, end)):
            m = evaluate(agent, dev_pool, q_source, encoder, cfg.batch_size, cfg.max_steps)
            row = {"iter": it + 1, "stage": stage, "loss": loss.item(), "lr": lr_at(it, cfg), "dev": m.as_dict(), "seconds": round(time.perf_counter() - t0, 1),
                   # training episodes and decision states (each a step the loss trains on) per
                   # second since the previous record (all ranks; a DAgger episode is rolled out
                   # twice, or once with dagger_teacher=offline, whose teacher states are counted
                   # apart), and this process's peak resident memory
                   "episodes_per_s": round(window_episodes / max(window_s, 1e-9), 3),
                   "states_per_s": round(window_states / max(window_s, 1e-9), 3),
                   "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / KIB_PER_MIB, 1)}
            window_s, window_episodes, window_states = 0.0, 0, 0
            with open(log_file, "a", encoding="utf-8") as f:
                f.write(json.dumps(row) + "\n")
            log.info("iter %d %s loss %.3f dev SR %.1f SPL %.1f RGS %.1f", it + 1, stage, loss.item(), m.sr, m.spl, m.rgs)
            save_checkpoint(out / "last.pt", checkpoint(it + 1, True, max(best, m.spl)))
            if m.spl > best:
                best = m.spl
                save_checkpoint(out / "best.pt", checkpoint(it + 1, False, best))
    if dist.is_main:
        plot_agent_metrics(log_file, out / "curves.png")
    distributed.teardown(dist)
    return out / "best.pt"


def plot_agent_metrics(jsonl: Path, png: Path) -> None:
    """Loss and dev SR / SPL over iterations (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in jsonl.read_text().splitlines() if line.strip()]
    if not rows:
        return
    it = [r["iter"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(it, [r["loss"] for r in rows], marker="o")
    a.set(title="training loss", xlabel="iteration")
    for key in ("sr", "spl", "rgs"):
        b.plot(it, [r["dev"][key] for r in rows], marker="o", label=key.upper())
    b.set(title="dev (unseen)", xlabel="iteration")
    b.legend()
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
