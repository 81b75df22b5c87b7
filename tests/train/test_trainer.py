"""The shared training loop (navq_core.train.trainer) on a tiny subclass: a linear model on synthetic data."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from navq_core.checkpoints import Checkpoint, load_checkpoint, save_checkpoint
from navq_core.errors import NavqInputError
from navq_core.train.agent_train import AgentTrainConfig
from navq_core.train.distributed import DistContext
from navq_core.train.schedule import warmup_cosine
from navq_core.train.trainer import BEST_CKPT, EMA_KEY, LAST_CKPT, METRICS_FILE, Progress, Trainer, adamw, read_rows

KIND = "linear"  # the checkpoint kind of the test's model
DIM, BATCH, SEED = 4, 8, 0
LR, WARMUP, MIN_LR_RATIO = 0.05, 2, 0.1
TIMING_KEYS = {"seconds", "samples_per_s", "peak_rss_mb"}


class LinearTrainer(Trainer):
    """Fits y = x . w on batches from a seeded generator (its state is what resume restores).
    ``scores``: the model-selection score the test wants at each evaluation point (by iterations done)."""

    desc, plot_file = "linear", "curves.txt"

    def __init__(self, out_dir: Path, total_iters: int = 6, eval_every: int = 2, scores: dict[int, float | None] | None = None,
                 extra_points: tuple[int, ...] = (), resume: bool = False, grad_clip: float = 1.0, ema_decay: float = 0.0) -> None:
        torch.manual_seed(SEED)
        model = torch.nn.Linear(DIM, 1)
        super().__init__(model, adamw(model, LR, weight_decay=0.01), dist=DistContext(), out_dir=out_dir,
                         total_iters=total_iters, eval_every=eval_every, grad_clip=grad_clip, ema_decay=ema_decay)
        self.data = torch.Generator().manual_seed(SEED)
        self.true_w = torch.arange(1.0, DIM + 1)
        self.scores, self.extra_points = scores or {}, extra_points
        self.steps: list[int] = []
        self.raw: list[torch.Tensor] = []  # the weight after each step of this run
        self.evaluated: dict[int, torch.Tensor] = {}  # the weight evaluate() saw, by iterations done
        if resume:
            self.resume()

    def lr_at(self, it: int) -> float:
        return warmup_cosine(it, self.total_iters, LR, WARMUP, MIN_LR_RATIO)

    def extra_eval_points(self) -> tuple[int, ...]:
        return self.extra_points

    def train_step(self, it: int) -> tuple[float, dict[str, float]]:
        self.steps.append(it)
        x = torch.randn(BATCH, DIM, generator=self.data)
        loss = F.mse_loss(self.model(x).squeeze(-1), x @ self.true_w)
        self.optimize(loss)
        self.raw.append(self.model.weight.detach().clone())
        return float(loss.detach()), {"samples": BATCH}

    def evaluate(self, progress: Progress) -> tuple[dict, float | None]:
        self.evaluated[progress.iter] = self.model.weight.detach().clone()
        score = self.scores.get(progress.iter)
        return {"score": score}, score

    def checkpoint(self, done: int, full: bool) -> Checkpoint:
        return Checkpoint(KIND, {"dim": DIM}, self.model.state_dict(), iter=done, best_val=self.best_score,
                          optimizer=self.optimizer.state_dict() if full else None, rng_state=self.data.get_state() if full else None)

    def restore(self, path: Path) -> tuple[int, float | None]:
        ckpt = load_checkpoint(path, KIND)
        self.model.load_state_dict(ckpt.model)
        self.optimizer.load_state_dict(ckpt.optimizer)
        self.data.set_state(ckpt.rng_state)
        return ckpt.iter, ckpt.best_val

    def plot(self, metrics: Path, png: Path) -> None:
        png.write_text(str(len(read_rows(metrics))))  # the rows it was drawn from


def _rows(out: Path, strip_timing: bool = False) -> list[dict]:
    rows = read_rows(out / METRICS_FILE)
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows] if strip_timing else rows


def test_runs_to_the_end_with_one_row_per_evaluation_point(tmp_path: Path) -> None:
    trainer = LinearTrainer(tmp_path, total_iters=7, eval_every=3, extra_points=(1,))
    w0 = trainer.model.weight.detach().clone()
    path = trainer.run()
    rows = _rows(tmp_path)
    assert trainer.steps == list(range(7))
    assert [r["iter"] for r in rows] == [1, 3, 6, 7]  # the extra point, every eval_every, the end
    assert [r["steps"] for r in rows] == [1, 2, 3, 1], "each row covers the steps since the previous one"
    assert all(list(r)[:6] == ["iter", "phase", "loss", "steps", "lr", "score"] for r in rows), "the loop's Progress, then the measures"
    assert all(set(r) >= TIMING_KEYS and r["samples_per_s"] > 0 and r["peak_rss_mb"] > 0 for r in rows)
    assert [r["lr"] for r in rows] == [trainer.lr_at(i - 1) for i in (1, 3, 6, 7)]
    assert trainer.optimizer.param_groups[0]["lr"] == trainer.lr_at(6) != LR, "each iteration sets lr_at(it)"
    assert not torch.equal(trainer.model.weight, w0), "optimize() steps"
    assert (tmp_path / "curves.txt").read_text() == "4", "the plot is redrawn at every point"
    last = load_checkpoint(tmp_path / LAST_CKPT, KIND)
    assert last.iter == 7 and last.optimizer is not None and last.rng_state is not None
    assert path == tmp_path / LAST_CKPT and not (tmp_path / BEST_CKPT).exists(), "no score, no best.pt"


def test_best_follows_the_best_score(tmp_path: Path) -> None:
    scores = {2: 0.1, 4: 0.5, 6: 0.3, 8: 0.5}  # a tie does not replace the best
    path = LinearTrainer(tmp_path, total_iters=8, scores=scores).run()
    assert path == tmp_path / BEST_CKPT
    best, last = load_checkpoint(path, KIND), load_checkpoint(tmp_path / LAST_CKPT, KIND)
    assert best.iter == 4 and best.best_val == 0.5 and best.optimizer is None and best.rng_state is None
    assert last.iter == 8 and last.best_val == 0.5
    assert [r["score"] for r in _rows(tmp_path)] == [0.1, 0.5, 0.3, 0.5]


def test_scores_of_none_are_never_best(tmp_path: Path) -> None:
    LinearTrainer(tmp_path, total_iters=6, scores={2: None, 4: 0.2, 6: None}).run()
    assert load_checkpoint(tmp_path / BEST_CKPT, KIND).iter == 4


@pytest.mark.parametrize("stop_after", [4, 3])
def test_stop_after_and_resume_repeat_an_uninterrupted_run(tmp_path: Path, stop_after: int) -> None:
    scores = {2: 0.1, 4: 0.2, 6: 0.3}
    LinearTrainer(tmp_path / "a", scores=scores).run()
    interrupted = LinearTrainer(tmp_path / "b", scores=scores)
    interrupted.run(stop_after=stop_after)
    assert interrupted.steps == list(range(stop_after)) and load_checkpoint(tmp_path / "b" / LAST_CKPT, KIND).iter == stop_after
    resumed = LinearTrainer(tmp_path / "b", scores=scores, resume=True)
    assert resumed.start_iter == stop_after
    resumed.run()
    assert resumed.steps == list(range(stop_after, 6))
    a, b = (load_checkpoint(tmp_path / d / LAST_CKPT, KIND) for d in "ab")
    assert a.iter == b.iter == 6
    for k in a.model:
        torch.testing.assert_close(b.model[k], a.model[k], atol=0, rtol=0, msg=k)
    straight, parts = _rows(tmp_path / "a", strip_timing=True), _rows(tmp_path / "b", strip_timing=True)
    if stop_after % 2 == 0:  # stopped at an evaluation point of the straight run: the same rows
        assert parts == straight
    else:  # one more row, at the stop
        assert [r["iter"] for r in parts] == [2, stop_after, 4, 6] and [r["loss"] for r in parts if r["iter"] == 6] == [straight[-1]["loss"]]
    assert load_checkpoint(tmp_path / "b" / BEST_CKPT, KIND).iter == 6


def test_resume_without_last_starts_from_scratch(tmp_path: Path) -> None:
    trainer = LinearTrainer(tmp_path, resume=True)
    assert trainer.start_iter == 0 and trainer.best_score is None
    trainer.run()
    assert trainer.steps == list(range(6))


def test_a_fresh_run_clears_a_stale_log_and_best(tmp_path: Path) -> None:
    LinearTrainer(tmp_path, scores={2: 9.0}).run()  # an earlier run's log and best.pt
    assert (tmp_path / BEST_CKPT).exists() and len(_rows(tmp_path)) == 3
    path = LinearTrainer(tmp_path, total_iters=4).run()  # fresh (no resume), no scores
    assert [r["iter"] for r in _rows(tmp_path)] == [2, 4]
    assert not (tmp_path / BEST_CKPT).exists() and path == tmp_path / LAST_CKPT


def test_optimize_clips_the_gradient_norm(tmp_path: Path) -> None:
    clip = 1e-3  # far below the gradient's norm on this problem
    for grad_clip, clipped in ((clip, True), (0.0, False)):
        trainer = LinearTrainer(tmp_path, grad_clip=grad_clip)
        x = torch.randn(BATCH, DIM, generator=trainer.data)
        trainer.optimize(F.mse_loss(trainer.model(x).squeeze(-1), x @ trainer.true_w))
        norm = float(torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in trainer.model.parameters()])))
        assert (norm <= clip * (1 + 1e-4)) == clipped, (grad_clip, norm)


EMA_DECAY = 0.5  # a short average: six steps move it visibly


def _ema_weight(ckpt: Checkpoint) -> torch.Tensor:
    return ckpt.extra[EMA_KEY]["module.weight"]


def test_weight_averaging_is_an_ema_of_the_raw_weights_and_leaves_training_alone(tmp_path: Path) -> None:
    plain = LinearTrainer(tmp_path / "plain")
    plain.run()
    avg = LinearTrainer(tmp_path / "ema", scores={2: 0.1, 4: 0.5, 6: 0.3}, ema_decay=EMA_DECAY)
    avg.run()
    for a, b in zip(plain.raw, avg.raw, strict=True):
        torch.testing.assert_close(b, a, atol=0, rtol=0, msg="the average never feeds back into training")
    expected, ema = {}, None
    for k, w in enumerate(avg.raw, start=1):  # brute force: the first step's weights, then d * ema + (1 - d) * w
        ema = w if ema is None else EMA_DECAY * ema + (1 - EMA_DECAY) * w
        expected[k] = ema
    for done, seen in avg.evaluated.items():
        torch.testing.assert_close(seen, expected[done], msg=f"evaluate() at {done} sees the average")
        assert not torch.equal(seen, avg.raw[done - 1])
    torch.testing.assert_close(avg.model.weight.detach(), avg.raw[-1], atol=0, rtol=0, msg="the raw weights are back after each evaluation")
    best, last = load_checkpoint(tmp_path / "ema" / BEST_CKPT, KIND), load_checkpoint(tmp_path / "ema" / LAST_CKPT, KIND)
    assert best.iter == 4
    torch.testing.assert_close(best.model["weight"], expected[4], msg="best.pt holds the averaged weights")
    torch.testing.assert_close(last.model["weight"], avg.raw[-1], atol=0, rtol=0, msg="last.pt's model holds the raw ones")
    torch.testing.assert_close(_ema_weight(last), expected[6], msg="last.pt carries the average")
    assert EMA_KEY not in (load_checkpoint(tmp_path / "plain" / LAST_CKPT, KIND).extra or {})


def test_resume_continues_the_average(tmp_path: Path) -> None:
    LinearTrainer(tmp_path / "a", ema_decay=EMA_DECAY).run()
    LinearTrainer(tmp_path / "b", ema_decay=EMA_DECAY).run(stop_after=3)
    LinearTrainer(tmp_path / "b", ema_decay=EMA_DECAY, resume=True).run()
    a, b = (load_checkpoint(tmp_path / d / LAST_CKPT, KIND) for d in "ab")
    torch.testing.assert_close(_ema_weight(b), _ema_weight(a), atol=0, rtol=0)
    torch.testing.assert_close(b.model["weight"], a.model["weight"], atol=0, rtol=0)


def test_resuming_with_averaging_needs_a_last_pt_with_an_average(tmp_path: Path) -> None:
    LinearTrainer(tmp_path, ema_decay=0.0).run(stop_after=2)
    with pytest.raises(NavqInputError, match="ema_decay=0") as err:
        LinearTrainer(tmp_path, ema_decay=EMA_DECAY, resume=True)
    assert str(tmp_path / LAST_CKPT) in str(err.value)
    last = load_checkpoint(tmp_path / LAST_CKPT, KIND)  # and the other way round is fine: the average is ignored
    last.extra = {EMA_KEY: {"module.weight": last.model["weight"]}}
    save_checkpoint(tmp_path / LAST_CKPT, last)
    assert LinearTrainer(tmp_path, resume=True).start_iter == 2


@pytest.mark.parametrize("decay", [-0.1, 1.0, 1.5])
def test_ema_decay_outside_0_1_is_refused(tmp_path: Path, decay: float) -> None:
    with pytest.raises(ValueError, match="ema_decay"):
        LinearTrainer(tmp_path, ema_decay=decay)
    with pytest.raises(ValueError, match="ema_decay"):
        AgentTrainConfig(ema_decay=decay)


def test_ctrl_c_ends_the_iteration_saves_last_and_resumes_like_an_uninterrupted_run(tmp_path: Path) -> None:
    """Ctrl-C during iteration 2: the iteration finishes, last.pt holds iteration 3, CommandInterrupted
    says so; --resume then ends with the same weights as a run never interrupted."""
    import os
    import signal

    from navq_core.errors import CommandInterrupted

    class CtrlC(LinearTrainer):
        def train_step(self, it: int) -> tuple[float, dict[str, float]]:
            if it == 2:
                os.kill(os.getpid(), signal.SIGINT)  # a terminal's Ctrl-C, mid-step
            return super().train_step(it)

    scores = {2: 0.1, 4: 0.2, 6: 0.3}
    LinearTrainer(tmp_path / "a", scores=scores).run()
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(CommandInterrupted) as stop:
        CtrlC(tmp_path / "b", scores=scores).run()
    assert stop.value.summary["iter"] == 3 and load_checkpoint(tmp_path / "b" / LAST_CKPT, KIND).iter == 3
    assert signal.getsignal(signal.SIGINT) is before  # the run's handler is gone
    resumed = LinearTrainer(tmp_path / "b", scores=scores, resume=True)
    assert resumed.start_iter == 3
    resumed.run()
    a, b = (load_checkpoint(tmp_path / d / LAST_CKPT, KIND) for d in "ab")
    for k in a.model:
        torch.testing.assert_close(b.model[k], a.model[k], atol=0, rtol=0, msg=k)
