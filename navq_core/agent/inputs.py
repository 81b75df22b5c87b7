"""StepInput: one observation as features, the form both the in-process evaluator and the
ROS nodes hand to the policy (sim_node publishes exactly these fields)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navq_core.encoders.base import TextEncoder
from navq_core.features import SceneFeatures
from navq_core.types import Candidate, Observation


@dataclass(frozen=True)
class ObjectInput:
    obj_id: str
    feature: np.ndarray  # (D,) encoded name (text space) or visual feature
    heading: float
    elevation: float
    size: float


@dataclass(frozen=True)
class StepInput:
    """Features of the agent's current viewpoint at one decision step."""

    instr_id: str
    step: int
    node_id: str
    position: np.ndarray  # (3,)
    heading: float
    views: np.ndarray  # (36, D) view features
    candidates: tuple[Candidate, ...]
    objects: tuple[ObjectInput, ...]
    blocked: tuple[tuple[str, str], ...] = ()  # edges (from, to) a robot failed to drive this episode; the agent drops them
    # Image views (DUET's rows, a robot's CLIP): the same views' text features, the Q-model's
    # space (R(N), Q-features, instruction match). None: ``views`` are that space.
    q_views: np.ndarray | None = None  # (36, Dq)

    @property
    def qspace_views(self) -> np.ndarray:
        """(36, Dq) the views in the Q-model's (text) space."""
        return self.views if self.q_views is None else self.q_views

    @property
    def descriptor(self) -> np.ndarray:
        """R(N) of this node: the mean view feature in the Q-model's space (DESIGN.md)."""
        return self.qspace_views.mean(axis=0)


def featurize(obs: Observation, features: SceneFeatures, object_encoder: TextEncoder | None) -> StepInput:
    """Turn a simulator observation into features (object names from ``features`` when it holds
    them, else through the encoder)."""
    objs = obs.view.objects
    feats = features.objects(obs.node_id)  # a feature store's pool: encoded once, before training
    if feats is not None:
        assert len(feats) == len(objs), f"{len(feats)} stored object features for {len(objs)} objects at {obs.node_id}"
    elif objs and object_encoder is None:
        raise ValueError("objects in the observation need an encoder for their names")
    else:
        feats = object_encoder.encode([o.name for o in objs]) if objs else np.zeros((0, features.dim), np.float32)
    objects = tuple(ObjectInput(o.obj_id, feats[k], o.heading, o.elevation, o.size) for k, o in enumerate(objs))
    return StepInput(obs.instr_id, obs.step, obs.node_id, np.asarray(obs.position, dtype=np.float64), obs.heading, features.view(obs.node_id), obs.candidates, objects,
                     q_views=features.q_view(obs.node_id))


@dataclass(frozen=True)
class InstructionInput:
    """An instruction as the agent consumes it."""

    tokens: np.ndarray  # (T, Dt) per-token embeddings (truncated to the model's max_text_len)
    goal: np.ndarray | None  # (Dt,) unit sentence embedding: the anchor of the instruction-match features (None: none)


def encode_instruction(encoder: TextEncoder, text: str, max_len: int) -> InstructionInput:
    """Encode one instruction (agent_node, benchmarks); batch code uses agent_data's helpers."""
    tokens = np.asarray(encoder.encode_tokens([text])[0][:max_len], dtype=np.float32)
    return InstructionInput(tokens, encoder.encode([text])[0])
