"""NavQModel: shapes, masking, the fusion rule by hand, baseline / ablation configs, losses."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import torch

from navq_core.constants import ANGLE_DIM, IGNORE_INDEX, NUM_VIEWS, POS_DIM
from navq_core.models.batch import (
    PROGRESS_BINS,
    FutureBatch,
    GraphBatch,
    PanoramaBatch,
    StepBatch,
    StepOutput,
    TextBatch,
)
from navq_core.models.losses import og_loss, progress_bins, progress_loss, room_loss, sap_loss
from navq_core.models.navq import OBJ_MATCH_SCALE_INIT, NavQConfig, NavQModel, fuse_logits

INF = float("inf")
TINY = dict(text_dim=24, view_dim=20, q_dim=16, hidden=32, n_head=4, text_layers=1, pano_layers=1,
            ge_layers=2, le_layers=2, fe_layers=2, max_steps=16, max_text_len=32)


@dataclass
class Sample:
    """One episode's unpadded step inputs (G includes [stop])."""

    text: torch.Tensor  # (T, Dt)
    view_feats: torch.Tensor  # (36, Dv)
    view_angles: torch.Tensor  # (36, ANGLE_DIM)
    cand_views: torch.Tensor  # (C,)
    cand_angles: torch.Tensor  # (C, ANGLE_DIM)
    obj_feats: torch.Tensor  # (O, Dv)
    obj_angles: torch.Tensor  # (O, ANGLE_DIM)
    node_embeds: torch.Tensor  # (G, H)
    visited: torch.Tensor  # (G,)
    step_ids: torch.Tensor  # (G,)
    pos_feats: torch.Tensor  # (G, POS_DIM)
    dist: torch.Tensor  # (G, G)
    cand_slots: torch.Tensor  # (C,)
    q_feats: torch.Tensor  # (G, Dq)


def make_sample(cfg: NavQConfig, n_nodes: int, n_cands: int, n_objs: int, n_text: int, seed: int) -> Sample:
    """A map of n_nodes real nodes (1-2 visited), n_cands candidates on distinct nodes, one visited."""
    g = torch.Generator().manual_seed(seed)
    G = 1 + n_nodes
    visited = torch.zeros(G, dtype=torch.bool)
    n_visited = 1 if n_nodes < 3 else 2
    visited[1 : 1 + n_visited] = True
    step_ids = torch.zeros(G, dtype=torch.long)
    step_ids[1 : 1 + n_visited] = torch.arange(1, 1 + n_visited)
    # Candidates: the previously visited node (slot 2) if any, then unvisited nodes.
    slots = ([2] if n_visited == 2 else []) + list(range(1 + n_visited, G))
    assert len(slots) >= n_cands
    xyz = torch.randn(G, 3, generator=g) * 3
    dist = torch.cdist(xyz, xyz)
    dist[0, :] = dist[:, 0] = 0.0
    return Sample(
        text=torch.randn(n_text, cfg.text_dim, generator=g),
        view_feats=torch.randn(NUM_VIEWS, cfg.view_dim, generator=g),
        view_angles=torch.randn(NUM_VIEWS, ANGLE_DIM, generator=g),
        cand_views=torch.randint(0, NUM_VIEWS, (n_cands,), generator=g),
        cand_angles=torch.randn(n_cands, ANGLE_DIM, generator=g),
        obj_feats=torch.randn(n_objs, cfg.view_dim, generator=g),
        obj_angles=torch.randn(n_objs, ANGLE_DIM, generator=g),
        node_embeds=torch.randn(G, cfg.hidden, generator=g),
        visited=visited,
        step_ids=step_ids,
        pos_feats=torch.randn(G, POS_DIM, generator=g),
        dist=dist,
        cand_slots=torch.tensor(slots[:n_cands], dtype=torch.long),
        q_feats=torch.randn(G, cfg.q_dim, generator=g),
    )


