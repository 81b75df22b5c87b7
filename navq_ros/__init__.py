"""navq_ros: ROS 2 (Jazzy) nodes of navq, thin adapters over :mod:`navq_core`.

- ``nodes/``: sim_node, qmodel_node, agent_node (``ros2 run navq_ros <node>``);
- ``conversions``: messages <-> core types, with validation; ``qos``, ``topics``, ``params``;
- ``launcher``: ``navq launch`` (the nodes as child processes); ``driver``: a node that runs
  episodes through ``start_episode``; ``demo``: ``navq demo``; ``bench``: ``navq bench ros``.

navq_core never imports this package; the CLI loads it only for the ROS commands.
"""
