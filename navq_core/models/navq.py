"""The NavQ agent: DUET's dual-scale history model (GE + LE) plus a future branch (FE).

One decision step (paper 3.1, 3.3; supplementary "Preliminaries on DUET"):

    TE  text encoder, once per episode                  -> (B, T, H) text tokens
    PE  panorama encoder, once per step                 -> view / candidate / object tokens
    GE  graph transformer over [stop] + the agent's map -> global logits over map slots
    LE  cross-modal transformer over the panorama       -> local logits over [stop] + candidates,
                                                           object logits
    FE  GE's architecture (separate weights) over Q-features on the same topology
                                                        -> future logits over map slots
    fusion: DUET's sigmoid gate (history-only baseline) or NavQ's 3-way softmax, with DUET's
    mapping of local logits onto map slots (fuse_logits)

The runtime (navq_core.agent.navq_agent) keeps the maps and builds the batches of
navq_core.models.batch; this file never sees node ids. Per step it calls:

    tokens = model.encode_panorama(pano)
    visited node feature   = model.node_embedding(tokens)       (B, H)
    unvisited node feature = running mean of tokens.candidates[b, c] over the candidates c
                             (of every visited node so far) that pointed at it
    out = model(StepBatch(text_embeds, text.mask, tokens, pano, graph, future))

``forward`` is its three documented parts in turn, which a caller may run apart (the
agent runs the history branch while the Q-features are still being computed):

    ge_out, le_out = model.history_branch(batch)   GE + LE (no Q-features unless q_into_ge)
    fe_out = model.future_branch(batch)            FE, None when batch.future is None
    out = model.predict(batch, ge_out, le_out, fe_out)   fusion and heads

``history_branch`` is ``global_branch`` (GE) and ``local_branch`` (LE); the "QM into GE"
model's GE reads the Q-features, its LE does not, so the agent runs LE before they arrive.
``future_branch`` is ``encode_future`` on the batch's Q-features, graph and text: FE needs
nothing else of the step, so it can also run in another process, beside the Q-model
(navq_core.agent.future_beside), and its outputs go to ``predict``.

``batch.future`` None says "no Q-features" (history-only); there is no other flag.

Pre-LN transformer layers (nanoGPT) with a final LayerNorm per encoder, not DUET's post-LN
BERT layers: nothing is loaded from BERT here and pre-LN trains stably from scratch.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

import torch
import torch.nn as nn
import torch.nn.functional as F

from navq_core.config import ConfigError, allowed, check_fields
from navq_core.constants import ANGLE_DIM, DIST_SCALE_M, NUM_VIEWS, POS_DIM, POS_EUCLIDEAN, POS_SIN_ELEVATION, STOP_SLOT, STOREY_M
from navq_core.models.batch import (
    PROGRESS_BINS,
    FutureBatch,
    GraphBatch,
    PanoramaBatch,
    PanoramaTokens,
    StepBatch,
    StepOutput,
    TextBatch,
)

FFN_EXPANSION = 4  # transformer FFN width = 4 x hidden (BERT / DUET: 3072 for 768)
INIT_STD = 0.02  # nanoGPT / BERT initialiser
NEG_INF = float("-inf")
OBJ_MATCH_SCALE_INIT = 10.0  # obj_match_logit: a 0.1 higher cosine is +1 logit at the start (MiniLM cosines span ~0-0.7)
# Token types of the panorama encoder.
TOKEN_VIEW, TOKEN_CANDIDATE, TOKEN_OBJECT = 0, 1, 2
NUM_TOKEN_TYPES = 3
NUM_BRANCHES = 3  # fusion weights are over (GE, LE, FE)
MAX_FLOOR_DELTA = 2  # floor_emb: floors further than this from the start share the last embedding


@dataclass
class NavQConfig:
    text_dim: int = allowed(384, ge=1)  # frozen sentence-encoder token embedding size (MiniLM: 384)
    view_dim: int = allowed(384, ge=1)  # view and object feature size
    q_dim: int = allowed(384, ge=1)  # Q-feature size (= the node descriptor R's size)
    hidden: int = allowed(128, ge=1)  # paper: 768 (DUET's BERT width)
    n_head: int = allowed(4, ge=1)  # paper: 12
    text_layers: int = allowed(2, ge=1)  # paper: 9 (DUET's language encoder)
    pano_layers: int = allowed(2, ge=1)
    ge_layers: int = allowed(4, ge=1)
    le_layers: int = allowed(4, ge=1)
    fe_layers: int = allowed(4, ge=1)
    dropout: float = allowed(0.1, ge=0.0, lt=1.0)
    # Dropout on the raw view and object features before PE's projections (DUET's
    # `feat_dropout`, 0.4 there): the agent cannot lean on any one feature of the training
    # scans' observations. Their instruction-match cues are not dropped. 0 = off.
    feat_dropout: float = allowed(0.0, ge=0.0, lt=1.0)
    max_steps: int = allowed(32, ge=1)  # step embedding table: 0 = unvisited / stop, 1.. = step first visited
    max_text_len: int = allowed(200, ge=1)  # learned text positions (DUET's REVERIE max_instr_len)
    future: bool = True  # False = the history-only DUET baseline: no FE, DUET's sigmoid gate
    q_into_ge: bool = False  # ablation "QM without FE": project Q-features into GE's unvisited inputs
    progress_heads: bool = True  # the two progress tasks (history from GE, future from FE)
    # Training batches run history-only with this probability, so the fallback gate used when
    # Q-features are missing at run time (Q-model node down or late) is trained too.
    future_dropout: float = allowed(0.1, ge=0.0, le=1.0)
    # Object logits also get a learned multiple of each object's instruction match (cosine of
    # its name with the instruction): grounding from the first iteration, where the OG head
    # alone learns slowly (REVERIE's many objects per viewpoint).
    obj_match_logit: bool = False
    # Auxiliary room-type head on GE's node outputs (issue #13): the number of room classes
    # (navq_core.data.rooms.ROOM_CLASSES on REVERIE), 0 = none. Trained only; nothing reads it
    # to act.
    room_classes: int = allowed(0, ge=0)
    # Floor cue (issue #13): GE and FE add an embedding of each node's floor relative to the
    # episode's start (its height from the position features, in storeys), for "upstairs".
    floor_emb: bool = False

    # Fields newer than the shipped checkpoints; their defaults are those checkpoints' behaviour.
    ADDED_LATER: ClassVar[tuple[str, ...]] = ("obj_match_logit", "room_classes", "floor_emb", "feat_dropout")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.hidden % self.n_head:
            raise ConfigError("hidden", self.hidden, f"must be divisible by n_head ({self.n_head})")
        if self.future and self.q_into_ge:
            raise ConfigError("q_into_ge", True, "replaces FE: use it with future=False")

    @classmethod
    def paper(cls, **overrides: object) -> NavQConfig:
        """The paper's sizes (DUET's BERT width and 9 text layers, 4-layer GE / LE / FE)."""
        return replace(cls(hidden=768, n_head=12, text_layers=9), **overrides)

    @property
    def uses_future_batch(self) -> bool:
        """Whether the model reads a FutureBatch (FE, or Q-features fed into GE)."""
        return self.future or self.q_into_ge


def relative_floors(graph: GraphBatch) -> torch.Tensor:
    """(B, G) long floor of every slot relative to the episode's start, shifted to [0, 2 MAX_FLOOR_DELTA].

    A node's height above the current node is its straight-line distance times the sine of
    its elevation (both in the position features); minus the start's (the slot first
    visited at step 1), in storeys, rounded and clipped. [stop] and padding read as the
    start's floor.
    """
    pos = graph.pos_feats.float()
    above_current = pos[..., POS_SIN_ELEVATION] * pos[..., POS_EUCLIDEAN] * DIST_SCALE_M  # (B, G) metres
    is_start = (graph.step_ids == 1) & graph.node_mask  # (B, G)
    start = (above_current * is_start).sum(dim=1, keepdim=True)  # (B, 1)
    floors = torch.round((above_current - start) / STOREY_M).clamp(-MAX_FLOOR_DELTA, MAX_FLOOR_DELTA).long()
    return torch.where(graph.node_mask, floors, 0) + MAX_FLOOR_DELTA


def padding_bias(mask: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """(B, T) bool, True = real -> (B, 1, 1, T) additive attention bias: 0 or -inf on padding."""
    bias = torch.zeros(mask.shape, dtype=dtype, device=mask.device).masked_fill(~mask, NEG_INF)
    return bias[:, None, None, :]


class Attention(nn.Module):
    """Multi-head attention of x over a context (x itself for self-attention)."""

    def __init__(self, config: NavQConfig) -> None:
        super().__init__()
        self.n_head = config.n_head
        self.dropout = config.dropout
        self.query = nn.Linear(config.hidden, config.hidden)
        self.key_value = nn.Linear(config.hidden, 2 * config.hidden)
        self.proj = nn.Linear(config.hidden, config.hidden)
        self.resid_dropout = nn.Dropout(config.dropout)

    def forward(self, x: torch.Tensor, context: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        B, Tq, H = x.shape
        Tk = context.shape[1]
        hs = H // self.n_head
        q = self.query(x).view(B, Tq, self.n_head, hs).transpose(1, 2)  # (B, nh, Tq, hs)
        k, v = self.key_value(context).split(H, dim=2)
        k = k.view(B, Tk, self.n_head, hs).transpose(1, 2)  # (B, nh, Tk, hs)
        v = v.view(B, Tk, self.n_head, hs).transpose(1, 2)  # (B, nh, Tk, hs)
        # bias broadcasts to (B, nh, Tq, Tk); every query row has at least one real key.
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=bias, dropout_p=self.dropout if self.training else 0.0
        )  # (B, nh, Tq, hs)
        y = y.transpose(1, 2).contiguous().view(B, Tq, H)
        return self.resid_dropout(self.proj(y))


class MLP(nn.Module):
    """The transformer feed-forward block."""

    def __init__(self, config: NavQConfig) -> None:
        super().__init__()
        self.fc = nn.Linear(config.hidden, FFN_EXPANSION * config.hidden)
        self.proj = nn.Linear(FFN_EXPANSION * config.hidden, config.hidden)
        self.dropout = nn.Dropout(config.dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(self.proj(F.gelu(self.fc(x))))


class Block(nn.Module):
    """A pre-LN self-attention layer (text and panorama encoders)."""

    def __init__(self, config: NavQConfig) -> None:
        super().__init__()
        self.ln_attn = nn.LayerNorm(config.hidden)
        self.attn = Attention(config)
        self.ln_mlp = nn.LayerNorm(config.hidden)
        self.mlp = MLP(config)

    def forward(self, x: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        h = self.ln_attn(x)
        x = x + self.attn(h, h, bias)
        return x + self.mlp(self.ln_mlp(x))


class CrossModalLayer(nn.Module):
    """DUET's cross-modal layer: cross-attention to the text, self-attention, FFN (LE)."""

    def __init__(self, config: NavQConfig) -> None:
        super().__init__()
        self.ln_cross = nn.LayerNorm(config.hidden)
        self.cross_attn = Attention(config)
        self.ln_self = nn.LayerNorm(config.hidden)
        self.self_attn = Attention(config)
        self.ln_mlp = nn.LayerNorm(config.hidden)
        self.mlp = MLP(config)

    def forward(
        self, x: torch.Tensor, x_bias: torch.Tensor, text: torch.Tensor, text_bias: torch.Tensor
    ) -> torch.Tensor:
        # x: (B, N, H); x_bias: (B, 1 or nh, 1 or N, N); text: (B, T, H); text_bias: (B, 1, 1, T)
        x = x + self.cross_attn(self.ln_cross(x), text, text_bias)
        h = self.ln_self(x)
        x = x + self.self_attn(h, h, x_bias)
        return x + self.mlp(self.ln_mlp(x))


