"""The bring-up: prefixed output, SIGINT -> SIGTERM -> SIGKILL, a dying node stops the rest; ``navq launch``."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from conftest import REPO, LineLog, sim_overrides  # noqa: E402
from navq_ros.launcher import Bringup, NodeSpec, overlay_params  # noqa: E402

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
    assert codes == {"ignores_int": -signal.SIGTERM, "ignores_both": -signal.SIGKILL}
    assert time.monotonic() - t0 < 10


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


def _navq(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "navq_core.cli", *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_navq_launch_ctrl_c_and_node_death(ros_env, checkpoints, tmp_path: Path) -> None:
    import os

    env = {**os.environ, **ros_env}
    params = overlay_params(tmp_path / "sim.yaml", {"sim_node": sim_overrides(**{"synthetic.num_houses": 1})})
    proc = _navq(["launch", "--params", str(params), "--nodes", "sim_node"], env)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + 60
    while not any("[sim_node]" in ln and "ready" in ln for ln in lines):
        assert proc.poll() is None and time.monotonic() < deadline, (lines, proc.stderr.read() if proc.poll() is not None else "")
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)  # what Ctrl-C does
    assert proc.wait(30) == 0
    reader.join(5)
    summary = json.loads(lines[-1])
    assert summary["command"] == "launch" and summary["exit_codes"] == {"sim_node": 0}

    bad = overlay_params(tmp_path / "bad.yaml", {"agent_node": {"checkpoint": str(tmp_path / "missing.pt")}})
    proc = _navq(["launch", "--params", str(bad), "--nodes", "agent_node"], env)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, (out, err)
    assert "agent_node exited with status 1" in err and "checkpoint file not found" in out
