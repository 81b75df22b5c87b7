"""Stage 1: random-walk data, configs and overrides, a tiny training run, resume, DDP."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import logging
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from navq_core.encoders import make_text_encoder
from navq_core.errors import NavqInputError
from navq_core.features import SceneFeatures, encode_scene
from navq_core.graph.geometry import angle_features, view_index
from navq_core.graph.navgraph import NavGraph
from navq_core.qgt.shortest_path import q_features
from navq_core.synth import generate_house
from navq_core.checkpoints import load_checkpoint, load_qmodel
from navq_core.models.losses import rank_loss
from navq_core.train.qmodel_data import QModelDataset, build_scene_data
from navq_core.train.stage1 import (
    PLOT_FILE,
    Stage1Config,
    Stage1Trainer,
    load_config,
    plot_metrics,
    read_metrics,
    score,
    train_qmodel,
)
from navq_core.train.trainer import METRICS_FILE

REPO = Path(__file__).resolve().parents[2]
CPU = torch.device("cpu")
HASH_DIM = 64
GAMMA = 0.5


@pytest.fixture(scope="module")
def scenes() -> list[tuple[NavGraph, SceneFeatures]]:
    enc = make_text_encoder(f"hash:{HASH_DIM}")
    return [(h.graph, encode_scene(h.scene, enc)) for h in map(generate_house, range(3))]


def _tiny(tmp_path: Path, *overrides: str) -> Stage1Config:
    """A config that trains in seconds on a few houses with the hash encoder."""
    return load_config(None, _tiny_overrides(tmp_path, *overrides))


def _tiny_overrides(tmp_path: Path, *overrides: str) -> list[str]:
    return [
        f"encoder=hash:{HASH_DIM}", f"model.in_dim={HASH_DIM}", f"model.q_dim={HASH_DIM}", "model.d_model=32",
        "model.n_head=2", "model.n_layer=2", "model.dropout=0.0", "data.train_seeds=(0, 4)",
        "data.val_seeds=(100000, 100002)", "data.max_len=6", "data.val_samples=64", "batch_size=16",
        "mae_iters=4", "iters=8", "eval_every=4", "warmup_iters=2", "lr=3e-3", f"out_dir={tmp_path / 'run'}",
        f"cache_dir={tmp_path / 'cache'}", *overrides]


# ----------------------------------------------------------------------------- data
def test_random_walks_follow_the_paper(scenes):
    data = QModelDataset(build_scene_data(scenes, GAMMA), max_len=8)
    rng = np.random.default_rng(0)
    lengths = set()
    for _ in range(200):
        s = data.sample(rng)
        graph, feats = scenes[s.scene]
        ids = [graph.ids[i] for i in s.nodes]
        lengths.add(len(ids))
        assert 1 <= len(ids) <= 8 and len(set(ids)) == len(ids), "walks visit distinct nodes"
        scene = data.scenes[s.scene]
        for k, (a, b) in enumerate(zip(ids, ids[1:])):
            assert graph.has_edge(a, b)
            assert scene.edge_dst[s.moves[k]] == s.nodes[k + 1]
            np.testing.assert_allclose(scene.edge_angles[s.moves[k]], angle_features(*graph.heading_elevation(a, b)), atol=1e-6)
        assert sorted(graph.ids[d] for d in scene.edge_dst[s.cands]) == graph.neighbors(ids[-1])
    assert len(lengths) > 4, "lengths are drawn at random"


def test_targets_and_baselines_are_those_of_the_last_edge(scenes):
    data = QModelDataset(build_scene_data(scenes, GAMMA), max_len=5)
    rng = np.random.default_rng(1)
    samples = [data.sample(rng) for _ in range(6)]
    batch = data.collate(samples, CPU)
    for b, s in enumerate(samples):
        graph, feats = scenes[s.scene]
        gt = q_features(graph, feats.descriptors, GAMMA).as_dict(graph)
        last = graph.ids[s.nodes[-1]]
        for j, row in enumerate(s.cands):
            cand = graph.ids[data.scenes[s.scene].edge_dst[row]]
            np.testing.assert_allclose(batch.target[b, j].numpy(), gt[(last, cand)], atol=1e-6)
            np.testing.assert_allclose(batch.cand_descriptor[b, j].numpy(), feats.descriptor(cand), atol=1e-6)
            column = view_index(*graph.heading_elevation(last, cand)) % 12  # the observed baseline: the view toward it
            np.testing.assert_allclose(batch.cand_observed[b, j].numpy(), feats.view(last).reshape(3, 12, -1).mean(0)[column], atol=1e-6)
        assert not batch.cand_observed[b, len(s.cands):].any(), "padded candidates stay zero"
        assert int(batch.inputs.node_mask[b].sum()) == len(s.nodes)
        np.testing.assert_allclose(batch.inputs.views[b, 0].numpy(), feats.view(graph.ids[s.nodes[0]]).reshape(3, 12, -1).mean(0), atol=1e-6)


def _centred_walks(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor):
    """(pred, target) of each walk with >= 2 real candidates, centred over them, in float64."""
    for b in range(target.shape[0]):
        idx = [j for j in range(target.shape[1]) if mask[b, j]]
        if len(idx) >= 2:
            p, t = pred[b, idx].double(), target[b, idx].double()
            yield p - p.mean(0), t - t.mean(0)


def _brute_force_match(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> tuple[float, float, float]:
    """QScore's candidate discrimination, one walk and one candidate at a time."""
    cos, hits, chance = [], [], []
    for p, t in _centred_walks(pred, target, mask):
        for i in range(len(p)):
            sims = [float(torch.nn.functional.cosine_similarity(p[i], t[j], dim=0)) for j in range(len(p))]
            cos.append(sims[i])
            hits.append(float(int(np.argmax(sims)) == i))
            chance.append(1.0 / len(p))
    return float(np.mean(cos)), float(np.mean(hits)), float(np.mean(chance))


