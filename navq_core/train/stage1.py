"""Stage 1: train the Q-model (MAE warm-up, then Q-feature regression) on random walks.

Single process::

    navq train qmodel --config config/qmodel_small.yaml --set out_dir=/tmp/qm iters=500

DDP (gloo on CPU, nccl on CUDA), the batch size is global and split over the ranks::

    torchrun --standalone --nproc_per_node=2 -m navq_core.cli train qmodel --config config/qmodel_small.yaml

Resume an interrupted run (same out_dir): add ``--resume`` (``train_qmodel(cfg, resume=True)``). The
loop is navq_core.train.trainer's: every evaluation writes ``out_dir/last.pt`` (model,
optimizer, iteration, RNG state), ``best.pt`` when the validation MSE improves, a line of
``metrics.jsonl`` and ``curves.png``. Sampling is seeded per (seed, rank, iteration), so a
resumed run repeats an uninterrupted one. Walks are drawn ``data.bucket`` batches at a time
and grouped by length, which roughly halves the padded tokens.

Validation compares against two baselines on the same held-out samples: the mean
ground-truth Q of the training edges, and R(A), the candidate's own descriptor (which the
model never sees: it only sees the views toward A from the current node).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from navq_core import config
from navq_core.config import ConfigError, allowed, check_fields, check_range
from navq_core.constants import DATA_SOURCES, DEFAULT_GAMMA
from navq_core.encoders import default_cache_dir, make_text_encoder
from navq_core.errors import NavqInputError
from navq_core.observations import parse_observations
from navq_core.features import SceneFeatures, encode_scene
from navq_core.graph.loaders import CONNECTIVITY_SUFFIX
from navq_core.graph.navgraph import NavGraph
from navq_core.models.losses import centre, q_loss, rank_loss, recon_loss
from navq_core.models.qmodel import QModel, QModelConfig, param_counts
from navq_core.checkpoints import QMODEL_KIND, Checkpoint, check_state_dict, config_diff, load_checkpoint, load_qmodel
from navq_core.train.distributed import DistContext, device_for, init_distributed, teardown
from navq_core.train.precision import autocast_for, warn_if_slow
from navq_core.train.qmodel_data import QModelDataset, QTrainBatch, WalkSample, build_scene_data
from navq_core.train.schedule import warmup_cosine
from navq_core.train.trainer import (DEVICE_RULE, EMA_RULE, ENCODER_RULE, OBSERVATIONS_RULE, PRECISION_RULE, Progress,
                                     Trainer, adamw, read_rows)

logger = logging.getLogger(__name__)

SOURCES = DATA_SOURCES
SELECT_BY = ("mse", "match")
PHASE_MAE, PHASE_Q = "mae", "q"
VAL_SEED_OFFSET = 1_000_003  # the validation walks use their own stream, apart from training's
STREAM_STEP, STREAM_WALKS = 0, 1  # random streams: per-iteration (MAE masks, dropout), per-pool walks
PLOT_FILE = "curves.png"  # the agent trainer's name too (agent_train.PLOT_FILE)
STAGE1_BETAS = (0.9, 0.95)  # nanoGPT's AdamW betas: a shorter second-moment memory, steadier for transformers

# ----------------------------------------------------------------------------- config
@dataclass
class DataConfig:
    source: str = allowed("synthetic", choices=SOURCES)  # 'synthetic' (procedural houses) or 'reverie' (a REVERIE-layout folder)
    train_seeds: tuple[int, int] = allowed((0, 200), ge=0)  # synthetic: [start, stop) house seeds to train on
    val_seeds: tuple[int, int] = allowed((100_000, 100_020), ge=0)  # synthetic: held-out seeds (val_unseen houses)
    reverie_dir: str = allowed("", says="a REVERIE-layout folder")  # reverie: the data folder
    scans: tuple[str, ...] = allowed((), says="scan ids")  # reverie: training scans; () = every connectivity scan not in dev_scans
    dev_scans: tuple[str, ...] = allowed((), says="scan ids")  # reverie: held-out scans (required)
    max_len: int = allowed(20, ge=1)  # random walks have 1..max_len nodes
    bucket: int = allowed(8, ge=1)  # batches drawn together and grouped by walk length (less padding); 1 = off
    val_samples: int = allowed(512, ge=1)  # fixed held-out walks evaluated at every eval
    workers: int = allowed(1, ge=1)  # processes for the ground-truth Q precompute
    observations: str = allowed("bbox", **OBSERVATIONS_RULE)  # reverie: the observation model of the views (navq_core.observations: bbox | sightline[:RANGE[:distance-words]])

    def __post_init__(self) -> None:
        check_fields(self)
        check_range("train_seeds", self.train_seeds)
        check_range("val_seeds", self.val_seeds)
        self.observations = parse_observations(self.observations).name


@dataclass
class Stage1Config:
    model: QModelConfig = field(default_factory=QModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    encoder: str = allowed("minilm", **ENCODER_RULE)  # text encoder spec (navq_core.encoders.make_text_encoder)
    cache_dir: str = allowed("", says="a folder")  # encoder disk cache; '' = default_cache_dir()
    gamma: float = allowed(DEFAULT_GAMMA, ge=0.0, le=1.0)  # decay of the ground-truth Q-features
    batch_size: int = allowed(32, ge=1)  # global; split evenly over DDP ranks
    lr: float = allowed(3e-4, gt=0.0)  # peak learning rate of each phase
    min_lr_ratio: float = allowed(0.1, ge=0.0, le=1.0)  # cosine decay ends at lr * min_lr_ratio
    warmup_iters: int = allowed(100, ge=0)  # linear warm-up at the start of each phase
    weight_decay: float = allowed(0.01, ge=0.0)
    grad_clip: float = allowed(1.0, ge=0.0)  # max gradient norm; 0 = off
    mae_iters: int = allowed(500, ge=0)  # MAE warm-up iterations (before the Q regression)
    iters: int = allowed(3000, ge=0)  # Q regression iterations, after mae_iters: the run is mae_iters + iters long
    eval_every: int = allowed(250, ge=1)
    seed: int = allowed(0, ge=0)
    out_dir: str = allowed("out/qmodel", says="a folder")
    device: str = allowed("cpu", **DEVICE_RULE)  # 'cpu' or 'cuda' (DDP ranks use cuda:LOCAL_RANK)
    precision: str = allowed("fp32", **PRECISION_RULE)  # fp32 | bf16: training steps under bfloat16 autocast (native on AVX512-BF16 / AMX / CUDA); evaluation stays fp32
    threads: int = allowed(0, ge=0)  # torch intra-op threads; 0 = torch's default (every core)
    init_from: str = allowed("", says="a Q-model checkpoint path")  # a Q-model checkpoint whose weights start this run (same model config); a fresh optimizer
    # Candidate ranking (0 = off): rank_weight x an InfoNCE term over each walk's candidates, on
    # features centred over them (see rank_loss): the agent compares candidates, which MSE barely
    # weighs (one node's candidates share most of their Q-feature).
    rank_weight: float = allowed(0.0, ge=0.0)
    rank_temperature: float = allowed(0.1, gt=0.0)  # of the centred-cosine logits
    select: str = allowed("mse", choices=SELECT_BY)  # best.pt by the held-out 'mse' (lower) or candidate 'match' (higher)
    ema_decay: float = allowed(0.0, **EMA_RULE)  # weight averaging: evaluation and best.pt on an EMA of the weights (train/trainer.py); 0 = off

    def __post_init__(self) -> None:
        check_fields(self)
        if self.mae_iters + self.iters == 0:
            raise ConfigError("iters", self.iters, "nothing to train: mae_iters + iters must be > 0")


def load_config(path: str | Path | None, overrides: Sequence[str] = ()) -> Stage1Config:
    """Defaults, then the YAML file (if any), then ``a.b=value`` overrides (navq_core.config)."""
    return config.load_config(Stage1Config, path, overrides)


# ----------------------------------------------------------------------------- scenes
SceneList = list[tuple[NavGraph, SceneFeatures]]


def load_scenes(cfg: Stage1Config) -> tuple[SceneList, SceneList]:
    """(training, held-out) scenes with their encoded view features."""
    encoder = make_text_encoder(cfg.encoder, cache_dir=cfg.cache_dir or default_cache_dir())
    d = cfg.data
    if d.source == "synthetic":
        from navq_core.sim.scenes import make_houses

        train, val = range(*d.train_seeds), range(*d.val_seeds)
        if set(train) & set(val):
            raise NavqInputError(f"data.train_seeds {d.train_seeds} and data.val_seeds {d.val_seeds} overlap")

        def houses(seeds: Iterable[int], desc: str | None = None) -> SceneList:
            scenes = make_houses(seeds, 0, 0)[0]
            return [(scene.graph, encode_scene(scene, encoder)) for scene in (tqdm(scenes, desc=desc, leave=False) if desc else scenes)]

        return houses(train, "train houses"), houses(val)
    from navq_core.data.reverie import CONNECTIVITY_DIR, ReverieDataset

    ds = ReverieDataset(d.reverie_dir, d.observations)
    if not d.dev_scans:
        raise NavqInputError("data.dev_scans must name the held-out scans of a 'reverie' source")
    available = sorted(p.name[:-len(CONNECTIVITY_SUFFIX)] for p in (ds.root / CONNECTIVITY_DIR).glob(f"*{CONNECTIVITY_SUFFIX}"))
    scans = list(d.scans) or [s for s in available if s not in set(d.dev_scans)]
    missing = sorted(set(scans + list(d.dev_scans)) - set(available))
    if missing or set(scans) & set(d.dev_scans):
        raise NavqInputError(f"scans without connectivity {missing[:5]} or in both scans and dev_scans", ds.root)

    def scenes(names: Iterable[str]) -> SceneList:
        return [(ds.graph(s), encode_scene(ds.scene(s), encoder)) for s in names]

    return scenes(tqdm(scans, desc="train scans", leave=False)), scenes(d.dev_scans)


# ----------------------------------------------------------------------------- metrics
@dataclass
class MetricsRecord:
    """One line of metrics.jsonl (written at every evaluation)."""

    iter: int  # iterations done (the head, iter .. lr and the timing, is the loop's: trainer.Progress)
    phase: str  # 'mae' or 'q'
    loss: float  # mean training loss since the previous record (squared L2 error, see q_loss)
    val_mse: float  # per-element MSE of the predicted Q on the held-out walks
    val_cosine: float  # mean cosine similarity of predicted vs ground-truth Q
    val_recon: float  # MAE reconstruction error (as recon_loss) at masked held-out view tokens
    baseline_mean_q_mse: float  # predicting the training edges' mean Q
    baseline_mean_q_cosine: float
    baseline_ra_mse: float  # predicting R(A), the candidate's own descriptor
    baseline_ra_cosine: float
    lr: float
    seconds: float  # since this process started training
    samples_per_s: float  # training samples per second since the previous record (all ranks)
    peak_rss_mb: float  # this process's peak resident memory
    # The same measures on as many fixed walks of the *training* scenes: a train / held-out gap
    # says the Q-model overfits its scenes, none says it underfits (more capacity or iterations).
    # NaN in metrics files written before these columns.
    seen_mse: float = math.nan
    seen_baseline_mean_q_mse: float = math.nan
    # Candidate discrimination (QScore.match / centered_cosine) of the model and of two
    # baselines: R(A) (what the candidate node itself would show; the model never sees it)
    # and the observed view (the last node's pooled view column toward the candidate: what
    # an agent without foresight has). NaN in metrics files written before these columns.
    val_match: float = math.nan
    val_centered_cosine: float = math.nan
    baseline_ra_match: float = math.nan
    baseline_observed_mse: float = math.nan
    baseline_observed_match: float = math.nan
    chance_match: float = math.nan
    steps: int = 0  # training steps the loss is the mean of (0 in metrics files written before this column)


@dataclass(frozen=True)
class QScore:
    mse: float
    cosine: float
    # Candidate discrimination (walks with >= 2 candidates): the agent compares candidates, and
    # the features of one node's candidates share most of their direction (mean-Q cosine ~0.95),
    # which MSE and cosine mostly measure. Centre each walk's predictions and targets over its
    # candidates, then: the mean cosine of centred pairs, and the share of candidates whose
    # centred prediction is nearest (cosine) to its own centred target (chance: mean 1 / C).
    centered_cosine: float = math.nan
    match: float = math.nan
    chance_match: float = math.nan


def score(preds: Iterable[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]) -> QScore:
    """Pooled MSE, mean cosine and candidate discrimination (see QScore) over
    (pred (B, C, Dq) or broadcastable, target (B, C, Dq), cand_mask (B, C)) triples."""
    sq_err, n_elem, cos_sum, n_cand = 0.0, 0, 0.0, 0
    ccos_sum, hits, chance, n_multi = 0.0, 0.0, 0.0, 0
    for pred, target, mask in preds:
        pred = pred.expand_as(target).float()
        target = target.float()
        p, t = pred[mask], target[mask]  # (n, Dq)
        sq_err += float((p - t).pow(2).sum())
        n_elem += t.numel()
        cos_sum += float(F.cosine_similarity(p, t, dim=-1).sum())
        n_cand += t.shape[0]
        counts = mask.sum(dim=1)  # (B,)
        multi = counts >= 2
        if not bool(multi.any()):
            continue
        pred, target, m, counts = pred[multi], target[multi], mask[multi], counts[multi]
        pc, tc = centre(pred, m), centre(target, m)  # centred over real candidates
        ccos_sum += float(F.cosine_similarity(pc, tc, dim=-1)[m].sum())
        sim = F.normalize(pc, dim=-1) @ F.normalize(tc, dim=-1).transpose(1, 2)  # (b, C, C): pred i vs target j
        sim = sim.masked_fill(~m[:, None, :], -math.inf)
        own = torch.arange(sim.shape[1], device=sim.device)
        hits += float((sim.argmax(dim=2) == own)[m].sum())
        chance += len(counts)  # a walk's C candidates add C * (1 / C)
        n_multi += int(counts.sum())
    return QScore(sq_err / max(n_elem, 1), cos_sum / max(n_cand, 1),
                  ccos_sum / n_multi if n_multi else math.nan, hits / n_multi if n_multi else math.nan,
                  chance / n_multi if n_multi else math.nan)


def read_metrics(path: str | Path) -> list[MetricsRecord]:
    return [MetricsRecord(**row) for row in read_rows(path)]


def plot_metrics(records: Sequence[MetricsRecord], path: str | Path) -> None:
    """Training loss, validation MSE (with both baselines) and, where recorded, candidate match
    (with the observed-view, R(A) and chance baselines) to a PNG; pyplot's backend is untouched."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    q_recs = [r for r in records if r.phase == PHASE_Q]
    with_match = bool(q_recs) and not math.isnan(q_recs[-1].val_match)
    fig = Figure(figsize=(15 if with_match else 10, 4))
    FigureCanvasAgg(fig)
    ax_train, ax_val, *ax_match = fig.subplots(1, 3 if with_match else 2)
    for phase, label in ((PHASE_MAE, "MAE reconstruction"), (PHASE_Q, "Q regression")):
        recs = [r for r in records if r.phase == phase]
        ax_train.plot([r.iter for r in recs], [r.loss for r in recs], marker=".", label=label)
    if q_recs:
        ax_val.plot([r.iter for r in q_recs], [r.val_mse for r in q_recs], marker="o", label="Q-model")
        if not math.isnan(q_recs[-1].seen_mse):
            ax_val.plot([r.iter for r in q_recs], [r.seen_mse for r in q_recs], marker=".", linestyle="--",
                        label="Q-model, training scenes' walks")
        ax_val.axhline(q_recs[-1].baseline_mean_q_mse, color="gray", linestyle="--", label="mean Q")
        ax_val.axhline(q_recs[-1].baseline_ra_mse, color="gray", linestyle=":", label="R(A) (candidate's own R)")
    for ax in ax_match:
        ax.plot([r.iter for r in q_recs], [r.val_match for r in q_recs], marker="o", label="Q-model")
        for value, style, label in ((q_recs[-1].baseline_ra_match, ":", "R(A)"), (q_recs[-1].baseline_observed_match, "-.", "observed view"),
                                    (q_recs[-1].chance_match, "--", "chance")):
            ax.axhline(value, color="gray", linestyle=style, label=label)
        ax.set(xlabel="iteration", ylabel="share of candidates", title="held-out candidate match (centred)")
    ax_train.set(xlabel="iteration", ylabel="squared L2 error", yscale="log", title="training loss")
    ax_val.set(xlabel="iteration", ylabel="per-element MSE", title="held-out Q MSE")
    for ax in (ax_train, ax_val, *ax_match):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path)


