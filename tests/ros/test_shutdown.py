"""Leaving ROS after a signal: ``settle`` waits for rclpy's own shutdown of the context before
anything is destroyed, a node that dies of a signal shows its Python stacks in the error, and
a node or a command whose teardown hangs (in Python, or in C with the GIL held, as rclpy's
binding does in Fast DDS) leaves after the watchdog's timeout, stacks printed; so does a node
or a ``navq`` command whose process exit hangs after its work is done, with the status it had."""

from __future__ import annotations

import os
import signal
import subprocess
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
from navq_core.cli import EXIT_INTERRUPTED  # noqa: E402
from navq_ros.driver import EXIT_TEARDOWN_HUNG  # noqa: E402
from navq_ros.launcher import launch_specs  # noqa: E402
from navq_core.exit_bound import EXIT_TIMEOUT_S  # noqa: E402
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
import ctypes, sys, time
from rclpy.node import Node
from navq_ros.nodes.common import spin_node

class HangsInTeardown(Node):
    def __init__(self):
        super().__init__("hangs_in_teardown")
        print("spinning", flush=True)

    def destroy_node(self):
        if HANG == "c-holding-the-gil":  # as rclpy's binding blocked in rcl_node_fini (Fast DDS) once in a while
            ctypes.PyDLL(None).sleep(3600)  # a PyDLL call keeps the GIL: no Python thread can run meanwhile
        while True:
            time.sleep(0.05)

sys.exit(spin_node(None, "hangs_in_teardown", "hangs_in_teardown\\n\\nA node whose teardown never returns.", [], HangsInTeardown))
"""


def _interrupt_hung_node(script: str, ros_env, bound: float) -> tuple[dict, float, str]:
    """Start ``script`` (it prints "spinning"), Ctrl-C it; its codes, seconds to exit and output."""
    b = Bringup([NodeSpec("hangs", (sys.executable, "-c", script))], sink=None, env=ros_env,
                stop_timeout=bound + 20.0).start()
    b.wait_for_line("hangs", "spinning", STARTUP_S)
    time.sleep(0.5)  # into rclpy.spin
    start = time.monotonic()
    codes = b.stop()  # SIGINT only: the bound ends it long before the SIGTERM
    return codes, time.monotonic() - start, "\n".join(b.output("hangs"))


@pytest.mark.parametrize("hang", ["python", "c-holding-the-gil"])
def test_a_node_whose_teardown_hangs_leaves_after_the_watchdog_timeout_with_its_stacks(ros_env, hang: str) -> None:
    codes, waited, out = _interrupt_hung_node(f"HANG = {hang!r}\n" + HANGS_IN_TEARDOWN, ros_env, TEARDOWN_TIMEOUT_S)
    assert codes == {"hangs": 0}, out  # the status the node was going to return after Ctrl-C
    assert TEARDOWN_TIMEOUT_S * 0.9 <= waited < TEARDOWN_TIMEOUT_S + 10.0, (waited, out)
    assert "Timeout (0:00:05)!" in out and "in destroy_node" in out, out  # faulthandler's stacks, then the exit


HANGS_IN_EXIT = """
import ctypes, sys
from rclpy.node import Node
from navq_ros.nodes.common import spin_node

class HangsWhenCollected:  # as a handle whose destructor blocked in the final garbage collection (CI)
    def __del__(self):
        ctypes.PyDLL(None).sleep(3600)  # blocked in C, the GIL held

class HangsInExit(Node):
    def __init__(self):
        super().__init__("hangs_in_exit")
        print("spinning", flush=True)

    def destroy_node(self):
        super().destroy_node()
        cycle = [HangsWhenCollected()]
        cycle.append(cycle)  # unreachable from here on: collected by the interpreter's exit at the latest

sys.exit(spin_node(None, "hangs_in_exit", "hangs_in_exit\\n\\nA node whose process never exits.", [], HangsInExit))
"""


def test_a_node_whose_process_exit_hangs_leaves_after_the_exit_bound_with_its_stacks(ros_env) -> None:
    codes, waited, out = _interrupt_hung_node(HANGS_IN_EXIT, ros_env, EXIT_TIMEOUT_S)
    assert codes == {"hangs": 0}, out
    assert EXIT_TIMEOUT_S * 0.9 <= waited < EXIT_TIMEOUT_S + 10.0, (waited, out)
    assert f"Timeout (0:00:{EXIT_TIMEOUT_S:02.0f})!" in out and "in __del__" in out, out


COMMAND_EXIT_HANGS = """
import ctypes, gc, sys
import rclpy  # the process of a command that used ROS
from navq_core.cli import entry

class HangsWhenCollected:
    def __del__(self):
        ctypes.PyDLL(None).sleep(3600)  # blocked in C, the GIL held

gc.disable()  # so that only the interpreter's exit collects it, after the command
cycle = [HangsWhenCollected()]
cycle.append(cycle)
del cycle
entry(["synth", "--seed", "3", "--describe"])
"""


def test_a_ros_command_whose_process_exit_hangs_leaves_with_its_status_after_the_exit_bound(ros_env) -> None:
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", COMMAND_EXIT_HANGS], env={**os.environ, **ros_env},
                          capture_output=True, text=True, timeout=EXIT_TIMEOUT_S + 60)
    waited = time.monotonic() - start
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr)
    assert '"scan": "synth_0003"' in proc.stdout.splitlines()[-1], proc.stdout  # its summary came out first
    assert f"Timeout (0:00:{EXIT_TIMEOUT_S:02.0f})!" in proc.stderr and "in __del__" in proc.stderr, proc.stderr
    assert waited < EXIT_TIMEOUT_S + 30.0, waited


def test_the_exit_timer_ends_the_process_with_its_code_unless_cancelled() -> None:
    script = ("import time; from navq_core.exit_bound import ExitTimer\n"
              "ExitTimer(0.2, 0).cancel(); time.sleep(0.5); print('survived', flush=True)\n"
              "ExitTimer(0.2, 7); time.sleep(30); print('not reached')")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=25)
    assert proc.returncode == 7 and proc.stdout.split() == ["survived"], (proc.returncode, proc.stdout, proc.stderr)


SESSION_HANGS = """
import ctypes, sys
from rclpy.node import Node
from navq_ros.driver import ros_session

class HangsInTeardown(Node):
    def destroy_node(self):
        ctypes.PyDLL(None).sleep(3600)  # blocked in C, the GIL held

with ros_session() as own:
    own(HangsInTeardown("session_hangs"))
    print("in session", flush=True)
    if sys.argv[1] == "interrupted":
        raise KeyboardInterrupt
print("not reached")
"""


@pytest.mark.parametrize("how, code", [("interrupted", EXIT_INTERRUPTED), ("done", EXIT_TEARDOWN_HUNG)])
def test_a_command_whose_session_teardown_hangs_leaves_with_a_status_that_says_so(ros_env, how: str, code: int) -> None:
    proc = subprocess.run([sys.executable, "-c", SESSION_HANGS, how], env={**os.environ, **ros_env},
                          capture_output=True, text=True, timeout=TEARDOWN_TIMEOUT_S + 60)
    assert proc.returncode == code, (proc.returncode, proc.stdout, proc.stderr)
    assert proc.stdout.split() == ["in", "session"] and "in destroy_node" in proc.stderr, (proc.stdout, proc.stderr)
