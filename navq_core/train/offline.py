"""Offline batched pre-training: stage 2 from sampled states (DUET's pre-training, issue #12).

A teacher-forced rollout runs the model once per decision step, B episodes at a time, in a
Python loop over the simulator. DUET pre-trains from *states* instead: an instruction, a
visited prefix, the agent's map built from that prefix, and the expert's labels. This module
does that for NavQ::

    sampler = OfflineSampler(pool, q_source, np.random.default_rng(0), encoder)
    ob = sampler.sample(128)                      # 128 states, one padded StepBatch
    loss = offline_loss(model, ob, og_weight=1.0, progress_weight=1.0)

How a batch is built (:meth:`OfflineSampler.build`):

1. **Walks** (:func:`trace_walk`, no model): per sampled episode a walk from its start,
   along the pseudo expert's moves, or off the path (``off_path_prob``): the expert for a
   few steps, a random walk of 1..``max_random`` moves to unvisited neighbours, then the
   expert's recovery to the nearest goal viewpoint. It records every decision step's
   :class:`StepInput` (the same as the simulator's: it walks a :class:`NavEnv`), the map's
   tensors, and the labels of ``run_batch``'s :class:`StepRecord`. The map is the agent's own
   :class:`TopoMap`, fed row indices instead of encoder outputs (see :class:`_TokenRef`).
2. **Encoders, once**: TE over each walk's instruction; PE over every step of every walk
   (a state's map holds the panorama embeddings of its earlier steps: one PE row serves
   all states of a walk); the Q-model over every prefix (``ModelQSource``: one full forward).
3. **Collate** the states: the current step's panorama rows, and the map's node embeddings
   gathered from the PE rows (visited: the node's latest panorama; frontier: the mean of the
   candidate tokens that saw it), with gradients into PE as in the rollout.

A state built here equals the state the online rollout reaches after the same moves
(tests/train/test_offline.py): the same map, the same StepBatch, the same targets.
Success is any goal viewpoint (REVERIE's ``goal_viewpoints``, DUET's ``multi_endpoints``):
the expert stops, and OG is supervised, at every viewpoint that sees the target.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import torch

from navq_core.agent.batch_runner import EpisodeSpec, local_target, object_target
from navq_core.agent.expert import PseudoExpert
from navq_core.agent.inputs import StepInput, featurize
from navq_core.agent.navq_agent import instruction_match, panorama_batch, text_batch
from navq_core.agent.qsource import ModelQSource, QSource, candidate_angles, move_angles
from navq_core.agent.topo_map import TopoMap
from navq_core.constants import IGNORE_INDEX, MOVE_ANGLE_DIM, REVERIE_MAX_STEPS, STOP_SLOT
from navq_core.data.rooms import RoomLabels
from navq_core.encoders.base import TextEncoder
from navq_core.models.batch import FutureBatch, GraphBatch, PanoramaBatch, PanoramaTokens, StepBatch
from navq_core.models.losses import StepTargets, step_loss
from navq_core.sim.env import NavEnv
from navq_core.train.agent_data import EpisodePool
from navq_core.types import Action

# Expert walks (and their Q-features) kept for reuse. A cache only pays when it holds much of
# the pool: episodes are drawn uniformly, so its hit rate is ~capacity / pool size (the metrics
# log it as ``expert_cache_hit_rate``). 4,096 holds a synthetic pool (1,000 episodes) whole; on
# REVERIE + generated instructions (37,939 episodes, ~0.4 MB of per-step arrays per walk) 2,048
# walks would hit ~5 % of lookups for ~0.8 GB, so the REVERIE recipes can keep a small one.
EXPERT_CACHE_WALKS = 4096


class _LRU(OrderedDict):
    """A dict that keeps its ``capacity`` most recently used entries."""

    def __init__(self, capacity: int) -> None:
        super().__init__()
        self.capacity = capacity

    def get(self, key, default=None):
        if key not in self:
            return default
        self.move_to_end(key)
        return self[key]

    def __setitem__(self, key, value) -> None:
        super().__setitem__(key, value)
        self.move_to_end(key)
        while len(self) > self.capacity:
            self.popitem(last=False)


# ----------------------------------------------------------------------------- walks
class _TokenRef(list):
    """Stand-in for a candidate token on a TopoMap: the map sums tokens with ``a + b``,
    which on lists concatenates, so a frontier node's ``cand_sum`` ends up listing the
    (step, candidate) tokens it would have summed, in the map's order."""

    def __add__(self, other: list) -> _TokenRef:
        return _TokenRef(list.__add__(self, other))


