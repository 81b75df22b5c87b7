"""Agents: the verb API (reset / act / fallback) and the episode runners.

- ``base``: the per-episode :class:`Agent` protocol and :func:`run_episode`; the baselines
  of ``baselines`` (random walk, zero-shot text-similarity frontier search) need no training.
- ``navq_agent``: :class:`~navq_core.agent.navq_agent.NavQAgent`, the learned agent (NavQ or
  its history-only baseline) over B episodes; ``batch_runner.run_batch`` runs it in
  simulation (evaluation, training), agent_node behind topics (B = 1).
- ``qjoin``: joining an observation with Q-features that arrive from elsewhere (agent_node).
- ``inputs``, ``topo_map``, ``qsource``, ``expert``, ``spaces``: what those consume.

The learned agent is not imported here: it needs torch, and importing this package
(e.g. for ``inputs``) stays light.
"""

from navq_core.agent.base import Agent, EpisodeRun, run_episode
from navq_core.agent.baselines import RandomWalkAgent, TextFrontierAgent

__all__ = ["Agent", "EpisodeRun", "RandomWalkAgent", "TextFrontierAgent", "run_episode"]
