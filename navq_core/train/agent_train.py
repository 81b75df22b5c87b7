"""Training stages 2 and 3 of the NavQ agent (paper 3.4; DESIGN.md "Training").

Stage 2 (pre-training): teacher-forced rollouts along the pseudo expert's moves with SAP
on the fused, global, local and future logits, OG at the goal and the two progress
tasks (``pretrain_mode=offline``: the same states, sampled and batched by train/offline.py).
Stage 3 (DAgger): a teacher-forced rollout (weight 0.2) plus a rollout sampled from
the agent's own policy (weight 1.0), every visited state labelled by the pseudo expert
(``dagger_teacher=offline``: the teacher-forced half from the offline sampler).
The Q-model is frozen throughout; it only provides Q-features. The loop is
navq_core.train.trainer's: every evaluation appends to ``metrics.jsonl``, redraws
``curves.png`` and writes ``last.pt`` (resumable: ``--resume``) and ``best.pt`` (by dev SPL).

Single process::

    navq train agent --config config/agent_synthetic.yaml --set qmodel=checkpoints/synthetic/qmodel.pt out_dir=runs/navq

DDP on CPU (gloo) or GPU (nccl)::

    torchrun --nproc_per_node=2 -m navq_core.cli train agent --config config/agent_synthetic.yaml --set out_dir=runs/navq
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import random
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import torch
from tqdm import tqdm

from navq_core.agent.batch_runner import RolloutMode, StepRecord, run_batch
from navq_core.agent.navq_agent import NavQAgent
from navq_core.agent.qsource import ModelQSource, QSource, make_q_source
from navq_core.agent.spaces import TEXT_SPACE, image_space, observation_space
from navq_core.observations import BBOX, parse_observations
from navq_core.observations.duet import DUET_VIEW_DIM, DUET_VIEW_MODEL, ImageObservations, valid_model_name
from navq_core.checkpoints import AGENT_KIND, Checkpoint, agent_checkpoint, config_diff, load_agent, load_checkpoint
from navq_core.config import ConfigError, allowed, check_fields, check_range
from navq_core.constants import DATA_SOURCES as SOURCES, DEFAULT_GAMMA, Q_SOURCE_KINDS, REVERIE_MAX_STEPS
from navq_core.data.rooms import ROOM_CLASSES, RoomLabels, training_room_labels
from navq_core.encoders import default_cache_dir, make_text_encoder
from navq_core.encoders.base import TextEncoder
from navq_core.errors import NavqInputError
from navq_core.eval.metrics import Metrics, score_results
from navq_core.models.losses import step_loss
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.store import FeatureStore
from navq_core.train import distributed
from navq_core.train.agent_data import EpisodePool, build_pool, reverie_pool, synthetic_pool
from navq_core.train.offline import EXPERT_CACHE_WALKS, OfflineSampler, offline_loss
from navq_core.train.precision import autocast_for, warn_if_slow
from navq_core.train.schedule import warmup_cosine
from navq_core.train.trainer import (DEVICE_RULE, EMA_RULE, ENCODER_RULE, OBSERVATIONS_RULE, PRECISION_RULE, RATE_DIGITS,
                                     Progress, Trainer, adamw, read_rows)

if TYPE_CHECKING:
    from navq_core.types import Episode

log = logging.getLogger(__name__)
PLOT_FILE = "curves.png"
class Stage(StrEnum):
    """The agent's training stages (the ``phase`` of its metrics rows)."""

    PRETRAIN = "pretrain"  # stage 2: teacher forcing
    DAGGER = "dagger"  # stage 3: DAgger (teacher-forced half + sampled half)


class Teacher(StrEnum):
    """Where a stage's teacher-forced states come from (``pretrain_mode``, ``dagger_teacher``)."""

    ROLLOUT = "rollout"  # teacher-forced rollouts of the batch's episodes
    OFFLINE = "offline"  # states sampled from expert and off-path walks (train/offline.py)