@dataclass(frozen=True)
class WalkState:
    """One decision step of a walk: the model's inputs as arrays, the labels."""

    step: StepInput
    slots: list[str]  # node id per global slot (slot 0 = "" for stop)
    visited_rows: np.ndarray  # (G,) long: for a visited slot, the step whose panorama it holds; -1 otherwise
    frontier_refs: list[list[tuple[int, int]]]  # per slot: (step, candidate) tokens averaged for a frontier node
    visited: np.ndarray  # (G,) bool
    step_ids: np.ndarray  # (G,) long
    pos: np.ndarray  # (G, POS_DIM)
    dist: np.ndarray  # (G, G)
    cand_slots: np.ndarray  # (C,) long
    expert_slot: int
    local_target: int
    object_target: int
    progress_history: np.ndarray  # (G,) s1
    progress_future: np.ndarray  # (G,) s2


@dataclass
class Walk:
    """A walk of one episode: its states and the decisions taken (node id, None = stop)."""

    spec: EpisodeSpec
    states: list[WalkState] = field(default_factory=list)
    moves: list[str | None] = field(default_factory=list)


# decide(k, state, tmap, expert) -> the node to move to (None: stop)
Chooser = Callable[[int, WalkState, TopoMap, PseudoExpert], "str | None"]


def expert_chooser(k: int, state: WalkState, tmap: TopoMap, expert: PseudoExpert) -> str | None:
    """The pseudo expert's move (teacher forcing)."""
    return None if state.expert_slot == STOP_SLOT else state.slots[state.expert_slot]


def off_path_chooser(rng: np.random.Generator, start: int, length: int) -> Chooser:
    """The expert, except ``length`` random moves to unvisited neighbours from step ``start``."""

    def choose(k: int, state: WalkState, tmap: TopoMap, expert: PseudoExpert) -> str | None:
        if start <= k < start + length:
            options = [c.node_id for c in state.step.candidates if not tmap.is_visited(c.node_id)]
            options = options or [n.node_id for n in tmap.nodes if not n.visited]
            if options:
                return options[int(rng.integers(len(options)))]
        return expert_chooser(k, state, tmap, expert)

    return choose


def script_chooser(moves: Sequence[str | None]) -> Chooser:
    """Replay given decisions (tests)."""
    return lambda k, state, tmap, expert: moves[k]


class _MemoEncoder:
    """An object-name encoder that remembers each viewpoint's names (featurize's only model call)."""

    def __init__(self, encoder: TextEncoder) -> None:
        self.encoder = encoder
        self.memo: dict[tuple[str, ...], np.ndarray] = {}

    def encode(self, names: list[str]) -> np.ndarray:
        key = tuple(names)
        if key not in self.memo:
            self.memo[key] = self.encoder.encode(names)
        return self.memo[key]


def trace_walk(spec: EpisodeSpec, choose: Chooser, object_encoder, max_steps: int = REVERIE_MAX_STEPS) -> Walk:
    """Walk one episode with ``choose``'s decisions; every decision step becomes a state.

    The steps and the map follow ``run_batch`` exactly (a :class:`NavEnv`, the agent's
    :class:`TopoMap`, the :class:`PseudoExpert`'s labels), without running any model.
    """
    env = NavEnv(spec.scene, spec.episode, max_steps)
    expert = PseudoExpert(spec.scene.graph, spec.episode)
    tmap = TopoMap()
    walk = Walk(spec)
    obs = env.reset()
    while obs is not None:
        k = len(walk.states)
        step = featurize(obs, spec.features, object_encoder)
        tmap.visit(step.node_id, step.position, step.step + 1, k, step.descriptor)  # embed: the step's PE row
        for j, cand in enumerate(step.candidates):
            tmap.see_candidate(step.node_id, cand.node_id, np.asarray(cand.position), cand.distance, _TokenRef([(k, j)]))
        state = _snapshot(tmap, step, expert, spec)
        walk.states.append(state)
        target = choose(k, state, tmap, expert)
        walk.moves.append(target)
        action = Action(None) if target is None else Action(target)
        obs = env.step(action)
    return walk


