"""``navq launch``: the nodes up until Ctrl-C, and a dying node stops the rest (Bringup itself: tests/core/test_process.py)."""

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

from conftest import REPO, default_sigint, descendants, kill_tree, sim_overrides  # noqa: E402
from navq_ros.launcher import overlay_params  # noqa: E402


def _navq(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "navq_ros.cli", *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)


@pytest.mark.slow
def test_navq_launch_ctrl_c_and_node_death(ros_env, checkpoints, tmp_path: Path) -> None:
    import os

    env = {**os.environ, **ros_env}
    params = overlay_params(tmp_path / "sim.yaml", {"sim_node": sim_overrides(**{"synthetic.num_houses": 1})})
    proc = _navq(["launch", "--params", str(params), "--nodes", "sim_node"], env)
    family: list = []
    try:
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
        reader.start()
        deadline = time.monotonic() + 60
        while not any("[sim_node]" in ln and "ready" in ln for ln in lines):
            assert proc.poll() is None and time.monotonic() < deadline, (lines, proc.stderr.read() if proc.poll() is not None else "")
            time.sleep(0.1)
        family = descendants(proc)  # its nodes, killed too should it die first
        proc.send_signal(signal.SIGINT)  # what Ctrl-C does
        assert proc.wait(30) == 130  # navq's exit story: interrupted, with the one-line JSON
    finally:
        kill_tree(proc, family)  # a failed test leaves no launch behind (its nodes would talk to the next test's)
    reader.join(5)
    summary = json.loads(lines[-1])
    assert summary["command"] == "launch" and summary["exit_codes"] == {"sim_node": 0} and summary["interrupted"] is True
    up = next(k for k, ln in enumerate(lines) if ln.startswith("navq launch: sim_node up"))
    assert up > next(k for k, ln in enumerate(lines) if "[sim_node]" in ln and "]: ready: " in ln)  # "up" once the node serves

    bad = overlay_params(tmp_path / "bad.yaml", {"agent_node": {"checkpoint": str(tmp_path / "missing.pt")}})
    proc = _navq(["launch", "--params", str(bad), "--nodes", "agent_node"], env)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, (out, err)
    assert "agent_node exited with status 1" in err and "checkpoint file not found" in out
