"""Shared test fixtures: paths to the optional shared data, temp ROS/rerun homes."""

from __future__ import annotations

import os
from pathlib import Path

# Small models on 2 shared cores: one OpenMP thread per process avoids spin-wait contention
# (set before torch is imported; subprocesses inherit it).
os.environ.setdefault("OMP_NUM_THREADS", "1")

import importlib.util

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_REVERIE = REPO.parent / "shared" / "data" / "reverie"


@pytest.fixture(scope="session")
def reverie_dir() -> Path:
    """The REVERIE-layout folder of ../shared (skips when a fresh clone has none)."""
    if not (SHARED_REVERIE / "connectivity").is_dir():
        pytest.skip(f"{SHARED_REVERIE} is absent (a user's fresh clone has no ../shared)")
    return SHARED_REVERIE


@pytest.fixture(autouse=True)
def _isolated_home(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Keep caches, ROS logs and analytics configs out of the user's home."""
    home = tmp_path_factory.getbasetemp() / "home"
    home.mkdir(exist_ok=True)
    monkeypatch.setenv("NAVQ_CACHE_DIR", str(home / "navq-cache"))
    monkeypatch.setenv("ROS_LOG_DIR", str(home / "ros-log"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("TRANSFORMERS_OFFLINE", "1")


ROS_MODULES_CI_NEEDS = ("rclpy", "navq_msgs")  # without them every ROS test would skip


def pytest_sessionstart(session: pytest.Session) -> None:
    """Under CI a broken ROS build fails the run instead of leaving it green with the ROS tests skipped."""
    if os.environ.get("CI", "").lower() not in ("1", "true", "yes"):
        return
    missing = [m for m in ROS_MODULES_CI_NEEDS if importlib.util.find_spec(m) is None]
    if missing:
        pytest.exit(f"CI: {', '.join(missing)} cannot be imported, so the ROS tests would all skip; "
                    "fix the build (make setup builds navq_msgs into .venv)", returncode=1)
