"""NavQPolicy: one batched decision step of the NavQ / DUET agent over B episodes.

The single code path behind batch evaluation, training rollouts and agent_node: it turns
:class:`StepInput` features and the episodes' :class:`TopoMap` s into the model's batch
tensors, updates the maps with the panorama tokens, runs the model and reads decisions
back as node ids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from navq_core.agent.inputs import StepInput
from navq_core.agent.topo_map import TopoMap
from navq_core.constants import ANGLE_DIM, NUM_VIEWS
from navq_core.graph.geometry import view_angles
from navq_core.models.batch import FutureBatch, GraphBatch, PanoramaBatch, PanoramaTokens, StepOutput, TextBatch
from navq_core.types import Action

_VIEW_ANGLES = np.array([view_angles(k) for k in range(NUM_VIEWS)])  # (36, 2) heading, elevation
MATCH_EPS = 1e-8  # guards the cosine of an all-zero feature (an empty Q-feature slot)


def angle_feature(rel_heading: float, elevation: float, size: float = 0.0) -> list[float]:
    return [math.sin(rel_heading), math.cos(rel_heading), math.sin(elevation), math.cos(elevation), size]


@dataclass
class EpisodeState:
    """Runtime state of one episode in a batch."""

    key: str
    goal: np.ndarray | None = None  # (Dt,) unit sentence embedding of the instruction (None: no match features)
    map: TopoMap = field(default_factory=TopoMap)
    done: bool = False
    fallback: Action | None = None


@dataclass(frozen=True)
class StepResult:
    """What one batched step produced, besides the model output."""

    output: StepOutput
    graph: GraphBatch
    history_only: bool  # decided without Q-features
    slots: list[list[str]]  # per episode: node id of each global slot (slot 0 = "" for stop)


def text_batch(tokens: list[np.ndarray], device: torch.device) -> TextBatch:
    """Pad per-instruction token embeddings (T_i, Dt) into a TextBatch."""
    t = max(len(x) for x in tokens)
    dim = tokens[0].shape[1]
    out = torch.zeros(len(tokens), t, dim, device=device)
    mask = torch.zeros(len(tokens), t, dtype=torch.bool, device=device)
    for b, x in enumerate(tokens):
        out[b, : len(x)] = torch.as_tensor(x, device=device)
        mask[b, : len(x)] = True
    return TextBatch(out, mask)


def _cosine(feats: np.ndarray, goal: np.ndarray | None) -> np.ndarray:
    """(N,) cosine similarity of feature rows with the instruction embedding (0 without one)."""
    if goal is None or len(feats) == 0:
        return np.zeros(len(feats), dtype=np.float32)
    norms = np.linalg.norm(feats, axis=1) * max(float(np.linalg.norm(goal)), MATCH_EPS)
    return (feats @ goal / np.maximum(norms, MATCH_EPS)).astype(np.float32)


def panorama_batch(steps: list[StepInput], device: torch.device, goals: list[np.ndarray | None] | None = None) -> PanoramaBatch:
    """The current viewpoints as padded tensors; angles relative to each agent's heading;
    instruction-match scores when the episodes' instruction embeddings are given."""
    b, dim = len(steps), steps[0].views.shape[1]
    c = max(1, max(len(s.candidates) for s in steps))
    o = max(1, max(len(s.objects) for s in steps))
    view_feats = torch.as_tensor(np.stack([s.views for s in steps]), dtype=torch.float32, device=device)
    view_ang = np.zeros((b, NUM_VIEWS, ANGLE_DIM), dtype=np.float32)
    cand_views = np.zeros((b, c), dtype=np.int64)
    cand_ang = np.zeros((b, c, ANGLE_DIM), dtype=np.float32)
    cand_mask = np.zeros((b, c), dtype=bool)
    obj_feats = np.zeros((b, o, dim), dtype=np.float32)
    obj_ang = np.zeros((b, o, ANGLE_DIM), dtype=np.float32)
    obj_mask = np.zeros((b, o), dtype=bool)
    view_match = np.zeros((b, NUM_VIEWS), dtype=np.float32)
    cand_match = np.zeros((b, c), dtype=np.float32)
    obj_match = np.zeros((b, o), dtype=np.float32)
    for i, s in enumerate(steps):
        goal = goals[i] if goals is not None else None
        view_match[i] = _cosine(s.views, goal)
        cand_match[i, : len(s.candidates)] = view_match[i][[cand.view_index for cand in s.candidates]]
        if s.objects:
            obj_match[i, : len(s.objects)] = _cosine(np.stack([obj.feature for obj in s.objects]), goal)
        view_ang[i] = [angle_feature(h - s.heading, e) for h, e in _VIEW_ANGLES]
        for j, cand in enumerate(s.candidates):
            cand_views[i, j] = cand.view_index
            cand_ang[i, j] = angle_feature(cand.heading - s.heading, cand.elevation)
            cand_mask[i, j] = True
        for j, obj in enumerate(s.objects):
            obj_feats[i, j] = obj.feature
            obj_ang[i, j] = angle_feature(obj.heading - s.heading, obj.elevation, obj.size)
            obj_mask[i, j] = True

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(x, device=device)

    return PanoramaBatch(view_feats, t(view_ang), t(cand_views), t(cand_ang), t(cand_mask), t(obj_feats), t(obj_ang), t(obj_mask),
                         t(view_match), t(cand_match), t(obj_match))