# ----------------------------------------------------------------------------- training
def lr_at(it: int, cfg: Stage1Config) -> float:
    """Linear warm-up then cosine decay, restarted at the start of the Q phase."""
    start, length = (0, cfg.mae_iters) if it < cfg.mae_iters else (cfg.mae_iters, cfg.iters)
    return warmup_cosine(it - start, length, cfg.lr, cfg.warmup_iters, cfg.min_lr_ratio)


def _seed(seed: int, stream: int, rank: int, index: int) -> int:
    """A 32-bit seed for (run seed, stream, rank, iteration or pool index): stateless, so resumable."""
    return int(np.random.SeedSequence((seed, stream, rank, index)).generate_state(1)[0])


class Stage1Trainer(Trainer):
    """Stage 1 on the shared loop (navq_core.train.trainer); ``run()`` returns best.pt, else last.pt."""

    desc, plot_file = "stage1", PLOT_FILE

    def __init__(self, cfg: Stage1Config, dist_ctx: DistContext | None = None, resume: bool = False) -> None:
        dist = dist_ctx or DistContext()
        if cfg.batch_size % dist.world_size:
            raise ValueError(f"batch_size {cfg.batch_size} must split evenly over {dist.world_size} ranks")
        self.cfg = cfg
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.device = device_for(dist, cfg.device)
        warn_if_slow(cfg.precision, self.device)
        init = init_checkpoint(cfg) if cfg.init_from else None  # checked before the (slow) data precompute
        self.train_data, self.val_data = load_datasets(cfg, dist)
        torch.manual_seed(cfg.seed)  # the same initial weights on every rank and every run
        model = QModel(cfg.model).to(self.device)
        # under DDP training calls the wrapper (it all-reduces gradients); each phase leaves one head unused
        net = DistributedDataParallel(model, find_unused_parameters=True) if dist.world_size > 1 else None
        optimizer = adamw(model, cfg.lr, cfg.weight_decay, betas=STAGE1_BETAS, decay_embeddings=True)
        super().__init__(model, optimizer, dist=dist, out_dir=cfg.out_dir, total_iters=cfg.mae_iters + cfg.iters,
                         eval_every=cfg.eval_every, grad_clip=cfg.grad_clip, net=net, ema_decay=cfg.ema_decay)
        self._pool_id, self._pool = -1, []  # the current pool of length-bucketed batches (see _walks)
        with torch.no_grad():  # the Q head starts out predicting the mean target: training learns the residual
            model.q_head.weight.zero_()
            model.q_head.bias.copy_(torch.from_numpy(self.train_data.mean_q()))
        if cfg.init_from:
            self._init_weights(cfg.init_from, init)
        if resume:  # out_dir/last.pt, when there is one
            self.resume()
        if dist.is_main:
            self._prepare_eval()
            logger.info("Q-model parameters: %s", param_counts(model))

    # ------------------------------------------------------------------------- Trainer hooks
    def lr_at(self, it: int) -> float:
        return lr_at(it, self.cfg)

    def phase(self, it: int) -> str:
        return PHASE_MAE if it < self.cfg.mae_iters else PHASE_Q

    def extra_eval_points(self) -> tuple[int, ...]:
        return (self.cfg.mae_iters,)  # the end of the MAE phase

    def train_step(self, it: int) -> tuple[float, dict[str, float]]:
        cfg, mae = self.cfg, it < self.cfg.mae_iters
        rng = np.random.default_rng(_seed(cfg.seed, STREAM_STEP, self.dist.rank, it))  # MAE masks
        torch.manual_seed(_seed(cfg.seed, STREAM_STEP, self.dist.rank, it))  # dropout: reproducible, hence resumable
        batch = self.train_data.collate(self._walks(it), self.device, cfg.model.mask_ratio if mae else 0.0, rng)
        with autocast_for(cfg.precision, self.device):  # backward follows the forward's dtypes
            out = self.net(batch.inputs)
        if mae:
            loss = recon_loss(out.recon, batch.inputs.views, batch.inputs.mae_mask, batch.inputs.node_mask)
        else:
            loss = q_loss(out.q, batch.target, batch.inputs.cand_mask)
            if cfg.rank_weight:
                loss = loss + cfg.rank_weight * rank_loss(out.q, batch.target, batch.inputs.cand_mask, cfg.rank_temperature)
        self.optimize(loss)
        return float(loss.detach()), {"samples": cfg.batch_size}  # batch_size is global

    def evaluate(self, progress: Progress) -> tuple[dict, float | None]:
        """MetricsRecord's measures; the score (Q phase only) is minus the held-out MSE, or the
        candidate match with ``select=match``."""
        q, recon = self.validate()
        seen = self._score(self.seen_batches)
        measures = {"val_mse": q.mse, "val_cosine": q.cosine, "val_recon": recon,
                    "baseline_mean_q_mse": self.base_mean.mse, "baseline_mean_q_cosine": self.base_mean.cosine,
                    "baseline_ra_mse": self.base_ra.mse, "baseline_ra_cosine": self.base_ra.cosine,
                    "seen_mse": seen.mse, "seen_baseline_mean_q_mse": self.seen_base_mean.mse,
                    "val_match": q.match, "val_centered_cosine": q.centered_cosine, "baseline_ra_match": self.base_ra.match,
                    "baseline_observed_mse": self.base_observed.mse, "baseline_observed_match": self.base_observed.match,
                    "chance_match": q.chance_match}
        logger.info("iter %d (%s): loss %.4g, val MSE %.4g (mean-Q %.4g, R(A) %.4g), cosine %.3f, candidate match %.3f "
                    "(observed view %.3f, R(A) %.3f, chance %.3f); training scenes' walks %.4g (mean-Q %.4g)",
                    progress.iter, progress.phase, progress.loss, q.mse, self.base_mean.mse, self.base_ra.mse, q.cosine, q.match,
                    self.base_observed.match, self.base_ra.match, q.chance_match, seen.mse, self.seen_base_mean.mse)
        if progress.phase != PHASE_Q:
            return measures, None
        if self.cfg.select == "match":  # NaN when no held-out walk has two candidates: nothing to select by
            return measures, None if math.isnan(q.match) else q.match
        return measures, -q.mse

    def checkpoint(self, done: int, full: bool) -> Checkpoint:
        return Checkpoint(kind=QMODEL_KIND, config=asdict(self.cfg.model), model=self.model.state_dict(),
                          train_config=asdict(self.cfg), iter=done,
                          optimizer=self.optimizer.state_dict() if full else None,
                          rng_state=torch.get_rng_state() if full else None,
                          best_val=self._flip(self.best_score))

    def _flip(self, value: float | None) -> float | None:
        """Score (higher = better) <-> best_val as stored (the val MSE, or the candidate match): its own inverse."""
        return None if value is None else (value if self.cfg.select == "match" else -value)

    def restore(self, path: Path) -> tuple[int, float | None]:
        ckpt = load_checkpoint(path, QMODEL_KIND, map_location=self.device)
        diff = config_diff(ckpt.config, asdict(self.cfg.model))
        if diff:
            raise NavqInputError(f"resume: the checkpoint's model config differs from this run's: {diff} (file, run)", path)
        check_state_dict(self.model, ckpt.model, path)
        self.model.load_state_dict(ckpt.model)
        if ckpt.optimizer is not None:
            self.optimizer.load_state_dict(ckpt.optimizer)
        if ckpt.rng_state is not None:
            torch.set_rng_state(ckpt.rng_state.cpu())
        return ckpt.iter, self._flip(ckpt.best_val)

    def _init_weights(self, path: str, ckpt: Checkpoint) -> None:
        """The weights of init_checkpoint's ``ckpt`` (before resume(), whose last.pt replaces them)."""
        check_state_dict(self.model, ckpt.model, path)
        self.model.load_state_dict({k: v.float() for k, v in ckpt.model.items()})
        logger.info("weights from %s (iteration %d); a fresh optimizer", path, ckpt.iter)

    def plot(self, metrics: Path, png: Path) -> None:
        plot_metrics(read_metrics(metrics), png)

    # ------------------------------------------------------------------------- stage 1's own
    def _prepare_eval(self) -> None:
        cfg = self.cfg
        self.val_batches = held_out_batches(self.val_data, cfg, self.device)
        mask_rng = np.random.default_rng(cfg.seed + VAL_SEED_OFFSET)
        self.val_mae_masks = [torch.from_numpy(mask_rng.random(tuple(b.inputs.views.shape[:3])) < cfg.model.mask_ratio).to(self.device)
                              for b in self.val_batches]
        self.seen_batches = held_out_batches(self.train_data, cfg, self.device)
        mean_q = torch.from_numpy(self.train_data.mean_q()).to(self.device)
        base = baseline_scores(self.val_batches, mean_q, cfg)
        self.base_mean, self.base_ra = base[BASE_MEAN_Q], base[BASE_RA]
        self.base_observed = base.get(BASE_OBSERVED, QScore(math.nan, math.nan))
        self.seen_base_mean = score((mean_q, b.target, b.inputs.cand_mask) for b in self.seen_batches)
        logger.info("baselines on %d held-out walks: mean Q %s, R(A) %s, observed view %s", cfg.data.val_samples,
                    self.base_mean, self.base_ra, self.base_observed)

    @torch.no_grad()
    def _score(self, batches: Sequence[QTrainBatch]) -> QScore:
        """The Q score of the model (in eval mode) on fixed walks."""
        self.model.eval()
        q = score((self.model(b.inputs).q, b.target, b.inputs.cand_mask) for b in batches)
        self.model.train()
        return q

    @torch.no_grad()
    def validate(self) -> tuple[QScore, float]:
        """(Q score, MAE reconstruction MSE) on the fixed held-out walks."""
        q = self._score(self.val_batches)
        self.model.eval()
        recon = []
        for b, m in zip(self.val_batches, self.val_mae_masks):
            inputs = dataclasses.replace(b.inputs, mae_mask=m)
            recon.append(float(recon_loss(self.model(inputs).recon, inputs.views, m, inputs.node_mask)))
        self.model.train()
        return q, float(np.mean(recon))

    def _walks(self, it: int) -> list[WalkSample]:
        """This rank's walks for iteration ``it``: one of the length-bucketed batches of its pool."""
        pool_id, k = divmod(it, self.cfg.data.bucket)
        if self._pool_id != pool_id:  # pools are seeded by their id, so a resumed run draws the same ones
            rng = np.random.default_rng(_seed(self.cfg.seed, STREAM_WALKS, self.dist.rank, pool_id))
            self._pool = self.train_data.length_buckets(self.cfg.data.bucket, self.cfg.batch_size // self.dist.world_size, rng)
            self._pool_id = pool_id
        return self._pool[k]


def init_checkpoint(cfg: Stage1Config) -> Checkpoint:
    """The Q-model checkpoint ``cfg.init_from``; NavqInputError naming the file when it is
    missing, of another kind, or its model config differs from the run's (the fields listed)."""
    ckpt = load_checkpoint(cfg.init_from, QMODEL_KIND)
    if ckpt.config != asdict(cfg.model):
        diff = config_diff(ckpt.config, asdict(cfg.model))
        raise NavqInputError(f"init_from: its model config differs from this run's (field: file vs run) {diff}", cfg.init_from)
    return ckpt


def held_out_batches(data: QModelDataset, cfg: Stage1Config, device: torch.device) -> list[QTrainBatch]:
    """The fixed walks every evaluation scores: data.val_samples of them, from their own seed stream."""
    return data.fixed_batches(cfg.data.val_samples, cfg.batch_size, cfg.seed + VAL_SEED_OFFSET, device)


BASE_MEAN_Q, BASE_RA, BASE_OBSERVED = "mean Q", "R(A)", "observed view"  # baseline_scores' keys


def baseline_scores(batches: Sequence[QTrainBatch], mean_q: torch.Tensor, cfg: Stage1Config) -> dict[str, QScore]:
    """The baselines' scores on ``batches``: the mean training Q, R(A) and, where views and
    Q-features share one space (in_dim == q_dim), the observed view toward each candidate."""
    out = {BASE_MEAN_Q: score((mean_q, b.target, b.inputs.cand_mask) for b in batches),
           BASE_RA: score((b.cand_descriptor, b.target, b.inputs.cand_mask) for b in batches)}
    if cfg.model.in_dim == cfg.model.q_dim:
        out[BASE_OBSERVED] = score((b.cand_observed, b.target, b.inputs.cand_mask) for b in batches)
    return out


@torch.no_grad()
def score_checkpoints(cfg: Stage1Config, paths: Sequence[str | Path]) -> dict[str, QScore]:
    """Saved Q-models scored as a run of ``cfg`` scores its own on the held-out walks (same
    walks, same targets: the config's gamma), with the baselines: mean training Q, R(A) and
    the observed view. Keys: "mean Q", "R(A)", "observed view", then each path as given."""
    device = torch.device(cfg.device)
    train, val = (QModelDataset(build_scene_data(scenes, cfg.gamma, cfg.data.workers), cfg.data.max_len) for scenes in load_scenes(cfg))
    batches = held_out_batches(val, cfg, device)
    out = baseline_scores(batches, torch.from_numpy(train.mean_q()).to(device), cfg)
    for path in paths:
        model = load_qmodel(path, device)
        if (model.config.in_dim, model.config.q_dim) != (cfg.model.in_dim, cfg.model.q_dim):
            raise NavqInputError(f"Q-model takes {model.config.in_dim}-d views and gives {model.config.q_dim}-d Q-features, "
                                 f"the config's data {cfg.model.in_dim} / {cfg.model.q_dim}", path)
        out[str(path)] = score((model(b.inputs).q, b.target, b.inputs.cand_mask) for b in batches)
    return out


def load_datasets(cfg: Stage1Config, dist: DistContext) -> tuple[QModelDataset, QModelDataset]:
    """The (training, held-out) walk datasets; rank 0 encodes first (filling the encoder's disk cache), the others then hit it."""
    if not dist.is_main:
        dist.barrier()
    train, val = load_scenes(cfg)
    if dist.is_main:
        dist.barrier()
    dim = train[0][1].dim
    if (cfg.model.in_dim, cfg.model.q_dim) != (dim, dim):
        raise NavqInputError(f"encoder {cfg.encoder!r} gives {dim}-d features but model.in_dim = "
                             f"{cfg.model.in_dim}, model.q_dim = {cfg.model.q_dim}", "config")

    def dataset(scenes: SceneList) -> QModelDataset:
        return QModelDataset(build_scene_data(scenes, cfg.gamma, cfg.data.workers), cfg.data.max_len)

    return dataset(train), dataset(val)


def train_qmodel(cfg: Stage1Config, resume: bool = False) -> Path:
    """Train stage 1 as configured (DDP under torchrun); returns best.pt, else last.pt.

    ``resume``: continue from ``out_dir/last.pt`` when it exists (as :func:`~navq_core.train.agent_train.train_agent`).
    """
    ctx = init_distributed(torch.device(cfg.device).type)
    try:
        with torch.random.fork_rng(devices=[]):  # training seeds torch's RNG; the caller's is restored
            return Stage1Trainer(cfg, ctx, resume=resume).run()
    finally:
        teardown(ctx)

