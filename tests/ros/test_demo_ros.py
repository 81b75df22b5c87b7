"""``navq demo`` through the three ROS processes, and ``navq bench ros``, end to end."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from conftest import REPO  # noqa: E402


def _navq(args: list[str], env: dict[str, str], cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "navq_ros.cli", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=400)


def _ctrl_c_once(proc: subprocess.Popen, ready, context, timeout: float = 300.0) -> int:
    """Once ``ready()``: Ctrl-C to the command's process group (a terminal's); its exit status.
    SIGKILL to the group if it did not exit (``context()`` goes into the failure message)."""
    try:
        deadline = time.monotonic() + timeout
        while not ready():
            assert proc.poll() is None and time.monotonic() < deadline, (context(), proc.poll())
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        return proc.wait(60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def env(ros_env) -> dict[str, str]:
    return {**os.environ, **ros_env}


@pytest.mark.slow
def test_demo_runs_episodes_and_writes_metrics_and_recording(env, checkpoints, tmp_path: Path) -> None:
    rrd, metrics = tmp_path / "runs" / "demo.rrd", tmp_path / "demo.json"  # the recording goes to runs/demo.rrd by default
    proc = _navq(["demo", "--episodes", "2", "--checkpoint", str(checkpoints.navq), "--metrics", str(metrics)], env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]  # every node exited 0 on SIGINT, too
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    print(proc.stdout[-4000:])  # shown when an assertion below fails
    assert summary == json.loads(metrics.read_text())
    assert summary["rrd"] == "runs/demo.rrd" and rrd.is_file()
    assert summary["episodes"] == 2 and summary["navq"]["n"] == 2 and summary["navq"]["invalid"] == 0
    # The demo keeps config/navq.yaml's q_deadline_ms (500 ms): on a busy machine a late step (and the
    # degraded one after it) may go history-only; more would mean the Q-model is not connected.
    assert summary["history_only_steps"] <= 4 and sum(summary["outcomes"].values()) == 2
    assert "SR" in proc.stdout and "episode 2/2" in proc.stdout  # the table and the progress lines

    from rerun.chunk import RrdReader

    paths = {str(c.entity_path) for c in RrdReader(rrd).stream().to_chunks()}
    assert {"/world/graph/nodes", "/world/agent/trajectory", "/scores/bars/fused", "/text/decisions", "/text/summary"} <= paths


@pytest.mark.slow
def test_demo_ctrl_c_exits_130_with_a_readable_recording(env, checkpoints, tmp_path: Path) -> None:
    rrd, metrics = tmp_path / "demo.rrd", tmp_path / "demo.json"
    # As a terminal runs it: SIGINT at its default (a shell's `cmd &` ignores it), its own process group.
    argv = ["demo", "--episodes", "20", "--checkpoint", str(checkpoints.navq), "--rrd", str(rrd), "--metrics", str(metrics)]
    proc = subprocess.Popen([sys.executable, "-m", "navq_ros.cli", *argv], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                            start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    rc = _ctrl_c_once(proc, lambda: any(ln.startswith("episode 1/20") for ln in lines), lambda: lines[-20:])
    reader.join(5)
    err = proc.stderr.read()
    if rc != 130:
        print(err)  # whole, in the failure report (an assertion message is cut)
    assert rc == 130, (rc, err[-3000:], lines[-20:])
    assert "navq demo: interrupted" in err and "Traceback" not in err, err[-3000:]
    assert not any(ln.startswith("episode 20/20") for ln in lines)
    done = sum(ln.startswith("episode ") for ln in lines)
    assert any(ln.startswith(f"interrupted after {done} of 20 episodes") for ln in lines), lines[-20:]
    assert json.loads(metrics.read_text())["episodes"] == done  # the episodes that ended, reported as usual
    last = json.loads(lines[-1])  # the one-line JSON, as every command ends
    assert last["interrupted"] is True and last["episodes"] == done and last["command"] == "demo"

    home = tmp_path / "home"  # the rerun CLI writes its config under HOME
    home.mkdir()
    verify = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(rrd)], env={**env, "HOME": str(home)},
                            capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr

    from rerun.chunk import RrdReader

    paths = {str(c.entity_path) for c in RrdReader(rrd).stream().to_chunks()}
    assert {"/world/graph/nodes", "/text/decisions", "/text/summary"} <= paths  # the episodes that ended, whole


@pytest.mark.slow
def test_demo_writes_its_outputs_before_its_own_ros_teardown(ros_env, checkpoints, monkeypatch: pytest.MonkeyPatch,
                                                              tmp_path: Path) -> None:
    """The teardown can hang in the middleware, and its watchdog then ends the process: the metrics
    and the recording must exist by the time the session starts tearing down."""
    from contextlib import contextmanager

    from navq_ros import demo

    rrd, metrics = tmp_path / "demo.rrd", tmp_path / "demo.json"
    seen: list[tuple[bool, bool]] = []
    real = demo.ros_session

    @contextmanager
    def watched_session():
        with real() as own:
            yield own
            seen.append((metrics.is_file(), rrd.is_file()))  # the body is done; the teardown has not begun

    monkeypatch.setattr(demo, "ros_session", watched_session)
    summary = demo.run_demo(1, checkpoints.navq, rrd, metrics)
    assert seen == [(True, True)]
    assert json.loads(metrics.read_text()) == summary and summary["episodes"] == 1


def test_demo_with_a_missing_checkpoint_says_how_to_train(env, tmp_path: Path) -> None:
    proc = _navq(["demo", "--episodes", "1", "--checkpoint", "runs/agent/best.pt"], env, cwd=tmp_path)  # relative to the cwd
    assert proc.returncode == 2
    assert "no checkpoint at runs/agent/best.pt" in proc.stderr and "navq train agent" in proc.stderr


def test_demo_defaults_to_the_shipped_agent(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """From any directory; where it is not installed, the error says so and how to train one."""
    from navq_core.errors import NavqInputError
    from navq_ros import demo

    monkeypatch.chdir(tmp_path)
    assert demo.resolve_checkpoint(None) == REPO / "checkpoints" / "synthetic" / "navq.pt"  # navq_ros runs from this checkout
    monkeypatch.setattr(demo, "DEFAULT_CHECKPOINT", "package://navq_ros/checkpoints/synthetic/missing.pt")
    with pytest.raises(NavqInputError, match=r"no trained agent \(.*not installed.*has no checkpoints/synthetic/missing.pt.*navq train agent"):
        demo.resolve_checkpoint(None)


@pytest.mark.slow
def test_bench_ros_reports_the_overhead(env, checkpoints) -> None:
    proc = _navq(["bench", "ros", "--checkpoint", str(checkpoints.navq), "--ros-episodes", "1"], env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ros = json.loads(proc.stdout.strip().splitlines()[-1])["ros"]
    assert {"ros_ms", "inprocess_ms", "overhead_ms"} <= set(ros)
    assert ros["steps"] > 0 and ros["ros_ms"] > 0 and ros["inprocess_ms"] > 0
    assert ros["overhead_ms"] == pytest.approx(ros["ros_ms"] - ros["inprocess_ms"], abs=1e-2)
    assert math.isfinite(ros["paired_overhead_ms"])  # its size is the benchmark's finding (a loaded CI machine swings it)
    assert ros["inprocess_qmodel_ms"] > 0 and ros["qmodel_inference_ms"] > 0
    assert ros["same_trajectories"] is True
    assert ros["side_by_side"] == ["/navq", "/history_only", "/fe_here"]  # one domain, three namespaces, all up at once
    assert ros["baseline_ros_ms"] > 0 and ros["ros_ratio"] == pytest.approx(ros["ros_ms"] / ros["baseline_ros_ms"], rel=0.01)
    assert ros["fe_beside_steps"] >= ros["steps"] - 1  # FE ran in qmodel_node (step 0 of an episode may not)
    assert ros["agent_inference_ms"] > 0 and ros["baseline_agent_inference_ms"] > 0
    assert 0 <= ros["q_wait_ms"] < ros["ros_ms"] and ros["q_wait_mean_ms"] >= 0  # the idle wait is part of a step
    assert ros["fe_here_ros_ms"] > 0 and ros["fe_here_same_trajectories"] is True  # FE in agent_node: the same walks
    assert ros["ros_ratio_fe_here"] == pytest.approx(ros["fe_here_ros_ms"] / ros["baseline_ros_ms"], rel=0.01)


@pytest.mark.slow
def test_bench_flood_serves_every_episode_under_the_flood(env, checkpoints) -> None:
    proc = _navq(["bench", "flood", "--checkpoint", str(checkpoints.navq), "--ros-episodes", "1", "--flood-messages", "3000"], env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    flood = json.loads(proc.stdout.strip().splitlines()[-1])["flood"]
    assert flood["outcomes"] and "timeout" not in flood["outcomes"] and flood["same_trajectories"] is True
    assert flood["steps"] > 0 and flood["lone_ms"] > 0 and flood["flood_ms"] > 0
    assert flood["flood_ratio"] == pytest.approx(flood["flood_ms"] / flood["lone_ms"], rel=0.01)
    assert flood["within_target"] == (flood["flood_ratio"] <= flood["target_ratio"])  # the ratio itself is the finding
    assert flood["observation_per_s"] > 0 and flood["decision_per_s"] > 0
    # Two floods (warm-up, timed) of 3000 observations and 3000 decisions: each reader rejects what reaches it (the
    # flooder's own keep-last queue drops some of its backlog while the readers are full: never more than half here).
    rejected = flood["rejected_messages"]
    assert all(3000 <= rejected[n] <= 2 * 3000 for n in ("/agent_node", "/qmodel_node", "/sim_node")), rejected
    assert set(flood["rss_mb"]) == {"sim_node", "qmodel_node", "agent_node"}


@pytest.mark.slow
def test_soak_ctrl_c_writes_what_it_finished(env, checkpoints, tmp_path: Path) -> None:
    """navq's one exit story for soak too: --metrics of the episodes that ended, the JSON line
    with "interrupted": true, exit 130."""
    metrics = tmp_path / "soak.json"
    argv = ["soak", "--episodes", "5000", "--houses", "1", "--checkpoint", str(checkpoints.navq), "--metrics", str(metrics)]
    proc = subprocess.Popen([sys.executable, "-m", "navq_ros.cli", *argv], cwd=tmp_path, env={**env, "PYTHONUNBUFFERED": "1"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), start_new_session=True)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(iter(lambda: proc.stderr.read(200), "")), daemon=True)
    reader.start()
    three_done = lambda: max(map(int, re.findall(r"(\d+)/5000 \[", "".join(err)[-2000:])), default=0) >= 3  # noqa: E731 (tqdm's bar)
    rc = _ctrl_c_once(proc, three_done, lambda: "".join(err)[-2000:])
    reader.join(5)
    out = proc.stdout.read()
    assert rc == 130, (rc, "".join(err)[-3000:])
    last = json.loads(out.strip().splitlines()[-1])
    written = json.loads(metrics.read_text())
    assert last["interrupted"] is True and last["command"] == "soak" and 3 <= last["episodes"] < 5000
    assert written["episodes"] == last["episodes"] and len(written["rss_samples_mb"]["agent_node"]) == last["episodes"]
    assert "Traceback" not in "".join(err)
