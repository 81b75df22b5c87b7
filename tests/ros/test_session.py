"""ros_session: a command's own nodes are destroyed and rclpy shut down, however the block
ends; the driver calls a take that Ctrl-C cut short an interrupt."""

from __future__ import annotations

import threading

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402

from navq_ros.driver import EpisodeDriver, ros_session  # noqa: E402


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


def _failing_take(driver, shut_down_after: float | None) -> None:
    """The executor's take fails as a Ctrl-C-cut take does; the context goes down ``shut_down_after``
    seconds later (what rclpy's deferred SIGINT thread does), or never (None)."""
    def spin_once(timeout_sec: float) -> None:
        if shut_down_after == 0.0:
            driver.context.shutdown()  # rclpy's SIGINT thread got there first
        elif shut_down_after is not None:
            threading.Timer(shut_down_after, driver.context.shutdown).start()
        raise RuntimeError("Unable to convert call argument '0' to Python object")
    driver._executor.spin_once = spin_once


@pytest.mark.parametrize("shut_down_after", [0.0, 0.05], ids=["context-already-down", "context-down-just-after"])
def test_a_take_cut_short_by_ctrl_c_is_an_interrupt_and_any_other_failure_is_not(ros_env, shut_down_after) -> None:
    with ros_session() as own:
        driver = own(EpisodeDriver("session_test_driver"))
        _failing_take(driver, shut_down_after=None)
        with pytest.raises(RuntimeError, match="Unable to convert"):  # the context stays up: a real error
            driver.spin_for(0.1)
        # CI saw the second: the KeyboardInterrupt lands in the take before the context is down.
        _failing_take(driver, shut_down_after=shut_down_after)
        with pytest.raises(KeyboardInterrupt):  # demo / robot-demo then exit 130 with what ended
            driver.spin_for(0.1)
    assert _destroyed(driver) and not rclpy.ok()
