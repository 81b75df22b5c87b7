"""``navq demo`` and ``navq synth`` end to end through the command line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def navq(*args: str, cli: str = "navq_core.cli") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", cli, *args], cwd=REPO, capture_output=True, text=True, timeout=600)


def navq_demo(*args: str) -> subprocess.CompletedProcess:
    """``navq demo`` comes with navq_ros: its CLI adds it without the installed entry points."""
    return navq("demo", *args, cli="navq_ros.cli")


def test_demo_runs_and_writes_metrics(tmp_path: Path) -> None:
    proc = navq_demo("--baselines", "--episodes", "4", "--encoder", "hash", "--metrics", str(tmp_path / "m.json"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    saved = json.loads((tmp_path / "m.json").read_text())
    assert summary == saved and summary["episodes"] == 4
    for agent in ("text_frontier", "random_walk"):
        assert {"sr", "spl", "rgs", "osr", "rgspl", "n", "invalid"} <= set(summary[agent])
        assert summary[agent]["n"] == 4 and summary[agent]["invalid"] == 0
    assert "SR" in proc.stdout  # the metrics table


def test_demo_rejects_zero_episodes() -> None:
    proc = navq_demo("--baselines", "--episodes", "0", "--encoder", "hash")
    assert proc.returncode == 2 and "--episodes" in proc.stderr and "must be >= 1" in proc.stderr


def test_synth_describe_and_png(tmp_path: Path) -> None:
    proc = navq("synth", "--seed", "3", "--describe", "--png", str(tmp_path / "h.png"))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["seed"] == 3 and summary["nodes"] > 20
    assert (tmp_path / "h.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "kitchen" in proc.stdout
