"""scripts/step_accuracy.py: teacher-forced step accuracy of an agent on a pool's expert walks."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

from navq_core.checkpoints import AgentBundle
from navq_core.encoders import HashTextEncoder
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.models.qmodel import QModel, QModelConfig
from navq_core.synth.episodes import split_seeds
from navq_core.train.agent_data import synthetic_pool

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("step_accuracy", REPO / "scripts" / "step_accuracy.py")  # scripts/: no package
step_accuracy = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(step_accuracy)

SMALL = dict(hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1, fe_layers=1)
DIM = 384  # the hash encoder's default dimension


@pytest.mark.parametrize("future", [False, True])
def test_scores_are_shares_and_the_step_split_adds_up(future: bool) -> None:
    torch.manual_seed(0)
    model = NavQModel(NavQConfig(**SMALL, future=future)).eval()
    qmodel = QModel(QModelConfig(in_dim=DIM, q_dim=DIM, d_model=32, n_layer=1, n_head=2)).eval() if future else None
    bundle = AgentBundle(model, qmodel, "hash", "text:hash", "model" if future else "none", 0.5, "test")
    pool = synthetic_pool(split_seeds("val_unseen")[:3], 2, 2, HashTextEncoder(), 32)
    res = step_accuracy.score(bundle, pool, HashTextEncoder(), states=step_accuracy.BATCH, seed=0)
    assert res["states"] == step_accuracy.BATCH
    assert ("future" in res) == future
    shares = [k for k in res if k in ("fused", "global", "local", "og", "future", "stop_recall") or
              (k.startswith("fused_at_step") and not k.endswith("_n"))]
    assert all(0.0 <= res[k] <= 1.0 for k in shares) and all(res[f"{b}_ce"] > 0 for b in ("fused", "global", "local"))
    # the split by decision step covers every state once: its weighted mean is the fused accuracy
    buckets = [f"fused_at_step_{lo}-{hi}" for lo, hi in step_accuracy.STEP_BUCKETS if f"fused_at_step_{lo}-{hi}" in res]
    assert sum(res[f"{b}_n"] for b in buckets) == res["states"]
    assert sum(res[b] * res[f"{b}_n"] for b in buckets) / res["states"] == pytest.approx(res["fused"], abs=2e-3)  # (rounded to 3 digits)
    again = step_accuracy.score(bundle, pool, HashTextEncoder(), states=step_accuracy.BATCH, seed=0)
    assert again == res, "seeded: the same walks, the same scores"
