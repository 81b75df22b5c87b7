"""The tensors the agent model takes at one decision step (B episodes, padded).

The runtime (:class:`navq_core.agent.navq_agent.NavQAgent`) builds these from its
topological maps; the model (navq_core.models.navq) never sees node ids. One step is a
:class:`StepBatch`, the input of ``NavQModel.forward``. Index 0 of every global-graph axis
is the [stop] slot; local candidate axes are prefixed by a [stop] slot inside the model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

PROGRESS_BINS = 5  # the progress tasks classify a ratio clipped to [0, 1] into 5 bins


@dataclass
class TextBatch:
    tokens: torch.Tensor  # (B, T, Dt) frozen sentence-encoder token embeddings
    mask: torch.Tensor  # (B, T) bool, True = real token


@dataclass
class PanoramaBatch:
    """The current viewpoint of each episode."""

    view_feats: torch.Tensor  # (B, 36, Dv)
    view_angles: torch.Tensor  # (B, 36, ANGLE_DIM)
    cand_views: torch.Tensor  # (B, C) long: view index (0-35) that looks at each candidate
    cand_angles: torch.Tensor  # (B, C, ANGLE_DIM): the exact direction of each candidate
    cand_mask: torch.Tensor  # (B, C) bool
    obj_feats: torch.Tensor  # (B, O, Dv)
    obj_angles: torch.Tensor  # (B, O, ANGLE_DIM)
    obj_mask: torch.Tensor  # (B, O) bool
    # Instruction match: cosine similarity of each view / candidate view / object feature with
    # the instruction's sentence embedding (None = not available, read as 0). In the text
    # observation space this is the zero-shot frontier agent's signal, given to the model.
    view_match: torch.Tensor | None = None  # (B, 36)
    cand_match: torch.Tensor | None = None  # (B, C)
    obj_match: torch.Tensor | None = None  # (B, O)


class PanoramaTokens(NamedTuple):
    views: torch.Tensor  # (B, 36, H)
    candidates: torch.Tensor  # (B, C, H)
    objects: torch.Tensor  # (B, O, H)


@dataclass
class GraphBatch:
    """The agent's topological map (history branch), slot 0 = [stop]."""

    node_embeds: torch.Tensor  # (B, G, H): visited = mean panorama token; unvisited = running mean of candidate tokens
    node_mask: torch.Tensor  # (B, G) bool: real slot (stop slot True)
    visited: torch.Tensor  # (B, G) bool (stop slot False)
    step_ids: torch.Tensor  # (B, G) long: step a node was first visited (1-based), 0 = unvisited / stop
    pos_feats: torch.Tensor  # (B, G, POS_DIM)
    dist: torch.Tensor  # (B, G, G) float: shortest-path metres on the agent's map (stop row/col 0)
    cand_slots: torch.Tensor  # (B, C) long: global slot of each local candidate (0 where padded)


@dataclass
class FutureBatch:
    """Inputs of the future encoder: the same topology, other node contents."""

    node_feats: torch.Tensor  # (B, G, Dq): unvisited = mean Q-feature predicted for it; visited = R(N); stop = 0
    match: torch.Tensor | None = None  # (B, G): cosine of node_feats with the instruction embedding (None = 0)


@dataclass
class StepBatch:
    """One decision step of B episodes: ``NavQModel.forward``'s input.

    ``future`` None is the one way to say "no Q-features" (a history-only model, or a NavQ
    model whose Q-features are missing): the step is decided by GE + LE alone.
    """

    text_embeds: torch.Tensor  # (B, T, H) from NavQModel.encode_text (once per episode)
    text_mask: torch.Tensor  # (B, T) bool, True = real token
    tokens: PanoramaTokens  # from NavQModel.encode_panorama(pano)
    pano: PanoramaBatch
    graph: GraphBatch
    future: FutureBatch | None = None


class StepOutput(NamedTuple):
    fused: torch.Tensor  # (B, G) logits over global slots (stop = 0); -inf where not allowed
    global_logits: torch.Tensor  # (B, G) GE's logits (already gated), -inf where not allowed
    local_logits: torch.Tensor  # (B, 1 + C) LE's logits over [stop] + candidates (gated)
    future_logits: torch.Tensor | None  # (B, G) FE's logits (gated), None without a future branch
    fusion_weights: torch.Tensor  # (B, 3): weights of (GE, LE, FE); FE's is 0 without a future branch
    obj_logits: torch.Tensor  # (B, O), -inf on padding
    progress_history: torch.Tensor | None  # (B, G, PROGRESS_BINS) from GE's node features, None without progress heads
    progress_future: torch.Tensor | None  # (B, G, PROGRESS_BINS) from FE's node features, None without FE or progress heads
    room_logits: torch.Tensor | None = None  # (B, G, room_classes) from GE's node features, None without a room head
