"""Checkpoints: one torch.save'd dict per file, read back only with ``weights_only=True``.

Layout (every kind)::

    {"kind": "qmodel" | "navq" | ..., "config": asdict(model config), "model": state_dict,
     "train_config": asdict(training config) | None, "iter": int,
     "optimizer": optimizer state | None, "rng_state": torch RNG state | None,
     "best_val": float | None, "extra": kind-specific dict | None}

Loading checks the kind, rebuilds the model config (a missing or unknown key is an
error) and compares every tensor's shape before ``load_state_dict``, so a mismatched file
gives a :class:`NavqInputError` naming the file and the first differences.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
import torch.nn as nn

from navq_core.errors import NavqInputError
from navq_core.models.qmodel import QModel, QModelConfig

logger = logging.getLogger(__name__)

QMODEL_KIND = "qmodel"
MAX_LISTED = 5  # mismatching keys named in an error message
_KEYS = ("kind", "config", "model")  # required in every checkpoint

ConfigT = TypeVar("ConfigT")


@dataclass
class Checkpoint:
    kind: str
    config: dict[str, Any]  # the model config, as a dict
    model: dict[str, torch.Tensor]  # state_dict
    train_config: dict[str, Any] | None = None
    iter: int = 0
    optimizer: dict[str, Any] | None = None
    rng_state: torch.Tensor | None = None
    best_val: float | None = None
    extra: dict[str, Any] | None = None  # kind-specific payload (e.g. an agent's encoder spec and embedded Q-model)
    extra: dict[str, Any] | None = None  # kind-specific payload (an agent embeds its Q-model here)


def save_checkpoint(path: str | Path, ckpt: Checkpoint) -> Path:
    """Write atomically (a temp file, then rename), so a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(dataclasses.asdict(ckpt), tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, expected_kind: str, map_location: torch.device | str = "cpu") -> Checkpoint:
    """Read a checkpoint of ``expected_kind`` (NavqInputError naming the file otherwise)."""
    path = Path(path)
    if not path.is_file():
        raise NavqInputError("checkpoint file not found", path)
    try:
        raw = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises many types for a corrupt or foreign file
        raise NavqInputError(f"not a readable navq checkpoint ({type(e).__name__}: {str(e).splitlines()[0][:200]})", path) from e
    if not isinstance(raw, dict) or any(k not in raw for k in _KEYS):
        have = sorted(raw) if isinstance(raw, dict) else type(raw).__name__
        raise NavqInputError(f"not a navq checkpoint: needs keys {list(_KEYS)}, has {have}", path)
    if raw["kind"] != expected_kind:
        raise NavqInputError(f"is a {raw['kind']!r} checkpoint, expected a {expected_kind!r} one", path)
    fields = {f.name for f in dataclasses.fields(Checkpoint)}
    return Checkpoint(**{k: v for k, v in raw.items() if k in fields})


def config_from_dict(cls: type[ConfigT], data: Mapping[str, Any], source: str | Path) -> ConfigT:
    """Rebuild a config dataclass from a checkpoint's dict: every field present, no extras --
    except fields the class lists in ``ADDED_LATER``, whose defaults are the behaviour of
    the checkpoints written before they existed."""
    names = {f.name for f in dataclasses.fields(cls)}
    optional = set(getattr(cls, "ADDED_LATER", ()))
    missing, unknown = sorted(names - set(data) - optional), sorted(set(data) - names)
    if missing or unknown:
        raise NavqInputError(f"{cls.__name__} in the checkpoint does not match this code: "
                             f"missing keys {missing}, unknown keys {unknown}", source)
    try:
        return cls(**data)
    except (TypeError, ValueError) as e:
        raise NavqInputError(f"bad {cls.__name__} in the checkpoint: {e}", source) from e


def check_state_dict(model: nn.Module, state: Mapping[str, torch.Tensor], source: str | Path) -> None:
    """Same keys and shapes as ``model``'s state_dict, else NavqInputError listing the differences."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unknown = sorted(set(state) - set(expected))
    shapes = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(v.shape)}"
              for k, v in expected.items() if k in state and tuple(state[k].shape) != tuple(v.shape)]
    if missing or unknown or shapes:
        parts = [f"{what} {items[:MAX_LISTED]}{' ...' if len(items) > MAX_LISTED else ''}"
                 for what, items in (("missing", missing), ("unexpected", unknown), ("shape mismatch", shapes)) if items]
        raise NavqInputError(f"weights do not fit {type(model).__name__}: " + "; ".join(parts), source)


def load_qmodel(path: str | Path, device: torch.device | None = None) -> QModel:
    """A QModel from a 'qmodel' checkpoint, on ``device`` (CPU by default), in eval mode."""
    device = device or torch.device("cpu")
    ckpt = load_checkpoint(path, QMODEL_KIND, map_location=device)
    model = QModel(config_from_dict(QModelConfig, ckpt.config, path))
    check_state_dict(model, ckpt.model, path)
    model.load_state_dict(ckpt.model)
    logger.info("loaded Q-model %s (iter %d, d_model %d)", path, ckpt.iter, model.config.d_model)
    return model.to(device).eval()
