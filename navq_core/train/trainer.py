"""The training loop both stages share: :class:`Trainer` owns its shape, a subclass fills in the parts.

A subclass builds its data, model and optimizer, hands the last two to ``Trainer.__init__``
and writes the hooks; ``run()`` does the rest (stage1.py and agent_train.py are the two)::

    class LinearTrainer(Trainer):
        desc, plot_file = "linear", "curves.png"

        def __init__(self, cfg: Config, dist: DistContext) -> None:
            self.cfg, model = cfg, torch.nn.Linear(cfg.dim, 1)
            super().__init__(model, adamw(model, cfg.lr, cfg.weight_decay), dist=dist, out_dir=cfg.out_dir,
                             total_iters=cfg.iters, eval_every=cfg.eval_every, grad_clip=cfg.grad_clip)
            if resume:
                self.resume()  # out_dir/last.pt, through restore()

        def lr_at(self, it):  # the learning rate of iteration ``it``
            return warmup_cosine(it, self.cfg.iters, self.cfg.lr, self.cfg.warmup_iters, self.cfg.min_lr_ratio)

        def train_step(self, it):  # one batch: the loss and what it trained on (all ranks)
            x, y = batch(it)
            loss = F.mse_loss(self.model(x), y)
            self.optimize(loss)  # zero_grad, backward, all-reduce, clip, step
            return float(loss), {"samples": len(x)}

        def evaluate(self, progress):  # rank 0: this trainer's measures for the row, and a score (higher = better)
            mse = validation_mse(self.model)
            return {"val_mse": mse}, -mse

        def checkpoint(self, done, full): ...  # last.pt (full: optimizer + RNG state) or best.pt
        def restore(self, path): ...  # load last.pt; returns (iterations done, best score)
        def plot(self, metrics, png): ...  # metrics.jsonl -> the curves PNG

    path = LinearTrainer(cfg, dist).run()  # best.pt, else last.pt

The loop: each iteration sets ``lr_at(it)`` on every parameter group and calls
``train_step(it)``. At every evaluation point (every ``eval_every`` iterations, the last
iteration of this run, and ``extra_eval_points()``) rank 0 calls ``evaluate``, appends the row
to ``metrics.jsonl``, redraws the plot, saves ``best.pt`` when the score improves and then
``last.pt``; every rank then meets at a barrier. Every row is written the same way, for both
stages: the loop's :class:`Progress` (``iter``, ``phase``, ``loss``: the mean over the ``steps``
since the previous row, ``lr``), then ``evaluate``'s measures, then the timing: ``seconds``
(since this run started), a ``<name>_per_s`` rate for each count ``train_step`` returns (over
training time since the previous evaluation point, evaluations excluded) and
``peak_rss_mb``. A fresh run (nothing resumed) starts a fresh ``metrics.jsonl`` and removes a
stale ``best.pt``. ``run(stop_after=n)`` stops, resumably, after iteration ``n``.

Weight averaging (``ema_decay`` > 0): after every optimizer step an exponential moving
average of the weights is updated (``torch.optim.swa_utils.AveragedModel``, fp32).
``evaluate`` and ``best.pt`` see the averaged weights; training, and ``last.pt``'s
``model``, keep the raw ones, and ``last.pt`` carries the average (``extra["ema"]``), which
a resumed run continues. The average never feeds back into training: a run's raw weights
are those of the same run without it.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import json
import logging
import resource
import signal
import threading
import time
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch
import torch.nn as nn
from tqdm import tqdm

from navq_core.checkpoints import Checkpoint, checkpoint_kind, load_checkpoint, save_checkpoint
from navq_core.encoders.factory import VALID_SPECS, spec_problem
from navq_core.errors import CommandInterrupted, NavqInputError
from navq_core.observations import parse_observations
from navq_core.train import distributed
from navq_core.train.distributed import DistContext
from navq_core.train.precision import PRECISIONS

logger = logging.getLogger(__name__)

LAST_CKPT, BEST_CKPT, METRICS_FILE = "last.pt", "best.pt", "metrics.jsonl"
POSTFIX_EVERY = 10  # iterations between tqdm postfix updates (each reads the loss)
KIB_PER_MIB = 1024  # ru_maxrss is in KiB on Linux
MIN_SECONDS = 1e-9  # a rate's floor on elapsed time: no division by zero on a coarse clock
SECONDS_DIGITS, RATE_DIGITS, RSS_DIGITS = 1, 3, 1  # rounding in the metrics row: noise beyond these
TORCH_BETAS = (0.9, 0.999)  # AdamW's own defaults (the agent trainer's)
EMA_KEY = "ema"  # last.pt's extra: the averaged weights (AveragedModel.state_dict())

Row = dict[str, Any]  # one line of metrics.jsonl


@dataclass(frozen=True)
class Progress:
    """Where training stands at an evaluation point: the head of every metrics row."""

    iter: int  # iterations done
    phase: str  # of the last of them (Trainer.phase: stage 1 'mae' / 'q', the agent 'pretrain' / 'dagger')
    loss: float  # mean training loss over the steps since the previous row
    steps: int  # how many steps that mean is over
    lr: float  # of the last iteration


def adamw(model: nn.Module, lr: float, weight_decay: float, betas: tuple[float, float] = TORCH_BETAS,
          decay_embeddings: bool = False) -> torch.optim.AdamW:
    """AdamW with weight decay on weight matrices only (nanoGPT): never on biases or norms (1-d
    parameters), on ``nn.Embedding`` tables only when ``decay_embeddings``."""
    embeddings = set() if decay_embeddings else {id(m.weight) for m in model.modules() if isinstance(m, nn.Embedding)}
    params = [p for p in model.parameters() if p.requires_grad]
    decay = [p for p in params if p.dim() >= 2 and id(p) not in embeddings]
    rest = [p for p in params if p.dim() < 2 or id(p) in embeddings]
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": rest, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=lr, betas=betas)


def check_ema_decay(decay: float) -> None:
    """0 (off) or a decay in (0, 1)."""
    if not (decay == 0.0 or 0.0 < decay < 1.0):
        raise ValueError(f"ema_decay must be 0 (off) or lie in (0, 1), got {decay}")


# ----------------------------------------------------------------------------- shared field rules
# What the fields both trainers' configs share allow (navq_core.config.allowed(default, **RULE)).
def _device_problem(device: str) -> str:
    kind, _, index = device.partition(":")
    return "" if (device == "cpu" or (kind == "cuda" and (not index or index.isdigit()))) else "unknown device"


def _observations_problem(spec: str) -> str:
    try:
        parse_observations(spec)
    except ValueError as e:
        return str(e).removeprefix("observations: ")
    return ""


DEVICE_RULE = dict(check=_device_problem, says="cpu, cuda or cuda:N")
ENCODER_RULE = dict(check=spec_problem, says=f"an encoder spec ({', '.join(VALID_SPECS)})")
OBSERVATIONS_RULE = dict(check=_observations_problem, says="bbox, sightline, sightline:RANGE or sightline:RANGE:distance-words (navq_core.observations)")
PRECISION_RULE = dict(choices=PRECISIONS)
EMA_RULE = dict(ge=0.0, lt=1.0)  # 0 = off, else the decay of the weight average


def peak_rss_mb() -> float:
    """This process's peak resident memory."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / KIB_PER_MIB


