"""The agent trainer's numerics: bf16 autocast vs fp32, the thread rule, the lr schedule, the
weight-decay groups, old checkpoints, and a resume that repeats an uninterrupted run bit for bit."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from navq_core.agent.batch_runner import RolloutMode, run_batch
from navq_core.agent.navq_agent import NavQAgent
from navq_core.agent.qsource import GroundTruthQSource, ModelQSource
from navq_core.checkpoints import config_from_dict, load_checkpoint
from navq_core.config import load_config
from navq_core.encoders import HashTextEncoder
from navq_core.errors import NavqInputError
from navq_core.models.navq import NavQModel
from navq_core.models.qmodel import QModel, QModelConfig
from navq_core.train import agent_train
from navq_core.train.agent_train import (AUTO_THREADS_MIN_BATCH, AgentTrainConfig, autocast, load_optimizer_state, lr_at, make_optimizer,
                                         make_pools, rollout_loss, threads_for, train_agent)

from test_agent_train import TINY

# bf16 keeps 8 significant bits (relative step 2**-8); through the tiny model's few layers the
# measured differences are ~1e-3 on logits of magnitude ~0.1 and ~2e-5 relative on the loss.
BF16_LOGIT_ATOL = 1e-2
BF16_LOSS_RTOL = 1e-2


def _teacher_loss(cfg: AgentTrainConfig, model: NavQModel, pool, q_source) -> tuple[torch.Tensor, list[torch.Tensor]]:
    with autocast(cfg, torch.device("cpu")):
        _, records = run_batch(NavQAgent(model), pool.specs(pool.episodes[:8]), q_source, HashTextEncoder(), RolloutMode.TEACHER, cfg.max_steps, record=True)
        loss = rollout_loss(records, cfg, torch.device("cpu"))
    return loss, [r.result.output.fused.detach().float() for r in records]


@pytest.mark.parametrize("q_kind", ["gt", "model"])
def test_bf16_agrees_with_fp32_on_a_fixed_batch(q_kind: str) -> None:
    fp32 = load_config(AgentTrainConfig, None, TINY)
    bf16 = dataclasses.replace(fp32, precision="bf16")
    pool, _ = make_pools(fp32, HashTextEncoder())
    torch.manual_seed(0)
    if q_kind == "gt":
        q_source = GroundTruthQSource.from_scenes(pool.graphs(), pool.features, pool.episodes, fp32.gamma)
    else:  # a random Q-model: its features must reach the agent as float32 numpy under autocast too
        dim = fp32.model.q_dim
        q_source = ModelQSource(QModel(QModelConfig(in_dim=dim, q_dim=dim, d_model=32, n_layer=1, n_head=2)).eval())
    model = NavQModel(fp32.model).eval()
    loss_a, logits_a = _teacher_loss(fp32, model, pool, q_source)
    loss_b, logits_b = _teacher_loss(bf16, model, pool, q_source)
    assert loss_a.dtype == loss_b.dtype == torch.float32 and loss_a.item() != loss_b.item()  # autocast did change something
    torch.testing.assert_close(loss_b, loss_a, rtol=BF16_LOSS_RTOL, atol=0)
    assert len(logits_a) == len(logits_b)  # teacher-forced: the same steps
    for a, b in zip(logits_a, logits_b):
        finite = torch.isfinite(a)
        assert torch.equal(finite, torch.isfinite(b)), "bf16 changed which slots are masked"
        torch.testing.assert_close(b[finite], a[finite], rtol=0, atol=BF16_LOGIT_ATOL)
    loss_b.backward()  # fp32 master weights get fp32 gradients
    assert all(p.grad is None or p.grad.dtype == torch.float32 for p in model.parameters())


def test_auto_threads_follow_the_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(agent_train.os, "sched_getaffinity", lambda pid: {0, 1})
    cfg = AgentTrainConfig()
    assert cfg.threads == 0
    assert threads_for(dataclasses.replace(cfg, batch_size=1)) == 1
    assert threads_for(dataclasses.replace(cfg, batch_size=AUTO_THREADS_MIN_BATCH)) == 2
    assert threads_for(dataclasses.replace(cfg, batch_size=AUTO_THREADS_MIN_BATCH), world_size=2) == 1
    assert threads_for(dataclasses.replace(cfg, threads=3, batch_size=1)) == 3
    offline = dataclasses.replace(cfg, batch_size=1, offline_batch_size=AUTO_THREADS_MIN_BATCH)
    assert threads_for(offline) == 1  # the sampler is not used
    assert threads_for(dataclasses.replace(offline, pretrain_mode="offline")) == threads_for(dataclasses.replace(offline, dagger_teacher="offline")) == 2


def test_lr_warms_up_then_decays() -> None:
    cfg = AgentTrainConfig(lr=1e-3, pretrain_iters=60, dagger_iters=40, warmup_iters=10, min_lr_ratio=0.1)
    lrs = [lr_at(it, cfg) for it in range(100)]
    assert lrs[:10] == sorted(lrs[:10]) and lrs[9] < cfg.lr
    assert lrs[10] == pytest.approx(cfg.lr) and lrs[10:] == sorted(lrs[10:], reverse=True) and lrs[-1] >= 1e-4
    assert {lr_at(it, AgentTrainConfig()) for it in range(10)} == {AgentTrainConfig().lr}  # the defaults: constant, as before
    with pytest.raises(ValueError, match="precision"):
        AgentTrainConfig(precision="fp16")


def test_no_weight_decay_on_biases_norms_and_embeddings() -> None:
    model = NavQModel(load_config(AgentTrainConfig, None, TINY).model)
    decay, rest = make_optimizer(model, AgentTrainConfig(weight_decay=0.05)).param_groups
    assert (decay["weight_decay"], rest["weight_decay"]) == (0.05, 0.0)
    embeddings = {id(m.weight) for m in model.modules() if isinstance(m, torch.nn.Embedding)}
    names = {id(p): n for n, p in model.named_parameters()}
    assert embeddings and all(p.dim() >= 2 and id(p) not in embeddings for p in decay["params"])
    assert embeddings <= {id(p) for p in rest["params"]} and any(names[id(p)].endswith("bias") for p in rest["params"])
    assert len(decay["params"]) + len(rest["params"]) == len(list(model.parameters()))


def test_an_old_single_group_optimizer_state_loads() -> None:
    model = NavQModel(load_config(AgentTrainConfig, None, TINY).model)
    old = torch.optim.AdamW(model.parameters(), lr=1e-3)
    for p in model.parameters():
        p.grad = torch.randn_like(p)
    old.step()
    new = make_optimizer(model, AgentTrainConfig())
    load_optimizer_state(new, old.state_dict(), model)
    for p in model.parameters():  # every parameter keeps its own moments
        torch.testing.assert_close(new.state[p]["exp_avg"], old.state[p]["exp_avg"], rtol=0, atol=0)


def test_an_old_train_config_still_loads() -> None:
    saved = dataclasses.asdict(AgentTrainConfig())
    for key in AgentTrainConfig.ADDED_LATER:
        del saved[key]
    cfg = config_from_dict(AgentTrainConfig, saved, "old.pt")
    assert (cfg.precision, cfg.warmup_iters, cfg.min_lr_ratio) == ("fp32", 0, 1.0)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_resume_repeats_an_uninterrupted_run(tmp_path: Path, precision: str) -> None:
    # dropout (torch's RNG), future dropout and episode picks (numpy), DAgger sampling (a torch Generator)
    run = [*TINY, "model.dropout=0.1", "pretrain_iters=4", "dagger_iters=2", "eval_every=2", "data.max_dev_episodes=4",
           "warmup_iters=2", "min_lr_ratio=0.1", f"precision={precision}"]
    straight = load_config(AgentTrainConfig, None, [*run, f"out_dir={tmp_path / 'a'}"])
    train_agent(straight)
    interrupted = load_config(AgentTrainConfig, None, [*run, f"out_dir={tmp_path / 'b'}"])
    train_agent(interrupted, stop_after=4)
    assert load_checkpoint(tmp_path / "b" / "last.pt", "navq").iter == 4
    train_agent(interrupted, resume=True)
    a, b = (load_checkpoint(tmp_path / d / "last.pt", "navq") for d in "ab")
    assert a.iter == b.iter == 6
    for k in a.model:
        torch.testing.assert_close(b.model[k], a.model[k], atol=0, rtol=0, msg=k)
    strip = lambda d: [{k: v for k, v in json.loads(r).items() if k not in ("seconds", "episodes_per_s", "states_per_s", "peak_rss_mb")}  # noqa: E731
                       for r in (tmp_path / d / "metrics.jsonl").read_text().splitlines()]
    assert strip("a") == strip("b")


def test_resume_refuses_another_models_last_pt(tmp_path: Path) -> None:
    run = [*TINY, "pretrain_iters=2", "dagger_iters=0", "eval_every=2", "data.max_dev_episodes=2", f"out_dir={tmp_path}"]
    train_agent(load_config(AgentTrainConfig, None, run), stop_after=2)
    other = load_config(AgentTrainConfig, None, [*run, "pretrain_iters=4", "model.fe_layers=2"])
    with pytest.raises(NavqInputError, match=r"last\.pt: resume: the checkpoint's model config differs from this run's: \{'fe_layers'"):
        train_agent(other, resume=True)
