"""navq_core never imports ROS: checked on the source and in a fresh interpreter."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

CORE = Path(__file__).resolve().parents[2] / "navq_core"
ROS_PACKAGE = "navq_ros"  # navq's own ROS adapter: it depends on the core, never the other way round
ROS_MODULES = ("rclpy", "rosidl_runtime_py", "std_msgs", "geometry_msgs", "nav_msgs", "navq_msgs", ROS_PACKAGE, "ament_index_python")


def _loaded_ros_modules(code: str) -> list[str]:
    """The ROS modules loaded after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport sys; print(sorted(m for m in sys.modules if m.split('.')[0] in {ROS_MODULES!r}))"
    return ast.literal_eval(subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.strip())


def test_no_ros_import_in_core_sources() -> None:
    offenders = []
    for f in CORE.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            offenders += [f"{f.relative_to(CORE)}: {n}" for n in names if n.split(".")[0] in ROS_MODULES]
    assert not offenders, offenders


def test_core_sources_never_name_the_ros_package() -> None:
    """No string in the core names navq_ros: no ``importlib.import_module("navq_ros...")``, no
    ``python -m navq_ros...`` or entry point, not even a docstring. The ROS commands reach the
    CLI through entry points, which the ROS package registers."""
    offenders = []
    for f in CORE.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and ROS_PACKAGE in node.value:
                offenders.append(f"{f.relative_to(CORE)}:{node.lineno}: {node.value[:80]!r}")
    assert not offenders, offenders


def test_importing_the_cli_loads_no_ros_module() -> None:
    assert _loaded_ros_modules("import navq_core.cli; navq_core.cli.build_parser(navq_core.cli.Plugins())") == []


def test_the_whole_cli_loads_no_ros_module_beyond_its_commands() -> None:
    """``navq --help`` with the ROS commands (found through entry points, or navq_ros.cli's table)
    imports navq_ros's command modules but no rclpy, messages or ament index."""
    for code in ("import navq_core.cli; navq_core.cli.build_parser()", "import navq_core.cli, navq_ros.cli; navq_core.cli.build_parser(navq_ros.cli.plugins())"):
        loaded = _loaded_ros_modules(code)
        assert [m for m in loaded if m.split(".")[0] != ROS_PACKAGE] == [], (code, loaded)
