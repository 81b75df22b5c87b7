"""Ctrl-C as a terminal delivers it: SIGINT to the whole process group, then the launcher's
forwarded SIGINT to each node within 50 ms (what ``ros2 launch`` does on Ctrl-C), and a third
from an impatient user. Every node must end with exit 0, no traceback, its resources released.

ros2 launch itself is not installable here (not on PyPI or in Debian's packages: ../shared/ENV.md),
so the first test starts the three nodes the way it does: executables of the installed package,
children of one process group, and sends the signals it and the terminal send. The second runs
``navq launch``, whose own Bringup forwards the SIGINT, under the same terminal."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from conftest import REPO, sim_overrides  # noqa: E402
from navq_ros.launcher import launch_specs, overlay_params  # noqa: E402

FORWARD_DELAY_S = 0.03  # the launcher's SIGINT follows the terminal's within 50 ms
READY_TIMEOUT_S = 120.0
EXIT_TIMEOUT_S = 40.0


def _terminal_ctrl_c(group: int, children: list[int], presses: int = 2) -> None:
    """SIGINT to the process group, then ``presses - 1`` more to each child, FORWARD_DELAY_S apart."""
    os.killpg(group, signal.SIGINT)
    for _ in range(presses - 1):
        time.sleep(FORWARD_DELAY_S)
        for pid in children:
            try:
                os.kill(pid, signal.SIGINT)
            except ProcessLookupError:
                pass


def _wait_for(lines: list[str], needles: list[str], procs: list[subprocess.Popen]) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not all(any(n in ln for ln in list(lines)) for n in needles):
        dead = [p.args for p in procs if p.poll() is not None]
        assert not dead and time.monotonic() < deadline, (dead, lines[-40:])
        time.sleep(0.1)


def _reader(stream, lines: list[str]) -> threading.Thread:
    t = threading.Thread(target=lambda: lines.extend(stream), daemon=True)
    t.start()
    return t


@pytest.mark.slow
@pytest.mark.parametrize("presses", [1, 2, 3])
def test_nodes_survive_a_terminal_ctrl_c_under_a_launcher(ros_env, checkpoints, tmp_path: Path, presses: int) -> None:
    """The three nodes in one process group (as ros2 launch starts them): SIGINT to the group,
    then the forwarded one (and a third): exit 0 each, no traceback."""
    env = {**os.environ, **ros_env, "PYTHONUNBUFFERED": "1"}
    overrides = {"sim_node": sim_overrides(**{"synthetic.num_houses": 1}), "agent_node": {"checkpoint": str(checkpoints.navq)},
                 "qmodel_node": {"checkpoint": str(checkpoints.navq)}}
    specs = launch_specs(None, None, ["sim_node", "qmodel_node", "agent_node"], tmp_path, overrides)
    # One process group for all three, led by a sleeping stand-in for the launcher itself.
    leader = subprocess.Popen(["sleep", "600"], process_group=0)
    procs, lines, readers = [], [], []
    try:
        for spec in specs:
            proc = subprocess.Popen(list(spec.argv), cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                    process_group=leader.pid, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
            procs.append(proc)
            readers.append(_reader(proc.stdout, lines))
        _wait_for(lines, ["[sim_node]: ready", "[qmodel_node]: ", "[agent_node]: "], procs)
        time.sleep(2.0)  # the model nodes configure and activate
        _terminal_ctrl_c(leader.pid, [p.pid for p in procs], presses)
        codes = {spec.name: proc.wait(EXIT_TIMEOUT_S) for spec, proc in zip(specs, procs)}
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
        leader.kill()
    for r in readers:
        r.join(5)
    text = "".join(lines)
    assert codes == {"sim_node": 0, "qmodel_node": 0, "agent_node": 0}, (codes, text[-4000:])
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-4000:]


@pytest.mark.slow
def test_navq_launch_survives_a_terminal_ctrl_c(ros_env, checkpoints, tmp_path: Path) -> None:
    """navq launch in its own process group (a terminal's foreground job): SIGINT to the group,
    its own forwarded SIGINT to each node: exit 130 (interrupted) and every node's status 0."""
    env = {**os.environ, **ros_env, "PYTHONUNBUFFERED": "1"}
    params = overlay_params(tmp_path / "p.yaml", {"sim_node": sim_overrides(**{"synthetic.num_houses": 1})})
    proc = subprocess.Popen([sys.executable, "-m", "navq_ros.cli", "launch", "--params", str(params), "--checkpoint", str(checkpoints.navq)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines: list[str] = []
    err: list[str] = []
    readers = [_reader(proc.stdout, lines), _reader(proc.stderr, err)]
    try:
        _wait_for(lines, ["[sim_node]", "[qmodel_node]", "[agent_node]"], [proc])
        time.sleep(4.0)
        children = [int(p) for p in subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()]
        assert len(children) == 3, children
        _terminal_ctrl_c(proc.pid, children, presses=2)
        code = proc.wait(EXIT_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    for r in readers:
        r.join(5)
    text = "".join(lines) + "".join(err)
    assert code == 130, text[-4000:]  # interrupted, navq's exit story
    summary = json.loads(lines[-1])
    assert summary["exit_codes"] == {"sim_node": 0, "qmodel_node": 0, "agent_node": 0} and summary["interrupted"], text[-4000:]
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-4000:]
