"""The navq ROS 2 nodes: ``sim_node``, ``qmodel_node`` and ``agent_node``.

Each module holds one importable node class and ``main(args=None)`` (the console script
``ros2 run navq_ros <node>`` runs). ``<node> --help`` lists the node's parameters.
"""
