"""Episodes for the agent, as :class:`EpisodeSpec` s: synthetic houses or REVERIE scans.

With a :class:`~navq_core.store.FeatureStore` (what training and ``navq eval`` use) every
string of the pool -- view descriptions, object names, instructions -- is encoded once per
dataset and read back memory-mapped: a warm build never calls the encoder. Without one,
scene features and instruction token embeddings are computed once per process (sentence
embeddings are also cached on disk by the encoder's SQLite cache).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from navq_core.agent.batch_runner import EpisodeSpec
from navq_core.constants import NUM_VIEWS
from navq_core.encoders.base import TextEncoder
from navq_core.features import SceneFeatures, encode_scene, has_image_rows, image_features
from navq_core.graph.navgraph import NavGraph
from navq_core.scene import Scene
from navq_core.store import FeatureStore, StoredTokens
from navq_core.types import Episode

if TYPE_CHECKING:
    from navq_core.data.reverie import ReverieDataset
    from navq_core.observations.duet import ImageObservations

log = logging.getLogger(__name__)

TOKEN_BATCH = 256  # instructions per token-embedding call


@dataclass
class EpisodePool:
    """Scenes, their features and episodes, ready to be batched."""

    scenes: dict[str, Scene] = field(default_factory=dict)
    features: dict[str, SceneFeatures] = field(default_factory=dict)
    episodes: list[Episode] = field(default_factory=list)
    tokens: Mapping[str, np.ndarray] = field(default_factory=dict)  # instr_id -> (T, Dt) float32 (a StoredTokens reads them on access)
    goals: dict[str, np.ndarray] = field(default_factory=dict)  # instr_id -> (Dt,) sentence embedding

    def graphs(self) -> dict[str, NavGraph]:
        return {s: sc.graph for s, sc in self.scenes.items()}

    def spec(self, episode: Episode) -> EpisodeSpec:
        return EpisodeSpec(self.scenes[episode.scan], self.features[episode.scan], episode, self.tokens[episode.instr_id], self.goals.get(episode.instr_id))

    def specs(self, episodes: Sequence[Episode] | None = None) -> list[EpisodeSpec]:
        return [self.spec(e) for e in (self.episodes if episodes is None else episodes)]


def instruction_tokens(encoder: TextEncoder, episodes: Sequence[Episode], max_len: int) -> dict[str, np.ndarray]:
    """Per-token embeddings of every instruction, truncated to ``max_len`` tokens."""
    out: dict[str, np.ndarray] = {}
    texts = sorted({e.instruction for e in episodes})
    by_text: dict[str, np.ndarray] = {}
    for k in tqdm(range(0, len(texts), TOKEN_BATCH), desc="instruction tokens", unit="batch", disable=len(texts) <= TOKEN_BATCH):
        chunk = texts[k : k + TOKEN_BATCH]
        for t, emb in zip(chunk, encoder.encode_tokens(chunk)):
            by_text[t] = np.asarray(emb[:max_len], dtype=np.float32)
    for e in episodes:
        out[e.instr_id] = by_text[e.instruction]
    return out


def instruction_goals(encoder: TextEncoder, episodes: Sequence[Episode]) -> dict[str, np.ndarray]:
    """Unit sentence embedding of every instruction (the instruction-match features' anchor)."""
    texts = sorted({e.instruction for e in episodes})
    table = dict(zip(texts, encoder.encode(texts))) if texts else {}
    return {e.instr_id: table[e.instruction] for e in episodes}


def build_pool(scenes: Sequence[Scene], episodes: Sequence[Episode], encoder: TextEncoder | None, max_text_len: int,
               store: FeatureStore | None = None) -> EpisodePool:
    """Encode the scenes' views and the episodes' instructions (``encoder`` None: scenes and
    episodes only, for agents that read the raw observations); through ``store`` when given."""
    pool = EpisodePool(scenes={s.scan: s for s in scenes})
    missing = sorted({e.scan for e in episodes} - set(pool.scenes))
    if missing:
        raise ValueError(f"episodes name scenes that were not given: {missing[:5]}")
    pool.episodes = list(episodes)
    if encoder is None:
        return pool
    if store is not None:
        return _stored_pool(pool, store, max_text_len)
    for scene in tqdm(scenes, desc="scene features", unit="scene", disable=len(scenes) < 4):
        pool.features[scene.scan] = encode_scene(scene, encoder)
    pool.tokens = instruction_tokens(encoder, pool.episodes, max_text_len)
    pool.goals = instruction_goals(encoder, pool.episodes)
    return pool


def _stored_pool(pool: EpisodePool, store: FeatureStore, max_text_len: int) -> EpisodePool:
    """Fill ``pool`` from the store's tables (built first where missing): view features,
    object names (for featurize), instruction tokens and sentence embeddings. An image scene's
    view texts come from the store too (its Q-space); its image rows from its observations."""
    observed = {scan: [scene.observation(n) for n in scene.graph.ids] for scan, scene in pool.scenes.items()}
    instructions = [e.instruction for e in pool.episodes]
    strings = {t for obs in observed.values() for o in obs for t in (*o.view_texts, *(x.name for x in o.objects))}
    sentences, tokens = store.tables(sorted(strings.union(instructions)), instructions)
    for scan, obs in observed.items():
        ids = pool.scenes[scan].graph.ids
        views = sentences.rows([t for o in obs for t in o.view_texts]).reshape(len(ids), NUM_VIEWS, sentences.dim)
        if has_image_rows(obs):
            pool.features[scan] = image_features(scan, ids, obs, np.asarray(views, dtype=np.float32))
            continue
        objects = tuple(np.array([sentences.row[x.name] for x in o.objects], dtype=np.int64) for o in obs)
        pool.features[scan] = SceneFeatures(scan, ids, views, sentences.vectors, objects)
    if tokens is not None:
        pool.tokens = StoredTokens(tokens, {e.instr_id: e.instruction for e in pool.episodes}, max_text_len)
        distinct = sorted(set(instructions))
        goals = dict(zip(distinct, sentences.rows(distinct)))
        pool.goals = {e.instr_id: goals[e.instruction] for e in pool.episodes}
    return pool


def synthetic_pool(seeds: Sequence[int], episodes_per_house: int, episode_seed: int, encoder: TextEncoder | None, max_text_len: int,
                   store: FeatureStore | None = None) -> EpisodePool:
    """Synthetic houses of the given seeds with their episodes."""
    from navq_core.sim.scenes import make_houses

    scenes, episodes = make_houses(seeds, episodes_per_house, episode_seed)
    return build_pool(scenes, episodes, encoder, max_text_len, store)


def reverie_pool(data_dir: str | Path | ReverieDataset, split: str, scans: Sequence[str] | None, encoder: TextEncoder | None, max_text_len: int, max_episodes: int | None = None, seed: int = 0,
                 store: FeatureStore | None = None, observations: str = "bbox", image: ImageObservations | None = None) -> EpisodePool:
    """REVERIE episodes of a split (optionally only some scans, a seeded subset), observed
    through ``observations`` (:mod:`navq_core.observations`); ``data_dir`` may be a dataset
    already open (its own observation model then). ``image``: an image agent's pool, whose
    views and objects are also DUET's image rows (:func:`~navq_core.observations.duet.attach_duet`)."""
    from navq_core.data.reverie import ReverieDataset
    from navq_core.sim.scenes import reverie_episodes

    ds = data_dir if isinstance(data_dir, ReverieDataset) else ReverieDataset(data_dir, observations)
    episodes = reverie_episodes(ds, split, scans, max_episodes or 0, seed)
    load = ds.scene if image is None else image.scene_loader(ds.scene)
    return build_pool([load(s) for s in sorted({e.scan for e in episodes})], episodes, encoder, max_text_len, store)
