"""navq_ros: ROS 2 (Jazzy) nodes of navq, thin adapters over :mod:`navq_core`.

The nodes (sim, Q-model, agent) come with the ROS system; this package already installs
the ament index marker and package.xml so ``ros2 run navq_ros ...`` resolves it.
"""
