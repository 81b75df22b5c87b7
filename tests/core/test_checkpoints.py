"""navq_core.checkpoints: the one module that writes and reads every navq model file."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import pytest
import torch

from navq_core.checkpoints import (
    AGENT_KIND,
    QMODEL_KIND,
    Checkpoint,
    checkpoint_kind,
    half_weights,
    load_agent,
    load_checkpoint,
    load_q_model,
    save_agent,
    save_checkpoint,
)
from navq_core.errors import NavqInputError
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.models.qmodel import QModel, QModelConfig

TINY_AGENT = dict(hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1, fe_layers=1)
TINY_Q = dict(d_model=32, n_head=2, n_layer=1)


class _RunsCode:
    """An object whose unpickling would run a command (what a hostile checkpoint holds)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _agent(tmp_path: Path, name: str = "agent.pt", q_dim: int = 384, **kwargs) -> Path:
    torch.manual_seed(0)
    model = NavQModel(NavQConfig(**TINY_AGENT, q_dim=q_dim))
    defaults = dict(encoder="hash", observation_space="text:hash-384", q_source="model", qmodel=QModel(QModelConfig(**TINY_Q)))
    return save_agent(tmp_path / name, model, **{**defaults, **kwargs})


def test_a_checkpoint_whose_pickle_would_run_code_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"kind": AGENT_KIND, "config": {}, "model": {}, "extra": _RunsCode(marker)}, path)
    for load in (lambda: load_checkpoint(path, AGENT_KIND), lambda: load_agent(path), lambda: load_q_model(path)):
        with pytest.raises(NavqInputError, match="not a readable navq checkpoint") as err:
            load()
        assert str(path) in str(err.value)
    assert checkpoint_kind(path) is None
    assert not marker.exists()  # the weights-only unpickler never called os.system


def test_agent_round_trip_and_kinds(tmp_path: Path) -> None:
    path = _agent(tmp_path)
    bundle = load_agent(path)
    assert checkpoint_kind(path) == AGENT_KIND
    assert bundle.encoder == "hash" and bundle.q_source == "model" and bundle.qmodel is not None and not bundle.history_only
    assert load_q_model(path).config.d_model == TINY_Q["d_model"]  # the embedded Q-model
    q = QModel(QModelConfig(**TINY_Q))
    qpath = save_checkpoint(tmp_path / "q.pt", Checkpoint(QMODEL_KIND, dataclasses.asdict(q.config), q.state_dict()))
    assert checkpoint_kind(qpath) == QMODEL_KIND and load_q_model(qpath).config.n_layer == 1
    with pytest.raises(NavqInputError, match="is a 'qmodel' checkpoint, expected a 'navq' one"):
        load_agent(qpath)


@pytest.mark.parametrize("key", ["encoder", "observation_space", "q_source"])
def test_load_agent_refuses_missing_metadata(tmp_path: Path, key: str) -> None:
    raw = torch.load(_agent(tmp_path), weights_only=True)
    del raw["extra"][key]
    torch.save(raw, tmp_path / "bad.pt")
    with pytest.raises(NavqInputError, match=rf"bad\.pt.*agent checkpoint lacks '{key}'"):
        load_agent(tmp_path / "bad.pt")


def test_load_agent_refuses_q_source_model_without_an_embedded_q_model(tmp_path: Path) -> None:
    raw = torch.load(_agent(tmp_path), weights_only=True)
    raw["extra"]["qmodel"] = None
    torch.save(raw, tmp_path / "noq.pt")
    with pytest.raises(NavqInputError, match=r"noq\.pt.*q_source 'model' embeds no Q-model"):
        load_agent(tmp_path / "noq.pt")
    with pytest.raises(ValueError, match="needs the Q-model to embed"):
        _agent(tmp_path, "x.pt", qmodel=None)


def test_load_agent_refuses_a_q_dim_mismatch(tmp_path: Path) -> None:
    path = _agent(tmp_path, q_dim=128)  # the embedded Q-model gives 384-d features
    with pytest.raises(NavqInputError, match=r"embedded Q-model gives 384-d features, the agent expects 128"):
        load_agent(path)


def test_history_only_agents_serve_no_q_model(tmp_path: Path) -> None:
    model = NavQModel(NavQConfig(**TINY_AGENT, future=False))
    path = save_agent(tmp_path / "base.pt", model, encoder="hash", observation_space="text:hash-384", q_source="none")
    assert load_agent(path).history_only
    with pytest.raises(NavqInputError, match="embeds no Q-model"):
        load_q_model(path)
    with pytest.raises(NavqInputError, match="not found"):
        load_q_model(tmp_path / "missing.pt")


def test_half_weights_ships_fp16_that_loads_back_into_fp32_models(tmp_path: Path) -> None:
    path = _agent(tmp_path)
    full = load_checkpoint(path, AGENT_KIND)
    slim = save_checkpoint(tmp_path / "slim.pt", half_weights(dataclasses.replace(full, optimizer={"state": {}}, rng_state=torch.zeros(2))))
    raw = load_checkpoint(slim, AGENT_KIND)
    assert raw.optimizer is None and raw.rng_state is None
    assert {t.dtype for t in raw.model.values() if t.is_floating_point()} == {torch.float16}
    assert {t.dtype for t in raw.extra["qmodel"]["model"].values() if t.is_floating_point()} == {torch.float32}  # kept exact
    assert slim.stat().st_size < 0.75 * path.stat().st_size
    a, b = load_agent(path), load_agent(slim)
    for (k, x), y in zip(a.model.state_dict().items(), b.model.state_dict().values()):
        assert y.dtype == x.dtype, k  # cast back into the fp32 module
        torch.testing.assert_close(y, x.half().to(x.dtype), atol=0, rtol=0, msg=k)
    for x, y in zip(a.qmodel.state_dict().values(), b.qmodel.state_dict().values()):
        assert torch.equal(x, y)
