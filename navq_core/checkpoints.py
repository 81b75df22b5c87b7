"""Checkpoints: every navq model file is written and read here (one module, no train/ import).

One torch.save'd dict per file, read back only with ``weights_only=True`` (a file whose
pickle would run code is refused by torch's restricted unpickler).

Layout (every kind)::

    {"kind": "qmodel" | "navq" | ..., "config": asdict(model config), "model": state_dict,
     "train_config": asdict(training config) | None, "iter": int,
     "optimizer": optimizer state | None, "rng_state": torch RNG state | None,
     "best_val": float | None, "extra": kind-specific dict | None}

Loading checks the kind, rebuilds the model config (a missing or unknown key is an
error) and compares every tensor's shape before ``load_state_dict``, so a mismatched file
gives a :class:`NavqInputError` naming the file and the first differences.

Kinds: ``"qmodel"`` (stage 1, :func:`load_qmodel`) and ``"navq"`` (an agent: its weights
plus everything ``navq eval`` and agent_node need to run it alone: its config, the
text-encoder spec of the observation space it was trained in, where its Q-features come
from, and the Q-model weights embedded; :func:`load_agent`). :func:`load_q_model` reads
the Q-model out of either kind (what qmodel_node serves; :func:`load_q_source` also hands over the agent, for FE beside the Q-model).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
import torch.nn as nn

from navq_core.constants import DEFAULT_GAMMA, Q_SOURCE_KINDS
from navq_core.errors import NavqInputError
from navq_core.observations import BBOX, parse_observations
from navq_core.observations.duet import ImageObservations, parse_image_record
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.models.qmodel import QModel, QModelConfig
from navq_core.paths import resolve

logger = logging.getLogger(__name__)

QMODEL_KIND = "qmodel"
AGENT_KIND = "navq"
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
    extra: dict[str, Any] | None = None  # kind-specific payload (an agent's encoder spec and embedded Q-model)


def save_checkpoint(path: str | Path, ckpt: Checkpoint) -> Path:
    """Write atomically (a temp file, then rename), so a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(dataclasses.asdict(ckpt), tmp)
    os.replace(tmp, path)
    return path


