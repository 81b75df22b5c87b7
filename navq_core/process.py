"""Child processes with prefixed output and an orderly stop: what ``navq launch`` is built on.

:class:`Bringup` starts each :class:`NodeSpec` as its own process, streams every output
line with a ``[name]`` prefix, and stops them cleanly: SIGINT first (rclpy's shutdown
path), SIGTERM after ``stop_timeout`` seconds, SIGKILL as the last resort. Just before the
SIGKILL it sends ``STACKS_SIGNAL``, on which navq's nodes (their shared ``spin_node``) print
every thread's Python stack (faulthandler), so a hung node says where it hung. It knows nothing
of ROS: the node command lines come from the ROS package's launcher (``node_specs``,
``launch_specs``), and any other command line works the same.

Children get their own session, so a terminal's Ctrl-C reaches only the parent, which
then shuts the children down in order instead of all of them racing. Used as a context
manager it also checks the shutdown: a child that did not exit 0 when stopped (it needed
SIGTERM or SIGKILL, or failed on the way down) raises NavqInputError, unless the block
is already leaving on an exception of its own.

Example::

    with Bringup([NodeSpec("sleeper", ("python3", "-c", "import time; print('up', flush=True); time.sleep(60)"))]) as b:
        b.wait_for_line("sleeper", "up", timeout=10)
        ...
"""

from __future__ import annotations

import logging
import os
import re
import signal
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from navq_core.errors import NavqInputError

log = logging.getLogger(__name__)

STOP_TIMEOUT_S = 10.0  # SIGINT -> SIGTERM
KILL_TIMEOUT_S = 3.0  # SIGTERM -> SIGKILL
POLL_S = 0.1
TAIL_LINES = 3  # a node's last lines quoted when it exits unexpectedly
STACKS_SIGNAL = signal.SIGUSR1  # before SIGKILL: a hung node prints its threads' stacks (others just die of it)
STACKS_WAIT_S = 1.0  # ... and gets this long to print them
CRASH_TAIL_LINES = 60  # ... when a signal killed it: the faulthandler stacks the nodes print (spin_node)
LINES_KEPT = 5000  # per node, for wait_for_line and tests

Sink = Callable[[str, str], None]  # (node name, line)


def print_sink(name: str, line: str) -> None:
    """The default output: ``[name] line`` on stdout."""
    print(f"[{name}] {line}", flush=True)


