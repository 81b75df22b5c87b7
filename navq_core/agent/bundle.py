"""Agent checkpoints ("navq" kind): the agent's weights plus everything ``navq eval`` and
agent_node need to run it alone: its config, the text-encoder spec (the observation space
it was trained in), where its Q-features come from, and the Q-model weights embedded.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import torch

from navq_core.agent.qsource import Q_SOURCE_KINDS
from navq_core.errors import NavqInputError
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.train.checkpoint import (
    QMODEL_KIND,
    Checkpoint,
    check_state_dict,
    config_from_dict,
    load_checkpoint,
    save_checkpoint,
)

log = logging.getLogger(__name__)

AGENT_KIND = "navq"
Q_SOURCES = Q_SOURCE_KINDS  # see navq_core.agent.qsource


@dataclass
class AgentBundle:
    """A loaded agent, ready for NavQPolicy (models in eval mode)."""

    model: NavQModel
    qmodel: torch.nn.Module | None  # the frozen Q-model when q_source == "model"
    encoder: str  # text encoder spec of the observation space (e.g. "minilm")
    observation_space: str  # e.g. "text:minilm-l6-v2"; a bridge in another mode must refuse it
    q_source: str
    gamma: float  # of the ground-truth Q-features (q_source == "gt")
    source: str  # the checkpoint file

    @property
    def history_only(self) -> bool:
        return not self.model.config.uses_future_batch


def agent_checkpoint(model: NavQModel, *, encoder: str, observation_space: str, q_source: str, qmodel: torch.nn.Module | None = None,
                     gamma: float = 0.5, train_config: dict | None = None, iteration: int = 0, optimizer: torch.optim.Optimizer | None = None,
                     best_val: float | None = None) -> Checkpoint:
    """Build an agent checkpoint (the Q-model's config and weights are embedded)."""
    if q_source not in Q_SOURCES:
        raise ValueError(f"q_source must be one of {Q_SOURCES}, got {q_source!r}")
    if q_source == "model" and qmodel is None and model.config.uses_future_batch:
        raise ValueError("q_source='model' needs the Q-model to embed")
    extra = {"encoder": encoder, "observation_space": observation_space, "q_source": q_source, "gamma": float(gamma), "qmodel": None}
    if qmodel is not None and q_source == "model":
        extra["qmodel"] = {"config": dataclasses.asdict(qmodel.config), "model": qmodel.state_dict()}
    return Checkpoint(AGENT_KIND, dataclasses.asdict(model.config), model.state_dict(), train_config, iteration,
                      None if optimizer is None else optimizer.state_dict(), None, best_val, extra)


def save_agent(path: str | Path, model: NavQModel, **kwargs) -> Path:
    return save_checkpoint(path, agent_checkpoint(model, **kwargs))


def load_agent(path: str | Path, device: torch.device | str = "cpu") -> AgentBundle:
    """Load a "navq" checkpoint; NavqInputError naming the file when anything is off."""
    from navq_core.models.qmodel import QModel, QModelConfig

    device = torch.device(device)
    ckpt = load_checkpoint(path, AGENT_KIND, map_location=device)
    extra = ckpt.extra or {}
    for key in ("encoder", "observation_space", "q_source"):
        if key not in extra:
            raise NavqInputError(f"agent checkpoint lacks '{key}'", path)
    model = NavQModel(config_from_dict(NavQConfig, ckpt.config, path))
    check_state_dict(model, ckpt.model, path)
    model.load_state_dict(ckpt.model)
    qmodel = None
    if extra["q_source"] == "model" and model.config.uses_future_batch:
        q = extra.get("qmodel")
        if not q:
            raise NavqInputError("agent checkpoint with q_source 'model' embeds no Q-model", path)
        qmodel = QModel(config_from_dict(QModelConfig, q["config"], path))
        check_state_dict(qmodel, q["model"], path)
        qmodel.load_state_dict(q["model"])
        qmodel = qmodel.to(device).eval()
        if qmodel.config.q_dim != model.config.q_dim:
            raise NavqInputError(f"embedded Q-model gives {qmodel.config.q_dim}-d features, the agent expects {model.config.q_dim}", path)
    log.info("loaded agent %s (%s, q_source %s)", path, "NavQ" if model.config.uses_future_batch else "history-only", extra["q_source"])
    return AgentBundle(model.to(device).eval(), qmodel, extra["encoder"], extra["observation_space"], extra["q_source"], float(extra.get("gamma", 0.5)), str(path))


__all__ = ["AGENT_KIND", "QMODEL_KIND", "AgentBundle", "agent_checkpoint", "load_agent", "save_agent"]
