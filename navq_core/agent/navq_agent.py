"""NavQAgent: the learned agent (NavQ, or its history-only baseline) over B episodes.

The one way to drive a NavQModel, behind batch evaluation and training (``run_batch``),
agent_node (B = 1) and the benchmarks::

    agent = NavQAgent(model, device)
    agent.reset([instruction, ...])       # TE once per episode, fresh topological maps
    while episodes run:
        agent.observe(steps, rows)        # PE, the maps, the history branch (GE + LE)
        result = agent.act(q_feats)       # FE over the Q-features (None: history-only), fusion
                                          # (fe_outs=...: FE computed beside the Q-model, FutureBeside)
        result.actions                    # per row: a waypoint, or stop and an object
    agent.fallback(row)                   # step budget spent: where to end

``observe`` runs the history branch at once, because it needs no Q-features (a model that
feeds them into GE, ``q_into_ge``, runs only LE there and GE in ``act``): agent_node runs
it while qmodel_node computes the Q-features in its own process and calls ``act`` when
they arrive (or when they are late, with None). In one process a worker thread would not
help: the per-step ops are tens of microseconds, so the GIL serialises the two branches
(measured slower than in turn).

The rest of this module turns :class:`StepInput` features and the episodes' :class:`TopoMap`
s into the model's batch tensors (navq_core.models.batch) and reads decisions back as node ids.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from navq_core.agent.inputs import InstructionInput, StepInput
from navq_core.agent.topo_map import TopoMap
from navq_core.constants import ANGLE_DIM, NO_SCORE, NUM_VIEWS, STOP_SLOT
from navq_core.graph.geometry import view_angles
from navq_core.models.batch import FutureBatch, GraphBatch, PanoramaBatch, StepBatch, StepOutput, TextBatch
from navq_core.types import Action

_VIEW_ANGLES = np.array([view_angles(k) for k in range(NUM_VIEWS)])  # (36, 2) heading, elevation
MATCH_EPS = 1e-8  # guards the cosine of an all-zero feature (an empty Q-feature slot)


def angle_feature(rel_heading: float, elevation: float, size: float = 0.0) -> list[float]:
    return [math.sin(rel_heading), math.cos(rel_heading), math.sin(elevation), math.cos(elevation), size]


@dataclass
class EpisodeState:
    """Runtime state of one episode in a batch."""

    goal: np.ndarray | None = None  # (Dt,) unit sentence embedding of the instruction (None: no match features)
    map: TopoMap = field(default_factory=TopoMap)


@dataclass(frozen=True)
class StepResult:
    """What one batched step decided (row b = the b-th observed episode)."""

    output: StepOutput
    batch: StepBatch  # the model's input (batch.future None: decided without Q-features, or FE's outputs were given)
    history_only: bool  # a future-branch model decided without Q-features
    slots: list[list[str]]  # per row: node id of each global slot (slot 0 = "" for stop)
    actions: list[Action]  # per row: argmax (or sampled) move, or stop with the grounded object

    def slot_scores(self, b: int = 0) -> SlotScores:
        """Row ``b``'s scores on its global slots (what a node sends with the decision): LE's
        [stop] + candidate logits placed on the candidates' slots; FE's None when it did not
        decide (no future branch, or history-only)."""
        out, n = self.output, len(self.slots[b])
        cands = self.batch.graph.cand_slots[b][self.batch.pano.cand_mask[b]].tolist()  # the real candidates' slots
        local = np.full(n, NO_SCORE, dtype=np.float32)
        logits = out.local_logits[b].float().numpy()
        local[0] = logits[0]
        local[cands] = logits[1 : 1 + len(cands)]
        future = None if out.future_logits is None or self.history_only else out.future_logits[b, :n].float().numpy()
        return SlotScores(out.fused[b, :n].float().numpy(), out.global_logits[b, :n].float().numpy(), local, future,
                          out.fusion_weights[b].float().numpy())


@dataclass(frozen=True)
class SlotScores:
    """One row's scores over its global slots (slot 0 = stop; -inf where a branch does not score)."""

    fused: np.ndarray  # (G,)
    global_: np.ndarray  # (G,) GE
    local: np.ndarray  # (G,) LE on stop and the candidates' slots
    future: np.ndarray | None  # (G,) FE, None without it
    fusion_weights: np.ndarray  # (3,) of (GE, LE, FE)