def config_diff(theirs: dict[str, Any], mine: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
    """The model-config fields where a checkpoint's (``theirs``) and a run's differ: {field: (file, run)}."""
    return {k: (theirs.get(k), mine.get(k)) for k in dict.fromkeys([*theirs, *mine]) if theirs.get(k) != mine.get(k)}


def half_weights(ckpt: Checkpoint) -> Checkpoint:
    """A copy for shipping: the model's fp32 weights stored as fp16, no optimizer or RNG state;
    loading casts them back into the fp32 modules. An embedded Q-model stays as it is: it must
    equal the Q-model file it came from (qmodel_node and the agent use the same weights)."""
    half = {k: v.half() if v.dtype == torch.float32 else v for k, v in ckpt.model.items()}
    return dataclasses.replace(ckpt, model=half, optimizer=None, rng_state=None)


def load_checkpoint(path: str | Path, expected_kind: str, map_location: torch.device | str = "cpu") -> Checkpoint:
    """Read a checkpoint of ``expected_kind`` (NavqInputError naming the file otherwise); ``path``
    may be a ``package://`` URI of a shipped one (navq_core.paths)."""
    path = resolve(path)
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
    hints = typing.get_type_hints(cls)
    values = {k: config_from_dict(hints[k], v, source) if dataclasses.is_dataclass(hints[k]) and isinstance(v, Mapping) else v
              for k, v in data.items()}  # sections (e.g. an agent config's model) are config dataclasses too
    try:
        return cls(**values)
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


def _observations_of(extra: dict, path: str | Path, what: str) -> str:
    try:
        return parse_observations(extra.get("observations", BBOX)).name
    except NavqInputError as err:
        raise NavqInputError(f"{what}'s 'observations': {err}", path) from None


def agent_observations(path: str | Path) -> str:
    """The observation model an agent checkpoint was trained on (older checkpoints: bbox), without building its model."""
    return _observations_of(load_checkpoint(path, AGENT_KIND).extra or {}, path, "agent checkpoint")


def qmodel_observations(path: str | Path) -> str:
    """The observation model a Q-model checkpoint's views came from (``data.observations`` of its
    training config; checkpoints from before observation models, and synthetic ones: bbox)."""
    data = (load_checkpoint(path, QMODEL_KIND).train_config or {}).get("data") or {}
    return _observations_of(data, path, "Q-model checkpoint's data")


@dataclass
class AgentBundle:
    """A loaded agent, ready for NavQAgent (models in eval mode)."""

    model: NavQModel
    qmodel: torch.nn.Module | None  # the frozen Q-model when q_source == "model"
    encoder: str  # text encoder spec of the observation space (e.g. "minilm")
    observation_space: str  # e.g. "text:minilm-l6-v2"; a bridge in another mode must refuse it
    q_source: str
    gamma: float  # of the ground-truth Q-features (q_source == "gt")
    source: str  # the checkpoint file
    observations: str = BBOX  # the observation model of its training views (navq_core.observations); older checkpoints: bbox
    # An image agent's image rows, e.g. "duet:vit-b16-imagenet:768" (navq_core.observations.duet); "": a text agent
    image_observations: str = ""

    @property
    def history_only(self) -> bool:
        return not self.model.config.uses_future_batch

    def image(self, view_features: str | Path, object_features: str | Path) -> ImageObservations:
        """An image agent's observations read from the user's files (its recorded model and width)."""
        model, width = parse_image_record(self.image_observations, self.source)
        return ImageObservations(str(view_features), str(object_features), width, model)


def agent_checkpoint(model: NavQModel, *, encoder: str, observation_space: str, q_source: str, observations: str = BBOX, qmodel: torch.nn.Module | None = None,
                     gamma: float = DEFAULT_GAMMA, train_config: dict | None = None, iteration: int = 0, optimizer: torch.optim.Optimizer | None = None,
                     best_val: float | None = None, image_observations: str = "") -> Checkpoint:
    """Build an agent checkpoint (the Q-model's config and weights are embedded)."""
    if q_source not in Q_SOURCE_KINDS:
        raise ValueError(f"q_source must be one of {Q_SOURCE_KINDS}, got {q_source!r}")
    if q_source == "model" and qmodel is None and model.config.uses_future_batch:
        raise ValueError("q_source='model' needs the Q-model to embed")
    extra = {"encoder": encoder, "observation_space": observation_space, "q_source": q_source, "gamma": float(gamma), "qmodel": None,
             "observations": parse_observations(observations).name}
    if image_observations:
        extra["image_observations"] = image_observations
    if qmodel is not None and q_source == "model":
        extra["qmodel"] = {"config": dataclasses.asdict(qmodel.config), "model": qmodel.state_dict()}
    return Checkpoint(AGENT_KIND, dataclasses.asdict(model.config), model.state_dict(), train_config, iteration,
                      None if optimizer is None else optimizer.state_dict(), None, best_val, extra)


def save_agent(path: str | Path, model: NavQModel, **kwargs) -> Path:
    return save_checkpoint(path, agent_checkpoint(model, **kwargs))


def load_agent(path: str | Path, device: torch.device | str = "cpu") -> AgentBundle:
    """Load a "navq" checkpoint; NavqInputError naming the file when anything is off."""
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
    logger.info("loaded agent %s (%s, q_source %s)", path, "NavQ" if model.config.uses_future_batch else "history-only", extra["q_source"])
    observations = _observations_of(extra, path, "agent checkpoint")
    image = str(extra.get("image_observations", ""))
    if image and parse_image_record(image, path)[1] != model.config.view_dim:
        raise NavqInputError(f"agent checkpoint's image_observations {image} does not fit its view_dim {model.config.view_dim}", path)
    return AgentBundle(model.to(device).eval(), qmodel, extra["encoder"], extra["observation_space"], extra["q_source"],
                       float(extra.get("gamma", DEFAULT_GAMMA)), str(path), observations, image)


def checkpoint_kind(path: str | Path) -> str | None:
    """The ``kind`` a navq checkpoint file declares (None when it is no readable navq checkpoint)."""
    try:
        raw = torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise NavqInputError("checkpoint file not found", path) from None
    except Exception:  # not a torch file at all: the caller's load_checkpoint words the error
        return None
    return raw.get("kind") if isinstance(raw, dict) else None


def load_q_model(path: str | Path, device: torch.device | str = "cpu") -> QModel:
    """The Q-model of a 'qmodel' checkpoint or embedded in a 'navq' agent checkpoint (qmodel_node's input)."""
    return load_q_source(path, device)[0]


def load_q_source(path: str | Path, device: torch.device | str = "cpu") -> tuple[QModel, AgentBundle | None]:
    """``load_q_model`` and, for a 'navq' agent checkpoint, the whole agent it came from (None
    for a 'qmodel' checkpoint): qmodel_node's one read of its checkpoint."""
    kind = checkpoint_kind(path)
    if kind == AGENT_KIND:
        bundle = load_agent(path, device)
        if bundle.qmodel is None:
            raise NavqInputError("this agent checkpoint embeds no Q-model (a history-only agent, or q_source is not "
                                 "'model'): run it without qmodel_node", path)
        return bundle.qmodel, bundle
    if kind == QMODEL_KIND:
        return load_qmodel(path, torch.device(device)), None
    load_checkpoint(path, QMODEL_KIND)  # raises the precise NavqInputError
    raise NavqInputError(f"a {kind!r} checkpoint holds no Q-model", path)


__all__ = ["AGENT_KIND", "QMODEL_KIND", "AgentBundle", "Checkpoint", "agent_checkpoint", "check_state_dict", "checkpoint_kind", "config_diff",
           "config_from_dict", "half_weights", "load_agent", "load_checkpoint", "load_q_model", "load_q_source", "load_qmodel", "qmodel_observations", "agent_observations", "save_agent",
           "save_checkpoint"]
