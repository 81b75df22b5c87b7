"""``navq qgt`` and ``navq bench`` through the real command line (subprocesses)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from navq_core.graph import NavGraph, load_connectivity_dir, save_geojson
from navq_core.qgt import q_features
from navq_core.train.precision import bf16_is_native

REPO = Path(__file__).resolve().parents[2]


def navq(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "navq_core.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def last_json(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _graph() -> NavGraph:
    rng = np.random.default_rng(5)
    pos = rng.random((15, 3)) * [6, 6, 0.1]
    ids = [f"n{i}" for i in range(15)]
    edges = [(ids[i], ids[j]) for i in range(15) for j in range(i + 1, 15) if np.linalg.norm(pos[i] - pos[j]) < 2.6]
    return NavGraph(ids, pos, edges, name="tiny")


def test_qgt_on_a_geojson_with_a_features_file(tmp_path: Path) -> None:
    g = _graph()
    save_geojson(g, tmp_path / "tiny.geojson")
    feats = np.random.default_rng(0).normal(size=(len(g), 8)).astype(np.float32)
    np.savez(tmp_path / "f.npz", ids=np.array(g.ids), feats=feats)
    summary = last_json(navq("qgt", "--graph", str(tmp_path / "tiny.geojson"), "--features", str(tmp_path / "f.npz"), "--gamma", "0.7", "--out", str(tmp_path / "q.npz")))
    assert summary["edges"] == len(g.edges.src) and summary["dim"] == 8
    with np.load(tmp_path / "q.npz") as out:
        want = q_features(g, feats, 0.7)
        assert list(out["src"]) == [g.ids[i] for i in want.src]
        assert list(out["dst"]) == [g.ids[i] for i in want.dst]
        assert set(out["scan"]) == {"tiny"}
        np.testing.assert_allclose(out["q"], want.q, atol=1e-6)


def test_qgt_covers_every_directed_edge_of_every_scan(tmp_path: Path, reverie_dir: Path) -> None:
    conn = reverie_dir / "connectivity"
    summary = last_json(navq("qgt", "--connectivity-dir", str(conn), "--features", "random:512", "--gamma", "0.5", "--out", str(tmp_path / "q.npz")))
    graphs = load_connectivity_dir(conn)
    want = {(s, g.ids[a], g.ids[b]) for s, g in graphs.items() for a, b in zip(g.edges.src, g.edges.dst)}
    with np.load(tmp_path / "q.npz") as out:
        got = set(zip(out["scan"], out["src"], out["dst"]))
        assert out["q"].shape == (len(want), 512) and out["q"].dtype == np.float32
        assert np.isfinite(out["q"]).all()
    assert got == want and summary["graphs"] == len(graphs) == 64


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p, g: np.savez(p, ids=np.array(g.ids[:-1]), feats=np.ones((len(g) - 1, 4), np.float32)), "no features for 1 nodes"),
        (lambda p, g: np.savez(p, ids=np.array(g.ids), feats=np.full((len(g), 4), np.nan, np.float32)), "NaN"),
        (lambda p, g: np.savez(p, ids=np.array(g.ids), feats=np.ones(len(g), np.float32)), "'feats' must be \\(N, D\\)"),
        (lambda p, g: np.savez(p, ids=np.array(g.ids), vectors=np.ones((len(g), 4))), "needs arrays 'ids' and 'feats'"),
        (lambda p, g: p.write_text("not an npz"), "not a readable npz"),
    ],
)
def test_bad_features_are_one_line_errors(tmp_path: Path, make, message: str) -> None:
    import re

    g = _graph()
    save_geojson(g, tmp_path / "tiny.geojson")
    feats = tmp_path / "f.npz"
    make(feats, g)
    proc = navq("qgt", "--graph", str(tmp_path / "tiny.geojson"), "--features", str(feats), "--out", str(tmp_path / "q.npz"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert str(feats) in lines[0] and re.search(message, lines[0]), lines[0]
    assert not (tmp_path / "q.npz").exists()


def test_malformed_graph_is_a_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "route.geojson"
    bad.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [0, 0]}, "properties": {"id": 1}},
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 1]]}, "properties": {"id": 9, "startid": 1, "endid": 2}},
    ]}))
    proc = navq("qgt", "--graph", str(bad), "--features", "random:4", "--out", str(tmp_path / "q.npz"))
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and str(bad) in proc.stderr and "endid 2 is not a node" in proc.stderr


@pytest.mark.parametrize(("option", "value", "message"), [("--gamma", "2", "--gamma"), ("--features", "random:x", "random:D")])
def test_bad_gamma_and_random_spec(tmp_path: Path, option: str, value: str, message: str) -> None:
    g = _graph()
    save_geojson(g, tmp_path / "tiny.geojson")
    opts = {"--graph": str(tmp_path / "tiny.geojson"), "--features": "random:4", "--out": str(tmp_path / "q.npz"), option: value}
    proc = navq("qgt", *[x for kv in opts.items() for x in kv])
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr


def test_random_policy_option(tmp_path: Path) -> None:
    g = _graph()
    save_geojson(g, tmp_path / "tiny.geojson")
    summary = last_json(navq("qgt", "--graph", str(tmp_path / "tiny.geojson"), "--features", "random:4", "--policy", "random", "--samples", "8", "--out", str(tmp_path / "q.npz")))
    assert summary["policy"] == "random" and summary["edges"] == len(g.edges.src)


def test_bench_qgt_reports_the_speedup_side_by_side() -> None:
    summary = last_json(navq("bench", "qgt", "--synthetic", "4", "--repeat", "1", "--no-shared"))
    q = summary["qgt"]
    assert q["source"] == "synthetic:4" and q["graphs"] == 4
    assert q["fast_s"] > 0 and q["reference_s"] > 0 and q["speedup"] == pytest.approx(q["reference_s"] / q["fast_s"], rel=0.01)
    assert q["max_abs_diff"] < 1e-4


def test_unknown_bench_is_an_error() -> None:
    proc = navq("bench", "nope")
    assert proc.returncode == 2 and "unknown benchmark" in proc.stderr


def test_bench_latency_reports_navq_vs_baseline() -> None:
    lat = last_json(navq("bench", "latency", "--fe-layers", "1", "4", "--q-into-ge", "--latency-episodes", "2"))["latency"]
    assert lat["navq_ms"] > 0 and lat["baseline_ms"] > 0 and 0 < lat["qmodel_ms"] < lat["navq_ms"]
    assert 0 < lat["fe_ms"] < lat["navq_ms"] and lat["ratio_qmodel_off"] < lat["ratio"]
    assert lat["ratio"] == pytest.approx(lat["navq_ms"] / lat["baseline_ms"], rel=0.01)
    # the shipped REVERIE NavQ's architecture by default: its FE depth first (the top-level keys),
    # then the other depths asked for, once each
    shipped = torch.load(REPO / "checkpoints" / "reverie_text" / "navq.pt", map_location="cpu", weights_only=True)["config"]
    assert lat["agent"] == "checkpoints/reverie_text/navq.pt" and lat["fe_layers"] == shipped["fe_layers"] not in (1, 4)
    assert [v["fe_layers"] for v in lat["variants"]] == [shipped["fe_layers"], 1, 4] and lat["variants"][0]["navq_ms"] == lat["navq_ms"]
    # QM without FE: the Q-model's time is in its decision, so taking it out lowers the ratio
    qge = lat["q_into_ge"]
    assert qge["navq_ms"] > 0 and 0 < qge["ratio_qmodel_off"] < qge["ratio"] == pytest.approx(qge["navq_ms"] / lat["baseline_ms"], rel=0.01)
    # the Q-model beside observe: per decision between "Q-model off" and "in series", so are the medians
    for row in (lat, qge, *lat["variants"]):
        assert row["ratio_qmodel_off"] <= row["ratio_overlapped"] <= row["ratio"], row
    # FE too beside observe, on the Q-model's core: per decision never slower than FE in act
    for row in (lat, *lat["variants"]):
        assert 0 < row["ratio_fe_beside"] <= row["ratio_overlapped"], row
    assert "ratio_fe_beside" not in qge  # no FE
    assert navq("bench", "latency", "--fe-layers", "0").returncode == 2
    assert navq("bench", "latency", "--latency-episodes", "0").returncode == 2


def test_bench_latency_times_the_named_architecture() -> None:
    """--latency-agent defaults: NavQConfig's defaults (a 4-layer FE); a history-only checkpoint
    has no FE to time, and the error names the file."""
    lat = last_json(navq("bench", "latency", "--latency-agent", "defaults", "--latency-episodes", "1"))["latency"]
    assert lat["agent"] == "defaults" and lat["fe_layers"] == 4 and "variants" not in lat
    proc = navq("bench", "latency", "--latency-agent", "checkpoints/reverie_text/baseline.pt", "--latency-episodes", "1")
    assert proc.returncode == 2 and "checkpoints/reverie_text/baseline.pt" in proc.stderr and "no FE" in proc.stderr


@pytest.mark.slow
def test_bench_train_reports_each_stage() -> None:
    """The synthetic half (--no-shared: no REVERIE run); every rate, ratio and peak of the JSON."""
    train = last_json(navq("bench", "train", "--train-iters", "2", "--train-threads", "1", "--no-shared", timeout=600))["train"]
    assert train["iters"] == 2 and "reverie" not in train
    for stage in ("stage1_mae", "stage1_q"):
        assert train[stage]["walks_per_s"] > 0
    syn = train["synthetic"]
    assert syn["store"]["build_s"] > 0 and syn["store"]["strings"] > 0 and syn["store"]["train_episodes"] == 100
    fast = "bf16" if bf16_is_native(torch.device("cpu")) else "fp32"  # the fast paths' precision where bf16 has native kernels
    for path, batch, precision in (("rollout", 8, "fp32"), ("offline", 256, fast), ("dagger_reference", 8, "fp32"), ("dagger", 32, fast)):
        run = syn[path]
        assert (run["batch_size"], run["precision"]) == (batch, precision), path
        assert run["states_per_s"] > 0 and run["episodes_per_s"] > 0 and run["peak_rss_mb"] > 100, path
    # a teacher-forced rollout trains on each of its steps: more states than episodes
    assert syn["rollout"]["states_per_s"] > syn["rollout"]["episodes_per_s"]
    assert syn["dagger"]["teacher_states"] >= 32
    assert syn["offline_states_per_s"] == syn["offline"]["states_per_s"] and syn["rollout_states_per_s"] == syn["rollout"]["states_per_s"]
    assert syn["dagger_episodes_per_s"] == syn["dagger"]["episodes_per_s"]
    assert syn["offline_vs_rollout"] == pytest.approx(syn["offline_states_per_s"] / syn["rollout_states_per_s"], abs=0.01)
    assert syn["dagger_vs_reference"] == pytest.approx(syn["dagger"]["episodes_per_s"] / syn["dagger_reference"]["episodes_per_s"], abs=0.01)
    assert syn["peak_rss_mb"] == max(syn[k]["peak_rss_mb"] for k in ("store", "rollout", "offline", "dagger_reference", "dagger"))
