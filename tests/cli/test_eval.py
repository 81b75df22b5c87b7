"""``navq eval`` end to end: predictions in the submission format, metrics that
``navq score`` reproduces, clear errors for bad checkpoints."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from navq_core.checkpoints import save_agent
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.models.qmodel import QModel, QModelConfig

REPO = Path(__file__).resolve().parents[2]
SMALL = dict(hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1, fe_layers=1, max_text_len=64)


def navq(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "navq_core.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "navq.pt"
    qmodel = QModel(QModelConfig(in_dim=384, q_dim=384, d_model=32, n_layer=1, n_head=2))
    save_agent(path, NavQModel(NavQConfig(**SMALL)).eval(), encoder="hash", observation_space="text:hash-384", q_source="model", qmodel=qmodel.eval())
    return path


def test_eval_on_synthetic_houses(tmp_path: Path, checkpoint: Path) -> None:
    proc = navq("eval", "--synthetic", "val_unseen", "--houses", "3", "--episodes-per-house", "2", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "p.json"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    preds = json.loads((tmp_path / "p.json").read_text())
    assert summary["episodes"] == len(preds) == 6 and summary["invalid"] == 0
    for p in preds:
        assert set(p) == {"instr_id", "trajectory", "predObjId"}
        assert all(len(step) == 3 for step in p["trajectory"])


def test_eval_metrics_agree_with_navq_score(tmp_path: Path, checkpoint: Path, reverie_dir: Path) -> None:
    out = tmp_path / "p.json"
    proc = navq("eval", "--data-dir", str(reverie_dir), "--split", "val_seen", "--scans", "1pXnuDYAj8r", "--max-episodes", "12",
                "--checkpoint", str(checkpoint), "--out", str(out), "--by-floor")
    assert proc.returncode == 0, proc.stderr[-3000:]
    ev = json.loads(proc.stdout.strip().splitlines()[-1])
    sc = navq("score", "--data-dir", str(reverie_dir), "--split", "val_seen", "--preds", str(out), "--allow-missing", "--by-floor")
    assert sc.returncode == 0, sc.stderr[-2000:]
    score = json.loads(sc.stdout.strip().splitlines()[-1])
    assert ev["n"] == score["n"] == 12
    for key in ("sr", "osr", "spl", "rgs", "rgspl", "tl", "invalid"):
        assert ev[key] == pytest.approx(score[key]), key
    assert ev["by_floor"].keys() == score["by_floor"].keys() and sum(m["n"] for m in ev["by_floor"].values()) == 12
    for name, m in ev["by_floor"].items():
        assert {k: m[k] for k in ("sr", "spl", "n")} == pytest.approx({k: score["by_floor"][name][k] for k in ("sr", "spl", "n")}), name


def test_mismatched_checkpoint_is_a_one_line_error(tmp_path: Path, checkpoint: Path) -> None:
    raw = torch.load(checkpoint, weights_only=True)
    raw["config"]["hidden"] = 64  # weights no longer fit
    torch.save(raw, tmp_path / "bad.pt")
    proc = navq("eval", "--synthetic", "val_unseen", "--houses", "1", "--checkpoint", str(tmp_path / "bad.pt"), "--out", str(tmp_path / "p.json"))
    assert proc.returncode == 2 and str(tmp_path / "bad.pt") in proc.stderr and "Traceback" not in proc.stderr
    torch.save({"kind": "qmodel", "config": {}, "model": {}}, tmp_path / "q.pt")
    proc = navq("eval", "--synthetic", "val_unseen", "--houses", "1", "--checkpoint", str(tmp_path / "q.pt"), "--out", str(tmp_path / "p.json"))
    assert proc.returncode == 2 and "expected a 'navq'" in proc.stderr


def test_reference_agents_on_reverie_agree_with_navq_score(tmp_path: Path, reverie_dir: Path) -> None:
    """--agent runs the zero-shot agents through the same writer and scorer as a checkpoint."""
    metrics = {}
    for agent in ("random-walk", "text-frontier"):
        out = tmp_path / f"{agent}.json"
        proc = navq("eval", "--data-dir", str(reverie_dir), "--split", "val_seen", "--max-episodes", "40",
                    "--agent", agent, "--encoder", "hash", "--out", str(out))
        assert proc.returncode == 0, proc.stderr[-3000:]
        ev = json.loads(proc.stdout.strip().splitlines()[-1])
        assert ev["agent"] == agent and ev["checkpoint"] is None and ev["n"] == 40
        sc = json.loads(navq("score", "--data-dir", str(reverie_dir), "--split", "val_seen", "--preds", str(out), "--allow-missing").stdout.strip().splitlines()[-1])
        for key in ("sr", "spl", "rgs", "tl"):
            assert ev[key] == pytest.approx(sc[key]), (agent, key)
        metrics[agent] = ev
    assert metrics["random-walk"]["invalid"] == metrics["text-frontier"]["invalid"] == 0


@pytest.fixture(scope="module")
def sightline_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "sightline.pt"
    save_agent(path, NavQModel(NavQConfig(**SMALL, future=False)).eval(), encoder="hash", observation_space="text:hash-384+sightline:6",
               q_source="none", observations="sightline:6")
    return path


def test_eval_uses_the_checkpoint_s_observation_model(tmp_path: Path, sightline_checkpoint: Path, checkpoint: Path, reverie_dir: Path) -> None:
    """A checkpoint runs on its own observations; --observations names another only to be refused;
    a reference agent takes a model or a checkpoint's."""
    common = ("eval", "--data-dir", str(reverie_dir), "--split", "val_seen", "--scans", "1pXnuDYAj8r", "--max-episodes", "6")
    proc = navq(*common, "--checkpoint", str(sightline_checkpoint), "--out", str(tmp_path / "p.json"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["observations"] == "sightline:6"
    proc = navq(*common, "--checkpoint", str(checkpoint), "--out", str(tmp_path / "p.json"))
    assert json.loads(proc.stdout.strip().splitlines()[-1])["observations"] == "bbox"  # written before observation models: bbox
    proc = navq(*common, "--checkpoint", str(sightline_checkpoint), "--observations", "bbox", "--out", str(tmp_path / "p.json"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "--observations bbox: this checkpoint was trained on sightline:6 observations" in proc.stderr and str(sightline_checkpoint) in proc.stderr
    for spec, want in (("sightline", "sightline:8"), (str(sightline_checkpoint), "sightline:6")):
        proc = navq(*common, "--agent", "text-frontier", "--encoder", "hash", "--observations", spec, "--out", str(tmp_path / "tf.json"))
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert json.loads(proc.stdout.strip().splitlines()[-1])["observations"] == want
    proc = navq(*common, "--agent", "random-walk", "--observations", "sightline:far", "--out", str(tmp_path / "rw.json"))
    assert proc.returncode == 2 and "sightline:far" in proc.stderr and "Traceback" not in proc.stderr
    proc = navq("eval", "--synthetic", "val_unseen", "--houses", "1", "--agent", "random-walk", "--observations", "sightline", "--out", str(tmp_path / "rw.json"))
    assert proc.returncode == 2 and "REVERIE" in proc.stderr


def test_eval_needs_a_checkpoint_or_an_agent(tmp_path: Path) -> None:
    proc = navq("eval", "--synthetic", "val_unseen", "--out", str(tmp_path / "p.json"))
    assert proc.returncode == 2 and "--checkpoint" in proc.stderr


@pytest.mark.parametrize("folder, embedded", [("synthetic", "qmodel_gamma0p3.pt"), ("reverie_text", "qmodel_gamma0p3.pt"),
                                              ("reverie_sightline", "qmodel.pt")])
def test_shipped_checkpoints_load_and_match_their_manifest(folder: str, embedded: str) -> None:
    """Each shipped folder holds qmodel.pt, navq.pt (embedding the Q-model ``embedded``, as its
    MANIFEST says) and baseline.pt."""
    from navq_core.checkpoints import load_agent
    from navq_core.checkpoints import load_qmodel

    root = REPO / "checkpoints" / folder
    assert embedded in (root / "MANIFEST.md").read_text()
    load_qmodel(root / "qmodel.pt")
    qmodel = load_qmodel(root / embedded)
    navq_agent, baseline = load_agent(root / "navq.pt"), load_agent(root / "baseline.pt")
    assert navq_agent.model.config.future and navq_agent.q_source == "model" and navq_agent.qmodel is not None
    for a, b in zip(navq_agent.qmodel.state_dict().values(), qmodel.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert not baseline.model.config.future and baseline.qmodel is None
    assert navq_agent.encoder == baseline.encoder
    assert navq_agent.observations == baseline.observations == ("sightline:6" if folder == "reverie_sightline" else "bbox")
    assert navq_agent.observation_space == baseline.observation_space  # what the nodes compare


def test_shipped_reverie_agent_on_val_seen_agrees_with_navq_score(tmp_path: Path, reverie_dir: Path) -> None:
    out = tmp_path / "p.json"
    proc = navq("eval", "--data-dir", str(reverie_dir), "--split", "val_seen", "--max-episodes", "24",
                "--checkpoint", str(REPO / "checkpoints/reverie_text/navq.pt"), "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    ev = json.loads(proc.stdout.strip().splitlines()[-1])
    score = json.loads(navq("score", "--data-dir", str(reverie_dir), "--split", "val_seen", "--preds", str(out), "--allow-missing").stdout.strip().splitlines()[-1])
    assert ev["n"] == score["n"] == 24 and ev["invalid"] == 0
    for key in ("sr", "osr", "spl", "rgs", "rgspl", "tl"):
        assert ev[key] == pytest.approx(score[key]), key


def test_eval_ctrl_c_writes_and_scores_the_episodes_that_ended(tmp_path: Path, checkpoint: Path) -> None:
    """navq's exit story for eval: the predictions of the finished episodes, their metrics, the JSON
    line with "interrupted": true, exit 130."""
    import os
    import re
    import signal
    import threading
    import time

    out = tmp_path / "p.json"
    proc = subprocess.Popen([sys.executable, "-m", "navq_core.cli", "eval", "--synthetic", "val_unseen", "--houses", "100",
                             "--episodes-per-house", "2", "--batch-size", "2", "--checkpoint", str(checkpoint), "--out", str(out)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(iter(lambda: proc.stderr.read(100), "")), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 300
        while max(map(int, re.findall(r"\| (\d+)/100 \[", "".join(err)[-1000:])), default=0) < 2:  # two batches done
            assert proc.poll() is None and time.monotonic() < deadline, "".join(err)[-2000:]
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    reader.join(5)
    stdout = proc.stdout.read()
    assert rc == 130, (rc, "".join(err)[-2000:])
    summary = json.loads(stdout.strip().splitlines()[-1])
    preds = json.loads(out.read_text())
    assert summary["interrupted"] is True and 4 <= summary["episodes"] == summary["n"] == len(preds) < 200
    assert "Traceback" not in "".join(err)
