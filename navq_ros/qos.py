"""Named QoS profiles of navq's topics (one place; the nodes and tests import these).

- :data:`LATCHED`: static data a late joiner must still get (the episode's instruction, the
  graph markers): reliable, transient_local, keep last 1, like nav2's ``map`` and
  ``amcl_pose``.
- :data:`STEP`: the per-step exchange (observation, Q-features, decision, episode
  result): reliable and volatile. A lost message would stall an episode until sim_node's
  decision timeout, so these are never best effort; depth 10 absorbs bursts.
- :data:`STEP_IN` / :data:`LATCHED_IN`: what the nodes *subscribe* to those topics with: the
  same reliability and durability, with history ``KEEP_ALL``. A reader's queue is shared by
  every writer of the topic; with keep-last, a flood of foreign or malformed messages arriving
  faster than the node rejects them pushed the real observation or decision out (measured: a
  reader at depth 1000 lost a real message sent amid 20,000 flooded ones in 1 of 2 runs, and
  always one sent just before them while it took nothing, tests/ros/test_isolation.py; a flood
  timed an episode out on a loaded 2-core CI machine). With keep-all a full reader refuses new
  samples and a reliable writer sends them again while they are still in its history (keep-last
  10 for navq's writers, who send one message per step), so a real message waits its turn
  instead of vanishing; a keep-last flooder loses its own backlog, never ours. Fast DDS bounds a
  keep-all reader at 5,000 samples (measured: a reader that took nothing for 4 s held 5,011 of a
  20,000-message flood): memory is bounded by that count times the message size (~275 MB of
  full-size observations; rclpy cannot set DDS resource limits). History is not part of QoS
  matching: any writer still matches.
- :data:`SENSOR`: ``qos_profile_sensor_data`` (best effort, small depth) for camera-like
  inputs of a robot bridge, where the newest sample is all that matters.
- :data:`SENSOR_BURST`: a robot bridge's detections and camera frames: best effort (it takes
  reliable publishers too), depth 64 because a robot turning in place sends a burst of frames
  and the panorama needs them all.
- :data:`POSE`: a robot's pose (``amcl_pose``, odometry): reliable, volatile, depth 64; AMCL
  latches ``amcl_pose`` but a volatile subscription still gets every new pose, and the depth
  keeps the poses that stamp a burst of camera frames.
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


def _keep_last(depth: int, reliability: ReliabilityPolicy, durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability, durability=durability)


LATCHED = _keep_last(1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
STEP = _keep_last(10, ReliabilityPolicy.RELIABLE)
STEP_IN = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
LATCHED_IN = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
SENSOR = qos_profile_sensor_data
SENSOR_BURST = _keep_last(64, ReliabilityPolicy.BEST_EFFORT)
POSE = _keep_last(64, ReliabilityPolicy.RELIABLE)
VIEW = _keep_last(10, ReliabilityPolicy.RELIABLE)

__all__ = ["LATCHED", "LATCHED_IN", "POSE", "SENSOR", "SENSOR_BURST", "STEP", "STEP_IN", "VIEW"]