def test_candidate_match_agrees_with_a_brute_force_count():
    rng = torch.Generator().manual_seed(0)
    target = torch.randn(40, 6, 8, generator=rng)
    mask = torch.rand(40, 6, generator=rng) < 0.6
    mask[:, 0] = True  # every walk has a candidate; some have only one (left out of the match)
    for noise in (0.0, 0.5, 3.0):
        pred = target + noise * torch.randn(target.shape, generator=rng)
        pred[~mask] = 99.0  # padding must not count
        got = score([(pred[:25], target[:25], mask[:25]), (pred[25:], target[25:], mask[25:])])
        want = _brute_force_match(pred, target, mask)
        assert got.centered_cosine == pytest.approx(want[0], abs=1e-5)
        assert got.match == pytest.approx(want[1], abs=1e-9) and got.chance_match == pytest.approx(want[2], abs=1e-9)
    assert score([(target, target, mask)]).match == 1.0
    assert score([(-target, target, mask)]).match == 0.0  # every centred prediction points away from its own target


def _brute_force_rank_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, temperature: float) -> float:
    """rank_loss one walk and one candidate at a time: -log softmax of its own centred target."""
    terms = []
    for p, t in _centred_walks(pred, target, mask):
        for i in range(len(p)):
            logits = torch.stack([torch.nn.functional.cosine_similarity(p[i], t[j], dim=0) for j in range(len(p))]) / temperature
            terms.append(float(-torch.log_softmax(logits, dim=0)[i]))
    return float(np.mean(terms))


def test_rank_loss_agrees_with_a_brute_force_infonce():
    rng = torch.Generator().manual_seed(1)
    target = torch.randn(30, 5, 8, generator=rng)
    mask = torch.rand(30, 5, generator=rng) < 0.6
    mask[:, 0] = True  # some walks have one candidate: they add no term
    for noise, temperature in ((0.3, 0.1), (2.0, 0.5)):
        pred = target + noise * torch.randn(target.shape, generator=rng)
        pred[~mask] = 99.0  # padding must not count
        got = float(rank_loss(pred, target, mask, temperature))
        assert got == pytest.approx(_brute_force_rank_loss(pred, target, mask, temperature), rel=1e-5)
    # exact predictions at a low temperature: every candidate picks its own target
    assert float(rank_loss(target, target, mask, 0.01)) < 1e-3
    lone = torch.zeros(2, 3, dtype=torch.bool)
    lone[:, 0] = True
    pred = torch.randn(2, 3, 8, requires_grad=True)
    loss = rank_loss(pred, torch.randn(2, 3, 8), lone, 0.1)  # no walk with two candidates: zero, still differentiable
    loss.backward()
    assert float(loss.detach()) == 0.0 and pred.grad is not None


