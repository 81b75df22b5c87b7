"""Under CI, a missing ROS build stops the test run instead of skipping every ROS test."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"


def _conftest():
    spec = importlib.util.spec_from_file_location("navq_tests_conftest", CONFTEST)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_ci_fails_when_a_ros_module_is_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    conftest = _conftest()
    monkeypatch.setattr(conftest, "ROS_MODULES_CI_NEEDS", ("rclpy", "navq_no_such_module"))
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.exit.Exception, match="navq_no_such_module cannot be imported"):
        conftest.pytest_sessionstart(None)
    monkeypatch.setenv("CI", "")
    conftest.pytest_sessionstart(None)  # outside CI the ROS tests may skip (a user's machine without ROS)
