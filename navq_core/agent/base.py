"""The agent verb API and the one episode loop shared by batch evaluation and the nodes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from navq_core.sim.env import NavEnv
from navq_core.types import Action, Episode, Observation


class Agent(Protocol):
    """An agent in the style of nav2_simple_commander's verbs."""

    def reset(self, episode: Episode) -> None:
        """Start an episode (the instruction is ``episode.instruction``)."""

    def act(self, obs: Observation) -> Action:
        """Choose the next move (or stop) from an observation."""

    def fallback(self) -> Action:
        """The step budget ran out: where to end (a visited node) and which object to name."""


@dataclass(frozen=True)
class EpisodeRun:
    """What an episode produced: the trajectory walked and the grounded object."""

    instr_id: str
    trajectory: tuple[str, ...]
    pred_obj_id: str | None
    stopped: bool  # False when the step budget ended the episode


def run_episode(agent: Agent, env: NavEnv) -> EpisodeRun:
    """Run one episode to its end (stop or step budget)."""
    agent.reset(env.episode)
    obs: Observation | None = env.reset()
    stopped = False
    while obs is not None:
        action = agent.act(obs)
        stopped = action.is_stop
        obs = env.step(action)
    if not stopped:
        env.end_at_budget(agent.fallback())
    return EpisodeRun(env.episode.instr_id, tuple(env.trajectory), env.pred_obj_id, stopped)
