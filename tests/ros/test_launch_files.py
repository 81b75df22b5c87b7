"""The launch files, checked without ros2 launch (not installable here): read as Python (ast).

Every ``Node(executable=...)`` must be one of navq_ros's node executables, every parameter
key a launch file passes must be declared by that node, every ``LaunchConfiguration`` must
be a declared launch argument (and every argument used), and the default paths must
resolve: a default naming a file is either ``package://navq_ros/...`` or the share
directory (``get_package_share_directory("navq_ros")``) joined with a path, never a path
relative to the caller's working directory, and the file is there both in this checkout
and in the installed share directory (the one ``ros2 launch`` reads).
"""

from __future__ import annotations

import ast
import importlib
import os
from pathlib import Path

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from navq_ros import share  # noqa: E402
from navq_ros.entry_points import NODES  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
LAUNCH_FILES = sorted((REPO / "launch").glob("*.launch.py"))
FILE_SUFFIXES = (".pt", ".yaml", ".yml", ".json", ".geojson", ".tmap2", ".bin", ".safetensors")


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", getattr(n.func, "attr", None)) == name]


def _kw(call: ast.Call, key: str) -> ast.expr | None:
    return next((k.value for k in call.keywords if k.arg == key), None)


def _const(node: ast.expr | None) -> object:
    return node.value if isinstance(node, ast.Constant) else None


def _declared(executable: str) -> set[str]:
    module = importlib.import_module(NODES[executable])
    return {p.name for p in module.PARAMS}


def _share_relative(node: ast.expr | None, names: dict[str, ast.expr]) -> tuple[str, str] | None:
    """(package, relative path) of ``os.path.join(get_package_share_directory(PKG), "a", "b")``, through names."""
    if isinstance(node, ast.Name) and node.id in names:
        return _share_relative(names[node.id], names)
    if not (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "join" and node.args):
        return None
    first, rest = node.args[0], node.args[1:]
    if isinstance(first, ast.Name) and first.id in names:
        first = names[first.id]
    if not (isinstance(first, ast.Call) and getattr(first.func, "id", getattr(first.func, "attr", None)) == "get_package_share_directory"):
        return None
    parts = [_const(a) for a in rest]
    if not all(isinstance(p, str) for p in parts) or not isinstance(_const(first.args[0]), str):
        return None
    return _const(first.args[0]), "/".join(parts)


def names_a_file(value: object) -> bool:
    return isinstance(value, str) and (value.startswith("package:/") or value.endswith(FILE_SUFFIXES))


def default_paths(tree: ast.AST) -> tuple[list[tuple[str, str, str]], list[str]]:
    """The launch arguments' default files as (argument, package, relative path), and the problems found."""
    names = {t.id: n.value for n in ast.walk(tree) if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)}
    found, problems = [], []
    for call in _calls(tree, "DeclareLaunchArgument"):
        arg, default = _const(call.args[0]), _kw(call, "default_value")
        if default is None:
            continue  # a required argument (map:=...)
        value = _const(default)
        if value is None:
            where = _share_relative(default, names)
            if where is None:
                problems.append(f"argument {arg!r}: a default that is neither a constant nor the share directory + a path")
            else:
                found.append((arg, *where))
        elif names_a_file(value):
            if not value.startswith(share.SCHEME):
                problems.append(f"argument {arg!r}: default {value!r} is relative to the working directory (use {share.SCHEME}navq_ros/...)")
            else:
                package, _, relative = value[len(share.SCHEME):].partition("/")
                found.append((arg, package, relative))
    return found, problems


def problems(source: str, name: str = "<launch>") -> list[str]:
    """What is wrong with a launch file (nothing: [])."""
    tree = ast.parse(source, filename=name)
    out = []
    nodes = _calls(tree, "Node")
    if not nodes:
        out.append("starts no Node")
    for node in nodes:
        executable = _const(_kw(node, "executable"))
        if executable not in NODES:
            out.append(f"{executable!r} is not a navq_ros node ({sorted(NODES)})")
            continue
        if _const(_kw(node, "package")) != "navq_ros":
            out.append(f"{executable}: package is not navq_ros")
        declared = _declared(executable)
        params = _kw(node, "parameters")
        if not isinstance(params, ast.List):
            out.append(f"{executable}'s parameters must be a list")
            continue
        for item in params.elts:
            if isinstance(item, ast.Dict):
                out += [f"{executable} declares no parameter {_const(k)!r}" for k in item.keys if _const(k) not in declared]
    arguments = {_const(c.args[0]) for c in _calls(tree, "DeclareLaunchArgument")}
    used = {_const(c.args[0]) for c in _calls(tree, "LaunchConfiguration")}
    if used - arguments:
        out.append(f"undeclared launch arguments {sorted(used - arguments)}")
    if arguments - used:
        out.append(f"launch arguments never used {sorted(arguments - used)}")
    out += default_paths(tree)[1]
    return out


