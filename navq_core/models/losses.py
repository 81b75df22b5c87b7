"""Training losses of both models: the NavQ agent's (stages 2-3) and the Q-model's (stage 1).

The agent (paper 3.4, supplementary "Training Tasks"): SAP (single-step action prediction) on
the fused / global / local / future logits, OG (object grounding), the two progress tasks and the
optional room-type task (issue #13). Every loss is a mean over the targets that are not
IGNORE_INDEX and is 0 (still differentiable) when all of them are.

The Q-model: the Q regression (``q_loss``), the candidate ranking term (``rank_loss``) and the
MAE warm-up's reconstruction (``recon_loss``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from navq_core.constants import IGNORE_INDEX
from navq_core.models.batch import PROGRESS_BINS, StepBatch, StepOutput


def _cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(N, K) logits (may hold -inf), (N,) long targets -> mean CE over non-ignored rows."""
    assert logits.shape[:1] == target.shape, f"logits {tuple(logits.shape)} vs target {tuple(target.shape)}"
    valid = target != IGNORE_INDEX
    # Drop ignored rows first: a row of all -inf (no objects) would give nan gradients.
    logits, target = logits[valid], target[valid]
    if target.numel() > 0:
        if bool(((target < 0) | (target >= logits.shape[1])).any()):
            raise ValueError(f"targets outside [0, {logits.shape[1]}) (use IGNORE_INDEX to skip a row)")
        if not bool(torch.isfinite(logits.gather(1, target[:, None])).all()):
            raise ValueError("a target points at a masked (-inf) logit: not an allowed choice")
    return F.cross_entropy(logits, target, reduction="sum") / max(target.numel(), 1)


def sap_loss(logits: torch.Tensor, target_slot: torch.Tensor) -> torch.Tensor:
    """(B, G) action logits (fused / global / future; or (B, 1 + C) local), (B,) target slot."""
    return _cross_entropy(logits, target_slot)


def og_loss(obj_logits: torch.Tensor, target_obj: torch.Tensor) -> torch.Tensor:
    """(B, O) object logits, (B,) index of the target object (IGNORE_INDEX off the goal)."""
    return _cross_entropy(obj_logits, target_obj)


def progress_bins(ratio: torch.Tensor) -> torch.Tensor:
    """Progress ratio, clipped to [0, 1] -> long bin in [0, PROGRESS_BINS) (1.0 in the last)."""
    bins = (ratio.clamp(0.0, 1.0) * PROGRESS_BINS).long()
    return bins.clamp(max=PROGRESS_BINS - 1)


def progress_loss(logits: torch.Tensor, ratio: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, G, PROGRESS_BINS) logits, (B, G) ratio s1 or s2, (B, G) bool slots to supervise.

    s1(A) = (d(S, C) + d(C, A)) / D1 with GE's logits, s2(A) = d(A, G) / D2 with FE's.
    """
    assert logits.shape == (*ratio.shape, PROGRESS_BINS), f"logits {tuple(logits.shape)} vs ratio {tuple(ratio.shape)}"
    assert mask.shape == ratio.shape, f"mask {tuple(mask.shape)} vs ratio {tuple(ratio.shape)}"
    target = progress_bins(ratio).masked_fill(~mask, IGNORE_INDEX)  # (B, G)
    return _cross_entropy(logits.flatten(0, 1), target.flatten())


@dataclass(frozen=True)
class StepTargets:
    """The pseudo expert's labels of one batched step (B rows, G global slots)."""

    expert_slot: torch.Tensor  # (B,) long: global slot the expert picks (0 = stop)
    local_target: torch.Tensor  # (B,) long: index in [stop] + candidates, IGNORE_INDEX when no neighbour
    object_target: torch.Tensor  # (B,) long: target object when the expert stops here, else IGNORE_INDEX
    progress_history: torch.Tensor  # (B, G) s1 ratios
    progress_future: torch.Tensor  # (B, G) s2 ratios
    room: torch.Tensor | None = None  # (B, G) long room class per slot, IGNORE_INDEX where unknown; None = no room labels


