"""NavQPolicy: the split step (observe / history / future / predict), as agent_node runs it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navq_core.agent.batch_runner import RolloutMode, run_batch
from navq_core.agent.inputs import featurize
from navq_core.agent.policy import EpisodeState, NavQPolicy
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


class NodeOrderPolicy(NavQPolicy):
    """``step`` in agent_node's order: observe and the history branch first, the Q-features after."""

    def step(self, text_embeds, text_mask, states, steps, q_feats):
        obs = self.observe(text_embeds, text_mask, states, steps)
        history = None if self.history_needs_q else self.history(obs, None)
        future = self.future(obs, states, steps, q_feats)
        if history is None:
            history = self.history(obs, future)
        return self.predict(obs, history, future)


def _scores(policy_cls, config: NavQConfig, pool):
    """Teacher-forced rollouts (a random-init agent would stop at once): trajectories and fused scores."""
    torch.manual_seed(0)
    policy = policy_cls(NavQModel(config).eval())
    qsource = ModelQSource(QModel(QModelConfig(in_dim=DIM, q_dim=DIM, d_model=32, n_layer=1, n_head=2)).eval())
    walks, scores = [], []
    with torch.no_grad():
        for spec in pool.specs():
            runs, records = run_batch(policy, [spec], qsource, HashTextEncoder(), RolloutMode.TEACHER, record=True)
            walks += [r.trajectory for r in runs]
            scores += [r.result.output.fused for r in records]
    return walks, scores


@pytest.mark.parametrize("overrides", [{}, {"future": False, "q_into_ge": True}], ids=["navq", "q_into_ge"])
def test_history_first_gives_the_same_decisions(pool, overrides) -> None:
    config = NavQConfig(**SMALL, **overrides)
    walks, scores = _scores(NavQPolicy, config, pool)
    node_walks, node_scores = _scores(NodeOrderPolicy, config, pool)
    assert walks == node_walks and len(scores) == len(node_scores) > 3 * len(walks)
    for a, b in zip(scores, node_scores):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_without_q_features_the_split_step_is_history_only(pool) -> None:
    torch.manual_seed(0)
    policy = NavQPolicy(NavQModel(NavQConfig(**SMALL)).eval())
    spec = pool.specs()[0]
    step = featurize(NavEnv(spec.scene, spec.episode, 15).reset(), spec.features, HashTextEncoder())
    embeds, mask = policy.encode_text([spec.tokens])
    with torch.no_grad():
        state = EpisodeState("a", spec.goal)
        obs = policy.observe(embeds, mask, [state], [step])
        result = policy.predict(obs, policy.history(obs, None), policy.future(obs, [state], [step], None))
        whole = policy.step(embeds, mask, [EpisodeState("b", spec.goal)], [step], None)
    assert result.history_only and result.output.future_logits is None
    assert np.isclose(float(result.output.fusion_weights[0, 2]), 0.0)
    torch.testing.assert_close(result.output.fused, whole.output.fused, rtol=0, atol=0)
