"""Leaving ROS after Ctrl-C without racing rclpy's signal handler.

rclpy (Jazzy) handles SIGINT / SIGTERM in two places at once: its C++ handler wakes a
*deferred* thread that shuts every context down (``rcl_shutdown``: the middleware's
participant goes), and the previous Python handler raises KeyboardInterrupt in the main
thread. The main thread can thus reach ``destroy_node()`` (or publish a last message) while
the other thread is still inside ``rcl_shutdown`` on the same context: a rare segfault on
exit (seen as ``agent_node exited with status -11`` under a loaded test suite; ros2/rclpy
#1331 describes the deferred thread). :func:`settle` waits for that shutdown to finish
first; :func:`try_shutdown` then ends the context if nobody did.

The teardown itself can still hang inside the middleware: rarely (about one robot-demo run
in fifty under the full test suite), ``destroy_node()`` after Ctrl-C never returns from
``rcl_node_fini`` in Fast DDS, and the node ignores every further SIGINT / SIGTERM until
Bringup's SIGKILL. :class:`TeardownWatchdog` bounds it: a node whose teardown is not done
after ``TEARDOWN_TIMEOUT_S`` prints every thread's stack, says so, and leaves with the
exit status it was going to return anyway.
"""

from __future__ import annotations

import faulthandler
import os
import sys
import threading
import time

import rclpy
from rclpy.context import Context

# rclpy's deferred handler shuts the context down within milliseconds; a context still up after
# this long was not being shut down by a signal (e.g. KeyboardInterrupt raised by other code).
SIGNAL_SHUTDOWN_WAIT_S = 2.0
SETTLE_POLL_S = 0.005
# Destroying a node and shutting its context down takes milliseconds; this long means hung in the
# middleware (well under Bringup's STOP_TIMEOUT_S, so a launcher never needs its SIGTERM for it).
TEARDOWN_TIMEOUT_S = 5.0


def settle(context: Context | None = None, timeout: float = SIGNAL_SHUTDOWN_WAIT_S) -> bool:
    """After an interrupt: wait until ``context`` (default: rclpy's) is shut down, at most ``timeout``.

    Returns True when the context is down (so nothing may publish any more), False when it is
    still up after ``timeout`` (the interrupt did not come through rclpy's signal handler).
    """
    context = context or rclpy.get_default_context()
    end = time.monotonic() + timeout
    while context.ok():
        if time.monotonic() >= end:
            return False
        time.sleep(SETTLE_POLL_S)
    return True


def try_shutdown() -> None:
    """``rclpy.try_shutdown()``, tolerating rclpy's SIGINT handler shutting the context down first.

    On rclpy 7.1 the signal handler's own shutdown can race the ``ok()`` check inside
    ``try_shutdown`` ("rcl_shutdown already called"): the context is down either way.
    """
    try:
        rclpy.try_shutdown()
    except RuntimeError as err:  # rclpy's RCLError
        if "already called" not in str(err):
            raise


class TeardownWatchdog:
    """Bound a node's teardown: ``with TeardownWatchdog(name, code):`` around destroying it.

    If the block has not finished after ``timeout`` seconds, a daemon thread writes a warning
    and every thread's stack to stderr and ends the process with ``code()`` (``os._exit``:
    the blocked main thread cannot be unwound). ``code`` is read when it fires, so it is the
    status the node would have returned.
    """

    def __init__(self, name: str, code, timeout: float = TEARDOWN_TIMEOUT_S) -> None:
        self.name, self.code, self.timeout = name, code, timeout
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="navq-teardown-watchdog", daemon=True)

    def _watch(self) -> None:
        if self._done.wait(self.timeout):
            return
        code = self.code()
        sys.stderr.write(f"[WARN] [{self.name}]: ROS teardown still blocked after {self.timeout:g} s (inside the "
                         f"middleware); leaving without it, exit status {code}. Stacks:\n")
        sys.stderr.flush()
        faulthandler.dump_traceback(all_threads=True)
        os._exit(code)

    def __enter__(self) -> TeardownWatchdog:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()


__all__ = ["SIGNAL_SHUTDOWN_WAIT_S", "TEARDOWN_TIMEOUT_S", "TeardownWatchdog", "settle", "try_shutdown"]