def room_loss(logits: torch.Tensor, room: torch.Tensor) -> torch.Tensor:
    """(B, G, K) room logits, (B, G) long classes (IGNORE_INDEX: padding, [stop], unlabelled)."""
    assert logits.shape[:2] == room.shape, f"room logits {tuple(logits.shape)} vs targets {tuple(room.shape)}"
    return _cross_entropy(logits.flatten(0, 1), room.flatten())


def step_loss(out: StepOutput, batch: StepBatch, targets: StepTargets, og_weight: float = 1.0,
              progress_weight: float = 1.0, room_weight: float = 0.0) -> torch.Tensor:
    """SAP (fused + global + local + future) + OG + progress (+ room) losses of one step.

    The same for a step of an online rollout and for a batch of offline sampled states. The
    room task needs a room head and room targets (the offline sampler's, given room labels).
    """
    slot = targets.expert_slot
    loss = sap_loss(out.fused, slot) + sap_loss(out.global_logits, slot)
    loss = loss + sap_loss(out.local_logits, targets.local_target)
    if out.future_logits is not None:
        loss = loss + sap_loss(out.future_logits, slot)
    loss = loss + og_weight * og_loss(out.obj_logits, targets.object_target)
    if progress_weight > 0:
        unvisited = batch.graph.node_mask & ~batch.graph.visited
        unvisited[:, 0] = False  # [stop] has no progress ratio
        loss = loss + progress_weight * progress_loss(out.progress_history, targets.progress_history, unvisited)
        if out.progress_future is not None:
            loss = loss + progress_weight * progress_loss(out.progress_future, targets.progress_future, unvisited)
    if room_weight > 0:
        if out.room_logits is None or targets.room is None:
            raise ValueError("room_weight > 0 needs a room head (model.room_classes) and room targets (room labels)")
        loss = loss + room_weight * room_loss(out.room_logits, targets.room)
    return loss


# ----------------------------------------------------------------------------- stage 1 (the Q-model)
# Training losses sum the squared error over feature dims (mean over candidates / tokens):
# per-element means of unit-norm text features are ~1e-3, and gradients that small reach
# Adam's eps and slow learning. Reported metrics (val_mse) are per-element means.
def q_loss(q: torch.Tensor, target: torch.Tensor, cand_mask: torch.Tensor) -> torch.Tensor:
    """Squared L2 error per real candidate, averaged: q, target (B, C, Dq), cand_mask (B, C)."""
    return (q - target).pow(2).sum(dim=-1)[cand_mask].mean()


def centre(x: torch.Tensor, cand_mask: torch.Tensor) -> torch.Tensor:
    """x (B, C, D) minus its mean over each row's real candidates; padded candidates are zero."""
    w = cand_mask[..., None].to(x.dtype)  # (B, C, 1)
    mean = (x * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp(min=1)
    return (x - mean) * w


def rank_loss(q: torch.Tensor, target: torch.Tensor, cand_mask: torch.Tensor, temperature: float) -> torch.Tensor:
    """InfoNCE over a walk's candidates: each centred prediction should be nearest (cosine) its
    own centred target among the walk's. Mean over the candidates of walks with >= 2; q, target
    (B, C, Dq), cand_mask (B, C). What QScore.match counts, made differentiable."""
    multi = cand_mask.sum(dim=1) >= 2
    if not bool(multi.any()):
        return q.sum() * 0.0
    q, target, m = q[multi], target[multi], cand_mask[multi]
    pc = F.normalize(centre(q.float(), m), dim=-1)
    tc = F.normalize(centre(target.float(), m), dim=-1)
    logits = (pc @ tc.transpose(1, 2)) / temperature  # (b, C, C): prediction i vs target j
    logits = logits.masked_fill(~m[:, None, :], -math.inf)
    own = torch.arange(logits.shape[1], device=logits.device).expand(logits.shape[0], -1)  # (b, C)
    return F.cross_entropy(logits[m], own[m])


def recon_loss(recon: torch.Tensor, views: torch.Tensor, mae_mask: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
    """Squared L2 error at the masked real view tokens, averaged: recon, views (B, Tn, 12, D)."""
    masked = mae_mask & node_mask[..., None]  # (B, Tn, 12)
    err = (recon - views).pow(2).sum(dim=-1)  # (B, Tn, 12)
    return err[masked].mean() if bool(masked.any()) else err.sum() * 0.0
