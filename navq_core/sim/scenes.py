"""Where episodes come from: synthetic houses or a REVERIE-layout folder.

The houses and their episodes are made in one place (:func:`make_houses`), and REVERIE's
episodes, with their seeded subset, are chosen in one place (:func:`reverie_episodes`): sim_node's
:class:`EpisodeSource`, ``navq eval``, the benchmarks and the agent's training pools
(:mod:`navq_core.train.agent_data`) all take them from here, so the same settings give the same
episodes everywhere. Pure Python over navq_core (no ROS): the demo driver builds the same
source to know the episodes' graphs and goals for its recording.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from navq_core.encoders.base import TextEncoder
from navq_core.errors import NavqInputError
from navq_core.features import SceneFeatures, encode_scene
from navq_core.graph.navgraph import NavGraph
from navq_core.scene import Scene
from navq_core.types import Episode

if TYPE_CHECKING:
    from navq_core.observations.duet import ImageObservations

log = logging.getLogger(__name__)

SCENE_SOURCES = ("synthetic", "reverie")
FEATURE_CACHE = 8  # scenes whose encoded views stay in memory


@dataclass(frozen=True)
class SourceConfig:
    """The scene-source parameters of sim_node."""

    kind: str = "synthetic"
    split: str = "val_unseen"  # synthetic split
    house_offset: int = 0  # first house: index into the split's seeds
    num_houses: int = 10
    episodes_per_house: int = 2
    data_dir: str = ""  # REVERIE-layout folder
    reverie_split: str = "val_unseen"
    scans: tuple[str, ...] = ()  # only these scans (empty = all)
    max_episodes: int = 0  # a seeded subset of this many REVERIE episodes (0 = all)
    seed: int = 0
    observations: str = "bbox"  # REVERIE: the views' observation model (navq_core.observations)
    image: ImageObservations | None = None  # REVERIE, an image agent's: DUET's rows beside the texts (navq_core.observations.duet)


class EpisodeSource:
    """A list of episodes and their scenes (scene features computed lazily, a few cached)."""

    def __init__(self, name: str, episodes: list[Episode], scenes: dict[str, Scene] | None = None, loader=None) -> None:
        if not episodes:
            raise NavqInputError("the scene source has no episodes", name)
        self.name = name
        self.episodes = episodes
        self._scenes: dict[str, Scene] = dict(scenes or {})
        self._loader = loader  # scan -> Scene, for sources that load on demand
        self._features: OrderedDict[str, SceneFeatures] = OrderedDict()
        self._by_instr = {e.instr_id: i for i, e in enumerate(episodes)}

    def __len__(self) -> int:
        return len(self.episodes)

    def index_of(self, instr_id: str) -> int:
        try:
            return self._by_instr[instr_id]
        except KeyError:
            raise NavqInputError(f"no episode with instr_id {instr_id!r} (of {len(self.episodes)})", self.name) from None

    def scene(self, scan: str) -> Scene:
        if scan not in self._scenes:
            if self._loader is None:
                raise NavqInputError(f"unknown scene {scan!r}", self.name)
            self._scenes[scan] = self._loader(scan)
        return self._scenes[scan]

    def graph(self, scan: str) -> NavGraph:
        return self.scene(scan).graph

    def features(self, scan: str, encoder: TextEncoder) -> SceneFeatures:
        """Encoded views of a scene (the same as encode_scene in the in-process evaluator)."""
        if scan in self._features:
            self._features.move_to_end(scan)
            return self._features[scan]
        feats = self._features[scan] = encode_scene(self.scene(scan), encoder)
        if len(self._features) > FEATURE_CACHE:
            self._features.popitem(last=False)
        return feats


def make_houses(seeds, episodes_per_house: int, episode_seed: int) -> tuple[list[Scene], list[Episode]]:
    """The synthetic houses of ``seeds`` and ``episodes_per_house`` episodes each, drawn with
    ``episode_seed``: the one place they are made, for sim_node, ``navq eval``, the benchmarks,
    the agent's training pools (:func:`navq_core.train.agent_data.synthetic_pool`) and stage 1's
    houses (no episodes: ``episodes_per_house`` 0)."""
    from navq_core.synth import generate_house, make_episodes

    houses = [generate_house(s) for s in seeds]
    if not episodes_per_house:  # the scenes alone (stage 1 walks them at random)
        return [h.scene for h in houses], []
    return [h.scene for h in houses], [e for h in houses for e in make_episodes(h, episodes_per_house, episode_seed)]


def synthetic_source(split: str, house_offset: int, num_houses: int, episodes_per_house: int) -> EpisodeSource:
    """Houses ``split_seeds(split)[offset : offset + n]`` with their episodes (navq eval's)."""
    from navq_core.synth import split_seeds
    from navq_core.synth.episodes import SPLIT_EPISODE_SEEDS

    if split not in SPLIT_EPISODE_SEEDS:
        raise NavqInputError(f"unknown synthetic split {split!r}; choose from {sorted(SPLIT_EPISODE_SEEDS)}", "synthetic.split")
    seeds = split_seeds(split)[house_offset : house_offset + num_houses]
    if len(seeds) == 0:
        raise NavqInputError(f"split {split!r} has no houses from index {house_offset}", "synthetic.house_offset")
    scenes, episodes = make_houses(seeds, episodes_per_house, SPLIT_EPISODE_SEEDS[split])
    return EpisodeSource(f"synthetic:{split}", episodes, {s.scan: s for s in scenes})


def reverie_episodes(ds, split: str, scans=None, max_episodes: int = 0, seed: int = 0) -> list[Episode]:
    """The episodes of ``split`` in an open ReverieDataset (only ``scans`` unless None; a seeded
    subset of ``max_episodes`` unless 0): the one place they are chosen, for sim_node, ``navq
    eval`` and the agent's training pools (:func:`navq_core.train.agent_data.reverie_pool`). An
    unknown split is the dataset's error (naming the missing file and the splits there)."""
    return ds.episodes(split, scans=set(scans) if scans is not None else None, max_episodes=max_episodes, seed=seed)


def reverie_source(data_dir: str | Path, split: str, scans: tuple[str, ...] = (), max_episodes: int = 0, seed: int = 0,
                   observations: str = "bbox", image: ImageObservations | None = None) -> EpisodeSource:
    """A REVERIE-layout folder's split (optionally some scans, a seeded subset like navq eval),
    observed through ``observations`` (:mod:`navq_core.observations`), and with ``image`` also
    through DUET's image rows."""
    from navq_core.data.reverie import ReverieDataset

    if not str(data_dir):
        raise NavqInputError("scene_source 'reverie' needs reverie.data_dir", "reverie.data_dir")
    ds = ReverieDataset(data_dir, observations)
    episodes = reverie_episodes(ds, split, scans or None, max_episodes, seed)
    if image is None:
        return EpisodeSource(f"reverie:{split}", episodes, loader=ds.scene)
    return EpisodeSource(f"reverie:{split}+{image.name}", episodes, loader=image.scene_loader(ds.scene))


def make_source(cfg: SourceConfig) -> EpisodeSource:
    if cfg.kind == "synthetic":
        return synthetic_source(cfg.split, cfg.house_offset, cfg.num_houses, cfg.episodes_per_house)
    if cfg.kind == "reverie":
        return reverie_source(cfg.data_dir, cfg.reverie_split, cfg.scans, cfg.max_episodes, cfg.seed, cfg.observations, cfg.image)
    raise NavqInputError(f"unknown scene source {cfg.kind!r}; choose from {list(SCENE_SOURCES)}", "scene_source")


__all__ = ["SCENE_SOURCES", "EpisodeSource", "SourceConfig", "make_houses", "make_source", "reverie_episodes",
           "reverie_source", "synthetic_source"]
