"""The Q-model: shapes, block-causal masking, padding, incremental == full, checkpoints."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from navq_core.constants import NUM_HEADINGS, NUM_VIEWS
from navq_core.errors import NavqInputError
from navq_core.models.qmodel import (
    MOVE_ANGLE_DIM,
    NUM_SLOTS,
    QModel,
    QModelConfig,
    QModelSession,
    QTrajectory,
    collate,
    param_counts,
    pool_headings,
    predict_batch,
    token_layout,
)
from navq_core.checkpoints import QMODEL_KIND, Checkpoint, load_checkpoint, load_qmodel, save_checkpoint

IN_DIM, Q_DIM = 16, 8
CFG = QModelConfig(in_dim=IN_DIM, q_dim=Q_DIM, d_model=32, n_layer=2, n_head=4, dropout=0.1, max_nodes=16)
ATOL = 1e-5
CPU = torch.device("cpu")


def _model(cfg: QModelConfig = CFG, seed: int = 0) -> QModel:
    torch.manual_seed(seed)
    return QModel(cfg).eval()


def _traj(rng: np.random.Generator, T: int, C: int) -> QTrajectory:
    return QTrajectory(rng.normal(size=(T, NUM_VIEWS, IN_DIM)).astype(np.float32),
                       rng.normal(size=(T - 1, MOVE_ANGLE_DIM)).astype(np.float32),
                       rng.normal(size=(C, MOVE_ANGLE_DIM)).astype(np.float32))


def _batch(trajs: list[QTrajectory]):
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return collate([pool_headings(as_t(t.views)) for t in trajs], [as_t(t.moves) for t in trajs],
                   [as_t(t.cand_angles) for t in trajs], CPU)


def test_pool_headings_averages_the_elevation_rows():
    views = torch.arange(NUM_VIEWS, dtype=torch.float32)[:, None].repeat(1, 2)  # view k holds k
    pooled = pool_headings(views)
    assert pooled.shape == (NUM_HEADINGS, 2)
    for col in range(NUM_HEADINGS):  # views col, 12 + col, 24 + col
        assert pooled[col, 0] == pytest.approx(col + NUM_HEADINGS)


def test_shapes_and_sequence_length():
    rng = np.random.default_rng(0)
    trajs = [_traj(rng, 1, 3), _traj(rng, 4, 2), _traj(rng, 6, 5)]
    batch = _batch(trajs)
    out = _model()(batch)
    assert out.q.shape == (3, 5, Q_DIM) and out.recon is None
    _, _, valid = token_layout(batch.node_mask, batch.cand_mask)
    assert valid.shape == (3, NUM_SLOTS * 6 + 5)
    assert valid.sum(dim=1).tolist() == [13 * T - 1 + C for T, C in ((1, 3), (4, 2), (6, 5))]
    masked = dataclasses.replace(batch, mae_mask=torch.zeros(3, 6, NUM_HEADINGS, dtype=torch.bool))
    assert _model()(masked).recon.shape == (3, 6, NUM_HEADINGS, IN_DIM)


def test_padding_does_not_change_results():
    rng = np.random.default_rng(1)
    model = _model()
    target = _traj(rng, 3, 2)
    alone = model(_batch([target])).q[0]
    padded = model(_batch([_traj(rng, 7, 6), target, _traj(rng, 1, 1)])).q[1, :2]
    torch.testing.assert_close(padded, alone, atol=ATOL, rtol=0)


def test_a_candidate_does_not_depend_on_the_others():
    rng = np.random.default_rng(2)
    model = _model()
    t = _traj(rng, 4, 5)
    full = model(_batch([t])).q[0]
    alone = model(_batch([dataclasses.replace(t, cand_angles=t.cand_angles[3:4])])).q[0, 0]
    torch.testing.assert_close(alone, full[3], atol=ATOL, rtol=0)
    perm = [4, 2, 0, 1, 3]
    permuted = model(_batch([dataclasses.replace(t, cand_angles=t.cand_angles[perm])])).q[0]
    torch.testing.assert_close(permuted, full[perm], atol=ATOL, rtol=0)


def test_every_part_of_the_trajectory_reaches_the_candidates():
    """Guards against an over-restrictive mask: the first node, a move and the last node all matter."""
    rng = np.random.default_rng(3)
    model = _model()
    t = _traj(rng, 3, 2)
    base = model(_batch([t])).q
    first = t.views.copy()
    first[0] = rng.normal(size=first[0].shape)
    last = t.views.copy()
    last[-1, 5] = rng.normal(size=IN_DIM)
    moves = t.moves.copy()
    moves[0] = rng.normal(size=MOVE_ANGLE_DIM)
    for changed in (dataclasses.replace(t, views=first), dataclasses.replace(t, views=last),
                    dataclasses.replace(t, moves=moves)):
        # a masked-out input would leave q unchanged to float rounding (~1e-8); at init the
        # effect of any one input is small but far above that
        assert (model(_batch([changed])).q - base).abs().max() > 1e-6


def test_mae_mask_hides_the_masked_inputs():
    rng = np.random.default_rng(4)
    model = _model()
    t = _traj(rng, 3, 2)
    mask = torch.zeros(1, 3, NUM_HEADINGS, dtype=torch.bool)
    mask[0, 1, :4] = True  # views of columns 0-3 of node 1 (rows 0, 1, 2 all pool into them)
    changed = t.views.copy()
    changed[1, [0, 12, 25]] += 5.0  # columns 0, 0, 1
    out_a = model(dataclasses.replace(_batch([t]), mae_mask=mask))
    out_b = model(dataclasses.replace(_batch([dataclasses.replace(t, views=changed)]), mae_mask=mask))
    torch.testing.assert_close(out_a.q, out_b.q, atol=ATOL, rtol=0)
    torch.testing.assert_close(out_a.recon, out_b.recon, atol=ATOL, rtol=0)


@pytest.mark.parametrize("seed", range(4))
def test_incremental_equals_full_forward(seed: int):
    rng = np.random.default_rng(10 + seed)
    model = _model(seed=seed)  # dropout 0.1 in the config: eval mode must switch it off
    T = int(rng.integers(1, 9))
    t = _traj(rng, T, 1)
    session = QModelSession(model)
    for step in range(T):
        session.add_node(t.views[step], None if step == 0 else t.moves[step - 1])
        cands = rng.normal(size=(int(rng.integers(1, 6)), MOVE_ANGLE_DIM)).astype(np.float32)
        prefix = QTrajectory(t.views[:step + 1], t.moves[:step], cands)
        torch.testing.assert_close(session.predict(cands), predict_batch(model, [prefix])[0], atol=ATOL, rtol=0)
    assert session.num_nodes == T
    session.reset()
    session.add_node(t.views[0], None)
    assert session.num_nodes == 1


@pytest.mark.parametrize("seed", range(3))
def test_one_pass_step_equals_add_node_then_predict(seed: int):
    """session.step (node and candidate tokens in one pass) == add_node + predict, and the
    caches stay equal (the next steps agree too); a node without candidates works."""
    rng = np.random.default_rng(20 + seed)
    model = _model(seed=seed)
    T = int(rng.integers(2, 8))
    t = _traj(rng, T, 1)
    two, one = QModelSession(model), QModelSession(model)
    for step in range(T):
        move = None if step == 0 else t.moves[step - 1]
        cands = rng.normal(size=(int(rng.integers(0, 6)) if step else 3, MOVE_ANGLE_DIM)).astype(np.float32)
        two.add_node(t.views[step], move)
        expected = two.predict(cands) if len(cands) else torch.zeros(0, Q_DIM)
        got = one.step(t.views[step], move, cands)
        assert got.shape == (len(cands), Q_DIM)
        torch.testing.assert_close(got, expected, atol=ATOL, rtol=0)
    assert one.num_nodes == two.num_nodes == T
    for (k1, v1), (k2, v2) in zip(one._cache, two._cache):
        torch.testing.assert_close(k1, k2, atol=ATOL, rtol=0)
        torch.testing.assert_close(v1, v2, atol=ATOL, rtol=0)


def test_predict_batch_zeroes_padding_and_matches_single_episodes():
    rng = np.random.default_rng(5)
    model = _model()
    trajs = [_traj(rng, 2, 1), _traj(rng, 5, 4)]
    q = predict_batch(model, trajs)
    assert q.shape == (2, 4, Q_DIM)
    assert bool((q[0, 1:] == 0).all())
    torch.testing.assert_close(q[0, :1], predict_batch(model, trajs[:1])[0], atol=ATOL, rtol=0)


def test_session_rejects_misuse():
    rng = np.random.default_rng(6)
    model = _model()
    t = _traj(rng, 2, 1)
    session = QModelSession(model)
    with pytest.raises(ValueError, match="add a node first"):
        session.predict(t.cand_angles)
    with pytest.raises(ValueError, match="first node"):
        session.add_node(t.views[0], t.moves[0])
    session.add_node(t.views[0], None)
    with pytest.raises(ValueError, match="first node"):
        session.add_node(t.views[1], None)
    model.train()
    with pytest.raises(AssertionError, match="eval"):
        session.predict(t.cand_angles)
    model.eval()
    small = QModelSession(_model(dataclasses.replace(CFG, max_nodes=2)))
    small.add_node(t.views[0], None)
    small.add_node(t.views[1], t.moves[0])
    with pytest.raises(ValueError, match="max_nodes"):
        small.add_node(t.views[1], t.moves[0])


def test_config_validation():
    with pytest.raises(ValueError, match="multiple of n_head"):
        QModelConfig(d_model=30, n_head=4)
    with pytest.raises(ValueError, match="in_dim"):
        QModelConfig(in_dim=0)


def test_param_counts():
    counts = param_counts(_model())
    assert counts["total"] == sum(v for k, v in counts.items() if k != "total")
    assert set(counts) == {"embed", "blocks", "ln_f", "q_head", "mae_head", "total"}
    # the paper's size (CLIP 512-d, hidden 768, 4 layers) lands near its 30.5 M Q-model parameters
    paper = QModel(QModelConfig(in_dim=512, q_dim=512, d_model=768, n_layer=4, n_head=12))
    assert 29e6 < param_counts(paper)["total"] < 32e6


# ----------------------------------------------------------------------------- checkpoints
def _save(path, model: QModel, kind: str = QMODEL_KIND, config: dict | None = None) -> None:
    save_checkpoint(path, Checkpoint(kind=kind, config=config or dataclasses.asdict(model.config), model=model.state_dict()))


def test_checkpoint_round_trip(tmp_path):
    model = _model(seed=3)
    path = tmp_path / "q.pt"
    _save(path, model)
    loaded = load_qmodel(path)
    assert loaded.config == model.config and not loaded.training
    batch = _batch([_traj(np.random.default_rng(0), 3, 2)])
    torch.testing.assert_close(loaded(batch).q, model(batch).q)
    assert load_checkpoint(path, QMODEL_KIND).iter == 0


def test_mismatched_checkpoints_give_clear_errors(tmp_path):
    model = _model()
    wrong_dim = tmp_path / "wrong_dim.pt"  # weights of d_model 32 under a config saying 64
    _save(wrong_dim, model, config={**dataclasses.asdict(CFG), "d_model": 64})
    with pytest.raises(NavqInputError, match=r"wrong_dim\.pt.*shape mismatch"):
        load_qmodel(wrong_dim)
    agent = tmp_path / "agent.pt"
    _save(agent, model, kind="navq")
    with pytest.raises(NavqInputError, match=r"agent\.pt.*'navq' checkpoint, expected a 'qmodel'"):
        load_qmodel(agent)
    old = tmp_path / "old.pt"
    config = dataclasses.asdict(CFG)
    del config["heading_embed"]
    _save(old, model, config=config)
    with pytest.raises(NavqInputError, match=r"old\.pt.*missing keys \['heading_embed'\]"):
        load_qmodel(old)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(NavqInputError, match=r"garbage\.pt.*not a readable"):
        load_qmodel(garbage)
    with pytest.raises(NavqInputError, match="not found"):
        load_qmodel(tmp_path / "absent.pt")


def test_predict_every_step_equals_the_session():
    """One forward over whole trajectories (each step's candidates at its own stage) == the
    session's step at every node, for a batch of trajectories of different lengths."""
    from navq_core.models.qmodel import QWalk, predict_every_step

    rng = np.random.default_rng(30)
    model = _model()
    walks, expected = [], []
    for T in (1, 5, 3):
        t = _traj(rng, T, 1)
        cands = [rng.normal(size=(int(rng.integers(0, 5)) if k else 2, MOVE_ANGLE_DIM)).astype(np.float32) for k in range(T)]
        session = QModelSession(model)
        expected.append([session.step(t.views[k], None if k == 0 else t.moves[k - 1], cands[k]) for k in range(T)])
        walks.append(QWalk(t.views, t.moves, cands))
    got = predict_every_step(model, walks)
    assert [len(g) for g in got] == [1, 5, 3]
    for g_walk, e_walk in zip(got, expected):
        for g, e in zip(g_walk, e_walk):
            assert g.shape == e.shape
            torch.testing.assert_close(g, e, atol=ATOL, rtol=0)
