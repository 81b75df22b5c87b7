"""NavQPolicy: the split step (observe / history / future / predict) and its parallel form."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navq_core.agent.batch_runner import RolloutMode, run_batch
from navq_core.agent.policy import NavQPolicy
from navq_core.agent.qsource import ModelQSource
from navq_core.encoders import HashTextEncoder
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.models.qmodel import QModel, QModelConfig
from navq_core.synth import split_seeds
from navq_core.train.agent_data import synthetic_pool

SMALL = dict(text_dim=384, view_dim=384, q_dim=384, hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1, fe_layers=1)


@pytest.fixture(scope="module")
def pool():
    return synthetic_pool(split_seeds("val_unseen")[:3], 1, 2, HashTextEncoder(), 32)


def _runs(config: NavQConfig, pool, parallel: bool):
    """Teacher-forced rollouts (a random-init agent would stop at once) and their fused scores."""
    torch.manual_seed(0)
    policy = NavQPolicy(NavQModel(config).eval())
    qsource = ModelQSource(QModel(QModelConfig(in_dim=384, q_dim=384, d_model=32, n_layer=1, n_head=2)).eval())
    runs, records = [], []
    with torch.no_grad():
        for spec in pool.specs():
            run, recs = run_batch(policy, [spec], qsource, HashTextEncoder(), RolloutMode.TEACHER, record=True, parallel=parallel)
            runs += run
            records += [r.result.output.fused for r in recs]
    policy.close()
    return runs, records


@pytest.mark.parametrize("overrides", [{}, {"future": False, "q_into_ge": True}], ids=["navq", "q_into_ge"])
def test_parallel_step_gives_the_sequential_decisions(pool, overrides) -> None:
    config = NavQConfig(**SMALL, **overrides)
    seq_runs, seq_scores = _runs(config, pool, parallel=False)
    par_runs, par_scores = _runs(config, pool, parallel=True)
    assert [r.trajectory for r in seq_runs] == [r.trajectory for r in par_runs]
    assert len(seq_scores) == len(par_scores) > 3 * len(seq_runs)
    for a, b in zip(seq_scores, par_scores):
        torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)


def test_parallel_step_keeps_the_grad_mode(pool) -> None:
    """The worker thread computes FE with the caller's grad mode (grad mode is per thread)."""
    torch.manual_seed(0)
    policy = NavQPolicy(NavQModel(NavQConfig(**SMALL)))
    qsource = ModelQSource(QModel(QModelConfig(in_dim=384, q_dim=384, d_model=32, n_layer=1, n_head=2)).eval())
    spec = pool.specs()[0]
    _, records = run_batch(policy, [spec], qsource, HashTextEncoder(), RolloutMode.TEACHER, record=True, parallel=True)
    fused = records[0].result.output.fused
    assert fused.requires_grad
    fused[torch.isfinite(fused)].sum().backward()
    grads = [p.grad for p in policy.model.fe.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    policy.close()


def test_split_step_without_q_features_is_history_only(pool) -> None:
    torch.manual_seed(0)
    policy = NavQPolicy(NavQModel(NavQConfig(**SMALL)).eval())
    spec = pool.specs()[0]
    from navq_core.agent.inputs import featurize
    from navq_core.agent.policy import EpisodeState
    from navq_core.sim import NavEnv

    step = featurize(NavEnv(spec.scene, spec.episode, 15).reset(), spec.features, HashTextEncoder())
    embeds, mask = policy.encode_text([spec.tokens])
    with torch.no_grad():
        state = EpisodeState("a", spec.goal)
        obs = policy.observe(embeds, mask, [state], [step])
        result = policy.predict(obs, policy.history(obs, None), policy.future(obs, [state], [step], None))
    assert result.history_only and result.output.future_logits is None
    assert np.isclose(float(result.output.fusion_weights[0, 2]), 0.0)