@dataclass(frozen=True)
class _Observed:
    """A step after ``observe``, before ``act``: the maps hold the new viewpoints."""

    rows: list[int]
    steps: list[StepInput]
    batch: StepBatch  # future None
    slots: list[list[str]]
    ge_out: torch.Tensor | None  # (B, G, H); None: GE waits for the Q-features (q_into_ge)
    le_out: torch.Tensor  # (B, 1+C+36+O, H)


class NavQAgent:
    """The verbs of a NavQModel over B episodes (``reset`` / ``observe`` / ``act`` / ``fallback``)."""

    def __init__(self, model, device: torch.device | str = "cpu") -> None:
        self.model = model
        self.device = torch.device(device)
        self.states: list[EpisodeState] = []
        self._text: TextBatch | None = None  # (B, T, H) encoded instructions and their (B, T) mask
        self._observed: _Observed | None = None

    @property
    def uses_future(self) -> bool:
        """Whether the model takes Q-features (its FE, or Q-features fed into GE)."""
        return bool(self.model.config.uses_future_batch)

    def reset(self, instructions: Sequence[InstructionInput]) -> None:
        """Start B episodes: encode the instructions (TE), fresh maps.

        Raises:
            ValueError: an instruction has no tokens.
        """
        for k, ins in enumerate(instructions):
            if ins.tokens.ndim != 2 or len(ins.tokens) == 0:
                raise ValueError(f"instruction {k} has no tokens (shape {ins.tokens.shape})")
        text = text_batch([ins.tokens for ins in instructions], self.device)
        self._text = TextBatch(self.model.encode_text(text), text.mask)
        self.states = [EpisodeState(ins.goal) for ins in instructions]
        self._observed = None

    def observe(self, steps: Sequence[StepInput], rows: Sequence[int] | None = None) -> None:
        """Add each step's viewpoint to its episode's map (``rows[b]``, default 0..B-1) and run
        the history branch; ``act`` decides. A second ``observe`` replaces an undecided step.

        Raises:
            ValueError: a step the model cannot take (e.g. past the model's ``max_steps``).
        """
        rows = list(range(len(self.states))) if rows is None else list(rows)
        steps = list(steps)
        states = [self.states[i] for i in rows]
        embeds, mask = self._text.tokens, self._text.mask
        if len(rows) != len(self.states):
            idx = torch.as_tensor(rows, device=self.device)
            embeds, mask = embeds[idx], mask[idx]
        pano = panorama_batch(steps, self.device, [st.goal for st in states])
        tokens = self.model.encode_panorama(pano)
        node_emb = self.model.node_embedding(tokens)  # (B, H)
        for b, (st, s) in enumerate(zip(states, steps)):
            update_map(st.map, s, node_emb[b], tokens.candidates[b])
        graph, slots = graph_batch(states, steps, pano.cand_mask.shape[1], self.model.config.hidden, self.device)
        batch = StepBatch(embeds, mask, tokens, pano, graph)
        self.model.check_inputs(batch)
        ge_out = None if self.model.config.q_into_ge else self.model.global_branch(batch)
        self._observed = _Observed(rows, steps, batch, slots, ge_out, self.model.local_branch(batch))

    @property
    def observed_slots(self) -> list[list[str]] | None:
        """Per row of the observed, undecided step: the node id of each global slot (slot 0 = ""
        for stop); None when no step awaits ``act``. FE outputs computed elsewhere must be over
        these slots."""
        return None if self._observed is None else self._observed.slots

    def act(self, q_feats: Sequence[np.ndarray] | None = None, sample: bool = False,
            generator: torch.Generator | None = None, fe_outs: Sequence[np.ndarray] | None = None) -> StepResult:
        """Decide the observed step: FE over each row's (C, Dq) candidate Q-features, then the
        fusion. ``q_feats`` None (or a model without a future branch): GE + LE alone, through
        the history gate. ``sample`` draws from the fused distribution instead of the argmax.
        ``fe_outs``: each row's FE outputs (G_b, H) over ``observed_slots``, computed beside the
        Q-model (:class:`navq_core.agent.future_beside.FutureBeside`, from the same ``q_feats``):
        FE is then not run here; the Q-features still go onto the maps.

        Raises:
            ValueError: a Q-feature matrix does not fit its step's candidates, or an FE output its map.
        """
        obs, self._observed = self._observed, None
        assert obs is not None, "act() without an observe() before it"
        states = [self.states[i] for i in obs.rows]
        future, fe_out = None, None
        if self.uses_future and q_feats is not None:
            self._add_q(obs, states, q_feats)
            if fe_outs is not None and self.model.fe is not None:
                fe_out = self._fe_outputs(obs, fe_outs)
            else:
                future = future_batch(states, obs.batch.graph.node_mask.shape[1], self.model.config.q_dim, self.device)
        batch = replace(obs.batch, future=future)
        ge_out = obs.ge_out if obs.ge_out is not None else self.model.global_branch(batch)
        if fe_out is None:
            fe_out = self.model.future_branch(batch)
        out = self.model.predict(batch, ge_out, obs.le_out, fe_out)
        actions = self._decide(out, obs, states, sample, generator)
        return StepResult(out, batch, self.uses_future and future is None and fe_out is None, obs.slots, actions)

    def node_position(self, row: int, node_id: str) -> np.ndarray:
        """Where a node of row ``row``'s map is (3,): e.g. a chosen waypoint's goal pose."""
        topo = self.states[row].map
        return topo.nodes[topo.slot(node_id) - 1].position

    def fallback(self, row: int = 0) -> Action:
        """Budget spent: go to the visited node with the highest stop probability (DESIGN.md)."""
        scores = self.states[row].map.stop_scores
        if not scores:
            return Action(None, None)
        node = max(scores, key=lambda n: scores[n][0])
        return Action(node, scores[node][1])

    def _add_q(self, obs: _Observed, states: list[EpisodeState], q_feats: Sequence[np.ndarray]) -> None:
        """Add each step's candidate Q-features to its map."""
        for st, s, q in zip(states, obs.steps, q_feats, strict=True):
            add_q(st.map, s, q, self.model.config.q_dim)

    def _fe_outputs(self, obs: _Observed, fe_outs: Sequence[np.ndarray]) -> torch.Tensor:
        """(B, G, H) FE outputs from each row's (G_b, H) matrix over its map's slots (padding 0:
        the fusion masks padded slots)."""
        g, hidden = obs.batch.graph.node_mask.shape[1], self.model.config.hidden
        out = torch.zeros(len(obs.rows), g, hidden, device=self.device)
        for b, (slots, fe) in enumerate(zip(obs.slots, fe_outs, strict=True)):
            if fe.shape != (len(slots), hidden):
                raise ValueError(f"step {obs.steps[b].step}: FE outputs {fe.shape} for a map of {len(slots)} slots of {hidden}-d")
            out[b, : len(slots)] = torch.as_tensor(fe, dtype=torch.float32, device=self.device)
        return out

    @staticmethod
    def _decide(out: StepOutput, obs: _Observed, states: list[EpisodeState], sample: bool,
                generator: torch.Generator | None) -> list[Action]:
        """Argmax (or sampled) decisions; records stop scores for the end-of-budget fallback."""
        fused = out.fused.detach()
        probs = torch.softmax(fused, dim=-1)
        obj_logits = out.obj_logits.detach()
        actions = []
        for b, (st, s) in enumerate(zip(states, obs.steps)):
            obj = None
            if s.objects:
                obj = s.objects[int(obj_logits[b, : len(s.objects)].argmax())].obj_id
            st.map.stop_scores[s.node_id] = (float(probs[b, STOP_SLOT]), obj)
            slot = int(torch.multinomial(probs[b], 1, generator=generator)) if sample else int(fused[b].argmax())
            actions.append(Action(None, obj) if slot == STOP_SLOT else Action(obs.slots[b][slot]))
        return actions