class GraphAwareLayer(CrossModalLayer):
    """GE / FE layer: the self-attention logits get a learned per-head bias slope * distance.

    DUET's bias is an affine map a * d + b of the pairwise shortest-path distance. The
    intercept b is left out: it adds one constant to a whole row of attention logits,
    which the softmax cancels, so it would never receive a gradient.
    """

    def __init__(self, config: NavQConfig) -> None:
        super().__init__(config)
        # Zero: the layer starts as plain attention and learns each head's distance preference.
        self.dist_slope = nn.Parameter(torch.zeros(config.n_head))

    def forward(
        self,
        x: torch.Tensor,
        x_bias: torch.Tensor,
        dist: torch.Tensor,
        text: torch.Tensor,
        text_bias: torch.Tensor,
    ) -> torch.Tensor:
        graph_bias = self.dist_slope.view(1, -1, 1, 1) * dist[:, None]  # (B, nh, G, G)
        return super().forward(x, x_bias + graph_bias, text, text_bias)


class PredictionHead(nn.Module):
    """DUET's ClsPrediction: Linear -> ReLU -> LayerNorm -> Linear."""

    def __init__(self, in_dim: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.fc = nn.Linear(in_dim, hidden)
        self.ln = nn.LayerNorm(hidden)
        self.out = nn.Linear(hidden, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.ln(F.relu(self.fc(x))))


class TextEncoder(nn.Module):
    """TE: projected frozen token embeddings + learned positions + self-attention layers."""

    def __init__(self, config: NavQConfig) -> None:
        super().__init__()
        self.max_len = config.max_text_len
        self.in_proj = nn.Sequential(nn.Linear(config.text_dim, config.hidden), nn.LayerNorm(config.hidden))
        self.pos_emb = nn.Embedding(config.max_text_len, config.hidden)
        self.drop = nn.Dropout(config.dropout)
        self.layers = nn.ModuleList(Block(config) for _ in range(config.text_layers))
        self.ln_f = nn.LayerNorm(config.hidden)

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        B, T, _ = tokens.shape
        assert T <= self.max_len, f"text length {T} exceeds max_text_len {self.max_len}"
        pos = torch.arange(T, device=tokens.device)
        x = self.drop(self.in_proj(tokens) + self.pos_emb(pos))  # (B, T, H)
        bias = padding_bias(mask, x.dtype)
        for layer in self.layers:
            x = layer(x, bias)
        return self.ln_f(x)


class MatchEmbedding(nn.Module):
    """A scalar instruction-match score per token -> (..., H), added to the token."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(1, hidden), nn.GELU(), nn.Linear(hidden, hidden))

    def forward(self, match: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
        if match is None:
            match = torch.zeros(like.shape[:-1], dtype=like.dtype, device=like.device)
        return self.net(match.to(like.dtype)[..., None])  # (..., H)


class PanoramaEncoder(nn.Module):
    """PE: view / candidate / object tokens and self-attention over [candidates; views; objects]."""

    def __init__(self, config: NavQConfig) -> None:
        super().__init__()
        H = config.hidden
        self.view_proj = nn.Sequential(nn.Linear(config.view_dim, H), nn.LayerNorm(H))  # views and candidates
        self.obj_proj = nn.Sequential(nn.Linear(config.view_dim, H), nn.LayerNorm(H))
        self.angle_proj = nn.Sequential(nn.Linear(ANGLE_DIM, H), nn.LayerNorm(H))
        self.type_emb = nn.Embedding(NUM_TOKEN_TYPES, H)
        self.match_emb = MatchEmbedding(H)
        self.feat_drop = nn.Dropout(config.feat_dropout)
        self.drop = nn.Dropout(config.dropout)
        self.layers = nn.ModuleList(Block(config) for _ in range(config.pano_layers))
        self.ln_f = nn.LayerNorm(config.hidden)

    def forward(self, pano: PanoramaBatch) -> PanoramaTokens:
        B, C = pano.cand_views.shape
        O = pano.obj_feats.shape[1]
        view_feats = self.feat_drop(pano.view_feats)  # (B, 36, Dv)
        # A candidate's input feature is the view looking at it, with its own exact direction.
        index = pano.cand_views[..., None].expand(B, C, view_feats.shape[2])
        cand_feats = view_feats.gather(1, index)  # (B, C, Dv)
        types = self.type_emb.weight  # (NUM_TOKEN_TYPES, H)
        cands = self.view_proj(cand_feats) + self.angle_proj(pano.cand_angles) + types[TOKEN_CANDIDATE]
        views = self.view_proj(view_feats) + self.angle_proj(pano.view_angles) + types[TOKEN_VIEW]
        objs = self.obj_proj(self.feat_drop(pano.obj_feats)) + self.angle_proj(pano.obj_angles) + types[TOKEN_OBJECT]
        cands = cands + self.match_emb(pano.cand_match, cands)
        views = views + self.match_emb(pano.view_match, views)
        objs = objs + self.match_emb(pano.obj_match, objs)
        x = self.drop(torch.cat([cands, views, objs], dim=1))  # (B, C + 36 + O, H)
        views_real = torch.ones(B, NUM_VIEWS, dtype=torch.bool, device=x.device)
        bias = padding_bias(torch.cat([pano.cand_mask, views_real, pano.obj_mask], dim=1), x.dtype)
        for layer in self.layers:
            x = layer(x, bias)
        cands, views, objs = self.ln_f(x).split([C, NUM_VIEWS, O], dim=1)
        return PanoramaTokens(views=views, candidates=cands, objects=objs)


class GraphEncoder(nn.Module):
    """GE and FE: a graph transformer over [stop] + map nodes (FE reuses GE's architecture).

    in_dim=None: the node inputs are already hidden-sized (GE's panorama tokens); otherwise
    they are projected first (FE's Q-features: Linear + LayerNorm, as PE's inputs).
    """

    def __init__(self, config: NavQConfig, n_layers: int, in_dim: int | None = None) -> None:
        super().__init__()
        H = config.hidden
        self.max_steps = config.max_steps
        self.in_proj = nn.Identity() if in_dim is None else nn.Sequential(nn.Linear(in_dim, H), nn.LayerNorm(H))
        # FE's inputs carry their instruction match (GE's come from already matched tokens).
        self.match_emb = None if in_dim is None else MatchEmbedding(H)
        self.stop = nn.Parameter(torch.randn(H) * INIT_STD)  # the [stop] node's input
        self.step_emb = nn.Embedding(config.max_steps, H)
        self.pos_proj = nn.Sequential(nn.Linear(POS_DIM, H), nn.LayerNorm(H))
        self.floor_emb = nn.Embedding(2 * MAX_FLOOR_DELTA + 1, H) if config.floor_emb else None
        self.drop = nn.Dropout(config.dropout)
        self.layers = nn.ModuleList(GraphAwareLayer(config) for _ in range(n_layers))
        self.ln_f = nn.LayerNorm(H)

    def forward(
        self, node_inputs: torch.Tensor, graph: GraphBatch, text: torch.Tensor, text_bias: torch.Tensor,
        match: torch.Tensor | None = None,
    ) -> torch.Tensor:
        x = self.in_proj(node_inputs)  # (B, G, H)
        if self.match_emb is not None:
            x = x + self.match_emb(match, x)
        is_stop = torch.arange(x.shape[1], device=x.device).view(1, -1, 1) == STOP_SLOT  # (1, G, 1)
        x = torch.where(is_stop, self.stop, x)
        x = x + self.step_emb(graph.step_ids) + self.pos_proj(graph.pos_feats)
        if self.floor_emb is not None:
            x = x + self.floor_emb(relative_floors(graph))
        x = self.drop(x)
        node_bias = padding_bias(graph.node_mask, x.dtype)  # (B, 1, 1, G)
        # Zero the distances of padded pairs: they are masked anyway, and may be inf.
        pair_real = graph.node_mask[:, :, None] & graph.node_mask[:, None, :]  # (B, G, G)
        dist = graph.dist.to(x.dtype).masked_fill(~pair_real, 0.0)
        for layer in self.layers:
            x = layer(x, node_bias, dist, text, text_bias)
        return self.ln_f(x)


class LocalEncoder(nn.Module):
    """LE: cross-modal layers over [stop] + candidates + views + objects (no graph bias)."""

    def __init__(self, config: NavQConfig) -> None:
        super().__init__()
        self.stop = nn.Parameter(torch.randn(config.hidden) * INIT_STD)  # the local [stop] token
        self.layers = nn.ModuleList(CrossModalLayer(config) for _ in range(config.le_layers))
        self.ln_f = nn.LayerNorm(config.hidden)

    def forward(
        self, tokens: PanoramaTokens, pano: PanoramaBatch, text: torch.Tensor, text_bias: torch.Tensor
    ) -> torch.Tensor:
        B = tokens.views.shape[0]
        stop = self.stop.expand(B, 1, -1)  # (B, 1, H)
        x = torch.cat([stop, tokens.candidates, tokens.views, tokens.objects], dim=1)  # (B, 1+C+36+O, H)
        stop_real = torch.ones(B, 1, dtype=torch.bool, device=x.device)
        views_real = torch.ones(B, NUM_VIEWS, dtype=torch.bool, device=x.device)
        bias = padding_bias(torch.cat([stop_real, pano.cand_mask, views_real, pano.obj_mask], dim=1), x.dtype)
        for layer in self.layers:
            x = layer(x, bias, text, text_bias)
        return self.ln_f(x)


class Heads(nn.Module):
    """Every prediction head: action logits per branch, fusion weights, objects, progress."""

    def __init__(self, config: NavQConfig) -> None:
        super().__init__()
        H = config.hidden
        self.global_sap = PredictionHead(H, H, 1)
        self.local_sap = PredictionHead(H, H, 1)
        self.future_sap = PredictionHead(H, H, 1) if config.future else None
        self.obj = PredictionHead(H, H, 1)
        self.obj_match_scale = nn.Parameter(torch.tensor(OBJ_MATCH_SCALE_INIT)) if config.obj_match_logit else None
        # Input: the [stop] tokens of the branches; out: DUET's 1 gate logit or NavQ's 3 weights.
        self.fuse = PredictionHead(NUM_BRANCHES * H, H, NUM_BRANCHES) if config.future else PredictionHead(2 * H, H, 1)
        # NavQ's fallback when no Q-features are available: DUET's gate over (GE, LE).
        self.fuse_history = PredictionHead(2 * H, H, 1) if config.future else None
        # Progress heads are single Linear layers ("lightweight"; with them the heads total the
        # paper's 4.1 M at hidden 768, where MLP progress heads would give 5.3 M).
        self.progress_history = nn.Linear(H, PROGRESS_BINS) if config.progress_heads else None
        has_future_progress = config.progress_heads and config.future
        self.progress_future = nn.Linear(H, PROGRESS_BINS) if has_future_progress else None
        # Room type of every map node from GE's outputs (a single Linear, as the progress heads).
        self.room = nn.Linear(H, config.room_classes) if config.room_classes else None

    def fusion_weights(
        self, ge_stop: torch.Tensor, le_stop: torch.Tensor, fe_stop: torch.Tensor | None
    ) -> torch.Tensor:
        """(B, H) stop tokens -> (B, 3) weights of (GE, LE, FE); FE's is 0 without FE."""
        if fe_stop is None:
            gate = self.fuse_history if self.fuse_history is not None else self.fuse
            w = torch.sigmoid(gate(torch.cat([ge_stop, le_stop], dim=1)))  # (B, 1): DUET's gate
            return torch.cat([w, 1.0 - w, torch.zeros_like(w)], dim=1)
        return F.softmax(self.fuse(torch.cat([ge_stop, le_stop, fe_stop], dim=1)), dim=1)


def fuse_logits(
    global_logits: torch.Tensor,
    local_logits: torch.Tensor,
    future_logits: torch.Tensor | None,
    weights: torch.Tensor,
    cand_slots: torch.Tensor,
    cand_visited: torch.Tensor,
    cand_mask: torch.Tensor,
    allowed: torch.Tensor,
) -> torch.Tensor:
    """DUET's dual-scale fusion (forward_navigation_per_step), with NavQ's future branch.

    global_logits, future_logits: (B, G) raw (ungated) logits over global slots (stop = 0);
    local_logits: (B, 1 + C) raw logits over [stop] + candidates; weights: (B, 3) of
    (GE, LE, FE); cand_slots: (B, C) global slot of each candidate; cand_visited: (B, C)
    True where a candidate is a visited node; cand_mask: (B, C) real candidates; allowed:
    (B, G) stop + unvisited real nodes. Entries outside allowed / cand_mask are ignored
    (they may be -inf). The local logits are mapped onto global slots:
        stop                    <- the local stop logit
        an unvisited neighbour  <- its candidate's local logit
        any other unvisited     <- bw = sum of the local logits of the visited candidates (0 if none)
    fused = w_g * global + w_l * local_mapped + w_f * future, -inf where not allowed.
    DUET scales each branch's logits by its weight before the mapping; the mapping is
    linear, so scaling after it (as here) gives the same numbers. Two candidates of one
    step never lead to the same slot (the runtime merges them); if they did, their
    logits would be summed.
    """
    B, G = global_logits.shape
    C = cand_slots.shape[1]
    assert local_logits.shape == (B, 1 + C), f"local_logits {tuple(local_logits.shape)} != {(B, 1 + C)}"
    assert weights.shape == (B, NUM_BRANCHES), f"weights {tuple(weights.shape)} != {(B, NUM_BRANCHES)}"
    assert cand_visited.shape == cand_mask.shape == (B, C), "cand_visited / cand_mask must be (B, C)"
    assert allowed.shape == (B, G), f"allowed {tuple(allowed.shape)} != {(B, G)}"
    # Zero what is ignored first: 0 * -inf would be nan (also in the backward pass).
    cand_logits = local_logits[:, 1:].masked_fill(~cand_mask, 0.0)  # (B, C)
    bw = cand_logits.masked_fill(~cand_visited, 0.0).sum(dim=1, keepdim=True)  # (B, 1)
    to_unvisited = (cand_mask & ~cand_visited).to(cand_logits.dtype)  # (B, C)
    neighbour_logits = torch.zeros_like(global_logits).scatter_add(1, cand_slots, cand_logits * to_unvisited)
    is_neighbour = torch.zeros_like(global_logits).scatter_add(1, cand_slots, to_unvisited) > 0  # (B, G)
    mapped = torch.where(is_neighbour, neighbour_logits, bw)  # (B, G)
    mapped = torch.cat([local_logits[:, :1], mapped[:, 1:]], dim=1)  # slot 0 <- local stop
    fused = weights[:, :1] * global_logits.masked_fill(~allowed, 0.0) + weights[:, 1:2] * mapped
    if future_logits is not None:
        fused = fused + weights[:, 2:] * future_logits.masked_fill(~allowed, 0.0)
    return fused.masked_fill(~allowed, NEG_INF)


class NavQModel(nn.Module):
    """The agent: TE, PE, GE, LE, optional FE, heads. See the module docstring for the call order."""

    def __init__(self, config: NavQConfig) -> None:
        super().__init__()
        self.config = config
        self.text_encoder = TextEncoder(config)
        self.pano_encoder = PanoramaEncoder(config)
        self.ge = GraphEncoder(config, config.ge_layers)
        # Ablation "QM without FE": Q-features projected into GE's unvisited node inputs.
        self.q_to_ge = (
            nn.Sequential(nn.Linear(config.q_dim, config.hidden), nn.LayerNorm(config.hidden))
            if config.q_into_ge
            else None
        )
        self.le = LocalEncoder(config)
        self.fe = GraphEncoder(config, config.fe_layers, in_dim=config.q_dim) if config.future else None
        self.heads = Heads(config)
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, mean=0.0, std=INIT_STD)
            nn.init.zeros_(module.bias)
        elif isinstance(module, nn.Embedding):
            nn.init.normal_(module.weight, mean=0.0, std=INIT_STD)

    def param_counts(self) -> dict[str, int]:
        """Parameters per module group, as the paper's Table 9 (the Q-model is a separate model)."""
        groups: dict[str, tuple[nn.Module | None, ...]] = {
            "PE": (self.pano_encoder,),
            "TE": (self.text_encoder,),
            "GE": (self.ge, self.q_to_ge),
            "FE": (self.fe,),
            "LE": (self.le,),
            "heads": (self.heads,),
        }
        return {
            name: sum(p.numel() for m in modules if m is not None for p in m.parameters())
            for name, modules in groups.items()
        }

    def encode_text(self, text: TextBatch) -> torch.Tensor:
        """(B, T, Dt) frozen token embeddings -> (B, T, H); once per episode."""
        assert text.tokens.shape[:2] == text.mask.shape, "text tokens and mask disagree"
        assert bool(text.mask.any(dim=1).all()), "every instruction needs at least one real token"
        return self.text_encoder(text.tokens, text.mask)

    def encode_panorama(self, pano: PanoramaBatch) -> PanoramaTokens:
        """The current viewpoint's tokens; feed them to node_embedding, the map and forward().

        Raises:
            ValueError: a candidate's view index is outside [0, 36) (it comes from the observation).
        """
        assert pano.view_feats.shape[1] == NUM_VIEWS, f"expected {NUM_VIEWS} views, got {pano.view_feats.shape[1]}"
        assert pano.cand_views.shape == pano.cand_mask.shape, "cand_views and cand_mask disagree"
        assert pano.obj_feats.shape[:2] == pano.obj_mask.shape, "obj_feats and obj_mask disagree"
        if not bool(((pano.cand_views >= 0) & (pano.cand_views < NUM_VIEWS)).all()):
            raise ValueError(f"cand_views must lie in [0, {NUM_VIEWS}), also on padding")
        return self.pano_encoder(pano)

    def node_embedding(self, tokens: PanoramaTokens) -> torch.Tensor:
        """(B, H) feature a visited node keeps on the map: the mean of its 36 view tokens.

        Views only, objects excluded (supplementary step (2): the mean of the view features).
        """
        return tokens.views.mean(dim=1)

    def forward(self, batch: StepBatch) -> StepOutput:
        """One decision step: history_branch, future_branch, predict (see the module docstring).

        ``batch.future`` None decides history-only: GE and LE fused by the history gate,
        ``future_logits`` None.
        """
        self.check_inputs(batch)
        ge_out, le_out = self.history_branch(batch)
        fe_out = self.future_branch(batch)
        return self.predict(batch, ge_out, le_out, fe_out)

    def history_branch(self, batch: StepBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """GE (B, G, H) and LE (B, 1+C+36+O, H) outputs: ``global_branch``, ``local_branch``."""
        return self.global_branch(batch), self.local_branch(batch)

    def global_branch(self, batch: StepBatch) -> torch.Tensor:
        """GE's outputs (B, G, H). ``batch.future`` is read only by the "QM into GE" ablation
        (``q_into_ge``); otherwise this needs no Q-features."""
        graph = batch.graph
        text_bias = padding_bias(batch.text_mask, batch.text_embeds.dtype)  # (B, 1, 1, T)
        ge_inputs = graph.node_embeds  # (B, G, H)
        if self.q_to_ge is not None and batch.future is not None:  # (slot 0 is then replaced by GE's stop embedding)
            unvisited = graph.node_mask & ~graph.visited  # (B, G)
            ge_inputs = ge_inputs + self.q_to_ge(batch.future.node_feats) * unvisited[..., None]
        return self.ge(ge_inputs, graph, batch.text_embeds, text_bias)

    def local_branch(self, batch: StepBatch) -> torch.Tensor:
        """LE's outputs (B, 1+C+36+O, H); never reads Q-features."""
        text_bias = padding_bias(batch.text_mask, batch.text_embeds.dtype)  # (B, 1, 1, T)
        return self.le(batch.tokens, batch.pano, batch.text_embeds, text_bias)

    def future_branch(self, batch: StepBatch) -> torch.Tensor | None:
        """FE outputs (B, G, H) over the map's Q-features; None without FE or without Q-features."""
        if self.fe is None or batch.future is None:
            return None
        return self.encode_future(batch.future, batch.graph, batch.text_embeds, batch.text_mask)

    def encode_future(self, future: FutureBatch, graph: GraphBatch, text_embeds: torch.Tensor, text_mask: torch.Tensor) -> torch.Tensor:
        """FE over the map's Q-features, (B, G, H): ``future_branch`` without the rest of a step's
        batch (FE reads no panorama and no node embedding), so that it can run apart from the
        agent, beside the Q-model (navq_core.agent.future_beside)."""
        assert self.fe is not None, "this model has no future branch (FE)"
        text_bias = padding_bias(text_mask, text_embeds.dtype)  # (B, 1, 1, T)
        return self.fe(future.node_feats, graph, text_embeds, text_bias, future.match)

    def predict(
        self, batch: StepBatch, ge_out: torch.Tensor, le_out: torch.Tensor, fe_out: torch.Tensor | None
    ) -> StepOutput:
        """Fusion and heads over the branch outputs (``fe_out`` None: the history gate)."""
        pano, graph = batch.pano, batch.graph
        unvisited = graph.node_mask & ~graph.visited  # (B, G), stop slot included (not visited)
        C = pano.cand_mask.shape[1]
        heads = self.heads
        allowed = unvisited.clone()
        allowed[:, STOP_SLOT] = True  # (B, G)
        local_mask = torch.cat([allowed[:, :1], pano.cand_mask], dim=1)  # (B, 1 + C)
        cand_visited = graph.visited.gather(1, graph.cand_slots) & pano.cand_mask  # (B, C)
        weights = heads.fusion_weights(ge_out[:, STOP_SLOT], le_out[:, STOP_SLOT],
                                       None if fe_out is None else fe_out[:, STOP_SLOT])  # (B, 3)
        global_raw = heads.global_sap(ge_out).squeeze(-1)  # (B, G)
        local_raw = heads.local_sap(le_out[:, : 1 + C]).squeeze(-1)  # (B, 1 + C)
        future_raw = None if fe_out is None else heads.future_sap(fe_out).squeeze(-1)  # (B, G)
        fused = fuse_logits(global_raw, local_raw, future_raw, weights, graph.cand_slots,
                            cand_visited, pano.cand_mask, allowed)
        obj_logits = heads.obj(le_out[:, 1 + C + NUM_VIEWS:]).squeeze(-1)  # (B, O)
        if heads.obj_match_scale is not None:
            obj_logits = obj_logits + heads.obj_match_scale * pano.obj_match
        obj_logits = obj_logits.masked_fill(~pano.obj_mask, NEG_INF)
        return StepOutput(
            fused=fused,
            global_logits=_gate(global_raw, weights[:, 0], allowed),
            local_logits=_gate(local_raw, weights[:, 1], local_mask),
            future_logits=None if future_raw is None else _gate(future_raw, weights[:, 2], allowed),
            fusion_weights=weights,
            obj_logits=obj_logits,
            progress_history=None if heads.progress_history is None else heads.progress_history(ge_out),
            progress_future=None if heads.progress_future is None or fe_out is None else heads.progress_future(fe_out),
            room_logits=None if heads.room is None else heads.room(ge_out),
        )

    def check_inputs(self, batch: StepBatch) -> None:
        """Shape and mask contract of one step.

        Raises:
            ValueError: the batch breaks it (the runtime builds it from observations, so a
                malformed observation ends here, e.g. a step past ``max_steps``).
        """
        tokens, pano, graph, future = batch.tokens, batch.pano, batch.graph, batch.future
        B, G = graph.node_mask.shape
        C = pano.cand_mask.shape[1]
        _require(graph.node_embeds.shape == (B, G, self.config.hidden), f"node_embeds {tuple(graph.node_embeds.shape)}")
        _require(graph.dist.shape == (B, G, G), f"dist {tuple(graph.dist.shape)} != {(B, G, G)}")
        _require(graph.pos_feats.shape == (B, G, POS_DIM), f"pos_feats {tuple(graph.pos_feats.shape)}")
        _require(graph.cand_slots.shape == (B, C), f"cand_slots {tuple(graph.cand_slots.shape)} != {(B, C)}")
        _require(tokens.candidates.shape[:2] == (B, C), "panorama tokens and cand_mask disagree")
        _require(bool(graph.node_mask[:, STOP_SLOT].all()), "slot 0 ([stop]) must be real")
        _require(not bool(graph.visited[:, STOP_SLOT].any()), "slot 0 ([stop]) must not be visited")
        _require(bool((graph.cand_slots[pano.cand_mask] > STOP_SLOT).all()), "a real candidate maps onto [stop]")
        _require(int(graph.step_ids.max()) < self.config.max_steps, f"step id >= max_steps {self.config.max_steps}")
        if future is None:
            return
        if not self.config.uses_future_batch:
            raise ValueError("this model has no future branch: pass future=None (no FutureBatch)")
        if future.node_feats.shape != (B, G, self.config.q_dim):
            raise ValueError(f"FutureBatch node_feats {tuple(future.node_feats.shape)} != {(B, G, self.config.q_dim)}")


def _require(ok: bool, what: str) -> None:
    if not ok:
        raise ValueError(f"broken step batch: {what}")


def _gate(raw: torch.Tensor, weight: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """(B, N) raw logits scaled by their branch's (B,) fusion weight, -inf where not allowed."""
    return (weight[:, None] * raw).masked_fill(~allowed, NEG_INF)
