"""Agents: the verb API (reset / act / fallback) and the episode runner.

The learned NavQ and history-only agents arrive with the learning stack; the baselines
here (random walk, zero-shot text-similarity frontier search) need no training.
"""

from navq_core.agent.base import Agent, EpisodeRun, run_episode
from navq_core.agent.baselines import RandomWalkAgent, TextFrontierAgent

__all__ = ["Agent", "EpisodeRun", "RandomWalkAgent", "TextFrontierAgent", "run_episode"]