def test_walks_stop_when_every_neighbour_is_visited():
    graph = NavGraph(["a", "b", "c"], np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]]), [("a", "b"), ("b", "c")])
    feats = SceneFeatures("line", graph.ids, np.ones((3, 36, 4), np.float32))
    data = QModelDataset(build_scene_data([(graph, feats)], GAMMA), max_len=10)
    rng = np.random.default_rng(0)
    walks = [data.sample(rng).nodes.tolist() for _ in range(100)]
    assert max(len(w) for w in walks) == 3, "no revisits, so at most the whole line"
    assert all(w in ([0, 1, 2], [2, 1, 0]) for w in walks if len(w) == 3)


def test_sampling_is_seeded(scenes):
    data = QModelDataset(build_scene_data(scenes, GAMMA), max_len=6)
    a = [data.sample(np.random.default_rng(7)).nodes.tolist() for _ in range(3)]
    b = [data.sample(np.random.default_rng(7)).nodes.tolist() for _ in range(3)]
    assert a == b


def test_length_buckets_group_similar_walks(scenes):
    data = QModelDataset(build_scene_data(scenes, GAMMA), max_len=10)
    buckets = data.length_buckets(4, 8, np.random.default_rng(0))
    assert [len(b) for b in buckets] == [8] * 4
    spans = sorted((min(len(s.nodes) for s in b), max(len(s.nodes) for s in b)) for b in buckets)
    assert all(hi <= lo_next for (_, hi), (lo_next, _) in zip(spans, spans[1:])), "buckets do not overlap"


@pytest.mark.slow
def test_parallel_precompute_matches_serial(scenes):
    serial = build_scene_data(scenes, GAMMA, workers=1)
    parallel = build_scene_data(scenes, GAMMA, workers=2)
    for s, p in zip(serial, parallel):
        assert s.scan == p.scan
        np.testing.assert_array_equal(s.edge_q, p.edge_q)
        np.testing.assert_array_equal(s.edge_angles, p.edge_angles)


# ----------------------------------------------------------------------------- config
@pytest.mark.parametrize("name", ["qmodel_small.yaml", "qmodel_paper.yaml"])
def test_shipped_configs_load(name: str):
    cfg = load_config(REPO / "config" / name)
    assert cfg.model.n_layer == 4 and cfg.encoder == "minilm" and cfg.data.source == "synthetic"
    if name == "qmodel_paper.yaml":
        assert (cfg.model.d_model, cfg.model.n_head, cfg.batch_size, cfg.lr, cfg.iters) == (768, 12, 128, 1e-5, 30_000)
    else:
        assert (cfg.model.d_model, cfg.model.n_head, cfg.batch_size) == (128, 4, 32)


def test_overrides():
    cfg = load_config(REPO / "config" / "qmodel_small.yaml",
                      ["model.d_model=64", "--lr=1", "data.train_seeds=[0, 5]", "encoder=hash:32",
                       "out_dir=/tmp/x y", "data.scans=('a', 'b')"])
    assert cfg.model.d_model == 64 and cfg.lr == 1.0 and isinstance(cfg.lr, float)
    assert cfg.data.train_seeds == (0, 5) and cfg.data.scans == ("a", "b")
    assert cfg.encoder == "hash:32" and cfg.out_dir == "/tmp/x y"
    assert cfg.model.n_layer == 4, "the file's values survive"


@pytest.mark.parametrize("override, match", [
    ("model.d_modle=64", "unknown config key 'model.d_modle'"),
    ("lerning_rate=1e-3", "unknown config key 'lerning_rate'"),
    ("lr.x=1", "lr has no fields"),
    ("model.d_model=1.5", "model.d_model: expected int"),
    ("data.bucket=yes", "data.bucket: expected int"),
    ("resume=True", "unknown config key 'resume'"),  # resuming is --resume (train_qmodel(cfg, resume=True)), as for the agent
    ("data.train_seeds=[1, 2, 3]", "data.train_seeds"),
    ("model=3", "names a section"),
    ("lr", "key=value"),
    ("model.n_head=5", r"model.d_model=128: must be a multiple of n_head \(5\)"),
    ("precision=fp16", "precision='fp16': one of fp32, bf16"),
    ("threads=-1", "threads=-1: must be >= 0"),
    ("rank_weight=-1", "rank_weight=-1.0: must be >= 0"),
    ("rank_temperature=0", "rank_temperature=0.0: must be > 0"),
    ("select=loss", "select='loss': one of mse, match"),
])
def test_bad_overrides(override: str, match: str):
    with pytest.raises(ValueError, match=match):
        load_config(None, [override])


