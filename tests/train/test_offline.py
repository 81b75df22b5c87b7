"""Offline pre-training states (navq_core.train.offline) against the online rollout."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest
import torch

from navq_core.agent.batch_runner import RolloutMode, run_batch
from navq_core.agent.navq_agent import NavQAgent, StepResult
from navq_core.agent.qsource import ModelQSource, ObservedQSource
from navq_core.constants import IGNORE_INDEX, STOP_SLOT
from navq_core.encoders import HashTextEncoder
from navq_core.models.losses import step_loss
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.models.qmodel import QModel, QModelConfig
from navq_core.synth import split_seeds
from navq_core.train.agent_data import synthetic_pool
from navq_core.train.agent_train import AgentTrainConfig, rollout_loss
from navq_core.train.offline import OfflineSampler, expert_chooser, off_path_chooser, offline_loss, trace_walk
from navq_core.types import Action

SMALL = dict(hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1, fe_layers=1)
DIM = 384  # the hash encoder's default dimension
MAX_STEPS = 15
ATOL = 1e-5  # encoder outputs of a batch of other rows (the raw inputs are compared exactly)


@pytest.fixture(scope="module")
def pool():
    return synthetic_pool(split_seeds("val_unseen")[:3], 2, 2, HashTextEncoder(), 32)


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    model = NavQModel(NavQConfig(**SMALL)).eval()
    qmodel = QModel(QModelConfig(in_dim=DIM, q_dim=DIM, d_model=32, n_layer=1, n_head=2)).eval()
    return model, qmodel


class ScriptedAgent(NavQAgent):
    """The online agent, made to take given decisions (one episode)."""

    def __init__(self, model, moves) -> None:
        super().__init__(model)
        self.moves, self.k = list(moves), 0

    def act(self, q_feats=None, sample=False, generator=None) -> StepResult:
        result = super().act(q_feats, sample, generator)
        target, self.k = self.moves[self.k], self.k + 1
        return replace(result, actions=[Action(target)])


def _walks(pool, enc, seeds=(1, 2, 3)):
    """The expert's walk of every episode and off-path walks (random moves, then the expert's recovery)."""
    walks = []
    for spec in pool.specs():
        expert = trace_walk(spec, expert_chooser, enc, MAX_STEPS)
        walks.append(expert)
        for seed in seeds:
            rng = np.random.default_rng(seed)
            walk = trace_walk(spec, off_path_chooser(rng, int(rng.integers(2)), 1 + seed % 3), enc, MAX_STEPS)
            walks.append(walk)
    return walks


def _online(model, qsource, walk, enc):
    agent = ScriptedAgent(model, walk.moves)
    runs, records = run_batch(agent, [walk.spec], qsource, enc, RolloutMode.GREEDY, MAX_STEPS, record=True)
    return runs[0], records


def _same(offline: torch.Tensor, online: torch.Tensor, row: int, exact: bool, padding_zero: bool = True) -> None:
    """Row ``row`` of the padded offline tensor, cropped to the online (B = 1) tensor, equals it;
    the rest of the row is padding."""
    assert offline.dim() == online.dim() and online.shape[0] == 1, (offline.shape, online.shape)
    crop = (row, *(slice(0, n) for n in online.shape[1:]))
    if exact:
        assert torch.equal(offline[crop], online[0]), (offline[crop], online[0])
    else:
        torch.testing.assert_close(offline[crop], online[0], atol=ATOL, rtol=0)
    if padding_zero:
        rest = offline[row].clone()
        rest[crop[1:]] = 0
        assert not rest.any()


def _same_batch(ob, i, batch) -> None:
    """Offline row i == the online StepBatch (B = 1), field by field."""
    o = ob.batch
    for name in ("view_feats", "view_angles", "cand_views", "cand_angles", "cand_mask", "obj_feats", "obj_angles", "obj_mask",
                 "view_match", "cand_match", "obj_match"):
        _same(getattr(o.pano, name), getattr(batch.pano, name), i, exact=True)
    for f in fields(o.graph):
        _same(getattr(o.graph, f.name), getattr(batch.graph, f.name), i, exact=f.name != "node_embeds")
    _same(o.text_mask, batch.text_mask, i, exact=True)
    _same(o.text_embeds, batch.text_embeds, i, exact=False, padding_zero=False)
    for a, b in zip(o.tokens, batch.tokens):
        _same(a, b, i, exact=False, padding_zero=False)
    assert (o.future is None) == (batch.future is None)
    if batch.future is not None:
        _same(o.future.node_feats, batch.future.node_feats, i, exact=False)
        _same(o.future.match, batch.future.match, i, exact=False)


@pytest.mark.parametrize("q_kind", ["model", "observed"])
def test_offline_states_equal_the_online_rollout(pool, models, q_kind) -> None:
    """Every state of expert and off-path walks, built in one batch, equals the state the online
    rollout reaches after the same moves: map, StepBatch tensors and targets."""
    model, qmodel = models
    enc = HashTextEncoder()
    qsource = ModelQSource(qmodel) if q_kind == "model" else ObservedQSource()
    sampler = OfflineSampler(pool, qsource, np.random.default_rng(0), model, enc, max_steps=MAX_STEPS)
    walks = _walks(pool, enc)
    expert_moves = {w.spec.episode.instr_id: w.moves for w in walks[:: 4]}
    assert sum(w.moves != expert_moves[w.spec.episode.instr_id] for w in walks) >= len(pool.episodes), "too few off-path walks"
    index = [(w, k) for w, walk in enumerate(walks) for k in range(len(walk.states))]
    with torch.no_grad():
        ob = sampler.build(walks, index)
        for w, walk in enumerate(walks):
            run, records = _online(model, qsource, walk, enc)
            assert len(records) == len(walk.states) > 0
            for k, rec in enumerate(records):
                i = index.index((w, k))
                batch = rec.result.batch
                assert rec.result.slots[0] == walk.states[k].slots
                _same_batch(ob, i, batch)
                targets = rec.targets(torch.device("cpu"))
                for f in fields(targets):
                    a, b = getattr(ob.targets, f.name), getattr(targets, f.name)
                    if f.name == "room":  # no room labels on either side (the room test below has them)
                        assert a is None and b is None
                        continue
                    _same(a[:, None] if a.dim() == 1 else a, b[:, None] if b.dim() == 1 else b, i, exact=True)


def test_offline_loss_equals_the_rollout_step_loss(pool, models) -> None:
    """The offline loss of one state == the online rollout's loss term for that step, and the
    gradients reach the panorama encoder through the map's node embeddings."""
    model, qmodel = models
    enc = HashTextEncoder()
    qsource = ModelQSource(qmodel)
    sampler = OfflineSampler(pool, qsource, np.random.default_rng(0), model, enc, max_steps=MAX_STEPS)
    cfg = AgentTrainConfig()
    checked = 0
    with torch.no_grad():
        for walk in _walks(pool, enc, seeds=(4,))[:4]:
            _, records = _online(model, qsource, walk, enc)
            for k, rec in enumerate(records):
                offline = offline_loss(model, sampler.build([walk], [(0, k)]), cfg.og_weight, cfg.progress_weight)
                online = step_loss(rec.result.output, rec.result.batch, rec.targets(torch.device("cpu")), cfg.og_weight, cfg.progress_weight)
                torch.testing.assert_close(offline, online, atol=ATOL, rtol=1e-5)
                torch.testing.assert_close(offline, rollout_loss([rec], cfg, torch.device("cpu")), atol=ATOL, rtol=1e-5)
                checked += 1
    assert checked > 8
    model.zero_grad()
    walk = trace_walk(pool.specs()[0], expert_chooser, enc, MAX_STEPS)
    offline_loss(model, sampler.build([walk], [(0, len(walk.states) - 1)])).backward()
    grad = model.pano_encoder.view_proj[0].weight.grad
    assert grad is not None and grad.abs().sum() > 0
    model.zero_grad()