def _snapshot(tmap: TopoMap, step: StepInput, expert: PseudoExpert, spec: EpisodeSpec) -> WalkState:
    """The map's tensors (as ``graph_batch`` builds them) and the labels (as ``run_batch`` records them)."""
    g = 1 + len(tmap)
    visited_rows = np.full(g, -1, dtype=np.int64)
    refs: list[list[tuple[int, int]]] = [[] for _ in range(g)]
    for k, n in enumerate(tmap.nodes, start=1):
        if n.visited:
            visited_rows[k] = n.embed  # (its R(N) is that step's descriptor too)
        else:
            refs[k] = list(n.cand_sum)
    metric, hops = tmap.distances()
    slots = [""] + [n.node_id for n in tmap.nodes]
    slot = expert.target_slot(tmap, step.node_id)
    s1, s2 = expert.progress_targets(tmap, step.node_id)
    result = SimpleNamespace(slots=[slots])  # local_target reads a StepResult's slots
    return WalkState(
        step, slots, visited_rows, refs, tmap.visited_mask(), tmap.step_ids(),
        tmap.pos_feats(step.node_id, step.heading, metric, hops), metric.astype(np.float32),
        np.array([tmap.slot(c.node_id) for c in step.candidates], dtype=np.int64),
        slot, local_target(slot, result, 0, step), object_target(slot, spec.episode, step), s1, s2,
    )


# ----------------------------------------------------------------------------- batches
@dataclass(frozen=True)
class OfflineBatch:
    """Sampled states as one padded step: the model's input and the expert's labels."""

    batch: StepBatch
    targets: StepTargets
    walks: list[Walk]
    index: list[tuple[int, int]]  # per row: (walk, step) it was taken from


