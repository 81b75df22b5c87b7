"""The graph simulator core: an episode on a scene, observations, moves (no ROS).

The walk's rules are :class:`navq_core.walk.KnownMapWalk`'s (shared with the robot bridge);
the types it speaks (:class:`~navq_core.types.Observation`, :class:`~navq_core.types.Candidate`,
:class:`~navq_core.types.Action`) live in :mod:`navq_core.types`.
"""

from navq_core.sim.env import NavEnv

__all__ = ["NavEnv"]