def update_map(topo: TopoMap, s: StepInput, node_embed: torch.Tensor, cand_tokens: torch.Tensor) -> None:
    """Grow an episode's map by one observed step: the robot's failed moves, the visit (with the
    node's (H,) embedding), each candidate (with its (C, H) token row). The one map update of
    NavQAgent and FutureBeside: their maps and slots agree when they saw the same steps."""
    for a, z in s.blocked:  # a robot's failed moves (map_bridge_node); never in simulation
        topo.block(a, z, s.node_id)
    topo.visit(s.node_id, s.position, s.step + 1, node_embed, s.descriptor)
    for j, cand in enumerate(s.candidates):
        topo.see_candidate(s.node_id, cand.node_id, np.asarray(cand.position), cand.distance, cand_tokens[j])


def add_q(topo: TopoMap, s: StepInput, q: np.ndarray, q_dim: int) -> None:
    """Add a step's (C, Dq) candidate Q-features to its map (visited candidates keep R(N)).

    Raises:
        ValueError: the matrix does not fit the step's candidates.
    """
    if q.shape != (len(s.candidates), q_dim):
        raise ValueError(f"step {s.step}: Q-features {q.shape} for {len(s.candidates)} candidates of {q_dim}-d")
    for j, cand in enumerate(s.candidates):
        if not topo.is_visited(cand.node_id):
            topo.add_q(cand.node_id, q[j])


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