def test_stop_and_grounding_at_every_goal_viewpoint(pool, models) -> None:
    """Success is any viewpoint that sees the target (DUET's multi_endpoints): the expert stops
    there and OG is supervised, whichever goal viewpoint a walk reaches."""
    model, qmodel = models
    enc = HashTextEncoder()
    assert any(len(e.goal_viewpoints) > 1 for e in pool.episodes)
    sampler = OfflineSampler(pool, ModelQSource(qmodel), np.random.default_rng(5), model, enc, max_steps=MAX_STEPS, off_path_prob=1.0)
    at_goal = set()
    for _ in range(40):
        walk = sampler.sample_walk()
        ep = walk.spec.episode
        for s in walk.states:
            if s.step.node_id in ep.goal_viewpoints:
                assert s.expert_slot == STOP_SLOT
                if any(o.obj_id == str(ep.target_obj_id) for o in s.step.objects):
                    assert s.object_target != IGNORE_INDEX
                at_goal.add((ep.instr_id, s.step.node_id))
            else:
                assert s.expert_slot != STOP_SLOT and s.object_target == IGNORE_INDEX
    ends = {(e.instr_id, e.path[-1]) for e in pool.episodes}
    assert at_goal - ends, "no walk ended at a goal viewpoint other than the path's end"


