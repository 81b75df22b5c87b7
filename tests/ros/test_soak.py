"""``navq soak`` end to end: a short soak through the three processes loses no episode and reports its memory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from conftest import REPO  # noqa: E402

EPISODES = 30  # under a second each here after ~40 s of start-up (the random-init test checkpoint)
NODES = {"sim_node", "qmodel_node", "agent_node"}


@pytest.mark.slow
def test_a_short_soak_loses_nothing_and_reports_rss(ros_env, checkpoints, tmp_path: Path) -> None:
    metrics = tmp_path / "soak.json"
    proc = subprocess.run([sys.executable, "-m", "navq_ros.cli", "soak", "--episodes", str(EPISODES), "--houses", "2",
                           "--checkpoint", str(checkpoints.navq), "--metrics", str(metrics)],
                          cwd=REPO, env={**os.environ, **ros_env}, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    print(proc.stdout[-3000:], proc.stderr[-1500:])  # shown when an assertion fails
    assert {"episodes", "lost", "rss_growth_pct", "episodes_per_min"} <= set(summary)
    assert summary["episodes"] == EPISODES and summary["lost"] == 0 and summary["unexpected_results"] == 0
    assert summary["refused"] == summary["timeouts"] == 0
    assert sum(summary["outcomes"].values()) == EPISODES  # 2 houses x 2 episodes, cycled over and over
    assert set(summary["rss_growth_pct"]) == NODES and all(isinstance(v, float) for v in summary["rss_growth_pct"].values())
    assert summary["episodes_per_min"] > 0
    samples = json.loads(metrics.read_text())["rss_samples_mb"]
    assert set(samples) == NODES and all(len(v) == EPISODES and min(v) > 10 for v in samples.values())  # a node is > 10 MB
    assert "soak" in proc.stderr and "ep" in proc.stderr  # the progress bar
