"""Nav2's NavigateToPose action as a goal sink: send a pose, hear back only when it fails.

map_bridge_node's ``goal_interface: action`` (a failed or refused goal blocks its edge at
once, without waiting for the arrival timeout). nav2_msgs is imported on construction, so
the topic interface works on an install without Nav2.
"""

from __future__ import annotations

from collections.abc import Callable

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node

from navq_core.errors import NavqInputError


class Nav2Goals:
    """An action client of ``navigate_to_pose`` on ``node``."""

    def __init__(self, node: Node, name: str = "navigate_to_pose") -> None:
        try:
            from nav2_msgs.action import NavigateToPose
        except ImportError as err:
            raise NavqInputError("goal_interface 'action' needs nav2_msgs (on a ROS 2 install: apt install "
                                 "ros-jazzy-nav2-msgs); use goal_interface 'topic' (goal_pose) otherwise",
                                 "map_bridge_node goal_interface") from err
        from rclpy.action import ActionClient

        self._action = NavigateToPose
        self._client = ActionClient(node, NavigateToPose, name)

    def send(self, goal: PoseStamped, on_failure: Callable[[str], None]) -> None:
        """Send ``goal``; ``on_failure(why)`` runs (in the node's executor) if Nav2 refuses or fails it."""

        def on_result(result_future) -> None:
            from action_msgs.msg import GoalStatus

            if result_future.result().status != GoalStatus.STATUS_SUCCEEDED:
                on_failure("Nav2 reported the goal as failed")

        def on_goal(goal_future) -> None:
            handle = goal_future.result()
            if not handle.accepted:
                on_failure("Nav2 rejected the goal")
            else:
                handle.get_result_async().add_done_callback(on_result)

        self._client.send_goal_async(self._action.Goal(pose=goal)).add_done_callback(on_goal)


__all__ = ["Nav2Goals"]