def test_unknown_yaml_key_names_the_file(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("model:\n  d_model: 64\n  n_layers: 2\n")
    with pytest.raises(NavqInputError, match=r"typo\.yaml.*unknown config key.*n_layers"):
        load_config(path)


# ----------------------------------------------------------------------------- training
@pytest.mark.slow
def test_training_beats_the_mean_q_baseline(tmp_path, capsys):
    """Must be able to fail: a model that ignores its input scores the mean-Q baseline at best."""
    overrides = _tiny_overrides(tmp_path, "model.d_model=64", "data.train_seeds=(0, 20)", "data.val_seeds=(100000, 100003)",
                                "data.val_samples=128", "mae_iters=10", "iters=500", "eval_every=100", "warmup_iters=10")
    cfg = load_config(None, overrides)
    best = train_qmodel(cfg)
    records = read_metrics(Path(cfg.out_dir) / METRICS_FILE)
    final = records[-1]
    assert final.iter == 510 and final.phase == "q" and records[0].phase == "mae"
    assert final.val_mse < 0.97 * final.baseline_mean_q_mse, records
    assert final.val_cosine > final.baseline_mean_q_cosine
    # the training scenes' own walks: scored every evaluation, beaten too (they were trained on)
    assert all(math.isfinite(r.seen_mse) and r.seen_baseline_mean_q_mse > 0 for r in records)
    assert final.seen_mse < final.seen_baseline_mean_q_mse, records
    # candidate discrimination: each walk's candidates told apart better than chance
    assert final.chance_match < final.val_match <= 1.0 and 0.0 < final.baseline_observed_match <= 1.0, final
    assert final.baseline_ra_match > final.chance_match and math.isfinite(final.baseline_observed_mse)
    assert (Path(cfg.out_dir) / PLOT_FILE).stat().st_size > 0
    assert best.name == "best.pt" and (Path(cfg.out_dir) / "last.pt").is_file()
    ckpt = load_checkpoint(best, "qmodel")
    assert ckpt.train_config["encoder"] == cfg.encoder and ckpt.config == dataclasses.asdict(cfg.model)
    assert load_qmodel(best).config == cfg.model
    # scripts/score_qmodel.py rescores a saved model as the run did: the final weights, the final row
    last = Path(cfg.out_dir) / "last.pt"
    spec = importlib.util.spec_from_file_location("score_qmodel", REPO / "scripts" / "score_qmodel.py")  # scripts/: no package
    score_qmodel = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(score_qmodel)
    assert score_qmodel.main(["--set", *overrides, "--", str(last)]) == 0
    rows = {r["model"]: r for r in map(json.loads, capsys.readouterr().out.splitlines())}
    assert set(rows) == {"mean Q", "R(A)", "observed view", str(last)}
    assert rows[str(last)]["mse"] == pytest.approx(final.val_mse, rel=1e-4) and rows[str(last)]["match"] == pytest.approx(final.val_match, rel=1e-5)
    assert rows["R(A)"]["match"] == pytest.approx(final.baseline_ra_match, rel=1e-5)
    assert rows["observed view"]["match"] == pytest.approx(final.baseline_observed_match, rel=1e-5)
    assert rows["mean Q"]["mse"] == pytest.approx(final.baseline_mean_q_mse, rel=1e-4)


def test_metrics_written_before_the_training_scene_columns_still_read(tmp_path):
    row = {"iter": 10, "phase": "q", "loss": 1.0, "val_mse": 1e-3, "val_cosine": 0.9, "val_recon": 0.1,
           "baseline_mean_q_mse": 2e-3, "baseline_mean_q_cosine": 0.8, "baseline_ra_mse": 3e-3, "baseline_ra_cosine": 0.7,
           "lr": 1e-3, "seconds": 1.0, "samples_per_s": 10.0, "peak_rss_mb": 100.0}
    (tmp_path / METRICS_FILE).write_text(json.dumps(row) + "\n")
    (rec,) = read_metrics(tmp_path / METRICS_FILE)
    assert rec.val_mse == 1e-3 and math.isnan(rec.seen_mse) and math.isnan(rec.seen_baseline_mean_q_mse)
    assert math.isnan(rec.val_match) and math.isnan(rec.baseline_observed_match)
    plot_metrics([rec], tmp_path / PLOT_FILE)  # the plot leaves the missing line out
    assert (tmp_path / PLOT_FILE).stat().st_size > 0


def test_resume_repeats_an_uninterrupted_run(tmp_path):
    straight = _tiny(tmp_path / "a")
    train_qmodel(straight)
    interrupted = _tiny(tmp_path / "b")
    Stage1Trainer(interrupted).run(stop_after=8)  # after the MAE phase and one Q eval
    assert load_checkpoint(Path(interrupted.out_dir) / "last.pt", "qmodel").iter == 8
    train_qmodel(interrupted, resume=True)
    a = load_checkpoint(Path(straight.out_dir) / "last.pt", "qmodel")
    b = load_checkpoint(Path(interrupted.out_dir) / "last.pt", "qmodel")
    assert a.iter == b.iter == 12
    for k in a.model:
        torch.testing.assert_close(a.model[k], b.model[k], atol=0, rtol=0, msg=k)
    strip = lambda recs: [dataclasses.replace(r, seconds=0, samples_per_s=0, peak_rss_mb=0) for r in recs]  # noqa: E731
    assert strip(read_metrics(Path(straight.out_dir) / METRICS_FILE)) == strip(read_metrics(Path(interrupted.out_dir) / METRICS_FILE))


def test_weight_averaging_keeps_the_raw_run_and_loads_as_a_q_model(tmp_path):
    once = ("mae_iters=0", "iters=8", "eval_every=8")  # one evaluation: best.pt is iteration 8's
    plain, avg = _tiny(tmp_path / "a", *once), _tiny(tmp_path / "b", *once, "ema_decay=0.9")
    train_qmodel(plain)
    train_qmodel(avg)
    a = load_checkpoint(Path(plain.out_dir) / "last.pt", "qmodel")
    b = load_checkpoint(Path(avg.out_dir) / "last.pt", "qmodel")
    for k in a.model:  # the average never feeds back into training
        torch.testing.assert_close(b.model[k], a.model[k], atol=0, rtol=0, msg=k)
    best = load_checkpoint(Path(avg.out_dir) / "best.pt", "qmodel")
    averaged = {k.removeprefix("module."): v for k, v in b.extra["ema"].items() if k.startswith("module.")}
    assert best.iter == b.iter == 8
    for k in averaged:  # best.pt holds the average it was scored on
        torch.testing.assert_close(best.model[k], averaged[k], atol=0, rtol=0, msg=k)
    assert any(not torch.equal(averaged[k], b.model[k]) for k in averaged)
    load_qmodel(Path(avg.out_dir) / "best.pt")
    load_qmodel(Path(avg.out_dir) / "last.pt")


def test_resume_with_another_model_config_is_an_error(tmp_path):
    cfg = _tiny(tmp_path, "mae_iters=0", "iters=2", "eval_every=2")
    train_qmodel(cfg)
    other = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, d_model=64))
    with pytest.raises(NavqInputError, match=r"last\.pt.*model config"):
        train_qmodel(other, resume=True)


