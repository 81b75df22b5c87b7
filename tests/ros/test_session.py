"""ros_session: a command's own nodes are destroyed and rclpy shut down, however the block ends."""

from __future__ import annotations

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402

from navq_ros.driver import ros_session  # noqa: E402


def _destroyed(node: Node) -> bool:
    try:
        node.get_name()
    except Exception:  # rclpy raises InvalidHandle (its own type) for a destroyed node
        return True
    return False


def test_the_session_destroys_its_nodes_then_shuts_down(ros_env) -> None:
    with ros_session() as own:
        first, second = own(Node("session_test_a")), own(Node("session_test_b"))
        assert rclpy.ok() and first.get_name() == "session_test_a"
    assert _destroyed(first) and _destroyed(second) and not rclpy.ok()


def test_an_error_inside_still_cleans_up_and_propagates(ros_env) -> None:
    with pytest.raises(KeyboardInterrupt):
        with ros_session() as own:
            node = own(Node("session_test_c"))
            raise KeyboardInterrupt  # what Ctrl-C looks like to the commands
    assert _destroyed(node) and not rclpy.ok()
    with ros_session():  # and a later session starts cleanly
        assert rclpy.ok()