# threads=0 (auto): a second intra-op thread pays off only from this many episodes per step
# (ENV.md: 2 threads gain nothing at batch 8, 1.3x at 64, 1.4x at 256 fp32); below it, 1.
AUTO_THREADS_MIN_BATCH = 64


@dataclass
class AgentDataConfig:
    source: str = allowed("synthetic", choices=SOURCES)  # synthetic | reverie
    train_seeds: tuple[int, int] = allowed((0, 300), ge=0)  # synthetic: house seeds [start, stop)
    dev_seeds: tuple[int, int] = allowed((100_000, 100_030), ge=0)  # synthetic unseen houses for model selection
    dev_episode_seed: int = allowed(2, ge=0)  # synthetic: episode seed of the dev houses (2 = val_unseen's; train's is 0)
    episodes_per_house: int = allowed(5, ge=1)
    data_dir: str = allowed("", says="a REVERIE-layout folder")  # reverie: a REVERIE-layout folder
    train_split: str = allowed("train", says="a split name of data_dir")
    # reverie: the split whose episodes select the model (e.g. val_unseen, as DUET); "" = data.dev_scans of train_split
    dev_split: str = allowed("", says="a split name of data_dir, or empty")
    dev_scans: tuple[str, ...] = allowed((), says="scan ids")  # reverie: train scans held out as dev-unseen (never trained on); with dev_split: only these of it
    train_scans: tuple[str, ...] = allowed((), says="scan ids")  # reverie: train only on these scans (a subset, e.g. ``navq bench train``); () = all but dev_scans
    max_train_episodes: int = allowed(0, ge=0)  # 0 = all
    max_dev_episodes: int = allowed(200, ge=0)
    # reverie: REVERIE-format files whose episodes join stage 2's pool, not stage 3's (``navq augment``'s
    # generated instructions: pre-train on real + generated, fine-tune on real); an episode on a dev scan is an error naming its file.
    extra_train_files: tuple[str, ...] = allowed((), says="REVERIE-format files")
    # reverie: the observation model of every view (navq_core.observations): bbox (REVERIE's 3 m
    # boxes) or sightline[:RANGE[:distance-words]] (what a camera sees, RANGE metres, default 8); the checkpoint records it.
    observations: str = allowed("bbox", **OBSERVATIONS_RULE)
    # reverie, image agents (the paper's setting; README, "Reproduce the paper with image features"):
    # DUET-layout HDF5 files of view and object features (navq_core.observations.duet). The agent
    # then sees image rows per view and per object; ``observations`` stays the text model of its
    # Q-model, R(N) and instruction-match cues. "" = a text agent.
    view_features: str = allowed("", says="a DUET-layout view-feature HDF5 file")
    object_features: str = allowed("", says="a DUET-layout object-feature HDF5 file (with directions, sizes, obj_ids)")
    view_feat_dim: int = allowed(DUET_VIEW_DIM, ge=1)  # columns kept per row (DUET: the first 768); = model.view_dim
    view_model: str = allowed(DUET_VIEW_MODEL, says="the image model that made the files (letters, digits, . _ -)")  # recorded; a robot's CLIP must match
    ADDED_LATER: ClassVar[tuple[str, ...]] = ("extra_train_files", "observations", "dev_split", "view_features", "object_features", "view_feat_dim", "view_model")

    def __post_init__(self) -> None:
        check_fields(self)
        check_range("train_seeds", self.train_seeds)
        check_range("dev_seeds", self.dev_seeds)
        self.observations = parse_observations(self.observations).name
        if bool(self.view_features) != bool(self.object_features):
            key = "object_features" if self.view_features else "view_features"
            raise ConfigError(key, getattr(self, key), "image agents need both data.view_features and data.object_features (DUET's two HDF5 files)")
        if self.view_features and self.source != "reverie":
            raise ConfigError("view_features", self.view_features, "image features are read for REVERIE folders: data.source=reverie")
        if not valid_model_name(self.view_model):
            raise ConfigError("view_model", self.view_model, "letters, digits, '.', '_' and '-' only")

    def image(self) -> ImageObservations | None:
        """The image observations of an image agent (None: a text agent)."""
        if not self.view_features:
            return None
        return ImageObservations(self.view_features, self.object_features, self.view_feat_dim, self.view_model)