def test_init_from_starts_from_the_checkpoints_weights(tmp_path, monkeypatch):
    first = _tiny(tmp_path / "a", "mae_iters=0", "iters=4", "eval_every=2")
    train_qmodel(first)
    start = load_checkpoint(Path(first.out_dir) / "best.pt", "qmodel")
    more = _tiny(tmp_path / "b", "mae_iters=0", "iters=2", "eval_every=2", f"init_from={Path(first.out_dir) / 'best.pt'}")
    trainer = Stage1Trainer(more)
    for k, v in trainer.model.state_dict().items():  # the checkpoint's, not a fresh init (nor the mean-Q head)
        torch.testing.assert_close(v, start.model[k], atol=0, rtol=0, msg=k)
    trainer.run()
    assert load_checkpoint(Path(more.out_dir) / "last.pt", "qmodel").iter == 2
    other = _tiny(tmp_path / "c", "mae_iters=0", "iters=2", "model.d_model=64", f"init_from={Path(first.out_dir) / 'best.pt'}")
    with monkeypatch.context() as mp:  # the file is checked before the data's (slow) precompute
        mp.setattr("navq_core.train.stage1.load_datasets", lambda *a: pytest.fail("the data was loaded first"))
        with pytest.raises(NavqInputError, match=r"best\.pt.*init_from.*d_model"):
            Stage1Trainer(other)


