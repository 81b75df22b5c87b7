"""NavQAgent: the verbs (reset / observe / act / fallback), the split step as agent_node runs it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from navq_core.agent.batch_runner import RolloutMode, run_batch
from navq_core.agent.inputs import featurize
from navq_core.agent.inputs import InstructionInput
from navq_core.agent.navq_agent import NavQAgent, StepResult
from navq_core.agent.qsource import ModelQSource
from navq_core.encoders import HashTextEncoder
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.models.qmodel import QModel, QModelConfig
from navq_core.sim import NavEnv
from navq_core.synth import split_seeds
from navq_core.train.agent_data import synthetic_pool

SMALL = dict(hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1, fe_layers=1)
DIM = 384  # the hash encoder's default dimension


@pytest.fixture(scope="module")
def pool():
    return synthetic_pool(split_seeds("val_unseen")[:3], 1, 2, HashTextEncoder(), 32)


class WholeStepAgent(NavQAgent):
    """``act`` that also runs the model's whole forward on the same batch and must agree with the
    split step (the history branch run at ``observe``, before the Q-features exist)."""

    mismatches = 0

    def act(self, q_feats=None, sample=False, generator=None) -> StepResult:
        result = super().act(q_feats, sample, generator)
        whole = self.model(result.batch)
        for a, b in zip(whole, result.output):
            if (a is None) != (b is None) or (a is not None and not torch.equal(a, b)):
                WholeStepAgent.mismatches += 1
        return result


def _scores(agent_cls, config: NavQConfig, pool):
    """Teacher-forced rollouts (a random-init agent would stop at once): trajectories and fused scores."""
    torch.manual_seed(0)
    agent = agent_cls(NavQModel(config).eval())
    qsource = ModelQSource(QModel(QModelConfig(in_dim=DIM, q_dim=DIM, d_model=32, n_layer=1, n_head=2)).eval())
    walks, scores = [], []
    with torch.no_grad():
        for spec in pool.specs():
            runs, records = run_batch(agent, [spec], qsource, HashTextEncoder(), RolloutMode.TEACHER, record=True)
            walks += [r.trajectory for r in runs]
            scores += [r.result.output.fused for r in records]
    return walks, scores


@pytest.mark.parametrize("overrides", [{}, {"future": False, "q_into_ge": True}], ids=["navq", "q_into_ge"])
def test_history_first_gives_the_same_decisions(pool, overrides) -> None:
    config = NavQConfig(**SMALL, **overrides)
    WholeStepAgent.mismatches = 0
    walks, scores = _scores(NavQAgent, config, pool)
    node_walks, node_scores = _scores(WholeStepAgent, config, pool)
    assert walks == node_walks and len(scores) == len(node_scores) > 3 * len(walks)
    for a, b in zip(scores, node_scores):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert WholeStepAgent.mismatches == 0


@pytest.mark.parametrize("overrides, in_observe, in_act", [
    ({}, ["global", "local"], []),
    ({"future": False, "q_into_ge": True}, ["local"], ["global"]),  # only GE waits for the Q-features
], ids=["navq", "q_into_ge"])
def test_observe_runs_every_encoder_that_needs_no_q_features(pool, monkeypatch, overrides, in_observe, in_act) -> None:
    torch.manual_seed(0)
    agent = NavQAgent(NavQModel(NavQConfig(**SMALL, **overrides)).eval())
    calls: list[str] = []
    for branch in ("global", "local"):
        run = getattr(agent.model, f"{branch}_branch")
        monkeypatch.setattr(agent.model, f"{branch}_branch", lambda batch, run=run, branch=branch: calls.append(branch) or run(batch))
    spec, step = _first_step(pool)
    q = np.zeros((len(step.candidates), DIM), dtype=np.float32)
    with torch.no_grad():
        agent.reset([spec.instruction])
        agent.observe([step])
        assert sorted(calls) == in_observe
        calls.clear()
        agent.act([q])
    assert calls == in_act


def _first_step(pool):
    spec = pool.specs()[0]
    return spec, featurize(NavEnv(spec.scene, spec.episode, 15).reset(), spec.features, HashTextEncoder())


def test_without_q_features_the_split_step_is_history_only(pool) -> None:
    torch.manual_seed(0)
    agent = NavQAgent(NavQModel(NavQConfig(**SMALL)).eval())
    spec, step = _first_step(pool)
    with torch.no_grad():
        agent.reset([spec.instruction])
        agent.observe([step])
        result = agent.act(None)
        whole = agent.model(result.batch)
    assert result.history_only and result.output.future_logits is None and result.batch.future is None
    assert np.isclose(float(result.output.fusion_weights[0, 2]), 0.0)
    torch.testing.assert_close(result.output.fused, whole.fused, rtol=0, atol=0)


def test_verbs_over_a_batch_of_episodes(pool) -> None:
    """Rows observe in any subset; each row's decision is the same as its episode alone (B = 1)."""
    torch.manual_seed(0)
    model = NavQModel(NavQConfig(**SMALL)).eval()
    specs = pool.specs()[:3]
    steps = [featurize(NavEnv(s.scene, s.episode, 15).reset(), s.features, HashTextEncoder()) for s in specs]
    q = [np.random.default_rng(k).standard_normal((len(s.candidates), DIM)).astype(np.float32) for k, s in enumerate(steps)]
    with torch.no_grad():
        batched = NavQAgent(model)
        batched.reset([s.instruction for s in specs])
        batched.observe([steps[2], steps[0]], rows=[2, 0])
        together = batched.act([q[2], q[0]])
        for b, i in enumerate([2, 0]):
            alone = NavQAgent(model)
            alone.reset([specs[i].instruction])
            alone.observe([steps[i]])
            one = alone.act([q[i]])
            assert one.actions[0] == together.actions[b] and one.slots[0] == together.slots[b]
            n = len(one.slots[0])
            torch.testing.assert_close(together.output.fused[b, :n], one.output.fused[0], atol=1e-5, rtol=1e-5)
            assert batched.fallback(i) == alone.fallback(0) != batched.fallback(1)  # row 1 has seen nothing
    assert batched.fallback(1).target is None


