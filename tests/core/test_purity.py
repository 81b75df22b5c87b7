"""navq_core never imports ROS: checked on the source and in a fresh interpreter."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

CORE = Path(__file__).resolve().parents[2] / "navq_core"
ROS_MODULES = ("rclpy", "rosidl_runtime_py", "std_msgs", "geometry_msgs", "nav_msgs", "navq_msgs", "navq_ros", "ament_index_python")


def test_no_ros_import_in_core_sources() -> None:
    offenders = []
    for f in CORE.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            offenders += [f"{f.relative_to(CORE)}: {n}" for n in names if n.split(".")[0] in ROS_MODULES]
    assert not offenders, offenders


def test_importing_the_cli_loads_no_ros_module() -> None:
    code = "import sys, navq_core.cli; navq_core.cli.build_parser(); print(sorted(m for m in sys.modules if m.split('.')[0] in %r))" % (ROS_MODULES,)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"
