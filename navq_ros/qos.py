"""Named QoS profiles of navq's topics (one place; the nodes and tests import these).

- :data:`LATCHED`: static data a late joiner must still get (the episode's instruction, the
  graph markers): reliable, transient_local, keep last 1, like nav2's ``map`` and
  ``amcl_pose``.
- :data:`STEP`: the per-step exchange (observation, Q-features, decision, episode
  result): reliable and volatile. A lost message would stall an episode until sim_node's
  decision timeout, so these are never best effort; depth 10 absorbs bursts.
- :data:`SENSOR`: ``qos_profile_sensor_data`` (best effort, small depth) for camera-like
  inputs of a robot bridge, where the newest sample is all that matters.
- :data:`VIEW`: visualisation streams (trajectory path, goal pose, diagnostics): reliable,
  volatile, depth 10 (RViz's defaults subscribe to these).
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

STEP = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

SENSOR = qos_profile_sensor_data

VIEW = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

__all__ = ["LATCHED", "SENSOR", "STEP", "VIEW"]