def test_bad_inputs_raise_value_errors(pool) -> None:
    agent = NavQAgent(NavQModel(NavQConfig(**SMALL)).eval())
    spec, step = _first_step(pool)
    with pytest.raises(ValueError, match="no tokens"):
        agent.reset([InstructionInput(np.zeros((0, DIM), np.float32), None)])
    with torch.no_grad():
        agent.reset([spec.instruction])
        agent.observe([step])
        with pytest.raises(ValueError, match="Q-features"):
            agent.act([np.zeros((len(step.candidates) + 1, DIM), np.float32)])
        agent.reset([spec.instruction])  # (a node keeps the step it was first visited at)
        with pytest.raises(ValueError, match="max_steps"):
            agent.observe([replace(step, step=NavQConfig().max_steps + 5)])


def test_a_batch_run_frees_its_q_model_sessions(pool) -> None:
    """run_batch releases each episode's Q-model session at its end (DAgger would otherwise keep
    one K/V cache per training episode for the whole run)."""
    torch.manual_seed(0)
    agent = NavQAgent(NavQModel(NavQConfig(**SMALL)).eval())
    qsource = ModelQSource(QModel(QModelConfig(in_dim=DIM, q_dim=DIM, d_model=32, n_layer=1, n_head=2)).eval())
    with torch.no_grad():
        runs, _ = run_batch(agent, pool.specs()[:3], qsource, HashTextEncoder(), RolloutMode.TEACHER)
    assert len(runs) == 3 and all(len(r.trajectory) > 1 for r in runs)
    assert qsource.sessions == {} and qsource.last_pos == {}
    qsource.release("never-started")  # an unknown key is a no-op


@pytest.mark.parametrize("future", [True, False])
def test_slot_scores_put_each_branch_on_the_global_slots(pool, future: bool) -> None:
    """StepResult.slot_scores (what agent_node sends): LE's stop + candidate logits on the
    candidates' slots, -inf elsewhere; FE's only when it decided."""
    torch.manual_seed(0)
    agent = NavQAgent(NavQModel(NavQConfig(future=future, **SMALL)).eval())
    qsource = ModelQSource(QModel(QModelConfig(in_dim=DIM, q_dim=DIM, d_model=32, n_layer=1, n_head=2)).eval())
    with torch.no_grad():
        _, records = run_batch(agent, pool.specs()[:1], qsource, HashTextEncoder(), RolloutMode.TEACHER, record=True)
    for rec in records:
        result, b = rec.result, 0
        scores = result.slot_scores(b)
        n = len(result.slots[b])
        real = result.batch.pano.cand_mask[b]
        cand_slots = result.batch.graph.cand_slots[b][real].tolist()
        local = result.output.local_logits[b].numpy()
        assert scores.local[0] == local[0]
        assert [scores.local[s] for s in cand_slots] == list(local[1 : 1 + len(cand_slots)])
        others = [s for s in range(1, n) if s not in cand_slots]
        assert all(scores.local[s] == -np.inf for s in others)
        assert np.array_equal(scores.fused, result.output.fused[b, :n].numpy())
        assert (scores.future is not None) == (future and not result.history_only)
        for s in cand_slots:  # the map only grows: every slot of an earlier step is still on it
            assert agent.node_position(0, result.slots[b][s]).shape == (3,)