class LineLog:
    """A sink that keeps every line for later assertions and echoes it like :func:`print_sink`
    (so pytest shows a failed test's node output)."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def __call__(self, name: str, line: str) -> None:
        self.lines.append((name, line))
        print(f"[{name}] {line}")

    def of(self, name: str) -> list[str]:
        """Every line ``name`` printed so far."""
        return [ln for n, ln in self.lines if n == name]


@dataclass(frozen=True)
class NodeSpec:
    """One child process: a name for its output prefix and the command line."""

    name: str
    argv: tuple[str, ...]


@dataclass
class _Child:
    spec: NodeSpec
    proc: subprocess.Popen
    reader: threading.Thread
    lines: deque = field(default_factory=lambda: deque(maxlen=LINES_KEPT))
    expected_exit: bool = False


class Bringup:
    """Start, watch and stop a set of node processes.

    Args:
        specs: the processes.
        env: extra environment variables for the children.
        sink: where each output line goes (default: printed with a prefix).
        stop_timeout: seconds between SIGINT and SIGTERM when stopping.
    """

    def __init__(self, specs: Sequence[NodeSpec], *, env: Mapping[str, str] | None = None, sink: Sink | None = print_sink,
                 stop_timeout: float = STOP_TIMEOUT_S, cwd: str | Path | None = None) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate node names {names}")
        self.specs = {s.name: s for s in specs}
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.sink = sink
        self.stop_timeout = stop_timeout
        self.cwd = cwd
        self.children: dict[str, _Child] = {}
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)

    # ------------------------------------------------------------------ start
    def start(self) -> Bringup:
        for name in self.specs:
            self.start_node(name)
        return self

    def start_node(self, name: str) -> None:
        """(Re)start one node; its earlier output is kept."""
        spec = self.specs[name]
        old = self.children.get(name)
        if old is not None and old.proc.poll() is None:
            raise RuntimeError(f"{name} is still running (pid {old.proc.pid})")
        proc = subprocess.Popen(list(spec.argv), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                env=self.env, cwd=self.cwd, start_new_session=True, text=True, errors="replace", bufsize=1)
        lines = old.lines if old is not None else deque(maxlen=LINES_KEPT)
        reader = threading.Thread(target=self._read, args=(name, proc, lines), name=f"read-{name}", daemon=True)
        self.children[name] = _Child(spec, proc, reader, lines)
        reader.start()
        log.debug("started %s (pid %d): %s", name, proc.pid, " ".join(spec.argv))

    def _read(self, name: str, proc: subprocess.Popen, lines: deque) -> None:
        for raw in proc.stdout:
            line = raw.rstrip("\n")
            if self.sink is not None:  # shown before a waiter hears of it: what it prints next comes after
                self.sink(name, line)
            with self._cond:
                lines.append(line)
                self._cond.notify_all()
        proc.stdout.close()

    # ------------------------------------------------------------------ watch
    def output(self, name: str) -> list[str]:
        with self._lock:
            return list(self.children[name].lines)

    def tail(self, name: str, rc: int | None) -> str:
        """The last lines of ``name`` for an error message: more of them when a signal killed it (rc < 0)."""
        n = CRASH_TAIL_LINES if rc is not None and rc < 0 else TAIL_LINES
        return " | ".join(self.output(name)[-n:])

    def wait_for_line(self, name: str, pattern: str, timeout: float, after: int = 0) -> str:
        """Block until a line of ``name`` (from index ``after`` on) matches the regex ``pattern``.

        Raises:
            TimeoutError: no such line in time.
            RuntimeError: the node exited first.
        """
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                lines = list(self.children[name].lines)[after:]
                hit = next((ln for ln in lines if rx.search(ln)), None)
                if hit is not None:
                    return hit
                if self.children[name].proc.poll() is not None and not self.children[name].reader.is_alive():
                    raise RuntimeError(f"{name} exited ({self.children[name].proc.returncode}) before printing /{pattern}/")
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{name} printed no line matching /{pattern}/ in {timeout:g} s")
                self._cond.wait(min(left, POLL_S))

    def failed(self) -> tuple[str, int] | None:
        """(name, exit status) of a node that exited on its own, if any."""
        for name, child in self.children.items():
            rc = child.proc.poll()
            if rc is not None and not child.expected_exit:
                return name, rc
        return None

    def check(self) -> None:
        """Raise NavqInputError naming a node that exited on its own, with its status and last lines
        (the ``check`` callback of EpisodeDriver's waits)."""
        dead = self.failed()
        if dead is not None:
            raise NavqInputError(f"{dead[0]} exited with status {dead[1]}: {self.tail(*dead)}")

    def wait(self, stop_event: threading.Event | None = None) -> tuple[str, int] | None:
        """Block until a node exits on its own (returned) or ``stop_event`` is set (None)."""
        while stop_event is None or not stop_event.is_set():
            dead = self.failed()
            if dead is not None:
                return dead
            time.sleep(POLL_S)
        return None

    def signal_node(self, name: str, sig: int) -> None:
        """Send ``sig`` to a running node and nothing more (the fault tests freeze one with SIGSTOP / SIGCONT)."""
        self.children[name].proc.send_signal(sig)

    # ------------------------------------------------------------------ stop
    def stop_node(self, name: str, sig: int = signal.SIGINT, timeout: float | None = None) -> int | None:
        """Stop one node on purpose (``sig`` first, escalating); returns its exit status."""
        child = self.children[name]
        child.expected_exit = True
        return self._stop([child], sig, self.stop_timeout if timeout is None else timeout)[name]

    def stop(self, timeout: float | None = None) -> dict[str, int | None]:
        """Stop every node: SIGINT, then SIGTERM, then SIGKILL. Returns the exit statuses."""
        children = list(self.children.values())
        for child in children:
            child.expected_exit = True
        return self._stop(children, signal.SIGINT, self.stop_timeout if timeout is None else timeout)

    def _stop(self, children: list[_Child], sig: int, timeout: float) -> dict[str, int | None]:
        steps = [(sig, timeout)] + [(s, KILL_TIMEOUT_S) for s in (signal.SIGTERM, signal.SIGKILL) if s != sig]
        if sig == signal.SIGKILL:
            steps = [(signal.SIGKILL, KILL_TIMEOUT_S)]
        for s, wait_s in steps:
            alive = [c for c in children if c.proc.poll() is None]
            if not alive:
                break
            if s == signal.SIGKILL and sig != signal.SIGKILL:
                self._ask_for_stacks(alive)
            for c in alive:
                if s != sig:
                    log.warning("%s did not stop; sending %s", c.spec.name, signal.Signals(s).name)
                try:
                    c.proc.send_signal(s)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait_s
            while time.monotonic() < end and any(c.proc.poll() is None for c in alive):
                time.sleep(0.05)
        for c in children:
            c.reader.join(timeout=2.0)
        return {c.spec.name: c.proc.poll() for c in children}

    @staticmethod
    def _ask_for_stacks(alive: list[_Child]) -> None:
        for c in alive:
            log.warning("%s did not stop; sending %s for its stacks", c.spec.name, STACKS_SIGNAL.name)
            try:
                c.proc.send_signal(STACKS_SIGNAL)
            except ProcessLookupError:
                pass
        time.sleep(STACKS_WAIT_S)

    def __enter__(self) -> Bringup:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, *exc) -> None:
        codes = self.stop()
        if exc_type is None:  # nothing else went wrong: a child that did not exit 0 is the error
            self.raise_unclean(codes)

    def raise_unclean(self, codes: Mapping[str, int | None]) -> None:
        """Raise NavqInputError naming each child of ``codes`` that did not exit 0, with its last lines."""
        unclean = {name: rc for name, rc in codes.items() if rc != 0}
        if unclean:
            detail = "; ".join(f"{name} exited with status {rc}: {self.tail(name, rc)}" for name, rc in unclean.items())
            raise NavqInputError(f"not every node shut down cleanly: {detail}")


__all__ = ["Bringup", "LineLog", "NodeSpec", "Sink", "print_sink"]
