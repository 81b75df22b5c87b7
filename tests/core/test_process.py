"""The process bring-up: prefixed output, SIGINT -> SIGTERM -> SIGKILL, a dying child is reported.

Plain child processes (``python -c``), no ROS: the same Bringup runs navq's nodes (tests/ros).
"""

from __future__ import annotations

import signal
import sys
import time

import pytest

from navq_core.errors import NavqInputError
from navq_core.process import STACKS_SIGNAL, Bringup, LineLog, NodeSpec


POLITE = """
import signal, sys, time
signal.signal(signal.SIGINT, lambda *_: (print("bye", flush=True), sys.exit(0)))
print("hello", flush=True)
while True:
    time.sleep(0.05)
"""
STUBBORN = """
import signal, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
{term}
print("up", flush=True)
while True:
    time.sleep(0.05)
"""


def _spec(name: str, code: str) -> NodeSpec:
    return NodeSpec(name, (sys.executable, "-c", code))


def test_output_is_prefixed_and_sigint_stops_cleanly() -> None:
    log = LineLog()
    with Bringup([_spec("a", POLITE), _spec("b", POLITE)], sink=log) as b:
        b.wait_for_line("a", "hello", 10)
        b.wait_for_line("b", "hello", 10)
        assert b.failed() is None
        codes = b.stop()
    assert codes == {"a": 0, "b": 0}
    assert log.of("a") == ["hello", "bye"] and log.of("b") == ["hello", "bye"]


def test_stop_escalates_to_sigterm_then_sigkill() -> None:
    specs = [_spec("ignores_int", STUBBORN.format(term="")),
             _spec("ignores_both", STUBBORN.format(term="signal.signal(signal.SIGTERM, signal.SIG_IGN)"))]
    b = Bringup(specs, sink=None, stop_timeout=0.5).start()
    for s in specs:
        b.wait_for_line(s.name, "up", 10)
    t0 = time.monotonic()
    codes = b.stop()
    # ignoring SIGTERM too, it gets STACKS_SIGNAL before the SIGKILL and dies of that (no handler)
    assert codes == {"ignores_int": -signal.SIGTERM, "ignores_both": -STACKS_SIGNAL}
    assert time.monotonic() - t0 < 10


HUNG = """
import faulthandler, signal, time
faulthandler.register(signal.SIGUSR1, all_threads=True)
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
def stuck_in_shutdown():
    print("up", flush=True)
    while True:
        time.sleep(0.05)
stuck_in_shutdown()
"""


def test_a_hung_child_prints_its_stacks_before_the_sigkill() -> None:
    assert STACKS_SIGNAL == signal.SIGUSR1  # what HUNG registers, as spin_node does
    b = Bringup([_spec("hung", HUNG)], sink=None, stop_timeout=0.3).start()
    b.wait_for_line("hung", "up", 10)
    assert b.stop() == {"hung": -signal.SIGKILL}
    stacks = "\n".join(b.output("hung"))
    assert "stuck_in_shutdown" in stacks and "Current thread" in stacks, stacks


def test_leaving_the_block_checks_that_every_child_exited_0() -> None:
    with pytest.raises(NavqInputError, match=r"ignores_int exited with status -15: up"):
        with Bringup([_spec("polite", POLITE), _spec("ignores_int", STUBBORN.format(term=""))], sink=None, stop_timeout=0.5) as b:
            b.wait_for_line("ignores_int", "up", 10)
    with pytest.raises(KeyError):  # an exception of the block's own is not masked by the check
        with Bringup([_spec("ignores_int", STUBBORN.format(term=""))], sink=None, stop_timeout=0.5) as b:
            b.wait_for_line("ignores_int", "up", 10)
            raise KeyError("mine")


def test_a_node_that_dies_is_reported() -> None:
    b = Bringup([_spec("ok", POLITE), _spec("dies", "print('oops', flush=True); raise SystemExit(3)")], sink=None).start()
    try:
        assert b.wait() == ("dies", 3)
        b.wait_for_line("dies", "oops", 5)  # its output may trail its exit
        assert b.output("dies") == ["oops"]
    finally:
        assert b.stop()["ok"] == 0
    with pytest.raises(RuntimeError, match="exited"):
        b.wait_for_line("dies", "never", 1)