def _pad(xs: list[torch.Tensor], dims: int, fill: str, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack tensors padded on their first `dims` axes with garbage; -> (stacked, (B, n) real mask)."""
    sizes = [max(x.shape[d] for x in xs) for d in range(dims)]
    out = []
    for x in xs:
        shape = (*sizes, *x.shape[dims:])
        if fill == "randn":
            y = torch.randn(shape, generator=g) * 7
        elif fill == "views":
            y = torch.randint(0, NUM_VIEWS, shape, generator=g)
        elif fill == "steps":
            y = torch.randint(0, 5, shape, generator=g)
        else:  # zeros (cand_slots: 0 where padded, by contract) / False
            y = torch.zeros(shape, dtype=x.dtype)
        y = y.to(x.dtype)
        y[tuple(slice(0, n) for n in x.shape[:dims])] = x
        out.append(y)
    mask = torch.zeros(len(xs), sizes[0], dtype=torch.bool)
    for i, x in enumerate(xs):
        mask[i, : x.shape[0]] = True
    return torch.stack(out), mask


def collate(samples: list[Sample], seed: int = 0) -> tuple[TextBatch, PanoramaBatch, GraphBatch, FutureBatch]:
    g = torch.Generator().manual_seed(seed)
    text, text_mask = _pad([s.text for s in samples], 1, "randn", g)
    cand_views, cand_mask = _pad([s.cand_views for s in samples], 1, "views", g)
    obj_feats, obj_mask = _pad([s.obj_feats for s in samples], 1, "randn", g)
    node_embeds, node_mask = _pad([s.node_embeds for s in samples], 1, "randn", g)
    dist, _ = _pad([s.dist for s in samples], 2, "randn", g)
    pano = PanoramaBatch(
        view_feats=torch.stack([s.view_feats for s in samples]),
        view_angles=torch.stack([s.view_angles for s in samples]),
        cand_views=cand_views,
        cand_angles=_pad([s.cand_angles for s in samples], 1, "randn", g)[0],
        cand_mask=cand_mask,
        obj_feats=obj_feats,
        obj_angles=_pad([s.obj_angles for s in samples], 1, "randn", g)[0],
        obj_mask=obj_mask,
    )
    # instruction-match scores, a function of each sample's own features (padding: garbage)
    pano.view_match = pano.view_feats.mean(-1)
    pano.cand_match = pano.cand_angles[..., 0]
    pano.obj_match = obj_feats.mean(-1)
    graph = GraphBatch(
        node_embeds=node_embeds,
        node_mask=node_mask,
        visited=_pad([s.visited for s in samples], 1, "zeros", g)[0],
        step_ids=_pad([s.step_ids for s in samples], 1, "steps", g)[0],
        pos_feats=_pad([s.pos_feats for s in samples], 1, "randn", g)[0],
        dist=dist.abs(),
        cand_slots=_pad([s.cand_slots for s in samples], 1, "zeros", g)[0],
    )
    q_feats = _pad([s.q_feats for s in samples], 1, "randn", g)[0]
    future = FutureBatch(node_feats=q_feats, match=q_feats.mean(-1))
    return TextBatch(text, text_mask), pano, graph, future


def run(model: NavQModel, batch: tuple[TextBatch, PanoramaBatch, GraphBatch, FutureBatch]) -> StepOutput:
    text, pano, graph, future = batch
    tokens = model.encode_panorama(pano)
    return model(StepBatch(model.encode_text(text), text.mask, tokens, pano, graph,
                           future if model.config.uses_future_batch else None))


# (n_nodes, n_cands, n_objs, n_text) of mixed sizes, including no objects at all
SIZES = [(3, 2, 1, 5), (7, 4, 3, 9), (5, 3, 0, 2)]


def make_model(seed: int = 0, **overrides: object) -> NavQModel:
    torch.manual_seed(seed)
    return NavQModel(NavQConfig(**{**TINY, **overrides})).eval()


@pytest.fixture(scope="module")
def navq() -> NavQModel:
    return make_model()


def test_shapes(navq: NavQModel) -> None:
    samples = [make_sample(navq.config, *s, seed=i) for i, s in enumerate(SIZES)]
    out = run(navq, collate(samples))
    B, G, C, O = 3, 8, 4, 3
    assert out.fused.shape == out.global_logits.shape == out.future_logits.shape == (B, G)
    assert out.local_logits.shape == (B, 1 + C)
    assert out.fusion_weights.shape == (B, 3)
    assert out.obj_logits.shape == (B, O)
    assert out.progress_history.shape == out.progress_future.shape == (B, G, PROGRESS_BINS)
    torch.testing.assert_close(out.fusion_weights.sum(1), torch.ones(B))
    assert bool((out.fusion_weights > 0).all())
    tokens = navq.encode_panorama(collate(samples)[1])
    assert navq.node_embedding(tokens).shape == (B, navq.config.hidden)
    assert tokens.views.shape == (B, NUM_VIEWS, navq.config.hidden)


def _real_parts(out: StepOutput, i: int, s: tuple[int, int, int, int]) -> list[torch.Tensor]:
    G, C, O = 1 + s[0], s[1], s[2]
    return [out.fused[i, :G], out.global_logits[i, :G], out.future_logits[i, :G], out.local_logits[i, : 1 + C],
            out.fusion_weights[i], out.obj_logits[i, :O], out.progress_history[i, :G], out.progress_future[i, :G]]


@pytest.mark.parametrize("overrides", [{}, {"floor_emb": True, "room_classes": 5}])
def test_padding_does_not_change_real_outputs(navq: NavQModel, overrides: dict) -> None:
    navq = make_model(**overrides) if overrides else navq
    samples = [make_sample(navq.config, *s, seed=i) for i, s in enumerate(SIZES)]
    batched = run(navq, collate(samples, seed=1))
    for i, s in enumerate(SIZES):
        alone = run(navq, collate([samples[i]]))
        for a, b in zip(_real_parts(alone, 0, s), _real_parts(batched, i, s)):
            torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)
    # The padding garbage itself may differ: a second draw of it changes nothing either.
    again = run(navq, collate(samples, seed=2))
    for a, b in zip(_real_parts(again, 0, SIZES[0]), _real_parts(batched, 0, SIZES[0])):
        torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)


def test_masked_slots_are_minus_inf(navq: NavQModel) -> None:
    samples = [make_sample(navq.config, *s, seed=i) for i, s in enumerate(SIZES)]
    _, pano, graph, _ = batch = collate(samples)
    out = run(navq, batch)
    blocked = graph.visited | ~graph.node_mask
    for logits in (out.fused, out.global_logits, out.future_logits):
        assert bool(torch.isneginf(logits[blocked]).all())
        assert bool(torch.isfinite(logits[~blocked]).all())  # stop and unvisited real nodes
        assert bool(torch.isfinite(logits[:, 0]).all())
    assert bool(torch.isneginf(out.local_logits[:, 1:][~pano.cand_mask]).all())
    assert bool(torch.isfinite(out.local_logits[:, 1:][pano.cand_mask]).all())
    assert bool(torch.isfinite(out.local_logits[:, 0]).all())
    assert bool(torch.isneginf(out.obj_logits[~pano.obj_mask]).all())
    assert bool(torch.isfinite(out.obj_logits[pano.obj_mask]).all())


def test_step_fused_is_fuse_of_its_gated_branches(navq: NavQModel) -> None:
    samples = [make_sample(navq.config, *s, seed=i) for i, s in enumerate(SIZES)]
    _, pano, graph, _ = batch = collate(samples)
    out = run(navq, batch)
    w = out.fusion_weights
    allowed = (graph.node_mask & ~graph.visited).index_fill(1, torch.tensor([0]), True)
    cand_visited = graph.visited.gather(1, graph.cand_slots) & pano.cand_mask
    again = fuse_logits(out.global_logits / w[:, :1], out.local_logits / w[:, 1:2], out.future_logits / w[:, 2:],
                        w, graph.cand_slots, cand_visited, pano.cand_mask, allowed)
    torch.testing.assert_close(again, out.fused)


def test_fusion_rule_by_hand() -> None:
    """Sample 0: stop, visited 1 (current) and 2, unvisited 3 (neighbour) and 4 (not), pad 5.

    Candidates: c0 -> slot 3 (unvisited), c1 -> slot 2 (visited), c2 padding (local -inf).
    Sample 1: visited 1, unvisited 2-5, c0 -> 2, c1 -> 5, c2 padding (local 100): bw = 0.
    """
    global_logits = torch.tensor([[1.0, 5.0, 6.0, 2.0, 3.0, 7.0], [2.0, 0.0, 1.0, 1.0, 1.0, 1.0]])
    local_logits = torch.tensor([[0.5, 4.0, -2.0, -INF], [1.0, 3.0, 5.0, 100.0]])
    future_logits = torch.tensor([[0.2, 1.0, 1.0, 1.5, -1.0, 3.0], [9.0, 9.0, 9.0, 9.0, 9.0, 9.0]])
    weights = torch.tensor([[0.5, 0.3, 0.2], [0.5, 0.5, 0.0]])
    cand_slots = torch.tensor([[3, 2, 0], [2, 5, 0]])
    cand_mask = torch.tensor([[True, True, False], [True, True, False]])
    cand_visited = torch.tensor([[False, True, False], [False, False, False]])
    allowed = torch.tensor([[True, False, False, True, True, False], [True, False, True, True, True, True]])
    fused = fuse_logits(global_logits, local_logits, future_logits, weights, cand_slots, cand_visited,
                        cand_mask, allowed)
    expected = torch.tensor([
        # stop: .5*1 + .3*.5 + .2*.2; slot 3: .5*2 + .3*4 + .2*1.5; slot 4 (bw = c1's -2): .5*3 + .3*-2 + .2*-1
        [0.69, -INF, -INF, 2.5, 0.7, -INF],
        # stop: .5*2 + .5*1; slot 2: .5*1 + .5*3; slots 3, 4 get bw = 0; slot 5: .5*1 + .5*5
        [1.5, -INF, 2.0, 0.5, 0.5, 3.0],
    ])
    torch.testing.assert_close(fused, expected)
    # The history-only baseline: no future logits, DUET's two-way gate.
    base = fuse_logits(global_logits[:1], local_logits[:1], None, torch.tensor([[0.6, 0.4, 0.0]]),
                       cand_slots[:1], cand_visited[:1], cand_mask[:1], allowed[:1])
    # stop: .6*1 + .4*.5; slot 3: .6*2 + .4*4; slot 4: .6*3 + .4*-2
    torch.testing.assert_close(base, torch.tensor([[0.8, -INF, -INF, 2.8, 1.0, -INF]]))


def test_fusion_gradients_are_finite_with_inf_inputs() -> None:
    local_logits = torch.tensor([[0.5, 4.0, -INF]], requires_grad=True)
    global_logits = torch.tensor([[1.0, -INF, 2.0, 3.0]], requires_grad=True)
    weights = torch.tensor([[0.5, 0.5, 0.0]], requires_grad=True)
    fused = fuse_logits(global_logits, local_logits, None, weights, torch.tensor([[2, 0]]),
                        torch.tensor([[False, False]]), torch.tensor([[True, False]]),
                        torch.tensor([[True, False, True, True]]))
    sap_loss(fused, torch.tensor([2])).backward()
    for t in (local_logits, global_logits, weights):
        assert bool(torch.isfinite(t.grad).all())


def test_baseline_has_no_future_branch() -> None:
    model = make_model(future=False)
    assert model.fe is None and model.heads.future_sap is None
    assert model.param_counts()["FE"] == 0
    out = run(model, collate([make_sample(model.config, *s, seed=i) for i, s in enumerate(SIZES)]))
    assert out.future_logits is None and out.progress_future is None
    assert bool((out.fusion_weights[:, 2] == 0).all())
    torch.testing.assert_close(out.fusion_weights.sum(1), torch.ones(len(SIZES)))


def test_future_batch_checked() -> None:
    """future=None is the history-only step (below); a FutureBatch that does not fit the map is refused."""
    model = make_model()
    text, pano, graph, future = collate([make_sample(model.config, *SIZES[0], seed=0)])
    with pytest.raises(ValueError, match="FutureBatch"):
        model(StepBatch(model.encode_text(text), text.mask, model.encode_panorama(pano), pano, graph,
                        FutureBatch(future.node_feats[:, :-1], future.match[:, :-1])))
    base = make_model(future=False)
    with pytest.raises(ValueError, match="no future branch"):
        base(StepBatch(base.encode_text(text), text.mask, base.encode_panorama(pano), pano, graph, future))


def test_q_into_ge_uses_q_features() -> None:
    model = make_model(future=False, q_into_ge=True)
    assert model.fe is None
    samples = [make_sample(model.config, *s, seed=i) for i, s in enumerate(SIZES)]
    batch = collate(samples)
    out = run(model, batch)
    batch[3].node_feats[0, 3] += 1.0  # an unvisited node's Q-feature
    changed = run(model, batch)
    assert not torch.allclose(out.global_logits[0, 3], changed.global_logits[0, 3])
    with pytest.raises(ValueError, match="q_into_ge"):
        NavQConfig(future=True, q_into_ge=True)


def _losses(out: StepOutput, graph: GraphBatch, pano: PanoramaBatch) -> torch.Tensor:
    allowed = graph.node_mask & ~graph.visited
    target = torch.where(allowed.any(1), allowed.float().argmax(1), torch.zeros_like(allowed[:, 0], dtype=torch.long))
    loss = sap_loss(out.fused, target) + sap_loss(out.global_logits, target)
    loss = loss + sap_loss(out.local_logits, torch.ones(len(target), dtype=torch.long))
    has_obj = pano.obj_mask.any(1)
    loss = loss + og_loss(out.obj_logits, torch.where(has_obj, 0, IGNORE_INDEX))
    if out.future_logits is not None:
        loss = loss + sap_loss(out.future_logits, target)
    ratio = torch.rand(graph.node_mask.shape)
    for progress in (out.progress_history, out.progress_future):
        if progress is not None:
            loss = loss + progress_loss(progress, ratio, allowed)
    if out.room_logits is not None:
        rooms = torch.randint(out.room_logits.shape[-1], graph.node_mask.shape).masked_fill(~graph.node_mask, IGNORE_INDEX)
        loss = loss + room_loss(out.room_logits, rooms)
    return loss


@pytest.mark.parametrize("overrides", [{}, {"future": False}, {"future": False, "q_into_ge": True}, {"obj_match_logit": True},
                                       {"floor_emb": True, "room_classes": 5}])
def test_gradients_reach_every_parameter(overrides: dict[str, bool]) -> None:
    model = make_model(**overrides).train()
    _, pano, graph, _ = batch = collate([make_sample(model.config, *s, seed=i) for i, s in enumerate(SIZES)])
    out = run(model, batch)
    loss = _losses(out, graph, pano)
    if model.config.future:  # the fallback gate is trained by history-only batches
        text, pano_b, graph_b, _ = batch
        hist = model(StepBatch(model.encode_text(text), text.mask, model.encode_panorama(pano_b), pano_b, graph_b, None))
        loss = loss + _losses(hist, graph, pano)
    loss.backward()
    missing = [name for name, p in model.named_parameters() if p.grad is None]
    assert not missing, f"no gradient for {missing}"
    assert all(bool(torch.isfinite(p.grad).all()) for p in model.parameters())


def test_param_counts_cover_the_model() -> None:
    for overrides in ({}, {"future": False}, {"future": False, "q_into_ge": True}):
        model = make_model(**overrides)
        counts = model.param_counts()
        assert set(counts) == {"PE", "TE", "GE", "FE", "LE", "heads"}
        assert sum(counts.values()) == sum(p.numel() for p in model.parameters())
    full, base = make_model().param_counts(), make_model(future=False).param_counts()
    assert full["GE"] == base["GE"] and full["LE"] == base["LE"] and full["FE"] > full["GE"]  # FE adds q projection


def test_text_too_long_is_rejected(navq: NavQModel) -> None:
    tokens = torch.randn(1, navq.config.max_text_len + 1, navq.config.text_dim)
    with pytest.raises(AssertionError, match="max_text_len"):
        navq.encode_text(TextBatch(tokens, torch.ones(tokens.shape[:2], dtype=torch.bool)))


def test_sap_loss_ignores_finished_episodes() -> None:
    logits = torch.tensor([[0.0, math.log(3.0), -INF], [5.0, -INF, 1.0]], requires_grad=True)
    loss = sap_loss(logits, torch.tensor([1, IGNORE_INDEX]))
    torch.testing.assert_close(loss, torch.tensor(-math.log(0.75)))
    loss.backward()
    assert bool((logits.grad[1] == 0).all())
    empty = sap_loss(logits, torch.tensor([IGNORE_INDEX, IGNORE_INDEX]))
    assert float(empty.detach()) == 0.0
    with pytest.raises(ValueError, match="masked"):
        sap_loss(logits, torch.tensor([2, IGNORE_INDEX]))


def test_og_loss_with_padding_and_no_objects() -> None:
    logits = torch.tensor([[2.0, 2.0, -INF], [-INF, -INF, -INF]], requires_grad=True)
    loss = og_loss(logits, torch.tensor([0, IGNORE_INDEX]))
    torch.testing.assert_close(loss, torch.tensor(math.log(2.0)))
    loss.backward()
    assert bool(torch.isfinite(logits.grad).all())


def test_progress_bins_and_loss() -> None:
    ratio = torch.tensor([-0.1, 0.0, 0.19, 0.2, 0.5, 0.99, 1.0, 1.7])
    assert progress_bins(ratio).tolist() == [0, 0, 0, 1, 2, 4, 4, 4]
    logits = torch.zeros(1, 3, PROGRESS_BINS)
    logits[0, 0, 2] = 10.0
    loss = progress_loss(logits, torch.tensor([[0.5, 0.0, 0.9]]), torch.tensor([[True, False, False]]))
    assert float(loss) < 1e-3  # only slot 0 counts, and it is right


def test_history_only_step_skips_the_future_branch() -> None:
    model = make_model().eval()
    text, pano, graph, future = collate([make_sample(model.config, *s, seed=i) for i, s in enumerate(SIZES)])
    text_embeds, tokens = model.encode_text(text), model.encode_panorama(pano)
    out = model(StepBatch(text_embeds, text.mask, tokens, pano, graph, None))
    assert out.future_logits is None and out.progress_future is None
    assert torch.allclose(out.fusion_weights[:, 2], torch.zeros(len(SIZES)))
    assert torch.allclose(out.fusion_weights.sum(1), torch.ones(len(SIZES)))
    # forward is its documented parts: the history branch, no FE, the history gate
    batch = StepBatch(text_embeds, text.mask, tokens, pano, graph, None)
    assert model.future_branch(batch) is None
    torch.testing.assert_close(model.predict(batch, *model.history_branch(batch), None).fused, out.fused, rtol=0, atol=0)
    with pytest.raises(ValueError, match="FutureBatch"):
        model(StepBatch(text_embeds, text.mask, tokens, pano, graph, FutureBatch(future.node_feats[:, :1], future.match[:, :1])))


def test_instruction_match_changes_the_decision_inputs() -> None:
    model = make_model().eval()
    text, pano, graph, future = collate([make_sample(model.config, *s, seed=i) for i, s in enumerate(SIZES)])
    out = run(model, (text, pano, graph, future))
    pano.view_match, pano.cand_match = pano.view_match + 1.0, pano.cand_match + 1.0
    future.match = future.match + 1.0
    changed = run(model, (text, pano, graph, future))
    assert not torch.equal(out.local_logits[0, 1:3], changed.local_logits[0, 1:3])  # small at init, never zero
    finite = torch.isfinite(out.future_logits)
    assert not torch.equal(out.future_logits[finite], changed.future_logits[finite])


def test_obj_match_logit_adds_the_scaled_match() -> None:
    """obj_match_logit: the object logits move by obj_match_scale * (change of obj_match); padding stays -inf."""
    model = make_model(obj_match_logit=True).eval()
    text, pano, graph, future = collate([make_sample(model.config, *s, seed=i) for i, s in enumerate(SIZES)])
    out = run(model, (text, pano, graph, future))
    pano.obj_match = pano.obj_match + 0.1
    moved = run(model, (text, pano, graph, future))
    real = pano.obj_mask
    torch.testing.assert_close(moved.obj_logits[real] - out.obj_logits[real], torch.full_like(out.obj_logits[real], 0.1 * OBJ_MATCH_SCALE_INIT),
                               atol=1e-4, rtol=0)
    assert bool(torch.isinf(moved.obj_logits[~real]).all())
    # an older checkpoint's config has no such key: off, the same parameters as before
    assert make_model().heads.obj_match_scale is None


def test_feat_dropout_drops_observation_features_only_in_training() -> None:
    """feat_dropout zeroes raw view / object features in training; in eval mode the model is
    the same function as without it; the instruction-match cues are never dropped."""
    plain, dropped = make_model(), make_model(feat_dropout=0.4)
    batch = collate([make_sample(plain.config, *s, seed=i) for i, s in enumerate(SIZES)])
    torch.testing.assert_close(run(dropped, batch).fused, run(plain, batch).fused)

    pano = batch[1]
    dropped.pano_encoder.feat_drop.train()
    torch.manual_seed(0)
    kept = dropped.pano_encoder.feat_drop(pano.view_feats) != 0
    share = 1.0 - kept.float().mean().item()
    assert 0.3 < share < 0.5, share  # ~0.4 of the entries (B x 36 x 384 draws)
    seen: list[torch.Tensor] = []
    matches: list[torch.Tensor] = []
    hook = dropped.pano_encoder.view_proj.register_forward_hook(lambda m, inp, out: seen.append(inp[0]))
    match_hook = dropped.pano_encoder.match_emb.register_forward_hook(lambda m, inp, out: matches.append(inp[0]))
    dropped.train()
    run(dropped, batch)
    hook.remove()
    match_hook.remove()
    assert [torch.equal(m, x) for m, x in zip(matches, (pano.cand_match, pano.view_match, pano.obj_match))] == [True] * 3
    assert any(bool((x == 0).float().mean() > 0.3) for x in seen)  # the projection saw dropped features
    assert not bool((pano.view_feats == 0).any())  # the batch itself is untouched
    with pytest.raises(ValueError, match="feat_dropout"):
        NavQConfig(**{**TINY, "feat_dropout": 1.0})


def test_checkpoints_from_before_a_field_was_added_still_load(tmp_path) -> None:
    """A config key listed in NavQConfig.ADDED_LATER may be missing (its default is the old
    behaviour); any other missing key is still a clear error."""
    from navq_core.checkpoints import load_agent, save_agent
    from navq_core.errors import NavqInputError

    path = save_agent(tmp_path / "a.pt", make_model(), encoder="hash", observation_space="text:hash-384", q_source="none")
    raw = torch.load(path, weights_only=True)
    del raw["config"]["obj_match_logit"]
    torch.save(raw, tmp_path / "old.pt")
    assert load_agent(tmp_path / "old.pt").model.config.obj_match_logit is False
    del raw["config"]["hidden"]
    torch.save(raw, tmp_path / "older.pt")
    with pytest.raises(NavqInputError, match=r"older\.pt.*missing keys \['hidden'\]"):
        load_agent(tmp_path / "older.pt")


def test_relative_floors_are_the_nodes_storeys_above_the_start() -> None:
    """floor_emb's floor index, from the position features, equals rounding the true height
    differences (node - start) to storeys (brute force from the map's positions)."""
    import numpy as np

    from navq_core.agent.topo_map import TopoMap
    from navq_core.models.batch import GraphBatch
    from navq_core.models.navq import MAX_FLOOR_DELTA, STOREY_M, relative_floors

    z = {"s": 0.0, "a": 0.4, "b": 3.1, "c": 6.3, "d": 9.5, "e": -2.8}  # start, same floor, +1, +2, +3 (clipped), -1
    xy = {n: np.array([4.0 * k, 1.0 * k]) for k, n in enumerate(z)}
    tmap = TopoMap()
    tmap.visit("s", np.array([*xy["s"], z["s"]]), 1, None, None)
    tmap.visit("a", np.array([*xy["a"], z["a"]]), 2, None, None)  # the agent now stands at "a"
    for n in ("b", "c", "d", "e"):
        tmap.see_candidate("a", n, np.array([*xy[n], z[n]]), 5.0, 0.0)
    tmap.graph.add_edge("s", "a", length=4.0)
    metric, hops = tmap.distances()
    pos = torch.as_tensor(tmap.pos_feats("a", 0.3, metric, hops))[None]
    g = pos.shape[1]
    graph = GraphBatch(torch.zeros(1, g, 8), torch.ones(1, g, dtype=torch.bool), torch.as_tensor(tmap.visited_mask())[None],
                       torch.as_tensor(tmap.step_ids())[None], pos, torch.zeros(1, g, g), torch.zeros(1, 0, dtype=torch.long))
    got = relative_floors(graph)[0].tolist()
    slots = [""] + [n.node_id for n in tmap.nodes]
    want = [MAX_FLOOR_DELTA] + [int(np.clip(round((z[n] - z["s"]) / STOREY_M), -MAX_FLOOR_DELTA, MAX_FLOOR_DELTA)) + MAX_FLOOR_DELTA
                                for n in slots[1:]]
    assert got == want == [2, 2, 2, 3, 4, 4, 1]
    model = NavQModel(NavQConfig(hidden=32, n_head=2, floor_emb=True))
    assert model.ge.floor_emb is not None and model.fe.floor_emb is not None
    assert NavQModel(NavQConfig(hidden=32, n_head=2)).ge.floor_emb is None
