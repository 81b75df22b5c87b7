"""What navq_ros installs, in one table: node executables, navq commands, benchmarks, path resolvers.

Plain data and no imports, so setup.py can read this file without importing the package
(``runpy.run_path``). setup.py turns NODES into console scripts and ``lib/navq_ros/``
wrappers (what ``ros2 run navq_ros <node>`` runs) and COMMANDS / BENCHES into the entry
points through which ``navq`` (navq_core's CLI) finds them; :mod:`navq_ros.launcher` starts
the NODES modules as child processes, and :mod:`navq_ros.cli` loads COMMANDS and BENCHES
directly (a source checkout whose installed metadata is older).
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

COMMAND_GROUP = "navq.commands"  # = navq_core.cli.COMMAND_GROUP
COMMANDS = {  # navq COMMAND -> its register(subparsers)
    "demo": "navq_ros.commands.demo:register",
    "robot-demo": "navq_ros.commands.robot_demo:register",
    "launch": "navq_ros.commands.launch:register",
    "soak": "navq_ros.commands.soak:register",
    "start-episode": "navq_ros.commands.start_episode:register",
}
BENCH_GROUP = "navq.benches"  # = navq_core.cli.BENCH_GROUP
BENCHES = {  # navq bench NAME -> a module or object with add_arguments(parser), run(args)
    "ros": "navq_ros.commands.bench",
    "flood": "navq_ros.commands.bench:FLOOD",
}
RESOLVER_GROUP = "navq.resolvers"  # = navq_core.paths.RESOLVER_GROUP
RESOLVERS = {  # navq_core.paths: package://PKG/REL -> its file; config/... or checkpoints/... -> the installed copy
    "package": "navq_ros.share:resolve",
    "shipped": "navq_ros.share:shipped",
}
