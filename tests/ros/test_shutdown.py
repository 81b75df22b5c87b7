"""Leaving ROS after a signal: ``settle`` waits for rclpy's own shutdown of the context before
anything is destroyed, a node that dies of a signal shows its Python stacks in the error, and
one whose teardown hangs leaves after the watchdog's timeout, stacks printed."""

from __future__ import annotations

import signal
import sys
import threading
import time

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402

from conftest import STARTUP_S, sim_overrides  # noqa: E402
from navq_core.errors import NavqInputError  # noqa: E402
from navq_core.process import Bringup, NodeSpec  # noqa: E402
from navq_ros.launcher import launch_specs  # noqa: E402
from navq_ros.shutdown import TEARDOWN_TIMEOUT_S, settle  # noqa: E402

SHUTDOWN_AFTER_S = 0.2


def test_settle_waits_until_another_thread_has_shut_the_context_down(ros_env) -> None:
    context = Context()
    rclpy.init(context=context)
    shutter = threading.Timer(SHUTDOWN_AFTER_S, context.shutdown)  # as rclpy's deferred signal thread does
    start = time.monotonic()
    shutter.start()
    try:
        assert settle(context, timeout=30.0)
        assert time.monotonic() - start >= SHUTDOWN_AFTER_S * 0.9 and not context.ok()
    finally:
        shutter.join()


def test_settle_gives_up_on_a_context_nobody_shuts_down(ros_env) -> None:
    context = Context()
    rclpy.init(context=context)
    try:
        assert not settle(context, timeout=0.05)
        assert context.ok()
    finally:
        context.try_shutdown()


def test_a_node_killed_by_a_signal_shows_its_python_stacks(ros_env, overlay_dir) -> None:
    specs = launch_specs(None, None, ["sim_node"], overlay_dir / "shutdown", {"sim_node": sim_overrides()})
    bringup = Bringup(specs, sink=None, env=ros_env).start()
    try:
        bringup.wait_for_line("sim_node", r"ready: ", STARTUP_S)  # spinning
        bringup.signal_node("sim_node", signal.SIGSEGV)  # what a crash in native code raises
        end = time.monotonic() + STARTUP_S
        while bringup.failed() is None and time.monotonic() < end:
            time.sleep(0.05)
        with pytest.raises(NavqInputError) as err:
            bringup.check()
    finally:
        codes = bringup.stop()
    assert codes["sim_node"] == -signal.SIGSEGV
    message = str(err.value)
    assert f"status {-signal.SIGSEGV}" in message and "Segmentation fault" in message  # faulthandler's report
    assert "spin_node" in message  # ... with the main thread's Python stack, not just the last 3 lines


HANGS_IN_TEARDOWN = """
import sys, time
from rclpy.node import Node
from navq_ros.nodes.common import spin_node

class HangsInTeardown(Node):
    def __init__(self):
        super().__init__("hangs_in_teardown")
        print("spinning", flush=True)

    def destroy_node(self):
        while True:  # as rcl_node_fini blocked inside Fast DDS once in a while
            time.sleep(0.05)

sys.exit(spin_node(None, "hangs_in_teardown", "hangs_in_teardown\\n\\nA node whose teardown never returns.", [], HangsInTeardown))
"""


def test_a_node_whose_teardown_hangs_leaves_after_the_watchdog_timeout_with_its_stacks(ros_env) -> None:
    b = Bringup([NodeSpec("hangs", (sys.executable, "-c", HANGS_IN_TEARDOWN))], sink=None, env=ros_env,
                stop_timeout=TEARDOWN_TIMEOUT_S + 20.0).start()
    b.wait_for_line("hangs", "spinning", STARTUP_S)
    time.sleep(0.5)  # into rclpy.spin
    start = time.monotonic()
    codes = b.stop()  # SIGINT only: the watchdog ends it long before the SIGTERM
    waited = time.monotonic() - start
    out = "\n".join(b.output("hangs"))
    assert codes == {"hangs": 0}, out  # the status the node was going to return after Ctrl-C
    assert TEARDOWN_TIMEOUT_S * 0.9 <= waited < TEARDOWN_TIMEOUT_S + 10.0, (waited, out)
    assert f"ROS teardown still blocked after {TEARDOWN_TIMEOUT_S:g} s" in out and "in destroy_node" in out, out