@pytest.fixture(scope="module")
def installed_share(ros_env) -> Path:
    """navq_ros's share directory in the installed prefix (the ament index's, not this checkout)."""
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("navq_ros"))


def test_there_are_launch_files() -> None:
    assert {p.name for p in LAUNCH_FILES} >= {"navq.launch.py", "robot.launch.py"}


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_names_real_nodes_parameters_and_arguments(path: Path) -> None:
    assert problems(path.read_text(), path.name) == []


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_default_paths_resolve(path: Path, installed_share: Path) -> None:
    found, _ = default_paths(ast.parse(path.read_text()))
    assert {arg for arg, _, _ in found} >= {"params_file", "checkpoint"}
    for arg, package, relative in found:
        assert package == "navq_ros", f"{path.name}: {arg} names a file of {package}"
        assert share.resolve(f"{share.SCHEME}{package}/{relative}") == REPO / relative  # this checkout's
        assert (installed_share / relative).is_file(), f"{path.name}: {arg}'s {relative} is not installed in {installed_share} (make setup)"


def test_launch_arguments_default_to_the_nodes_defaults() -> None:
    """checkpoint:= defaults to what agent_node and qmodel_node would load without it."""
    from navq_ros.nodes import agent_node, qmodel_node

    for path in LAUNCH_FILES:
        tree = ast.parse(path.read_text())
        default = next(_const(_kw(c, "default_value")) for c in _calls(tree, "DeclareLaunchArgument") if _const(c.args[0]) == "checkpoint")
        for module in (agent_node, qmodel_node):
            assert default == next(p.default for p in module.PARAMS if p.name == "checkpoint"), (path.name, module.__name__)


BAD = '''
import os
from ament_index_python.packages import get_package_share_directory
def generate_launch_description():
    params = os.path.join(get_package_share_directory("navq_ros"), "config", "navq.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=params),
        DeclareLaunchArgument("checkpoint", default_value="checkpoints/synthetic/navq.pt"),
        DeclareLaunchArgument("unused", default_value="x"),
        DeclareLaunchArgument("weird", default_value=os.getcwd()),
        Node(package="navq_ros", executable="agent_node", parameters=[LaunchConfiguration("params_file"),
             {"checkpoint": LaunchConfiguration("checkpoint"), "q_deadline": 1.0, "x": LaunchConfiguration("typo")}]),
        Node(package="navq_ros", executable="planner_node", parameters=[LaunchConfiguration("weird")]),
    ])
'''


def test_the_check_catches_each_mistake() -> None:
    found = problems(BAD)
    expected = [
        "agent_node declares no parameter 'q_deadline'",
        "agent_node declares no parameter 'x'",
        "'planner_node' is not a navq_ros node",
        "undeclared launch arguments ['typo']",
        "launch arguments never used ['unused']",
        "argument 'checkpoint': default 'checkpoints/synthetic/navq.pt' is relative to the working directory",
        "argument 'weird': a default that is neither a constant nor the share directory + a path",
    ]
    for message in expected:
        assert any(message in p for p in found), (message, found)
    assert len(found) == len(expected), found
    assert default_paths(ast.parse(BAD))[0] == [("params_file", "navq_ros", "config/navq.yaml")]


def test_node_and_config_defaults_that_name_files_resolve(installed_share: Path) -> None:
    """Every default naming a shipped file: node parameters, config/navq.yaml, the commands' defaults."""
    import yaml

    from navq_ros import demo, launcher

    defaults = [(f"{exe}.{p.name}", p.default) for exe, module in NODES.items()
                for p in importlib.import_module(module).PARAMS if names_a_file(p.default)]
    config = yaml.safe_load((REPO / "config" / "navq.yaml").read_text())
    defaults += [(f"navq.yaml {node.removeprefix('/**/')}.{k}", v) for node, body in config.items() for k, v in body["ros__parameters"].items() if names_a_file(v)]
    defaults += [("navq_ros.demo.DEFAULT_CHECKPOINT", demo.DEFAULT_CHECKPOINT), ("navq_ros.launcher.DEFAULT_PARAMS", launcher.DEFAULT_PARAMS)]
    assert {name for name, _ in defaults} >= {"agent_node.checkpoint", "qmodel_node.checkpoint", "navq.yaml agent_node.checkpoint"}
    for name, value in defaults:
        assert value.startswith(share.SCHEME + "navq_ros/"), f"{name}: {value!r} depends on the working directory"
        relative = value[len(share.SCHEME + "navq_ros/"):]
        assert share.resolve(value) == REPO / relative and (REPO / relative).is_file(), name
        assert (installed_share / relative).is_file(), f"{name}: {relative} is not installed in {installed_share} (make setup)"


def test_installed_share_is_not_this_checkout(installed_share: Path) -> None:
    assert Path(os.path.realpath(installed_share)) != REPO  # the install is what the default-path checks above read