def test_ranking_run_selects_by_candidate_match_and_resumes(tmp_path):
    cfg = _tiny(tmp_path, "mae_iters=0", "iters=6", "eval_every=2", "rank_weight=0.5", "select=match")
    train_qmodel(cfg)
    records = read_metrics(Path(cfg.out_dir) / METRICS_FILE)
    best = load_checkpoint(Path(cfg.out_dir) / "best.pt", "qmodel")
    assert best.best_val == pytest.approx(max(r.val_match for r in records))  # the stored best is the match, not an MSE
    assert best.iter == max(records, key=lambda r: r.val_match).iter  # the first of ties
    more = dataclasses.replace(cfg, iters=8)
    trainer = Stage1Trainer(more, resume=True)
    assert trainer.best_score == pytest.approx(best.best_val)  # resume restores the match as the score to beat


def test_bf16_training_step_tracks_fp32(tmp_path, monkeypatch, caplog):
    """precision=bf16 runs the step under bfloat16 autocast: the loss moves off fp32's (it must be
    a different computation) but stays within bf16's ~3 significant digits; the weights stay fp32.
    On a device without native bf16 kernels the trainer says fp32 is faster."""
    from navq_core.train import precision

    monkeypatch.setattr(precision, "bf16_is_native", lambda device: False)
    losses = {}
    for prec in ("fp32", "bf16"):
        with caplog.at_level(logging.WARNING, logger=precision.__name__):
            trainer = Stage1Trainer(_tiny(tmp_path / prec, "mae_iters=0", f"precision={prec}", "threads=1"))
        warned = [r.getMessage() for r in caplog.records if "bfloat16" in r.getMessage()]
        assert bool(warned) == (prec == "bf16"), warned
        caplog.clear()
        losses[prec], _ = trainer.train_step(0)
        assert all(p.dtype == torch.float32 for p in trainer.model.parameters())
    assert losses["bf16"] != losses["fp32"], "bf16 autocast did not change the computation"
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=2e-2), losses


def test_encoder_dim_must_match_the_model(tmp_path):
    with pytest.raises(NavqInputError, match="32-d features but model.in_dim = 64"):
        train_qmodel(_tiny(tmp_path, "encoder=hash:32"))


@pytest.mark.slow
def test_ddp_under_torchrun(tmp_path):
    """``navq train qmodel`` under torchrun: two gloo ranks; rank 0 alone prints the summary and writes metrics."""
    out = tmp_path / "ddp"
    overrides = [
        f"encoder=hash:{HASH_DIM}", f"model.in_dim={HASH_DIM}", f"model.q_dim={HASH_DIM}", "model.d_model=32",
        "model.n_head=2", "model.n_layer=1", "data.train_seeds=(0, 2)", "data.val_seeds=(100000, 100001)",
        "data.max_len=4", "data.val_samples=16", "batch_size=8", "mae_iters=2", "iters=3", "eval_every=5",
        f"out_dir={out}", f"cache_dir={tmp_path / 'cache'}"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                           "-m", "navq_core.cli", "train", "qmodel", "--set", *overrides], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summaries = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(summaries) == 1, proc.stdout[-3000:]  # rank 0 alone prints
    summary = summaries[0]
    assert summary["last"]["iter"] == 5 and Path(summary["checkpoint"]).is_file()
    assert len(read_metrics(out / METRICS_FILE)) == 2  # the end of MAE and the end: rank 0 alone writes
