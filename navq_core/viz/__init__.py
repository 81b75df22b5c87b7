"""Visualisation: Rerun recordings of navigation episodes (no ROS; imports rerun-sdk)."""

from navq_core.viz.recording import (
    CandidateScore,
    EpisodeInfo,
    EpisodeRecorder,
    EpisodeSummary,
    FusionWeights,
    Paths,
    StepInfo,
    default_blueprint,
)

__all__ = [
    "CandidateScore",
    "EpisodeInfo",
    "EpisodeRecorder",
    "EpisodeSummary",
    "FusionWeights",
    "Paths",
    "StepInfo",
    "default_blueprint",
]