@dataclass(frozen=True)
class Observed:
    """A batched step after observation, before scoring: the maps hold the new viewpoints."""

    text_embeds: torch.Tensor  # (B, T, H)
    text_mask: torch.Tensor  # (B, T)
    pano: PanoramaBatch
    tokens: PanoramaTokens
    graph: GraphBatch
    slots: list[list[str]]  # per episode: node id of each global slot (slot 0 = "" for stop)


class NavQPolicy:
    """Batched steps of a NavQModel (or its history-only configuration).

    ``step`` is ``observe`` -> ``history`` and ``future`` -> ``predict``. The history branch
    (GE + LE) needs no Q-features (unless the model feeds them into GE), so a caller can run
    it while the Q-features are being computed elsewhere: agent_node does, while
    qmodel_node computes them in its own process. Both give the same decisions.

    (In one process a worker thread does not help: the per-step ops are tens of
    microseconds, so the GIL serialises the two branches; measured slower than in turn.)
    """

    def __init__(self, model, device: torch.device | str = "cpu") -> None:
        self.model = model
        self.device = torch.device(device)

    @property
    def uses_future(self) -> bool:
        """Whether the model needs Q-features (its FE, or Q-features fed into GE)."""
        return bool(self.model.config.uses_future_batch)

    @property
    def history_needs_q(self) -> bool:
        """GE reads the Q-features (the "QM into GE" ablation): the history branch must wait for them."""
        return bool(self.model.config.q_into_ge)

    def encode_text(self, tokens: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
        text = text_batch(tokens, self.device)
        return self.model.encode_text(text), text.mask

    def step(
        self,
        text_embeds: torch.Tensor,
        text_mask: torch.Tensor,
        states: list[EpisodeState],
        steps: list[StepInput],
        q_feats: list[np.ndarray] | None,
    ) -> StepResult:
        """Observe ``steps`` (one per state), update the maps, score every global slot.

        ``q_feats`` holds each step's (C, Dq) candidate Q-features; None for a model with a
        future branch means they are missing (Q-model down or late): decide history-only.
        """
        obs = self.observe(text_embeds, text_mask, states, steps)
        future = self.future(obs, states, steps, q_feats)
        history = self.history(obs, future)
        return self.predict(obs, history, future)

    def observe(self, text_embeds: torch.Tensor, text_mask: torch.Tensor, states: list[EpisodeState], steps: list[StepInput]) -> Observed:
        """Encode the panoramas and add the viewpoints and their candidates to the maps."""
        pano = panorama_batch(steps, self.device, [st.goal for st in states])
        tokens = self.model.encode_panorama(pano)
        node_emb = self.model.node_embedding(tokens)  # (B, H)
        for b, (st, s) in enumerate(zip(states, steps)):
            for a, z in s.blocked:  # a robot's failed moves (map_bridge_node); never in simulation
                st.map.block(a, z, s.node_id)
            st.map.visit(s.node_id, s.position, s.step + 1, node_emb[b], s.descriptor)
            for j, cand in enumerate(s.candidates):
                st.map.see_candidate(s.node_id, cand.node_id, np.asarray(cand.position), cand.distance, tokens.candidates[b, j])
        graph, slots = self._graph_batch(states, steps, pano.cand_mask.shape[1])
        return Observed(text_embeds, text_mask, pano, tokens, graph, slots)

    def future(self, obs: Observed, states: list[EpisodeState], steps: list[StepInput], q_feats: list[np.ndarray] | None) -> FutureBatch | None:
        """Add each step's candidate Q-features to the maps and batch the map's Q-features;
        None when the model has no future branch or the Q-features are missing."""
        if not self.uses_future or q_feats is None:
            return None
        for st, s, q in zip(states, steps, q_feats):
            for j, cand in enumerate(s.candidates):
                if not st.map.is_visited(cand.node_id):
                    st.map.add_q(cand.node_id, q[j])
        return self._future_batch(states, obs.graph.node_mask.shape[1])

    def history(self, obs: Observed, future: FutureBatch | None) -> tuple[torch.Tensor, torch.Tensor]:
        """GE and LE outputs (``future`` is read only when GE takes the Q-features)."""
        return self.model.history_branch(obs.text_embeds, obs.text_mask, obs.tokens, obs.pano, obs.graph,
                                         future if self.history_needs_q else None)

    def predict(self, obs: Observed, history: tuple[torch.Tensor, torch.Tensor], future: FutureBatch | None) -> StepResult:
        """FE (when there are Q-features), then the fusion into the step's scores."""
        history_only = self.uses_future and future is None
        self.model.check_inputs(obs.tokens, obs.pano, obs.graph, future, history_only)
        fe_out = self.model.future_branch(obs.text_embeds, obs.text_mask, obs.graph, future)
        out = self.model.predict(*history, fe_out, obs.pano, obs.graph)
        return StepResult(out, obs.graph, history_only, obs.slots)

    def _graph_batch(self, states: list[EpisodeState], steps: list[StepInput], c: int) -> tuple[GraphBatch, list[list[str]]]:
        hidden = self.model.config.hidden
        g = 1 + max(len(st.map) for st in states)
        b = len(states)
        embeds = torch.zeros(b, g, hidden, device=self.device)
        node_mask = np.zeros((b, g), dtype=bool)
        visited = np.zeros((b, g), dtype=bool)
        step_ids = np.zeros((b, g), dtype=np.int64)
        pos = np.zeros((b, g, 7), dtype=np.float32)
        dist = np.zeros((b, g, g), dtype=np.float32)
        cand_slots = np.zeros((b, c), dtype=np.int64)
        slots = []
        for i, (st, s) in enumerate(zip(states, steps)):
            n = 1 + len(st.map)
            embeds[i, :n] = st.map.node_embeds(hidden, self.device)
            node_mask[i, :n] = True
            visited[i, :n] = st.map.visited_mask()
            step_ids[i, :n] = st.map.step_ids()
            metric, hops = st.map.distances()
            dist[i, :n, :n] = metric
            pos[i, :n] = st.map.pos_feats(s.node_id, s.heading, metric, hops)
            for j, cand in enumerate(s.candidates):
                cand_slots[i, j] = st.map.slot(cand.node_id)
            slots.append([""] + [nd.node_id for nd in st.map.nodes])

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(x, device=self.device)

        return GraphBatch(embeds, t(node_mask), t(visited), t(step_ids), t(pos), t(dist), t(cand_slots)), slots

    def _future_batch(self, states: list[EpisodeState], g: int) -> FutureBatch:
        q_dim = self.model.config.q_dim
        feats = np.zeros((len(states), g, q_dim), dtype=np.float32)
        match = np.zeros((len(states), g), dtype=np.float32)
        for i, st in enumerate(states):
            f = st.map.future_feats(q_dim)
            feats[i, : len(f)] = f
            match[i, 1 : len(f)] = _cosine(f[1:], st.goal)
        return FutureBatch(torch.as_tensor(feats, device=self.device), torch.as_tensor(match, device=self.device))


def decide(result: StepResult, states: list[EpisodeState], steps: list[StepInput], sample: bool = False, generator: torch.Generator | None = None) -> list[Action]:
    """Argmax (or sampled) decisions; records stop scores for the end-of-budget fallback."""
    fused = result.output.fused.detach()
    probs = torch.softmax(fused, dim=-1)
    obj_logits = result.output.obj_logits.detach()
    actions = []
    for b, (st, s) in enumerate(zip(states, steps)):
        obj = None
        if s.objects:
            obj = s.objects[int(obj_logits[b, : len(s.objects)].argmax())].obj_id
        st.map.stop_scores[s.node_id] = (float(probs[b, 0]), obj)
        slot = int(torch.multinomial(probs[b], 1, generator=generator)) if sample else int(fused[b].argmax())
        actions.append(Action(None, obj) if slot == 0 else Action(result.slots[b][slot]))
    return actions


def fallback_action(state: EpisodeState) -> Action:
    """Budget spent: go to the visited node with the highest stop probability (DESIGN.md)."""
    if not state.map.stop_scores:
        return Action(None, None)
    node = max(state.map.stop_scores, key=lambda n: state.map.stop_scores[n][0])
    return Action(node, state.map.stop_scores[node][1])