def instruction_match(feats: np.ndarray, goal: np.ndarray | None) -> np.ndarray:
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
        view_match[i] = instruction_match(s.qspace_views, goal)  # the instruction's text space (an image step's view texts)
        cand_match[i, : len(s.candidates)] = view_match[i][[cand.view_index for cand in s.candidates]]
        if s.objects and s.q_views is None:  # image objects have no text row to match: their cue stays 0, as in DUET
            obj_match[i, : len(s.objects)] = instruction_match(np.stack([obj.feature for obj in s.objects]), goal)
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


def graph_batch(states: list[EpisodeState], steps: list[StepInput], c: int, hidden: int,
                device: torch.device) -> tuple[GraphBatch, list[list[str]]]:
    """The maps as padded tensors (slot 0 = [stop]) and each map's node id per slot."""
    g = 1 + max(len(st.map) for st in states)
    b = len(states)
    embeds = torch.zeros(b, g, hidden, device=device)
    node_mask = np.zeros((b, g), dtype=bool)
    visited = np.zeros((b, g), dtype=bool)
    step_ids = np.zeros((b, g), dtype=np.int64)
    pos = np.zeros((b, g, 7), dtype=np.float32)
    dist = np.zeros((b, g, g), dtype=np.float32)
    cand_slots = np.zeros((b, c), dtype=np.int64)
    slots = []
    for i, (st, s) in enumerate(zip(states, steps)):
        n = 1 + len(st.map)
        embeds[i, :n] = st.map.node_embeds(hidden, device)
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
        return torch.as_tensor(x, device=device)

    return GraphBatch(embeds, t(node_mask), t(visited), t(step_ids), t(pos), t(dist), t(cand_slots)), slots


def future_batch(states: list[EpisodeState], g: int, q_dim: int, device: torch.device) -> FutureBatch:
    """The maps' Q-features (unvisited: mean predicted; visited: R(N)) and their instruction match."""
    feats = np.zeros((len(states), g, q_dim), dtype=np.float32)
    match = np.zeros((len(states), g), dtype=np.float32)
    for i, st in enumerate(states):
        f = st.map.future_feats(q_dim)
        feats[i, : len(f)] = f
        match[i, 1 : len(f)] = instruction_match(f[1:], st.goal)
    return FutureBatch(torch.as_tensor(feats, device=device), torch.as_tensor(match, device=device))
