"""What navq_ros installs, in one table: its node executables.

Plain data and no imports, so setup.py can read this file without importing the package
(``runpy.run_path``). setup.py turns NODES into console scripts and ``lib/navq_ros/``
wrappers (what ``ros2 run navq_ros <node>`` runs); :mod:`navq_ros.launcher` starts the
same modules as child processes.
"""

NODES = {  # executable -> module with main()
    "sim_node": "navq_ros.nodes.sim_node",
    "qmodel_node": "navq_ros.nodes.qmodel_node",
    "agent_node": "navq_ros.nodes.agent_node",
    "map_bridge_node": "navq_ros.nodes.map_bridge_node",
    "fake_robot_node": "navq_ros.nodes.fake_robot_node",
}
BRINGUP = ("sim_node", "qmodel_node", "agent_node")  # navq launch's default
ROBOT_NODES = ("map_bridge_node", "fake_robot_node")  # the robot path (navq robot-demo): map_bridge_node instead of sim_node
