"""Bounding a process's last seconds from C: :class:`ExitTimer` and :func:`bound_exit`.

A process can hang where no Python code runs any more: inside the middleware while rclpy's
handles are destroyed, with the GIL held (the ROS package's shutdown module tells that
story), or in the interpreter's final garbage collection after main returned. There no
Python thread, timer or signal handler runs. What still runs: faulthandler's watchdog
thread (it prints every thread's stack without the GIL) and a POSIX timer whose expiry
calls libc's ``_exit`` on a thread glibc starts. :func:`arm` sets both; :func:`bound_exit`
arms them for the rest of a process whose main is about to return. Nothing here imports
ROS: ``navq``'s own entry point (:func:`navq_core.cli.entry`) bounds the exit of a command
that used rclpy, and the ROS package's nodes and sessions bound their teardown with the
same pair.
"""

from __future__ import annotations

import ctypes
import faulthandler
import sys

EXIT_GRACE_S = 0.5  # between faulthandler's stacks and the exit: time to write them
# A process's exit after its teardown (the final garbage collection of what is left of rclpy's
# handles, module teardown) takes well under a second; teardown + exit bounds together stay under
# Bringup's STOP_TIMEOUT_S (10 s), so a launcher's SIGTERM is never needed for either.
EXIT_TIMEOUT_S = 3.0
SIGEV_THREAD = 2  # <signal.h>: the timer's expiry calls a function on a new thread
CLOCK_MONOTONIC = 1  # <time.h>
SIGEVENT_SIZE = 64  # <bits/types/sigevent_t.h>: __SIGEV_MAX_SIZE


class _Sigval(ctypes.Union):
    _fields_ = [("sival_int", ctypes.c_int), ("sival_ptr", ctypes.c_void_p)]


class _SigevThread(ctypes.Structure):
    _fields_ = [("function", ctypes.c_void_p), ("attribute", ctypes.c_void_p)]


class _SigevUnion(ctypes.Union):
    _fields_ = [("pad", ctypes.c_int * ((SIGEVENT_SIZE - ctypes.sizeof(_Sigval) - 2 * ctypes.sizeof(ctypes.c_int))
                                         // ctypes.sizeof(ctypes.c_int))),
                ("thread", _SigevThread)]


class _Sigevent(ctypes.Structure):
    _fields_ = [("value", _Sigval), ("signo", ctypes.c_int), ("notify", ctypes.c_int), ("un", _SigevUnion)]


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


class ExitTimer:
    """``_exit(code)`` after ``seconds`` unless cancelled, from a thread that needs no GIL.

    A POSIX timer (``timer_create`` with SIGEV_THREAD) whose notify function is libc's
    ``_exit`` itself, called with ``sigev_value.sival_int = code``: it fires even while the
    main thread blocks in C holding the GIL, where a Python thread or signal handler never runs.
    """

    def __init__(self, seconds: float, code: int) -> None:
        process = ctypes.CDLL(None, use_errno=True)
        # glibc < 2.34 keeps the POSIX timers in librt
        libc = process if hasattr(process, "timer_create") else ctypes.CDLL("librt.so.1", use_errno=True)
        self._libc = libc
        event = _Sigevent(notify=SIGEV_THREAD)
        event.value.sival_int = code
        event.un.thread.function = ctypes.cast(process._exit, ctypes.c_void_p).value
        self._timer = ctypes.c_void_p()
        if libc.timer_create(CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(self._timer)) != 0:
            raise OSError(ctypes.get_errno(), "timer_create failed")
        whole = int(seconds)
        spec = _Itimerspec(it_value=_Timespec(whole, int((seconds - whole) * 1e9)))
        if libc.timer_settime(self._timer, 0, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            self.cancel()
            raise OSError(err, "timer_settime failed")

    def cancel(self) -> None:
        if self._timer is not None:
            self._libc.timer_delete(self._timer)
            self._timer = None


def _stderr_fd() -> int:
    """The file descriptor behind ``sys.stderr``; 2 where it has none (an in-memory capture)."""
    try:
        return sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is both an OSError and a ValueError
        return 2


def arm(timeout: float, code: int) -> ExitTimer:
    """faulthandler's stacks after ``timeout``, ``_exit(code)`` ``EXIT_GRACE_S`` later."""
    sys.stdout.flush()
    sys.stderr.flush()
    faulthandler.dump_traceback_later(timeout, exit=False, file=_stderr_fd())
    return ExitTimer(timeout + EXIT_GRACE_S, code)


def bound_exit(code: int, timeout: float = EXIT_TIMEOUT_S) -> None:
    """For a process's main about to return ``code``: the process ends within ``timeout`` anyway.

    Everything after it (returning from main, the interpreter's exit) must finish within
    ``timeout``, or faulthandler prints every thread's stack and the process ends with
    ``_exit(code)``: the status it was returning. Only for code that ends its process right after.
    """
    arm(timeout, code)  # never cancelled: the kernel's timer outlives the ExitTimer object (no finalizer)


__all__ = ["EXIT_GRACE_S", "EXIT_TIMEOUT_S", "ExitTimer", "arm", "bound_exit"]
