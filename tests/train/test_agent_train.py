"""A tiny end-to-end run of training stages 2 + 3 and evaluation on synthetic houses."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest
import torch

from navq_core.agent import RandomWalkAgent, run_episode
from navq_core.checkpoints import load_agent
from navq_core.agent.navq_agent import NavQAgent
from navq_core.agent.qsource import GroundTruthQSource
from navq_core.config import load_config
from navq_core.encoders import HashTextEncoder
from navq_core.eval.metrics import score_results
from navq_core.sim import NavEnv
from navq_core.train.agent_train import AgentTrainConfig, evaluate, make_pools, train_agent

TINY = [
    "encoder=hash", "q_source=gt", "model.hidden=32", "model.n_head=2", "model.text_layers=1", "model.pano_layers=1",
    "model.ge_layers=1", "model.le_layers=1", "model.fe_layers=1", "model.max_text_len=48", "model.dropout=0.0",
    # dev = the training episodes themselves: a check that the loop learns, in CI time
    "data.train_seeds=(0,6)", "data.dev_seeds=(0,6)", "data.dev_episode_seed=0", "data.episodes_per_house=4", "data.max_dev_episodes=24",
    "batch_size=8", "lr=3e-3", "eval_every=40",
]


@pytest.mark.slow
def test_tiny_training_beats_a_random_walk(tmp_path: Path) -> None:
    cfg = load_config(AgentTrainConfig, None, [*TINY, "pretrain_iters=100", "dagger_iters=20", f"out_dir={tmp_path}"])
    best = train_agent(cfg)
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["iter"] for r in rows] == [40, 80, 120] and (tmp_path / "curves.png").exists()
    bundle = load_agent(best)
    assert bundle.q_source == "gt" and bundle.encoder == "hash"
    # the same episodes, walked at random
    enc = HashTextEncoder()
    train_pool, dev_pool = make_pools(cfg, enc)
    walks = [run_episode(RandomWalkAgent(seed=0), NavEnv(dev_pool.scenes[e.scan], e)) for e in dev_pool.episodes]
    random_sr = score_results([(e, w.trajectory, w.pred_obj_id) for e, w in zip(dev_pool.episodes, walks)], dev_pool.graphs()).metrics.sr
    q_source = GroundTruthQSource.from_scenes(dev_pool.graphs(), dev_pool.features, dev_pool.episodes, cfg.gamma)
    trained = evaluate(NavQAgent(bundle.model), dev_pool, q_source, enc, 8, cfg.max_steps)
    assert trained.sr >= random_sr + 20, (trained, random_sr)
    assert max(r["dev"]["spl"] for r in rows) == pytest.approx(torch.load(best, weights_only=True)["best_val"])


def test_resume_continues_from_last(tmp_path: Path) -> None:
    cfg = load_config(AgentTrainConfig, None, [*TINY, "pretrain_iters=4", "dagger_iters=0", "eval_every=2", "data.max_dev_episodes=4", f"out_dir={tmp_path}"])
    train_agent(cfg)
    more = load_config(AgentTrainConfig, None, [*TINY, "pretrain_iters=4", "dagger_iters=2", "eval_every=2", "data.max_dev_episodes=4", f"out_dir={tmp_path}"])
    train_agent(more, resume=True)
    iters = [json.loads(line)["iter"] for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert iters == [2, 4, 6]


def test_weight_averaging_through_the_agent_trainer(tmp_path: Path) -> None:
    """ema_decay > 0: best.pt (an agent file like any other) holds the average, last.pt the raw
    weights and the average, and a resumed run continues it to the same average."""
    from navq_core.checkpoints import AGENT_KIND, load_checkpoint
    from navq_core.train.trainer import EMA_KEY

    def averaged(path: Path) -> dict[str, torch.Tensor]:
        state = load_checkpoint(path, AGENT_KIND).extra[EMA_KEY]
        return {k.removeprefix("module."): v for k, v in state.items() if k.startswith("module.")}

    base = [*TINY, "pretrain_iters=4", "dagger_iters=0", "eval_every=4", "data.max_dev_episodes=4", "ema_decay=0.9"]
    train_agent(load_config(AgentTrainConfig, None, [*base, f"out_dir={tmp_path / 'a'}"]))
    last = load_checkpoint(tmp_path / "a" / "last.pt", AGENT_KIND)
    ema = averaged(tmp_path / "a" / "last.pt")
    assert last.iter == 4 and last.train_config["ema_decay"] == 0.9
    assert ema.keys() == last.model.keys() and any(not torch.equal(ema[k], last.model[k]) for k in ema)
    best = load_agent(tmp_path / "a" / "best.pt").model.state_dict()  # loads as any agent checkpoint
    for k in ema:
        torch.testing.assert_close(best[k], ema[k], atol=0, rtol=0, msg=k)
    train_agent(load_config(AgentTrainConfig, None, [*base, f"out_dir={tmp_path / 'b'}"]), stop_after=2)
    train_agent(load_config(AgentTrainConfig, None, [*base, f"out_dir={tmp_path / 'b'}"]), resume=True)
    resumed = averaged(tmp_path / "b" / "last.pt")
    for k in ema:
        torch.testing.assert_close(resumed[k], ema[k], msg=k)


def test_unknown_q_source_and_missing_qmodel_are_errors(tmp_path: Path) -> None:
    with pytest.raises(Exception, match="q_source"):
        train_agent(load_config(AgentTrainConfig, None, [*TINY, "q_source=magic", "pretrain_iters=1", "dagger_iters=0", f"out_dir={tmp_path}"]))
    with pytest.raises(ValueError, match="qmodel"):
        train_agent(load_config(AgentTrainConfig, None, [*TINY, "q_source=model", "qmodel=", "pretrain_iters=1", "dagger_iters=0", f"out_dir={tmp_path}"]))


def test_offline_pretraining_through_the_cli(tmp_path: Path) -> None:
    """``navq train agent`` with pretrain_mode=offline: sampled-state batches, then DAgger; best.pt written."""
    from navq_core.cli import main

    overrides = [*TINY, "pretrain_mode=offline", "offline_batch_size=32", "pretrain_iters=4", "dagger_iters=1", "eval_every=4",
                 "data.max_dev_episodes=4", f"out_dir={tmp_path}"]
    assert main(["train", "agent", "--set", *overrides]) == 0
    assert (tmp_path / "best.pt").exists()
    first, row = (json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines())
    assert row["iter"] == 5 and row["phase"] == "dagger"
    assert 0.0 <= first["expert_cache_hit_rate"] <= 1.0  # the offline sampler's, over stage 2's iterations
    assert "expert_cache_hit_rate" not in row  # stage 3 rolls out: no sampler
    with pytest.raises(ValueError, match="pretrain_mode"):
        train_agent(load_config(AgentTrainConfig, None, [*TINY, "pretrain_mode=magic", f"out_dir={tmp_path}"]))


@pytest.mark.parametrize("teacher", ["rollout", "offline"])
def test_dagger_teacher_half_comes_from_the_chosen_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, teacher: str) -> None:
    """dagger_teacher=offline: stage 3's teacher-forced half is the offline sampler's loss (no
    teacher-forced rollout), the sampled rollout stays; rollout (the default) keeps both rollouts."""
    from navq_core.agent.batch_runner import RolloutMode
    from navq_core.train import agent_train, offline

    modes, sampled_states = [], []
    run_batch, sample = agent_train.run_batch, offline.OfflineSampler.sample

    def spy_run_batch(agent, specs, *args, **kwargs):
        if agent.model.training:  # training rollouts (evaluation runs in eval mode)
            modes.append(args[2] if len(args) > 2 else kwargs.get("mode"))
        return run_batch(agent, specs, *args, **kwargs)

    def spy_sample(self, batch_size, history_only=False):
        sampled_states.append(batch_size)
        return sample(self, batch_size, history_only)

    monkeypatch.setattr(agent_train, "run_batch", spy_run_batch)
    monkeypatch.setattr(offline.OfflineSampler, "sample", spy_sample)
    cfg = load_config(AgentTrainConfig, None, [*TINY, "pretrain_mode=offline", "offline_batch_size=16", f"dagger_teacher={teacher}",
                                               "pretrain_iters=2", "dagger_iters=3", "eval_every=5", "data.max_dev_episodes=4",
                                               "precision=bf16", f"out_dir={tmp_path}"])
    train_agent(cfg)
    want_teacher = 0 if teacher == "offline" else 3
    assert modes.count(RolloutMode.TEACHER) == want_teacher and modes.count(RolloutMode.SAMPLE) == 3, modes
    assert sampled_states == [16] * (2 + (3 if teacher == "offline" else 0))
    row = json.loads((tmp_path / "metrics.jsonl").read_text().splitlines()[-1])
    assert row["phase"] == "dagger" and row["states_per_s"] > row["episodes_per_s"] > 0


def test_bad_dagger_teacher_is_an_error() -> None:
    with pytest.raises(ValueError, match="dagger_teacher"):
        load_config(AgentTrainConfig, None, [*TINY, "dagger_teacher=magic"])


@pytest.mark.parametrize("precision, native, warns", [("bf16", False, True), ("bf16", True, False), ("fp32", False, False)])
def test_bf16_without_native_kernels_warns(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
                                           precision: str, native: bool, warns: bool) -> None:
    """bf16 autocast on a CPU without AVX512-BF16 / AMX runs generic gemm loops (far slower than fp32): say so."""
    from navq_core.train import agent_train
    from navq_core.train import precision as precision_module

    monkeypatch.setattr(precision_module, "bf16_is_native", lambda device: native)
    cfg = load_config(AgentTrainConfig, None, [*TINY, f"precision={precision}", f"out_dir={tmp_path}"])
    with caplog.at_level(logging.WARNING, logger=precision_module.__name__):
        agent_train.AgentTrainer(cfg)
    said = [r.getMessage() for r in caplog.records if "bfloat16" in r.getMessage()]
    assert bool(said) == warns, said
    if warns:
        assert "precision=fp32" in said[0]


def test_init_from_starts_from_a_checkpoints_weights_and_refuses_another_model(tmp_path: Path) -> None:
    """init_from: the run's model starts as the checkpoint's (fp16 weights cast back), with a
    fresh optimizer; a checkpoint of another model config is an error naming the file and field;
    a resumed run's last.pt wins over it."""
    from navq_core.checkpoints import AGENT_KIND, half_weights, load_checkpoint, save_checkpoint
    from navq_core.errors import NavqInputError
    from navq_core.train.agent_train import AgentTrainer

    first = tmp_path / "first"
    train_agent(load_config(AgentTrainConfig, None, [*TINY, "pretrain_iters=2", "dagger_iters=0", "eval_every=2",
                                                     "data.max_dev_episodes=4", f"out_dir={first}"]))
    half = save_checkpoint(tmp_path / "half.pt", half_weights(load_checkpoint(first / "last.pt", AGENT_KIND)))
    want = load_checkpoint(half, AGENT_KIND).model
    cfg = load_config(AgentTrainConfig, None, [*TINY, "pretrain_iters=0", "dagger_iters=1", f"init_from={half}", f"out_dir={tmp_path / 'tune'}"])
    trainer = AgentTrainer(cfg)
    got = trainer.model.state_dict()
    assert got.keys() == want.keys()
    assert all(got[k].dtype == torch.float32 or not got[k].is_floating_point() for k in got)
    assert all(torch.equal(got[k], want[k].to(got[k].dtype)) for k in got)
    assert not trainer.optimizer.state  # fresh moments
    fresh = AgentTrainer(load_config(AgentTrainConfig, None, [*TINY, "pretrain_iters=0", "dagger_iters=1", f"out_dir={tmp_path / 'fresh'}"]))
    assert not all(torch.equal(fresh.model.state_dict()[k], got[k]) for k in got)  # the test can fail: a fresh model differs

    other = load_config(AgentTrainConfig, None, [*TINY, "model.hidden=16", f"init_from={half}", f"out_dir={tmp_path / 'other'}"])
    with pytest.raises(NavqInputError, match="hidden") as err:
        AgentTrainer(other)
    assert "half.pt" in str(err.value)

    # --resume with last.pt: the run continues from it, not from init_from
    resumed = load_config(AgentTrainConfig, None, [*TINY, "pretrain_iters=4", "dagger_iters=0", "eval_every=2", "data.max_dev_episodes=4",
                                                   f"init_from={half}", f"out_dir={first}"])
    again = AgentTrainer(resumed, resume=True)
    assert again.start_iter == 2
    last = load_checkpoint(first / "last.pt", AGENT_KIND).model
    assert all(torch.equal(again.model.state_dict()[k], last[k]) for k in last)