class OfflineSampler:
    """Sample training states of a pool's episodes and collate them (see the module docstring).

    ``states_per_walk`` 0 takes every state of a walk (a teacher-forced rollout's states);
    k > 0 a random k of them (more episodes per batch, more PE rows per state).
    """

    def __init__(self, pool: EpisodePool, q_source: QSource | None, rng: np.random.Generator, model,
                 object_encoder: TextEncoder, *, max_steps: int = REVERIE_MAX_STEPS, off_path_prob: float = 0.5,
                 max_random: int = 3, states_per_walk: int = 0, device: torch.device | str = "cpu",
                 cache_walks: int = EXPERT_CACHE_WALKS, rooms: RoomLabels | None = None) -> None:
        if not pool.episodes:
            raise ValueError("the offline sampler needs a pool with episodes")
        if not 0.0 <= off_path_prob <= 1.0 or max_random < 1 or states_per_walk < 0 or cache_walks < 1:
            raise ValueError(f"off_path_prob {off_path_prob} must lie in [0, 1], max_random {max_random} >= 1, "
                             f"states_per_walk {states_per_walk} >= 0, cache_walks {cache_walks} >= 1")
        if q_source is None and model.config.uses_future_batch:
            raise ValueError("the agent's future branch needs a Q-feature source")
        self.pool, self.q_source, self.rng, self.model = pool, q_source, rng, model
        self.object_encoder = _MemoEncoder(object_encoder)
        self.max_steps, self.off_path_prob, self.max_random, self.states_per_walk = max_steps, off_path_prob, max_random, states_per_walk
        self.device = torch.device(device)
        self.rooms = rooms  # room targets of the map nodes (training scans' labels only), None = no room task
        # the expert's walk of an episode never changes (the most recent ``cache_walks`` are kept) ...
        self._expert_walks: _LRU = _LRU(cache_walks)
        # ... nor, the Q-model being frozen and causal, its Q-features: per step, (C_k, Dq) for its candidates
        self._expert_q: _LRU = _LRU(cache_walks)
        self.cache_lookups = self.cache_hits = 0  # expert-walk cache, since the last take_cache_hit_rate()

    def sample_walk(self) -> Walk:
        """A walk of a random episode: the expert's, or (``off_path_prob``) one that strays and recovers."""
        episode = self.pool.episodes[int(self.rng.integers(len(self.pool.episodes)))]
        if self.rng.random() < self.off_path_prob:
            start = int(self.rng.integers(max(1, len(episode.path) - 1)))
            length = int(self.rng.integers(1, self.max_random + 1))
            return trace_walk(self.pool.spec(episode), off_path_chooser(self.rng, start, length), self.object_encoder, self.max_steps)
        walk = self._expert_walks.get(episode.instr_id)
        self.cache_lookups += 1
        self.cache_hits += walk is not None
        if walk is None:
            walk = trace_walk(self.pool.spec(episode), expert_chooser, self.object_encoder, self.max_steps)
            self._expert_walks[episode.instr_id] = walk
        return walk

    def take_cache_hit_rate(self) -> float | None:
        """Share of expert walks served from the cache since the last call (None: no lookup), then reset."""
        rate = self.cache_hits / self.cache_lookups if self.cache_lookups else None
        self.cache_lookups = self.cache_hits = 0
        return rate

    def sample(self, batch_size: int, history_only: bool = False) -> OfflineBatch:
        """``batch_size`` states from fresh walks (``history_only``: without Q-features)."""
        walks: list[Walk] = []
        index: list[tuple[int, int]] = []
        while len(index) < batch_size:
            walk = self.sample_walk()
            n = len(walk.states)
            ks = range(n) if not self.states_per_walk or self.states_per_walk >= n else \
                sorted(self.rng.choice(n, self.states_per_walk, replace=False).tolist())
            index += [(len(walks), int(k)) for k in ks][: batch_size - len(index)]
            walks.append(walk)
        return self.build(walks, index, history_only)

    def build(self, walks: list[Walk], index: list[tuple[int, int]], history_only: bool = False) -> OfflineBatch:
        """Collate states ``index`` ((walk, step) pairs) of ``walks`` into one StepBatch.

        TE runs once per walk, PE once per step of a walk up to its last state used, the
        Q-model (if any) over each of those prefixes.
        """
        model, device = self.model, self.device
        last = {}
        for w, k in index:
            last[w] = max(last.get(w, -1), k)
        rows = {(w, k): r for r, (w, k) in enumerate((w, k) for w in sorted(last) for k in range(last[w] + 1))}
        steps = [walks[w].states[k].step for w, k in rows]
        # TE once per walk, PE once per walk step.
        text = text_batch([walk.spec.tokens for walk in walks], device)
        text_embeds = model.encode_text(text)  # (W, T, H)
        pano_all = panorama_batch(steps, device, [walks[w].spec.goal for w, _ in rows])
        tokens_all = model.encode_panorama(pano_all)
        node_emb = model.node_embedding(tokens_all)  # (R, H)
        by_walk = torch.as_tensor([w for w, _ in index], device=device)
        by_row = torch.as_tensor([rows[i] for i in index], device=device)
        pano = PanoramaBatch(*(None if t is None else t[by_row] for t in _fields(pano_all)))
        tokens = PanoramaTokens(*(t[by_row] for t in tokens_all))
        graph = self._graph(walks, index, rows, node_emb, tokens_all.candidates)
        future = None
        if self.q_source is not None and model.config.uses_future_batch and not history_only:
            future = self._future(walks, index, rows, steps, graph.node_mask.shape[1])
        batch = StepBatch(text_embeds[by_walk], text.mask[by_walk], tokens, pano, graph, future)
        return OfflineBatch(batch, self._targets(walks, index, graph.node_mask.shape[1]), walks, list(index))

    def _graph(self, walks: list[Walk], index: list[tuple[int, int]], rows: dict[tuple[int, int], int],
               node_emb: torch.Tensor, cand_tokens: torch.Tensor) -> GraphBatch:
        """The states' maps as padded tensors; node embeddings gathered from the PE rows."""
        states = [walks[w].states[k] for w, k in index]
        b, g = len(states), max(len(s.slots) for s in states)
        r_all, c, hidden = cand_tokens.shape
        node_mask = np.zeros((b, g), dtype=bool)
        visited = np.zeros((b, g), dtype=bool)
        step_ids = np.zeros((b, g), dtype=np.int64)
        pos = np.zeros((b, g, states[0].pos.shape[1]), dtype=np.float32)
        dist = np.zeros((b, g, g), dtype=np.float32)
        cand_slots = np.zeros((b, c), dtype=np.int64)
        dst, src, count = [], [], np.ones(b * g, dtype=np.float32)
        for i, ((w, _), s) in enumerate(zip(index, states)):
            n = len(s.slots)
            node_mask[i, :n], visited[i, :n], step_ids[i, :n] = True, s.visited, s.step_ids
            pos[i, :n], dist[i, :n, :n] = s.pos, s.dist
            cand_slots[i, : len(s.cand_slots)] = s.cand_slots
            for slot in range(1, n):
                if s.visited_rows[slot] >= 0:  # the node's latest panorama embedding
                    dst.append(i * g + slot)
                    src.append(rows[w, int(s.visited_rows[slot])])
                else:  # the mean of the candidate tokens that saw it
                    refs = s.frontier_refs[slot]
                    dst += [i * g + slot] * len(refs)
                    src += [r_all + rows[w, k] * c + j for k, j in refs]
                    count[i * g + slot] = max(len(refs), 1)
        device = node_emb.device
        source = torch.cat([node_emb, cand_tokens.reshape(r_all * c, hidden)])  # (R + R C, H)
        # index_add sums in index order, as the map's running ``cand_sum + token`` does
        embeds = torch.zeros(b * g, hidden, device=device, dtype=source.dtype).index_add(
            0, torch.as_tensor(dst, dtype=torch.long, device=device), source[torch.as_tensor(src, dtype=torch.long, device=device)])
        embeds = (embeds / torch.as_tensor(count, device=device)[:, None]).view(b, g, hidden)

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(x, device=device)

        return GraphBatch(embeds, t(node_mask), t(visited), t(step_ids), t(pos), t(dist), t(cand_slots))

    def _future(self, walks: list[Walk], index: list[tuple[int, int]], rows: dict[tuple[int, int], int],
                steps: list[StepInput], g: int) -> FutureBatch:
        """The maps' Q-features: visited R(N), frontier the mean of the Q-features predicted for it."""
        q_rows = self._q_features(walks, rows, steps)
        q_dim = self.model.config.q_dim
        feats = np.zeros((len(index), g, q_dim), dtype=np.float32)
        match = np.zeros((len(index), g), dtype=np.float32)
        for i, (w, k) in enumerate(index):
            s = walks[w].states[k]
            for slot in range(1, len(s.slots)):
                if s.visited_rows[slot] >= 0:
                    feats[i, slot] = walks[w].states[int(s.visited_rows[slot])].step.descriptor
                    continue
                refs = s.frontier_refs[slot]
                acc = q_rows[rows[w, refs[0][0]]][refs[0][1]].astype(np.float32)  # summed in the map's order
                for kk, j in refs[1:]:
                    acc = acc + q_rows[rows[w, kk]][j]
                feats[i, slot] = acc / len(refs)
            match[i, 1 : len(s.slots)] = instruction_match(feats[i, 1 : len(s.slots)], walks[w].spec.goal)
        return FutureBatch(torch.as_tensor(feats, device=self.device), torch.as_tensor(match, device=self.device))

    def _q_features(self, walks: list[Walk], rows: dict[tuple[int, int], int], steps: list[StepInput]) -> list[np.ndarray]:
        """(C_k, Dq) Q-features of every PE row's candidates, as the rollout's Q-source gives them."""
        if isinstance(self.q_source, ModelQSource):
            # the Q-model's decision-node sequence of each walk, every step's candidates in one full forward
            from navq_core.models.qmodel import QWalk, predict_every_step

            last = {}
            for w, k in rows:
                last[w] = k
            by_walk: dict[int, list[np.ndarray]] = {}
            todo = []  # walks to run: an expert walk whole (its Q-features are kept), another up to its last state used
            for w in last:
                instr_id = walks[w].spec.episode.instr_id
                expert = self._expert_walks.get(instr_id) is walks[w]  # (an evicted expert walk counts as another)
                if expert and instr_id in self._expert_q:
                    by_walk[w] = self._expert_q[instr_id]
                else:
                    todo.append((w, len(walks[w].states) if expert else last[w] + 1, expert))
            walks_in = []
            for w, n, _ in todo:
                states = walks[w].states[:n]
                views = np.stack([s.step.qspace_views for s in states])  # the Q-model's (text) space
                moves = np.stack([move_angles(a.step.position, b.step.position) for a, b in zip(states, states[1:])]) \
                    if len(states) > 1 else np.zeros((0, MOVE_ANGLE_DIM), np.float32)
                walks_in.append(QWalk(views, moves, [candidate_angles(s.step) for s in states]))
            if walks_in:
                # Step k's candidates see nodes 0..k only (block-causal), so a whole walk's rows equal its prefixes'.
                with torch.autocast(self.device.type, enabled=False):  # the frozen Q-model runs in fp32, as online
                    q = predict_every_step(self.q_source.model, walks_in)
                for (w, _, expert), rows_w in zip(todo, q):
                    by_walk[w] = [r.float().cpu().numpy() for r in rows_w]
                    if expert:
                        self._expert_q[walks[w].spec.episode.instr_id] = by_walk[w]
            return [by_walk[w][k] for w, k in rows]
        out, key = [], None
        for (w, k), s in zip(rows, steps):
            if k == 0:
                if key is not None:
                    self.q_source.release(key)
                key = walks[w].spec.episode.instr_id
                self.q_source.reset(key)
            out.append(self.q_source.predict(key, s))
        if key is not None:
            self.q_source.release(key)
        return out

    def _targets(self, walks: list[Walk], index: list[tuple[int, int]], g: int) -> StepTargets:
        states = [walks[w].states[k] for w, k in index]
        p1 = np.zeros((len(states), g), dtype=np.float32)
        p2 = np.zeros((len(states), g), dtype=np.float32)
        for i, s in enumerate(states):
            p1[i, : len(s.progress_history)], p2[i, : len(s.progress_future)] = s.progress_history, s.progress_future

        def t(x) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x), device=self.device)

        room = None
        if self.rooms is not None:
            room = np.full((len(states), g), IGNORE_INDEX, dtype=np.int64)
            for i, ((w, _), s) in enumerate(zip(index, states)):
                room[i, : len(s.slots)] = self.rooms.targets(walks[w].spec.episode.scan, s.slots)
        return StepTargets(t([s.expert_slot for s in states]), t([s.local_target for s in states]),
                           t([s.object_target for s in states]), t(p1), t(p2), None if room is None else t(room))


def _fields(pano: PanoramaBatch) -> list[torch.Tensor | None]:
    return [getattr(pano, f) for f in PanoramaBatch.__dataclass_fields__]


def offline_loss(model, ob: OfflineBatch, og_weight: float = 1.0, progress_weight: float = 1.0,
                 room_weight: float = 0.0) -> torch.Tensor:
    """The rollout's step loss (:func:`navq_core.models.losses.step_loss`) over the sampled states."""
    return step_loss(model(ob.batch), ob.batch, ob.targets, og_weight, progress_weight, room_weight)
