"""The graph simulator core: an episode on a scene, observations, moves (no ROS)."""

from navq_core.sim.env import Action, Candidate, NavEnv, Observation

__all__ = ["Action", "Candidate", "NavEnv", "Observation"]
