"""Leaving ROS after Ctrl-C without racing rclpy's signal handler.

rclpy (Jazzy) handles SIGINT / SIGTERM in two places at once: its C++ handler wakes a
*deferred* thread that shuts every context down (``rcl_shutdown``: the middleware's
participant goes), and the previous Python handler raises KeyboardInterrupt in the main
thread. The main thread can thus reach ``destroy_node()`` (or publish a last message) while
the other thread is still inside ``rcl_shutdown`` on the same context: a rare segfault on
exit (seen as ``agent_node exited with status -11`` under a loaded test suite; ros2/rclpy
#1331 describes the deferred thread). :func:`settle` waits for that shutdown to finish
first; :func:`try_shutdown` then ends the context if nobody did.
"""

from __future__ import annotations

import time

import rclpy
from rclpy.context import Context

# rclpy's deferred handler shuts the context down within milliseconds; a context still up after
# this long was not being shut down by a signal (e.g. KeyboardInterrupt raised by other code).
SIGNAL_SHUTDOWN_WAIT_S = 2.0
SETTLE_POLL_S = 0.005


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


__all__ = ["SIGNAL_SHUTDOWN_WAIT_S", "settle", "try_shutdown"]