def read_rows(path: str | Path) -> list[Row]:
    """The rows of a metrics.jsonl."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


@dataclass
class Window:
    """Training since the previous evaluation point: its seconds (evaluations excluded), losses and counts."""

    seconds: float = 0.0
    losses: list[float] = field(default_factory=list)
    counts: dict[str, float] = field(default_factory=dict)

    def add(self, seconds: float, loss: float, counts: dict[str, float]) -> None:
        self.seconds += seconds
        self.losses.append(loss)
        for name, n in counts.items():
            self.counts[name] = self.counts.get(name, 0) + n

    def rates(self) -> dict[str, float]:
        """``<name>_per_s`` for each count."""
        return {f"{name}_per_s": round(n / max(self.seconds, MIN_SECONDS), RATE_DIGITS) for name, n in self.counts.items()}


class Trainer(abc.ABC):
    """The loop; subclasses write the hooks (see the module docstring)."""

    desc: ClassVar[str] = "train"  # the progress bar's label
    plot_file: ClassVar[str] = "curves.png"  # the curves PNG in out_dir

    def __init__(self, model: nn.Module, optimizer: torch.optim.Optimizer, *, dist: DistContext, out_dir: str | Path,
                 total_iters: int, eval_every: int, grad_clip: float, net: nn.Module | None = None,
                 ema_decay: float = 0.0) -> None:
        """``model``: what checkpoints hold and clipping sees; ``net``: what ``train_step`` calls when it
        is not ``model`` (a DistributedDataParallel wrapper, which all-reduces gradients in backward);
        ``ema_decay``: weight averaging (see the module docstring), 0 = off."""
        self.model, self.optimizer = model, optimizer
        self.net = model if net is None else net
        self.dist, self.out_dir = dist, Path(out_dir)
        self.total_iters, self.eval_every, self.grad_clip = total_iters, eval_every, grad_clip
        self.start_iter = 0  # iterations done before this run (resume() sets it)
        self.best_score: float | None = None  # the best evaluate() score so far (higher = better)
        check_ema_decay(ema_decay)
        self.ema: torch.optim.swa_utils.AveragedModel | None = None
        if ema_decay > 0:
            self.ema = torch.optim.swa_utils.AveragedModel(
                model, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(ema_decay), use_buffers=True)

    # ------------------------------------------------------------------------- hooks
    @abc.abstractmethod
    def lr_at(self, it: int) -> float:
        """The learning rate of iteration ``it`` (0-based)."""

    @abc.abstractmethod
    def train_step(self, it: int) -> tuple[float, dict[str, float]]:
        """One training step (calling ``optimize``): the loss, and the counts it trained on summed
        over the ranks (e.g. ``{"samples": 32}``), which become ``<name>_per_s`` rates."""

    @abc.abstractmethod
    def evaluate(self, progress: Progress) -> tuple[Row, float | None]:
        """Rank 0, after ``progress.iter`` iterations: this trainer's measures for the metrics row
        (the loop writes the progress before them and the timing after) and a model-selection
        score (higher = better, None = no candidate for best.pt)."""

    @abc.abstractmethod
    def checkpoint(self, done: int, full: bool) -> Checkpoint:
        """The checkpoint after ``done`` iterations: ``full`` (last.pt) with optimizer and RNG state."""

    @abc.abstractmethod
    def restore(self, path: Path) -> tuple[int, float | None]:
        """Load last.pt into the model, optimizer and RNGs; returns (iterations done, best score)."""

    @abc.abstractmethod
    def plot(self, metrics: Path, png: Path) -> None:
        """Draw metrics.jsonl's curves to ``png``."""

    def phase(self, it: int) -> str:
        """The phase iteration ``it`` belongs to (shown on the progress bar)."""
        return "train"

    def extra_eval_points(self) -> Collection[int]:
        """Iteration counts to evaluate at besides every eval_every and the end."""
        return ()

    # ------------------------------------------------------------------------- the loop
    def resume(self) -> None:
        """Continue from out_dir/last.pt when it exists (else start from scratch)."""
        path = self.out_dir / LAST_CKPT
        if not path.is_file():
            logger.info("resume: no %s yet, starting from scratch", path)
            return
        self.start_iter, self.best_score = self.restore(path)
        if self.ema is not None:
            self._restore_ema(path)
        logger.info("resumed from %s at iteration %d", path, self.start_iter)

    def _restore_ema(self, path: Path) -> None:
        """The averaged weights of last.pt (a file written without averaging has none: an error)."""
        ckpt = load_checkpoint(path, checkpoint_kind(path) or "", map_location=next(self.model.parameters()).device)
        state = (ckpt.extra or {}).get(EMA_KEY)
        if state is None:
            raise NavqInputError(f"has no averaged weights (extra['{EMA_KEY}']): it was written with ema_decay=0; "
                                 "resume it with ema_decay=0 or start a fresh run", path)
        self.ema.load_state_dict(state)

    @contextlib.contextmanager
    def averaged_weights(self) -> Iterator[None]:
        """Inside, ``model`` holds the averaged weights (nothing changes when averaging is off)."""
        if self.ema is None:
            yield
            return
        raw = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        self.model.load_state_dict(self.ema.module.state_dict())  # in place: the optimizer keeps its tensors
        try:
            yield
        finally:
            self.model.load_state_dict(raw)

    def optimize(self, loss: torch.Tensor) -> None:
        """zero_grad, backward, average the gradients over the ranks, clip (grad_clip > 0), step."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.net is self.model:  # no DDP wrapper to all-reduce during backward (a no-op on one process)
            distributed.all_reduce_grads(self.model, self.dist)
        if self.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.grad_clip)
        self.optimizer.step()
        if self.ema is not None:
            self.ema.update_parameters(self.model)

    def run(self, stop_after: int | None = None) -> Path:
        """Train to total_iters (or stop, resumably, after ``stop_after``); returns best.pt, else last.pt."""
        end = self.total_iters if stop_after is None else min(self.total_iters, stop_after)
        if self.dist.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            if self.start_iter == 0:  # a fresh run: a fresh log, no stale best.pt
                (self.out_dir / METRICS_FILE).write_text("")
                (self.out_dir / BEST_CKPT).unlink(missing_ok=True)
        eval_points = {end, *self.extra_eval_points()}
        t0 = time.perf_counter()
        window = Window()
        bar = tqdm(range(self.start_iter, end), initial=self.start_iter, total=self.total_iters, desc=self.desc,
                   unit="it", disable=not self.dist.is_main)
        with self._ctrl_c_ends_the_iteration() as stop:
            self._loop(bar, eval_points, t0, window, stop)
        best = self.out_dir / BEST_CKPT
        return best if best.is_file() else self.out_dir / LAST_CKPT

    @contextlib.contextmanager
    def _ctrl_c_ends_the_iteration(self) -> Iterator[list[bool]]:
        """Ctrl-C (one process, in the main thread) ends the run after the iteration under way: its
        ``last.pt`` is saved and ``CommandInterrupted`` raised (``--resume`` continues it); a second
        Ctrl-C interrupts at once. Elsewhere (DDP ranks would disagree on where to stop) Ctrl-C is
        Python's KeyboardInterrupt, and ``last.pt`` is the last evaluation's."""
        stop = [False]
        if self.dist.world_size > 1 or threading.current_thread() is not threading.main_thread():
            yield stop
            return

        def on_sigint(signum: int, frame) -> None:
            if stop[0]:
                raise KeyboardInterrupt
            stop[0] = True

        previous = signal.signal(signal.SIGINT, on_sigint)
        try:
            yield stop
        finally:
            signal.signal(signal.SIGINT, previous)

    def _loop(self, bar, eval_points: set[int], t0: float, window: Window, stop: list[bool]) -> None:
        for it in bar:
            t_step = time.perf_counter()
            lr = self.lr_at(it)
            for group in self.optimizer.param_groups:
                group["lr"] = lr
            loss, counts = self.train_step(it)
            window.add(time.perf_counter() - t_step, loss, counts)
            if it % POSTFIX_EVERY == 0:
                bar.set_postfix(phase=self.phase(it), loss=f"{loss:.4g}")
            done = it + 1
            if done % self.eval_every == 0 or done in eval_points:
                if self.dist.is_main:
                    timing = {"seconds": round(time.perf_counter() - t0, SECONDS_DIGITS), **window.rates(),
                              "peak_rss_mb": round(peak_rss_mb(), RSS_DIGITS)}
                    self._record(done, window.losses, timing)
                window = Window()
                self.dist.barrier()
            if stop[0]:
                bar.close()
                self._save_last(done)
                raise CommandInterrupted({"command": "train", "what": self.desc, "iter": done, "total_iters": self.total_iters,
                                          "last": str(self.out_dir / LAST_CKPT), "out_dir": str(self.out_dir)})

    def _record(self, done: int, losses: list[float], timing: dict[str, float]) -> None:
        """Rank 0: evaluate, append the row, redraw the plot, save best.pt (on a better score) and last.pt
        (evaluation and best.pt on the averaged weights when averaging is on)."""
        progress = Progress(done, str(self.phase(done - 1)), sum(losses) / len(losses), len(losses), self.lr_at(done - 1))
        with self.averaged_weights():
            measures, score = self.evaluate(progress)
            row = {**dataclasses.asdict(progress), **measures, **timing}
            if score is not None and (self.best_score is None or score > self.best_score):
                self.best_score = score
                save_checkpoint(self.out_dir / BEST_CKPT, self.checkpoint(done, full=False))
        metrics = self.out_dir / METRICS_FILE
        with open(metrics, "a", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")
        self.plot(metrics, self.out_dir / self.plot_file)
        self._save_last(done)

    def _save_last(self, done: int) -> None:
        """last.pt after ``done`` iterations: weights, optimizer, RNG state and the average, to resume from."""
        last = self.checkpoint(done, full=True)
        if self.ema is not None:
            last.extra = {**(last.extra or {}), EMA_KEY: self.ema.state_dict()}
        save_checkpoint(self.out_dir / LAST_CKPT, last)