@dataclass
class AgentTrainConfig:
    model: NavQConfig = field(default_factory=NavQConfig)
    data: AgentDataConfig = field(default_factory=AgentDataConfig)
    encoder: str = allowed("minilm", **ENCODER_RULE)  # text encoder spec (navq_core.encoders.make_text_encoder)
    q_source: str = allowed("model", choices=Q_SOURCE_KINDS)  # model (the Q-model) | gt (exact Q, the upper bound) | observed (FE w/o QM) | none
    qmodel: str = allowed("", says="a Q-model checkpoint path")  # Q-model checkpoint for q_source=model
    # An agent checkpoint whose weights start the run (fresh optimizer): fine-tuning, e.g.
    # DAgger alone on a shipped agent with pretrain_iters=0. Its model config must equal ``model``.
    # A resumed run (--resume with out_dir/last.pt) continues from last.pt instead.
    init_from: str = allowed("", says="an agent checkpoint path")
    gamma: float = allowed(DEFAULT_GAMMA, ge=0.0, le=1.0)  # decay of the ground-truth Q-features for q_source=gt
    pretrain_iters: int = allowed(600, ge=0)  # stage 2: teacher-forced batches
    pretrain_mode: str = allowed("rollout", choices=tuple(Teacher))  # stage 2: rollout (teacher-forced rollouts) | offline (sampled states, train/offline.py)
    offline_batch_size: int = allowed(128, ge=1)  # pretrain_mode=offline: states per batch
    offline_off_path: float = allowed(0.5, ge=0.0, le=1.0)  # pretrain_mode=offline: share of walks that stray from the expert and recover
    offline_cache_walks: int = allowed(EXPERT_CACHE_WALKS, ge=1)  # offline: expert walks (and Q-features) kept for reuse (~0.4 MB each on REVERIE); hit rate ~ this / pool size
    dagger_iters: int = allowed(600, ge=0)  # stage 3: DAgger batches
    dagger_teacher: str = allowed("rollout", choices=tuple(Teacher))  # stage 3's teacher-forced half: rollout (of the batch's episodes) | offline (offline_batch_size sampled states)
    batch_size: int = allowed(16, ge=1)
    lr: float = allowed(5e-4, gt=0.0)
    weight_decay: float = allowed(0.01, ge=0.0)
    grad_clip: float = allowed(1.0, ge=0.0)
    teacher_weight: float = allowed(0.2, ge=0.0)  # stage 3: the teacher-forced rollout's loss weight (paper)
    sample_weight: float = allowed(1.0, ge=0.0)  # stage 3: the sampled rollout's loss weight (paper)
    og_weight: float = allowed(1.0, ge=0.0)
    progress_weight: float = allowed(1.0, ge=0.0)  # 0 = the "without progress losses" ablation
    # Auxiliary room-type task (issue #13): GE's node outputs predict each map node's room
    # (REVERIE: rooms/viewpoint_rooms.json of the training scans, never the dev scans';
    # synthetic: the training houses' room types). Offline batches only (the sampler gives
    # the room targets); needs model.room_classes.
    room_weight: float = allowed(0.0, ge=0.0)
    max_steps: int = allowed(REVERIE_MAX_STEPS, ge=1)
    eval_every: int = allowed(200, ge=1)
    seed: int = allowed(0, ge=0)
    out_dir: str = allowed("runs/agent", says="a folder")
    device: str = allowed("cpu", **DEVICE_RULE)
    threads: int = allowed(0, ge=0)  # torch intra-op threads, 0 = auto (threads_for); small per-step ops run ~20x slower on oversubscribed cores
    precision: str = allowed("fp32", **PRECISION_RULE)  # fp32 | bf16: forward/backward under bfloat16 autocast (AMX); weights and optimizer stay fp32
    warmup_iters: int = allowed(0, ge=0)  # linear lr warm-up over the first iterations
    min_lr_ratio: float = allowed(1.0, ge=0.0, le=1.0)  # cosine decay from lr to lr * min_lr_ratio over the run; 1.0 = a constant lr
    # Weight averaging: dev evaluation and best.pt use an exponential moving average of the
    # weights with this decay (0.99: ~the last 100 iterations); training is unchanged (train/trainer.py). 0 = off.
    ema_decay: float = allowed(0.0, **EMA_RULE)
    # Fields newer than the first checkpoints: absent from an old train_config, their
    # defaults are the old behaviour (fp32, constant lr).
    ADDED_LATER: ClassVar[tuple[str, ...]] = ("precision", "warmup_iters", "min_lr_ratio", "pretrain_mode", "offline_batch_size",
                                              "offline_off_path", "dagger_teacher", "room_weight", "offline_cache_walks", "init_from",
                                              "ema_decay")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.pretrain_iters + self.dagger_iters == 0:
            raise ConfigError("pretrain_iters", self.pretrain_iters, "nothing to train: pretrain_iters + dagger_iters must be > 0")
        if self.room_weight > 0:
            if self.model.room_classes != len(ROOM_CLASSES):
                raise ConfigError("model.room_classes", self.model.room_classes,
                                  f"room_weight > 0 needs {len(ROOM_CLASSES)} (navq_core.data.rooms.ROOM_CLASSES)")
            if Teacher.OFFLINE not in (self.pretrain_mode, self.dagger_teacher):
                raise ConfigError("room_weight", self.room_weight,
                                  "trains on offline batches: set pretrain_mode=offline (or dagger_teacher=offline), or 0")
        if self.data.view_features and self.model.view_dim != self.data.view_feat_dim:
            raise ConfigError("model.view_dim", self.model.view_dim, f"must equal data.view_feat_dim ({self.data.view_feat_dim}): the image rows' width")
        if self.data.view_features and self.model.obj_match_logit:
            raise ConfigError("model.obj_match_logit", True, "image objects have no text row to match the instruction with: false for image agents")
        if self.data.view_features and self.model.q_dim != self.model.text_dim:
            raise ConfigError("model.q_dim", self.model.q_dim, f"an image agent's Q-features are text features: model.text_dim ({self.model.text_dim})")
        if self.model.uses_future_batch and self.q_source == "none":
            raise ConfigError("q_source", self.q_source, "the agent's future branch needs Q-features: model, gt or observed (or model.future=False)")