def test_sample_fills_the_batch(pool, models) -> None:
    model, qmodel = models
    sampler = OfflineSampler(pool, ModelQSource(qmodel), np.random.default_rng(0), model, HashTextEncoder(),
                             max_steps=MAX_STEPS, states_per_walk=2)
    with torch.no_grad():
        ob = sampler.sample(24)
        hist = sampler.sample(8, history_only=True)
    assert ob.batch.graph.node_mask.shape[0] == 24 == len(ob.index) and ob.batch.future is not None
    assert all(sum(w == v for v, _ in ob.index) <= 2 for w in range(len(ob.walks)))
    assert hist.batch.future is None
    with pytest.raises(ValueError, match="Q-feature source"):
        OfflineSampler(pool, None, np.random.default_rng(0), model, HashTextEncoder())


def test_an_expert_walks_kept_q_features_equal_its_prefixes(pool, models) -> None:
    """The expert's walks (and their Q-features, the Q-model being frozen and block-causal) are
    kept: a prefix state built from the kept whole-walk Q-features equals one built fresh."""
    model, qmodel = models
    enc = HashTextEncoder()
    kept = OfflineSampler(pool, ModelQSource(qmodel), np.random.default_rng(0), model, enc, max_steps=MAX_STEPS, off_path_prob=0.0)
    with torch.no_grad():
        walk = kept.sample_walk()
        assert kept.sample_walk() is walk or len(pool.episodes) > 1
        k = len(walk.states) // 2
        kept.build([walk], [(0, len(walk.states) - 1)])  # keeps its Q-features
        assert walk.spec.episode.instr_id in kept._expert_q
        a = kept.build([walk], [(0, k)]).batch.future
        fresh = OfflineSampler(pool, ModelQSource(qmodel), np.random.default_rng(0), model, enc, max_steps=MAX_STEPS)
        b = fresh.build([trace_walk(walk.spec, expert_chooser, enc, MAX_STEPS)], [(0, k)]).batch.future
    assert k > 0 and walk.spec.episode.instr_id not in fresh._expert_q
    torch.testing.assert_close(a.node_feats, b.node_feats, atol=ATOL, rtol=1e-5)
    torch.testing.assert_close(a.match, b.match, atol=ATOL, rtol=1e-5)


def test_the_kept_expert_walks_are_bounded_and_change_no_batch(pool, models) -> None:
    """A sampler keeping 2 expert walks holds at most 2 (and their Q-features), and builds
    the same batches, from the same seed, as one that keeps every walk."""
    model, qmodel = models
    enc = HashTextEncoder()

    def sampler(cache_walks: int) -> OfflineSampler:
        return OfflineSampler(pool, ModelQSource(qmodel), np.random.default_rng(3), model, enc,
                              max_steps=MAX_STEPS, off_path_prob=0.3, cache_walks=cache_walks)

    small, big = sampler(2), sampler(10_000)
    with torch.no_grad():
        for _ in range(4):
            a, b = small.sample(12), big.sample(12)
            torch.testing.assert_close(a.batch.future.node_feats, b.batch.future.node_feats, atol=ATOL, rtol=1e-5)
            assert a.index == b.index and torch.equal(a.targets.expert_slot, b.targets.expert_slot)
            assert len(small._expert_walks) <= 2 and len(small._expert_q) <= 2
    assert len(big._expert_walks) > 2  # the pool has more episodes than the small cache holds
    with pytest.raises(ValueError, match="cache_walks"):
        sampler(0)


def test_the_expert_cache_hit_rate_counts_repeated_episodes(pool, models) -> None:
    """Every expert walk is looked up once: the misses are the distinct episodes drawn (a cache
    that holds the pool keeps each), the rate resets when taken, None before any lookup."""
    model, qmodel = models
    sampler = OfflineSampler(pool, ModelQSource(qmodel), np.random.default_rng(4), model, HashTextEncoder(),
                             max_steps=MAX_STEPS, off_path_prob=0.0, cache_walks=10_000)
    assert sampler.take_cache_hit_rate() is None
    with torch.no_grad():
        for _ in range(3):
            sampler.sample(24)
    lookups = sampler.cache_lookups
    assert lookups >= 24 // MAX_STEPS * 3 and len(sampler._expert_walks) < lookups  # some episode came twice
    assert sampler.take_cache_hit_rate() == pytest.approx(1.0 - len(sampler._expert_walks) / lookups)
    assert sampler.take_cache_hit_rate() is None
