"""The Q-model: a Transformer that predicts a Q-feature for every candidate action.

NavQ paper 3.2 and supplementary "Details of the Q-Model". For a trajectory of T nodes and
C candidate moves at its last node the input sequence is (13 T - 1 + C tokens)::

    [v0_0 .. v0_11] a0 [v1_0 .. v1_11] a1 ... [v{T-1}_0 .. v{T-1}_11] c_0 .. c_{C-1}

``v_i_k``: the 36 views of node i pooled into 12 heading columns (mean over the 3
elevation rows), Linear-projected; ``a_i``: the move node i -> i+1 (sin/cos heading, sin/cos
elevation), projected; ``c_j``: a candidate move, encoded like an action. Every token gets
a learned order embedding (node index; a_i shares node i's, candidates the last node's)
plus one of 13 learned slot embeddings (12 view slots + the action slot, which actions and
candidates share). The outputs at the candidate tokens, through a Linear head, are the
predicted Q-features.

Attention is block-causal at node granularity. Each token has a *stage*: 2i for node i's
views, 2i + 1 for action i, 2(T - 1) + 1 for the candidates. A token attends to every token
of an earlier stage; node i's 12 view tokens also attend to each other; actions and
candidates attend to themselves only (so candidates never see each other). Hence nothing
ever attends forward: a node's tokens are final once it is added, which is what makes the
per-layer K/V cache of :class:`QModelSession` exact, and a candidate's output independent
of the other candidates (a candidate is exactly "the next action token").

Batches of different lengths are padded: each sample gets ``Tn`` node blocks of 13 tokens
(slot 12 of block i holding action i) followed by ``C`` candidate slots; padded tokens are
never attended to.

MAE warm-up: ``QBatch.mae_mask`` zeroes the input features of some view tokens and the
model also returns, from an MLP head, a reconstruction of every pooled view feature (the
loss is taken at the masked ones).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from navq_core.config import ConfigError, allowed, check_fields
from navq_core.constants import HEADING_STEP, MOVE_ANGLE_DIM, NUM_ELEVATIONS, NUM_HEADINGS, NUM_VIEWS
from navq_core.graph.geometry import angle_features

NUM_SLOTS = NUM_HEADINGS + 1  # per node block: 12 view slots + 1 action slot
ACTION_SLOT = NUM_HEADINGS  # the slot index shared by actions and candidates
INIT_STD = 0.02  # GPT-2 / nanoGPT initialisation


@dataclass
class QModelConfig:
    in_dim: int = allowed(384, ge=1)  # view feature dim (MiniLM: 384, CLIP ViT-B/16: 512)
    q_dim: int = allowed(384, ge=1)  # Q-feature dim = dim of the node descriptor R(N)
    d_model: int = allowed(128, ge=1)  # paper: 768
    n_layer: int = allowed(4, ge=1)
    n_head: int = allowed(4, ge=1)  # paper: 12
    dropout: float = allowed(0.0, ge=0.0, lt=1.0)
    max_nodes: int = allowed(64, ge=1)  # size of the order embedding: the longest trajectory the model takes
    mask_ratio: float = allowed(0.15, ge=0.0, lt=1.0)  # share of view tokens zeroed in MAE warm-up
    bias: bool = True  # biases in Linear layers and LayerNorms
    # Not in the paper: add the projected orientation of each heading column (the move
    # projection applied to its heading, elevation 0) to its view tokens, so a candidate's
    # token can find the views that look toward it; otherwise the model must learn which
    # of the 12 learned slots matches which sin/cos orientation.
    heading_embed: bool = True

    def __post_init__(self) -> None:
        check_fields(self)
        if self.d_model % self.n_head:
            raise ConfigError("d_model", self.d_model, f"must be a multiple of n_head ({self.n_head})")


@dataclass
class QBatch:
    """Q-model input for B trajectories, padded (see the module docstring)."""

    views: torch.Tensor  # (B, Tn, 12, in_dim) heading-pooled view features of each node
    node_mask: torch.Tensor  # (B, Tn) bool: real node; True on a prefix of each row (>= 1 node)
    moves: torch.Tensor  # (B, Tn, 4) move node i -> i + 1; rows >= T - 1 are padding
    cand_angles: torch.Tensor  # (B, C, 4) candidate moves at the last node
    cand_mask: torch.Tensor  # (B, C) bool: real candidate
    mae_mask: torch.Tensor | None = None  # (B, Tn, 12) bool: view tokens zeroed (MAE warm-up)

    def to(self, device: torch.device) -> QBatch:
        return QBatch(**{f.name: None if (t := getattr(self, f.name)) is None else t.to(device)
                         for f in dataclasses.fields(self)})


class QOutput(NamedTuple):
    q: torch.Tensor  # (B, C, q_dim) predicted Q-features (padding: arbitrary)
    recon: torch.Tensor | None  # (B, Tn, 12, in_dim) reconstructed pooled views, when mae_mask is given


def pool_headings(views: torch.Tensor) -> torch.Tensor:
    """(..., 36, D) -> (..., 12, D): mean over the 3 elevation rows (view k = 12 row + col)."""
    assert views.shape[-2] == NUM_VIEWS, f"expected {NUM_VIEWS} views, got shape {tuple(views.shape)}"
    return views.unflatten(-2, (NUM_ELEVATIONS, NUM_HEADINGS)).mean(dim=-3)


# ----------------------------------------------------------------------------- modules
class SelfAttention(nn.Module):
    """Multi-head self-attention with a boolean mask and an optional K/V prefix (cache)."""

    def __init__(self, config: QModelConfig) -> None:
        super().__init__()
        self.n_head = config.n_head
        self.c_attn = nn.Linear(config.d_model, 3 * config.d_model, bias=config.bias)
        self.c_proj = nn.Linear(config.d_model, config.d_model, bias=config.bias)
        self.dropout = config.dropout
        self.resid_dropout = nn.Dropout(config.dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor,
                past: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        B, T, C = x.size()  # mask: (B or 1, 1, T, T_past + T), True = may attend
        q, k, v = self.c_attn(x).split(C, dim=2)
        q, k, v = (t.view(B, T, self.n_head, C // self.n_head).transpose(1, 2) for t in (q, k, v))  # (B, nh, T, hs)
        if past is not None:
            k, v = torch.cat([past[0], k], dim=2), torch.cat([past[1], v], dim=2)  # (B, nh, T_past + T, hs)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0)
        y = y.transpose(1, 2).contiguous().view(B, T, C)  # (B, T, C)
        return self.resid_dropout(self.c_proj(y)), (k, v)


class MLP(nn.Module):
    def __init__(self, config: QModelConfig) -> None:
        super().__init__()
        self.c_fc = nn.Linear(config.d_model, 4 * config.d_model, bias=config.bias)
        self.c_proj = nn.Linear(4 * config.d_model, config.d_model, bias=config.bias)
        self.dropout = nn.Dropout(config.dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(self.c_proj(F.gelu(self.c_fc(x))))


class Block(nn.Module):
    """Pre-norm Transformer block; returns this layer's K/V of the tokens it was given."""

    def __init__(self, config: QModelConfig) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(config.d_model, bias=config.bias)
        self.attn = SelfAttention(config)
        self.ln_2 = nn.LayerNorm(config.d_model, bias=config.bias)
        self.mlp = MLP(config)

    def forward(self, x: torch.Tensor, mask: torch.Tensor,
                past: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        a, kv = self.attn(self.ln_1(x), mask, past)
        x = x + a
        x = x + self.mlp(self.ln_2(x))
        return x, kv


class TokenEmbedding(nn.Module):
    """Content projections (views, moves) plus order and intra-node slot embeddings."""

    def __init__(self, config: QModelConfig) -> None:
        super().__init__()
        self.max_nodes = config.max_nodes
        self.view_proj = nn.Sequential(nn.Linear(config.in_dim, config.d_model, bias=config.bias),
                                       nn.LayerNorm(config.d_model, bias=config.bias))
        self.move_proj = nn.Sequential(nn.Linear(MOVE_ANGLE_DIM, config.d_model, bias=config.bias),
                                       nn.LayerNorm(config.d_model, bias=config.bias))
        self.order = nn.Embedding(config.max_nodes, config.d_model)
        self.slot = nn.Embedding(NUM_SLOTS, config.d_model)
        self.drop = nn.Dropout(config.dropout)
        self.heading_embed = config.heading_embed
        columns = [angle_features(col * HEADING_STEP, 0.0) for col in range(NUM_HEADINGS)]
        self.register_buffer("column_angles", torch.from_numpy(np.stack(columns)), persistent=False)  # (12, 4)

    def views(self, views: torch.Tensor, order: torch.Tensor) -> torch.Tensor:
        """views (B, n, 12, in_dim), order (B, n) node indices -> (B, n, 12, d)."""
        assert int(order.max()) < self.max_nodes, f"trajectory of {int(order.max()) + 1} nodes > max_nodes = {self.max_nodes}"
        slots = self.slot.weight[:NUM_HEADINGS]  # (12, d)
        if self.heading_embed:
            slots = slots + self.move_proj(self.column_angles)  # (12, d)
        return self.drop(self.view_proj(views) + self.order(order)[:, :, None, :] + slots)

    def moves(self, angles: torch.Tensor, order: torch.Tensor) -> torch.Tensor:
        """angles (B, n, 4), order (B, n) index of the node the move leaves -> (B, n, d)."""
        assert int(order.max()) < self.max_nodes, f"trajectory of {int(order.max()) + 1} nodes > max_nodes = {self.max_nodes}"
        return self.drop(self.move_proj(angles) + self.order(order) + self.slot.weight[ACTION_SLOT])


class ReconHead(nn.Module):
    """MAE head: reconstructs a pooled view feature from a view token's final state."""

    def __init__(self, config: QModelConfig) -> None:
        super().__init__()
        self.fc = nn.Linear(config.d_model, config.d_model, bias=config.bias)
        self.out = nn.Linear(config.d_model, config.in_dim, bias=config.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(F.gelu(self.fc(x)))


# ----------------------------------------------------------------------------- model
class QModel(nn.Module):
    def __init__(self, config: QModelConfig) -> None:
        super().__init__()
        self.config = config
        self.embed = TokenEmbedding(config)
        self.blocks = nn.ModuleList([Block(config) for _ in range(config.n_layer)])
        self.ln_f = nn.LayerNorm(config.d_model, bias=config.bias)
        self.q_head = nn.Linear(config.d_model, config.q_dim, bias=config.bias)
        self.mae_head = ReconHead(config)
        self.apply(self._init_weights)
        for name, p in self.named_parameters():  # scaled residual projections (GPT-2)
            if name.endswith("c_proj.weight"):
                nn.init.normal_(p, mean=0.0, std=INIT_STD / math.sqrt(2 * config.n_layer))

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, (nn.Linear, nn.Embedding)):
            nn.init.normal_(module.weight, mean=0.0, std=INIT_STD)
        if isinstance(module, nn.Linear) and module.bias is not None:
            nn.init.zeros_(module.bias)

    def forward(self, batch: QBatch) -> QOutput:
        B, Tn = batch.node_mask.shape
        C = batch.cand_mask.shape[1]
        lengths = batch.node_mask.sum(dim=1)  # (B,)
        assert bool((lengths >= 1).all()), "every trajectory needs at least one node"
        views = batch.views if batch.mae_mask is None else batch.views.masked_fill(batch.mae_mask[..., None], 0.0)
        cands = self.embed.moves(batch.cand_angles, (lengths - 1)[:, None].expand(B, C))  # (B, C, d): at the last node
        x = torch.cat([self.embed_nodes(views, batch.moves), cands], dim=1)  # (B, L, d)
        x = self.encode(x, layout_mask(batch.node_mask, batch.cand_mask))
        q = self.head(x[:, Tn * NUM_SLOTS:])  # (B, C, q_dim)
        recon = None
        if batch.mae_mask is not None:
            view_states = self.ln_f(x)[:, :Tn * NUM_SLOTS].view(B, Tn, NUM_SLOTS, -1)[:, :, :NUM_HEADINGS]  # (B, Tn, 12, d)
            recon = self.mae_head(view_states)  # (B, Tn, 12, in_dim)
        return QOutput(q, recon)

    def embed_nodes(self, views: torch.Tensor, moves: torch.Tensor) -> torch.Tensor:
        """The node blocks' tokens (B, Tn * 13, d): per node its 12 pooled views (B, Tn, 12, in_dim),
        then the move out of it (B, Tn, 4), each with its order embedding."""
        B, Tn = views.shape[:2]
        order = torch.arange(Tn, device=views.device).expand(B, Tn)  # (B, Tn)
        return torch.cat([self.embed.views(views, order), self.embed.moves(moves, order)[:, :, None]], dim=2).flatten(1, 2)

    def encode(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Every block over tokens (B, L, d) under an attention mask (B, 1, L, L): the last states."""
        for block in self.blocks:
            x, _ = block(x, mask)
        return x

    def head(self, x: torch.Tensor) -> torch.Tensor:
        """Q-features (..., q_dim) of candidate tokens' last states (..., d)."""
        return self.q_head(self.ln_f(x))


def layout_mask(node_mask: torch.Tensor, cand_mask: torch.Tensor, cand_stage: torch.Tensor | None = None) -> torch.Tensor:
    """The block-causal attention mask (B, 1, L, L) of the padded layout (True = attend).

    A candidate sits at the stage after the node it leaves: by default the last node's
    (2 * length - 1); ``cand_stage`` (B, C) gives each its own, so the candidates of every
    step of a walk share one sequence (:func:`predict_every_step`). No token attends to a
    candidate but itself, so candidates never mix.
    """
    Tn = node_mask.shape[1]
    device = node_mask.device
    stage, is_view, valid = token_layout(node_mask, cand_mask)  # (B, L) each
    if cand_stage is not None:
        stage = torch.cat([stage[:, : Tn * NUM_SLOTS], cand_stage], dim=1)
    is_cand = torch.arange(stage.shape[1], device=device) >= Tn * NUM_SLOTS  # (L,)
    sq, sk = stage[:, :, None], stage[:, None, :]  # (B, L, 1), (B, 1, L)
    same_node_views = (sq == sk) & is_view[:, :, None] & is_view[:, None, :]
    eye = torch.eye(stage.shape[1], dtype=torch.bool, device=device)
    # Padding always sits at stages >= the candidates', so stages alone keep it from real
    # tokens; `valid` states it anyway. Every row keeps its diagonal: no empty softmax.
    allowed = ((valid & ~is_cand)[:, None, :] & ((sk < sq) | same_node_views)) | eye  # (B, L, L)
    return allowed[:, None]


def token_layout(node_mask: torch.Tensor, cand_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per token of the padded layout: stage (B, L) long, is_view (B, L), valid (B, L) bool."""
    B, Tn = node_mask.shape
    C = cand_mask.shape[1]
    device = node_mask.device
    assert bool((node_mask[:, :-1] | ~node_mask[:, 1:]).all()), "node_mask must be True on a prefix of each row"
    lengths = node_mask.sum(dim=1)  # (B,)
    node = torch.arange(Tn, device=device)
    block_stage = torch.stack([2 * node] * NUM_HEADINGS + [2 * node + 1], dim=1)  # (Tn, 13)
    stage = torch.cat([block_stage.flatten().expand(B, -1), (2 * lengths - 1)[:, None].expand(B, C)], dim=1)
    slot_is_view = torch.arange(NUM_SLOTS, device=device) < NUM_HEADINGS  # (13,)
    is_view = torch.cat([slot_is_view.repeat(Tn), torch.zeros(C, dtype=torch.bool, device=device)]).expand(B, -1)
    action_valid = torch.cat([node_mask[:, 1:], torch.zeros_like(node_mask[:, :1])], dim=1)  # action i iff node i + 1
    block_valid = torch.cat([node_mask[:, :, None].expand(B, Tn, NUM_HEADINGS), action_valid[:, :, None]], dim=2)
    valid = torch.cat([block_valid.flatten(1), cand_mask], dim=1)  # (B, L)
    return stage, is_view, valid


def param_counts(model: nn.Module) -> dict[str, int]:
    """Parameters per top-level module, plus 'total'."""
    counts = {name: sum(p.numel() for p in child.parameters()) for name, child in model.named_children()}
    counts["total"] = sum(p.numel() for p in model.parameters())
    return counts


# ----------------------------------------------------------------------------- batching
@dataclass(frozen=True)
class QTrajectory:
    """One episode's Q-model query: its nodes so far and the candidate moves at the last."""

    views: np.ndarray | torch.Tensor  # (T, 36, in_dim) view features of each trajectory node
    moves: np.ndarray | torch.Tensor  # (T - 1, 4) angle features of each move node i -> i + 1
    cand_angles: np.ndarray | torch.Tensor  # (C, 4) angle features of each candidate move


@dataclass(frozen=True)
class QWalk:
    """A whole walk, for the Q-features at every step in one pass (:func:`predict_every_step`)."""

    views: np.ndarray | torch.Tensor  # (T, 36, in_dim) view features of each node
    moves: np.ndarray | torch.Tensor  # (T - 1, 4) angle features of each move node i -> i + 1
    cands: Sequence[np.ndarray | torch.Tensor]  # T arrays (C_k, 4): the candidate moves at node k


def collate(views: Sequence[torch.Tensor], moves: Sequence[torch.Tensor], cands: Sequence[torch.Tensor],
            device: torch.device, mae_mask: Sequence[torch.Tensor] | None = None) -> QBatch:
    """Pad per-sample tensors into a QBatch.

    views[b]: (T_b, 12, in_dim) pooled; moves[b]: (T_b - 1, 4); cands[b]: (C_b, 4);
    mae_mask[b]: (T_b, 12) bool.
    """
    B = len(views)
    assert B and len(moves) == B and len(cands) == B, "views, moves and cands need one entry per sample"
    lengths = [int(v.shape[0]) for v in views]
    n_cand = [int(c.shape[0]) for c in cands]
    Tn, C, D = max(lengths), max(n_cand), int(views[0].shape[2])
    out_views = torch.zeros(B, Tn, NUM_HEADINGS, D)
    out_moves = torch.zeros(B, Tn, MOVE_ANGLE_DIM)
    out_cands = torch.zeros(B, C, MOVE_ANGLE_DIM)
    out_mae = None if mae_mask is None else torch.zeros(B, Tn, NUM_HEADINGS, dtype=torch.bool)
    for b in range(B):
        T = lengths[b]
        assert T >= 1 and tuple(moves[b].shape) == (T - 1, MOVE_ANGLE_DIM), \
            f"sample {b}: {T} nodes need ({T - 1}, {MOVE_ANGLE_DIM}) moves, got {tuple(moves[b].shape)}"
        out_views[b, :T] = torch.as_tensor(views[b])
        out_moves[b, :T - 1] = torch.as_tensor(moves[b])
        out_cands[b, :n_cand[b]] = torch.as_tensor(cands[b])
        if out_mae is not None:
            out_mae[b, :T] = torch.as_tensor(mae_mask[b])
    node_mask = torch.arange(Tn)[None, :] < torch.tensor(lengths)[:, None]
    cand_mask = torch.arange(C)[None, :] < torch.tensor(n_cand)[:, None]
    return QBatch(out_views, node_mask, out_moves, out_cands, cand_mask, out_mae).to(device)


@torch.no_grad()
def predict_batch(model: QModel, trajectories: Sequence[QTrajectory]) -> torch.Tensor:
    """Q-features for many episodes in one full forward: (B, C_max, q_dim), zero where padded."""
    device = next(model.parameters()).device
    as_float = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    batch = collate([pool_headings(as_float(t.views)) for t in trajectories],
                    [as_float(t.moves).reshape(-1, MOVE_ANGLE_DIM) for t in trajectories],
                    [as_float(t.cand_angles).reshape(-1, MOVE_ANGLE_DIM) for t in trajectories], device)
    q = model(batch).q  # (B, C, q_dim)
    return q.masked_fill(~batch.cand_mask[..., None], 0.0)


@torch.no_grad()
def predict_every_step(model: QModel, walks: Sequence[QWalk]) -> list[list[torch.Tensor]]:
    """Q-features at every step of whole trajectories, one full forward: what a session's
    ``step`` gives at each node, without a forward per prefix (``predict_batch`` would
    need one sequence per prefix: quadratic in the length).

    Returns per walk, per step k, (C_k, q_dim).

    The candidates of step k join the sequence at stage 2k + 1 (the stage they have in the
    prefix ending at node k): they see nodes 0..k and moves 0..k-1, exactly the prefix.
    Nothing attends to a candidate token but itself, so the steps' candidates do not mix.
    """
    device = next(model.parameters()).device
    as_float = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    B = len(walks)
    lengths = [len(w.cands) for w in walks]
    n_cands = [[int(np.shape(c)[0]) for c in w.cands] for w in walks]
    Tn, Cs = max(lengths), max(1, max(sum(n) for n in n_cands))
    batch = collate([pool_headings(as_float(w.views)) for w in walks], [as_float(w.moves).reshape(-1, MOVE_ANGLE_DIM) for w in walks],
                    [torch.zeros(1, MOVE_ANGLE_DIM)] * B, device)  # node blocks (its one candidate slot unused)
    cand_angles = torch.zeros(B, Cs, MOVE_ANGLE_DIM)
    cand_step = torch.zeros(B, Cs, dtype=torch.long)
    cand_mask = torch.zeros(B, Cs, dtype=torch.bool)
    for b, w in enumerate(walks):
        at = 0
        for k, c in enumerate(w.cands):
            n = n_cands[b][k]
            cand_angles[b, at : at + n] = as_float(c).reshape(n, MOVE_ANGLE_DIM)
            cand_step[b, at : at + n], cand_mask[b, at : at + n] = k, True
            at += n
    cand_angles, cand_step, cand_mask = cand_angles.to(device), cand_step.to(device), cand_mask.to(device)
    x = torch.cat([model.embed_nodes(batch.views, batch.moves), model.embed.moves(cand_angles, cand_step)], dim=1)  # (B, Tn 13 + Cs, d)
    x = model.encode(x, layout_mask(batch.node_mask, cand_mask, cand_stage=2 * cand_step + 1))
    q = model.head(x[:, Tn * NUM_SLOTS :])  # (B, Cs, q_dim)
    out = []
    for b in range(B):
        splits = torch.split(q[b, : sum(n_cands[b])], n_cands[b])
        out.append(list(splits))
    return out


# ----------------------------------------------------------------------------- incremental
class QModelSession:
    """Incremental inference for one episode: a per-layer K/V cache of the trajectory.

    ``add_node`` runs only the new tokens (the move into the node, then its 12 views)
    against the cache; ``predict`` runs only the candidate tokens and leaves the cache
    unchanged. Equal to the full forward (block-causal attention), in eval mode.

    Example::

        model.eval()
        session = QModelSession(model)
        session.add_node(views0, None)
        q = session.predict(cand_angles)          # (C, q_dim)
        session.add_node(views1, move_0_to_1)
    """

    def __init__(self, model: QModel) -> None:
        self.model = model
        self.device = next(model.parameters()).device
        self._cache: list[tuple[torch.Tensor, torch.Tensor]] | None = None
        self._num_nodes = 0

    def reset(self) -> None:
        self._cache, self._num_nodes = None, 0

    @property
    def num_nodes(self) -> int:
        return self._num_nodes

    @torch.no_grad()
    def add_node(self, views: np.ndarray | torch.Tensor, move: np.ndarray | torch.Tensor | None) -> None:
        """Append a node: views (36, in_dim); move (4,) from the previous node (None for the first)."""
        x, new = self._node_tokens(views, move)
        self._cache = self._run(x, self._mask(new))[1]
        self._num_nodes += 1

    @torch.no_grad()
    def step(self, views: np.ndarray | torch.Tensor, move: np.ndarray | torch.Tensor | None,
             cand_angles: np.ndarray | torch.Tensor) -> torch.Tensor:
        """``add_node`` then ``predict`` in one pass through the layers (half the ops):
        the node's tokens and the candidates' run together, the candidates masked out of
        the node's attention and of the cache. Returns (C, q_dim)."""
        cands = self._tensor(cand_angles).view(1, -1, MOVE_ANGLE_DIM)  # (1, C, 4)
        C = cands.shape[1]
        if C == 0:
            self.add_node(views, move)
            return torch.zeros(0, self.model.config.q_dim, device=self.device)
        x_node, new = self._node_tokens(views, move)
        n, T = x_node.shape[1], self._num_nodes
        x_cand = self.model.embed.moves(cands, torch.full((1, C), T, device=self.device))  # (1, C, d)
        both = torch.zeros(n + C, n + C, dtype=torch.bool, device=self.device)
        both[:n, :n] = new  # the node's tokens never see the candidates
        both[n:, :n] = True  # a candidate sees the whole new node ...
        both[n:, n:] = torch.eye(C, dtype=torch.bool, device=self.device)  # ... and itself
        x, kvs = self._run(torch.cat([x_node, x_cand], dim=1), self._mask(both))
        past = 0 if self._cache is None else self._cache[0][0].shape[2]
        self._cache = [(k[:, :, : past + n], v[:, :, : past + n]) for k, v in kvs]  # the candidates are not kept
        self._num_nodes += 1
        return self.model.head(x[:, n:])[0]

    def _node_tokens(self, views: np.ndarray | torch.Tensor, move: np.ndarray | torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The new node's tokens (1, n, d) (the move token first, then 12 views) and their mask (n, n)."""
        assert not self.model.training, "QModelSession needs model.eval() (dropout would break the cache)"
        T = self._num_nodes
        if (move is None) != (T == 0):
            raise ValueError(f"add_node: the first node takes move=None, later nodes a move (node {T}, move {move})")
        if T >= self.model.config.max_nodes:
            raise ValueError(f"trajectory longer than the Q-model's max_nodes = {self.model.config.max_nodes}")
        pooled = pool_headings(self._tensor(views))[None, None]  # (1, 1, 12, in_dim)
        x = self.model.embed.views(pooled, torch.full((1, 1), T, device=self.device))[:, 0]  # (1, 12, d)
        if move is not None:
            a = self.model.embed.moves(self._tensor(move).view(1, 1, MOVE_ANGLE_DIM), torch.full((1, 1), T - 1, device=self.device))
            x = torch.cat([a, x], dim=1)  # (1, 13, d): the move token first
        n = x.shape[1]
        new = torch.ones(n, n, dtype=torch.bool, device=self.device)
        if move is not None:
            new[0, 1:] = False  # the move token sees only the past and itself
        return x, new

    @torch.no_grad()
    def predict(self, cand_angles: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Q-features (C, q_dim) of candidate moves (C, 4) at the last node added."""
        assert not self.model.training, "QModelSession needs model.eval()"
        if self._num_nodes == 0:
            raise ValueError("predict: add a node first")
        cands = self._tensor(cand_angles).view(1, -1, MOVE_ANGLE_DIM)  # (1, C, 4)
        C = cands.shape[1]
        x = self.model.embed.moves(cands, torch.full((1, C), self._num_nodes - 1, device=self.device))  # (1, C, d)
        x, _ = self._run(x, self._mask(torch.eye(C, dtype=torch.bool, device=self.device)))  # cache unchanged
        return self.model.head(x)[0]  # (C, q_dim)

    def _tensor(self, a: np.ndarray | torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float32, device=self.device)

    def _mask(self, new: torch.Tensor) -> torch.Tensor:
        """(1, 1, n, past + n): the whole cache, then ``new`` (n, n) among the new tokens."""
        past = 0 if self._cache is None else self._cache[0][0].shape[2]
        cache = torch.ones(new.shape[0], past, dtype=torch.bool, device=self.device)
        return torch.cat([cache, new], dim=1)[None, None]

    def _run(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]]]:
        """The new tokens through every layer; returns their states and each layer's full K/V."""
        kvs = []
        for i, block in enumerate(self.model.blocks):
            x, kv = block(x, mask, None if self._cache is None else self._cache[i])
            kvs.append(kv)
        return x, kvs