# ----------------------------------------------------------------------------- numerics
def threads_for(cfg: AgentTrainConfig, world_size: int = 1) -> int:
    """cfg.threads, or for 0 (auto) this process's share of the cores from AUTO_THREADS_MIN_BATCH
    rows a step (episodes, or the offline sampler's states when it is used), else 1."""
    if cfg.threads > 0:
        return cfg.threads
    cores = max(1, len(os.sched_getaffinity(0)) // max(world_size, 1))
    rows = max(cfg.batch_size, cfg.offline_batch_size if Teacher.OFFLINE in (cfg.pretrain_mode, cfg.dagger_teacher) else 0)
    return cores if rows >= AUTO_THREADS_MIN_BATCH else 1


def autocast(cfg: AgentTrainConfig, device: torch.device) -> contextlib.AbstractContextManager:
    """bfloat16 autocast for precision=bf16 (a no-op context for fp32)."""
    return autocast_for(cfg.precision, device)


def lr_at(it: int, cfg: AgentTrainConfig) -> float:
    """Linear warm-up, then cosine decay to lr * min_lr_ratio over stages 2 + 3 (stage 1's schedule)."""
    return warmup_cosine(it, cfg.pretrain_iters + cfg.dagger_iters, cfg.lr, cfg.warmup_iters, cfg.min_lr_ratio)


def make_optimizer(model: torch.nn.Module, cfg: AgentTrainConfig) -> torch.optim.Optimizer:
    """AdamW with weight decay on weight matrices only: not on biases, norms or embeddings (nanoGPT)."""
    return adamw(model, cfg.lr, cfg.weight_decay)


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
        from navq_core.checkpoints import load_qmodel, qmodel_observations

        if not cfg.qmodel:
            raise ValueError("q_source=model needs qmodel=<path to a Q-model checkpoint>")
        qmodel = load_qmodel(cfg.qmodel, device)
        trained_on = qmodel_observations(cfg.qmodel) if cfg.data.source == "reverie" else cfg.data.observations
        if trained_on != cfg.data.observations:
            raise NavqInputError(f"the Q-model was trained on {trained_on} observations, the agent's "
                                 f"data.observations is {cfg.data.observations} (train a Q-model on the agent's)", cfg.qmodel)
    return make_q_source(cfg.q_source, qmodel=qmodel, graphs={s: g for p in pools for s, g in p.graphs().items()},
                         features={s: f for p in pools for s, f in p.features.items()},
                         episodes=[e for p in pools for e in p.episodes], gamma=cfg.gamma)


def check_extra_train_files(files: dict[str, list[Episode]], dev_scans: set[str]) -> None:
    """NavqInputError naming the file when an extra training file (path -> its episodes) has episodes on a dev scan."""
    for path, episodes in files.items():
        on_dev = sorted({e.scan for e in episodes} & dev_scans)
        if on_dev:
            raise NavqInputError(f"data.extra_train_files: episodes on dev scans {on_dev[:5]} (never train on them)", path)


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

        ds, image = ReverieDataset(d.data_dir, d.observations), d.image()  # each split read once, both files opened once per pool
        scans = sorted({e.scan for e in ds.episodes(d.train_split)})
        dev_scans = [s for s in scans if s in set(d.dev_scans)]
        train_scans = [s for s in scans if s not in set(d.dev_scans) and (not d.train_scans or s in set(d.train_scans))]
        if d.dev_split:  # DUET's selection split (val_unseen), on data.dev_scans of it if given
            dev_scans = sorted({e.scan for e in ds.episodes(d.dev_split)})
            dev_scans = [s for s in dev_scans if not d.dev_scans or s in set(d.dev_scans)]
            if not dev_scans:
                raise NavqInputError(f"data.dev_split={d.dev_split!r}: none of data.dev_scans {list(d.dev_scans)[:5]} is in that split",
                                     d.data_dir)
        train = reverie_pool(ds, d.train_split, train_scans, encoder, max_len, d.max_train_episodes or None, cfg.seed, store, image=image)
        dev = reverie_pool(ds, d.dev_split or d.train_split, dev_scans, encoder, max_len, d.max_dev_episodes or None, cfg.seed, store,
                           image=image)
        return train, dev
    raise ValueError(f"data.source must be 'synthetic' or 'reverie', got {d.source!r}")


def pretrain_pool(cfg: AgentTrainConfig, encoder: TextEncoder, train: EpisodePool, store: FeatureStore | None = None) -> EpisodePool:
    """Stage 2's pool: ``train`` plus the episodes of ``data.extra_train_files`` on its scans
    (pre-train on real + generated, fine-tune on real: DAgger keeps ``train``); ``train``
    itself when there are none."""
    d = cfg.data
    if not d.extra_train_files:
        return train
    if d.source != "reverie":
        raise ValueError(f"data.extra_train_files needs data.source=reverie, got {d.source!r}")
    from navq_core.data.reverie import ReverieDataset

    ds = ReverieDataset(d.data_dir, d.observations)
    files = {path: ds.episodes_from_file(path) for path in d.extra_train_files}  # each file read once
    check_extra_train_files(files, set(d.dev_scans))
    extra = [e for episodes in files.values() for e in episodes if e.scan in train.scenes]
    log.info("stage 2 pool: %d real + %d generated episodes (%s)", len(train.episodes), len(extra), ", ".join(d.extra_train_files))
    return build_pool([train.scenes[s] for s in sorted(train.scenes)], [*train.episodes, *extra], encoder, cfg.model.max_text_len,
                      store or FeatureStore(encoder))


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


def init_weights(config: NavQConfig, path: str | Path) -> dict[str, torch.Tensor]:
    """The fp32 weights of the agent checkpoint ``path`` (load_agent: fp16 weights cast back) for a
    model of ``config``; NavqInputError naming the file when its model config differs."""
    theirs = load_agent(path).model
    if theirs.config != config:
        diff = config_diff(dataclasses.asdict(theirs.config), dataclasses.asdict(config))
        raise NavqInputError(f"init_from: its model config differs from this run's (field: file vs run) {diff}", path)
    log.info("weights from %s; a fresh optimizer", path)
    return theirs.state_dict()


# ----------------------------------------------------------------------------- loop
def room_labels(cfg: AgentTrainConfig) -> RoomLabels | None:
    """The room task's labels (room_weight > 0): every scan's but the dev scans' (model selection
    never sees them, and nothing at test time reads room labels)."""
    if cfg.room_weight <= 0:
        return None
    if cfg.data.source == "synthetic":
        from navq_core.synth import generate_house

        train, dev = range(*cfg.data.train_seeds), range(*cfg.data.dev_seeds)
        if max(train.start, dev.start) < min(train.stop, dev.stop):
            raise ValueError(f"room_weight > 0: data.train_seeds {cfg.data.train_seeds} overlap data.dev_seeds "
                             f"{cfg.data.dev_seeds}: the room task would read dev houses' rooms")
        houses = (generate_house(seed) for seed in tqdm(train, desc="room labels", unit="house", disable=None))
        return RoomLabels({h.name: h.region_codes() for h in houses})
    rooms = training_room_labels(cfg.data.data_dir, exclude_scans=cfg.data.dev_scans)
    assert not rooms.scans & set(cfg.data.dev_scans), "room labels of a dev scan"
    return rooms


class AgentTrainer(Trainer):
    """Stages 2 + 3 on the shared loop (navq_core.train.trainer); best.pt by dev SPL."""

    desc, plot_file = "agent", PLOT_FILE

    def __init__(self, cfg: AgentTrainConfig, dist_ctx: distributed.DistContext | None = None, resume: bool = False) -> None:
        dist = dist_ctx or distributed.DistContext()
        torch.set_num_threads(threads_for(cfg, dist.world_size))
        self.cfg = cfg
        self.device = device = distributed.device_for(dist, cfg.device)
        warn_if_slow(cfg.precision, device)
        init = init_weights(cfg.model, cfg.init_from) if cfg.init_from else None  # checked before the pools are built
        torch.manual_seed(cfg.seed + dist.rank)
        self.rng = np.random.default_rng([cfg.seed, dist.rank])
        self.encoder = make_text_encoder(cfg.encoder, cache_dir=default_cache_dir())
        self.observations = cfg.data.observations if cfg.data.source == "reverie" else BBOX  # the views' observation model (navq_core.observations)
        self.train_pool, self.dev_pool = make_pools(cfg, self.encoder)
        self.pretrain_pool = pretrain_pool(cfg, self.encoder, self.train_pool)  # train_pool + data.extra_train_files
        self.q_source = q_source_for(cfg, [self.pretrain_pool, self.dev_pool], device)
        model = NavQModel(cfg.model).to(device)
        if init is not None:
            model.load_state_dict(init)  # before resume(), whose last.pt, when there is one, replaces them
        super().__init__(model, make_optimizer(model, cfg), dist=dist, out_dir=cfg.out_dir,
                         total_iters=cfg.pretrain_iters + cfg.dagger_iters, eval_every=cfg.eval_every, grad_clip=cfg.grad_clip,
                         ema_decay=cfg.ema_decay)
        self.gen = torch.Generator().manual_seed(cfg.seed + dist.rank)  # DAgger's sampled actions
        if resume:
            self.resume()  # before the sampler takes self.rng, which restore() may replace
        distributed.broadcast_parameters(model, dist)
        self.agent = NavQAgent(model, device)
        self.qmodel = self.q_source.model if isinstance(self.q_source, ModelQSource) else None
        # the offline sampler of each stage that uses one, over that stage's pool (one sampler when the pools are one)
        self.samplers: dict[Stage, OfflineSampler] = {}
        self.rooms = room_labels(cfg)
        for stage, mode in ((Stage.PRETRAIN, cfg.pretrain_mode), (Stage.DAGGER, cfg.dagger_teacher)):
            if mode != Teacher.OFFLINE:
                continue
            pool = self.pool_of(stage)
            shared = next((s for s in self.samplers.values() if s.pool is pool), None)
            self.samplers[stage] = shared or OfflineSampler(pool, self.q_source, self.rng, model, self.encoder, max_steps=cfg.max_steps,
                                                            off_path_prob=cfg.offline_off_path, device=device, rooms=self.rooms,
                                                            cache_walks=cfg.offline_cache_walks)

    def pool_of(self, stage: Stage) -> EpisodePool:
        """Stage 2 trains on real + generated episodes, stage 3 on the real ones."""
        return self.pretrain_pool if stage == Stage.PRETRAIN else self.train_pool

    def lr_at(self, it: int) -> float:
        return lr_at(it, self.cfg)

    def phase(self, it: int) -> Stage:
        return Stage.PRETRAIN if it < self.cfg.pretrain_iters else Stage.DAGGER

    def train_step(self, it: int) -> tuple[float, dict[str, float]]:
        cfg, stage = self.cfg, self.phase(it)
        pool = self.pool_of(stage)
        self.model.train()
        pick = self.rng.choice(len(pool.episodes), cfg.batch_size, replace=len(pool.episodes) < cfg.batch_size)
        specs = pool.specs([pool.episodes[i] for i in pick])
        hist = self.agent.uses_future and self.rng.random() < cfg.model.future_dropout  # trains the fallback gate
        episodes = len(specs)
        offline_teacher = (cfg.pretrain_mode if stage == Stage.PRETRAIN else cfg.dagger_teacher) == Teacher.OFFLINE
        with autocast(cfg, self.device):  # forward under autocast; backward follows the forward's dtypes
            if offline_teacher:
                ob = self.samplers[stage].sample(cfg.offline_batch_size, history_only=hist)
                loss = offline_loss(self.model, ob, cfg.og_weight, cfg.progress_weight, cfg.room_weight)
                states = len(ob.index)
                if stage == Stage.PRETRAIN:
                    episodes = len(ob.walks)
            else:
                _, teacher = run_batch(self.agent, specs, self.q_source, self.encoder, RolloutMode.TEACHER, cfg.max_steps, record=True,
                                       history_only=hist)
                loss = rollout_loss(teacher, cfg, self.device)
                states = sum(len(r.active) for r in teacher)
            if stage == Stage.DAGGER:
                _, sampled = run_batch(self.agent, specs, self.q_source, self.encoder, RolloutMode.SAMPLE, cfg.max_steps, record=True,
                                       generator=self.gen, history_only=hist)
                loss = cfg.teacher_weight * loss + cfg.sample_weight * rollout_loss(sampled, cfg, self.device)
                states += sum(len(r.active) for r in sampled)
        self.optimize(loss)
        # training episodes and decision states (each a step the loss trains on), all ranks; a DAgger
        # episode is rolled out twice, or once with dagger_teacher=offline, whose teacher states count apart
        ranks = self.dist.world_size
        return loss.item(), {"episodes": episodes * ranks, "states": states * ranks}

    def evaluate(self, progress: Progress) -> tuple[dict, float | None]:
        """The dev metrics (and the expert cache's hit rate) for the row; dev SPL as the score."""
        # the module-level evaluate(): greedy rollouts over the dev pool
        m = evaluate(self.agent, self.dev_pool, self.q_source, self.encoder, self.cfg.batch_size, self.cfg.max_steps)
        log.info("iter %d %s loss %.3f dev SR %.1f SPL %.1f RGS %.1f", progress.iter, progress.phase, progress.loss, m.sr, m.spl, m.rgs)
        measures = {"dev": m.as_dict()}
        sampler = self.samplers.get(Stage(progress.phase))
        rate = sampler.take_cache_hit_rate() if sampler is not None else None
        if rate is not None:
            measures["expert_cache_hit_rate"] = round(rate, RATE_DIGITS)
        return measures, m.spl

    def checkpoint(self, done: int, full: bool) -> Checkpoint:
        cfg = self.cfg
        image = cfg.data.image()
        space = observation_space(TEXT_SPACE, self.encoder.name, self.observations)
        ckpt = agent_checkpoint(self.model, encoder=cfg.encoder, observation_space=space if image is None else image_space(image.name, space),
                                observations=self.observations, image_observations=image.name if image else "", q_source=cfg.q_source, qmodel=self.qmodel, gamma=cfg.gamma, train_config=dataclasses.asdict(cfg),
                                iteration=done, optimizer=self.optimizer if full else None, best_val=self.best_score)
        if full:
            ckpt.extra["rng"] = rng_states(self.rng, self.gen)
        return ckpt

    def restore(self, path: Path) -> tuple[int, float | None]:
        cfg, rank = self.cfg, self.dist.rank
        last = load_checkpoint(path, AGENT_KIND, map_location=self.device)
        diff = config_diff(last.config, dataclasses.asdict(cfg.model))  # as stage 1's restore: not another model's last.pt
        if diff:
            raise NavqInputError(f"resume: the checkpoint's model config differs from this run's: {diff} (file, run)", path)
        self.model.load_state_dict(last.model)
        load_optimizer_state(self.optimizer, last.optimizer, self.model)
        saved = (last.extra or {}).get("rng")
        if saved is not None and self.dist.world_size == 1:
            set_rng_states(saved, self.rng, self.gen)
        else:  # a checkpoint from before the saved RNG, or ranks that only rank 0's state was saved for
            torch.manual_seed(cfg.seed + rank + last.iter)
            self.rng = np.random.default_rng([cfg.seed, rank, last.iter])
            self.gen.manual_seed(cfg.seed + rank + last.iter)
        return last.iter, last.best_val

    def plot(self, metrics: Path, png: Path) -> None:
        plot_agent_metrics(metrics, png)


def train_agent(cfg: AgentTrainConfig, resume: bool = False, stop_after: int | None = None) -> Path:
    """Run stage 2 then stage 3 (DDP under torchrun); returns best.pt (by dev SPL), else last.pt.

    ``stop_after``: stop (resumably, at an evaluation) after that many iterations.
    """
    ctx = distributed.init_distributed(torch.device(cfg.device).type)
    try:
        return AgentTrainer(cfg, ctx, resume=resume).run(stop_after)
    finally:
        distributed.teardown(ctx)


def plot_agent_metrics(jsonl: Path, png: Path) -> None:
    """Loss and dev SR / SPL over iterations (matplotlib's Figure API: pyplot's backend is untouched)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = read_rows(jsonl)
    if not rows:
        return
    it = [r["iter"] for r in rows]
    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    a, b = fig.subplots(1, 2)
    a.plot(it, [r["loss"] for r in rows], marker="o")
    a.set(title="training loss", xlabel="iteration")
    for key in ("sr", "spl", "rgs"):
        b.plot(it, [r["dev"][key] for r in rows], marker="o", label=key.upper())
    b.set(title="dev (unseen)", xlabel="iteration")
    b.legend()
    fig.tight_layout()
    fig.savefig(png)
