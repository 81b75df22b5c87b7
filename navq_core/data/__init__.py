"""Datasets: REVERIE-layout folders, SOON annotations and DUET's precomputed features."""

from navq_core.data.reverie import (
    EMPTY_VIEW_TEXT,
    BoxedObject,
    ReverieDataset,
    observation_from_boxes,
    read_bbox_file,
)
from navq_core.data.soon import SoonEpisode, SoonInstruction, SoonTarget, load_soon, load_soon_episodes

__all__ = [
    "EMPTY_VIEW_TEXT",
    "BoxedObject",
    "ReverieDataset",
    "SoonEpisode",
    "SoonInstruction",
    "SoonTarget",
    "load_soon",
    "load_soon_episodes",
    "observation_from_boxes",
    "read_bbox_file",
]
