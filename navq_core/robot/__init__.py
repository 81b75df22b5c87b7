"""The robot side of navq, pure Python: what map_bridge_node and fake_robot_node call.

What the robot's sensors become (the panorama of camera views, a detector's labels as view
texts) are observation models: :mod:`navq_core.observations`.

- :mod:`~navq_core.robot.bridge`: map_bridge_node's episode as a pure event -> command
  machine (sense, decide, drive legs, return, finish) over :class:`navq_core.walk.KnownMapWalk`.
- :mod:`~navq_core.robot.arrival`: has the robot reached its waypoint, or timed out?
- :mod:`~navq_core.robot.house_map`: a synthetic house as a robot map and what its sensors see.
"""
