"""Scoring: REVERIE / SOON navigation and grounding metrics, submission files."""

from navq_core.eval.metrics import (
    EpisodeResult,
    Metrics,
    Prediction,
    ScoreReport,
    TrajectoryStep,
    format_metrics,
    read_predictions,
    score_episode,
    score_predictions,
    score_results,
    summarize,
    trajectory_error,
    write_episode_results,
    write_predictions,
)

__all__ = [
    "EpisodeResult",
    "Metrics",
    "Prediction",
    "ScoreReport",
    "TrajectoryStep",
    "format_metrics",
    "read_predictions",
    "score_episode",
    "score_predictions",
    "score_results",
    "summarize",
    "trajectory_error",
    "write_episode_results",
    "write_predictions",
]
