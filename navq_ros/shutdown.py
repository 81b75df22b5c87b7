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
Bringup's SIGKILL. rclpy's pybind11 binding (``destroy_when_not_in_use``) keeps the GIL
there, so no Python thread, timer or signal handler can run (a Python watchdog thread fired
only when the blocking call returned, in a test that blocks in C the same way).
:class:`TeardownWatchdog` bounds it from C instead: faulthandler prints every thread's
stack after ``TEARDOWN_TIMEOUT_S`` (its ``Timeout (0:00:05)!`` header), and a
POSIX timer whose expiry runs libc's ``_exit(code)`` on a thread glibc starts (SIGEV_THREAD)
ends the process ``EXIT_GRACE_S`` later with the status it was going to return anyway.

The interpreter's own exit after a clean teardown can hang the same way (CI saw a
``qmodel_node`` stuck in the final garbage collection, "<no Python frame>", the GIL held):
:func:`bound_exit` arms the same pair for the rest of the process once its main is done
(both live in :mod:`navq_core.exit_bound`, which needs no ROS: ``navq``'s own entry point
bounds a ROS command's exit the same way). Hangs in DDS while rclpy's handles are destroyed
are a known family (ros2/rclpy#456: a futex inside the middleware during capsule
destruction, made rarer there, not gone).
"""

from __future__ import annotations

import faulthandler
import signal
import time

import rclpy
from rclpy.context import Context

from navq_core.exit_bound import ExitTimer, arm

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


def take_cut_short(context: Context | None = None) -> bool:
    """After a RuntimeError from an executor's take: whether Ctrl-C cut that take short.

    Ctrl-C's KeyboardInterrupt can land inside rclpy's ``take_message``, which pybind11 then
    reports as ``RuntimeError: Unable to convert call argument``, sometimes a few milliseconds
    before rclpy's deferred thread has shut the context down (CI saw the context still up). So the
    error is an interrupt when the context goes down within :func:`settle`'s wait, and a real
    failure otherwise.
    """
    return settle(context)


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
    """Bound a teardown: ``with TeardownWatchdog(code):`` around destroying nodes and the context.

    If the block has not finished after ``timeout`` seconds, faulthandler writes every
    thread's stack to stderr and, ``EXIT_GRACE_S`` later, the process ends with ``code``
    (``_exit``: the blocked main thread cannot be unwound; Python's buffers are flushed on
    the way in). Both run from C, so a teardown stuck in the middleware with the GIL held is
    bounded too.
    """

    def __init__(self, code: int, timeout: float = TEARDOWN_TIMEOUT_S) -> None:
        self.code, self.timeout = code, timeout
        self._exit: ExitTimer | None = None

    def __enter__(self) -> TeardownWatchdog:
        self._exit = arm(self.timeout, self.code)
        return self

    def __exit__(self, *exc) -> None:
        self._exit.cancel()
        faulthandler.cancel_dump_traceback_later()


_interrupts = 0  # SIGINTs this process has received since interrupt_once()


def _interrupt_once(signum: int, frame) -> None:
    global _interrupts
    _interrupts += 1
    if _interrupts == 1:
        raise KeyboardInterrupt  # what Python's default handler does: the node stops


def interrupt_once() -> None:
    """Make the first SIGINT stop the node and every later one do nothing. Call before ``rclpy.init``.

    A terminal's Ctrl-C reaches every process of the foreground group, and a launcher
    (``ros2 launch``, ``navq launch``) forwards another SIGINT to each child a few milliseconds
    later; an impatient user presses again. rclpy's handler (installed by ``rclpy.init`` over
    this one) shuts the context down and chains to the handler it found, this one: the first
    SIGINT raises KeyboardInterrupt as Python's default handler would, the next ones would have
    raised it again wherever the teardown is (inside ``destroy_node``: a traceback and the
    status -2) and now do nothing. Once the node is stopping, :func:`ignore_further_interrupts`
    hands SIGINT to the kernel to discard. SIGTERM keeps its meaning (a launcher's escalation
    after its timeout), and the teardown stays bounded by :class:`TeardownWatchdog`.
    """
    global _interrupts
    _interrupts = 0
    signal.signal(signal.SIGINT, _interrupt_once)


def ignore_further_interrupts() -> None:
    """From here on the kernel discards SIGINT: the node is stopping (see :func:`interrupt_once`).

    ``SIG_IGN``, not a Python function: the interpreter's finalization resets every signal
    with a Python handler to ``SIG_DFL``, and a forwarded SIGINT arriving then (a few ms after
    a fast teardown) killed the process with status -2. rclpy's own shutdown keeps it: when it
    finds another handler in place of its own, it puts that one back.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)


__all__ = ["SIGNAL_SHUTDOWN_WAIT_S", "TEARDOWN_TIMEOUT_S", "TeardownWatchdog", "ignore_further_interrupts", "interrupt_once", "settle", "try_shutdown"]
