"""navq_core.cli: start-up cost, commands from entry points, and the message when the ROS ones are missing."""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from navq_core.cli import ROS_BENCHES, ROS_COMMANDS, Plugins, main

REPO = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "scipy", "networkx", "numpy", "rclpy")  # what `navq --help` must not pay for


def _run(code: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _heavy_after(cli: str, argv: list[str]) -> list[str]:
    """The HEAVY modules loaded once ``cli.main(argv)`` returned (or exited, as --help does)."""
    proc = _run(f"""
        import sys
        from {cli} import main
        try:
            main({argv!r})
        except SystemExit:
            pass
        print(sorted(m for m in {HEAVY!r} if m in sys.modules))
    """)
    return ast.literal_eval(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("cli", ["navq_core.cli", "navq_ros.cli"])
@pytest.mark.parametrize("argv", [["--help"], ["score", "--help"], ["bench", "--help"], ["demo", "--help"]])
def test_help_imports_no_heavy_module(cli: str, argv: list[str]) -> None:
    assert _heavy_after(cli, argv) == []


def test_qgt_imports_only_what_it_uses(tmp_path: Path) -> None:
    from navq_core.graph import NavGraph, save_geojson

    pos = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0]], dtype=float)
    save_geojson(NavGraph(["a", "b", "c", "d"], pos, [("a", "b"), ("b", "c"), ("c", "d")], name="line"), tmp_path / "g.geojson")
    proc = _run(f"""
        import sys
        from navq_core.cli import main
        assert main(["qgt", "--graph", {str(tmp_path / "g.geojson")!r}, "--features", "random:4", "--out", {str(tmp_path / "q.npz")!r}]) == 0
        print(sorted(m for m in ("torch", "rclpy") if m in sys.modules))
    """)
    assert '"edges": 6' in proc.stdout and proc.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("argv", [["demo", "--episodes", "3"], ["robot-demo"], ["launch", "--help"], ["bench", "ros"],
                                  ["bench", "flood"]])
def test_a_missing_ros_command_is_one_line_and_exit_2(argv: list[str], capsys: pytest.CaptureFixture) -> None:
    assert main(argv, Plugins()) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"navq {argv[0]}: error: ") and "navq's ROS 2 package" in err and "`make setup`" in err
    assert argv[0] != "bench" or f"benchmark {argv[1]!r}" in err


def test_help_lists_the_ros_commands_even_when_missing(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(["--help"], Plugins())
    out = capsys.readouterr().out
    for name in ROS_COMMANDS:
        assert re.search(rf"^ +{name}\s+\(not available: comes with navq's ROS 2 package\)$", out, re.MULTILINE), out  # a long name wraps
    assert ROS_BENCHES == ("ros", "flood")


PLUGIN = '''
import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hello", help="say hello")
    p.add_argument("--name", default="world")
    p.set_defaults(func=lambda args: {"hello": args.name})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fake-n", type=int, default=1)


def run(args: argparse.Namespace) -> dict:
    return {"n": args.fake_n}
'''
ENTRY_POINTS = """
[navq.commands]
hello = navq_fake_plugin:register
demo = navq_fake_missing_module:register

[navq.benches]
fake = navq_fake_plugin
"""


@pytest.fixture()
def plugin_env(tmp_path: Path) -> dict[str, str]:
    """An installed package (a dist-info on PYTHONPATH) that registers a command, a benchmark and a broken ``demo``."""
    (tmp_path / "navq_fake_plugin.py").write_text(PLUGIN)
    dist = tmp_path / "navq_fake_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: navq-fake-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(ENTRY_POINTS)
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO)])}


def _navq(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "navq_core.cli", *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def test_commands_and_benches_come_from_entry_points(plugin_env: dict[str, str]) -> None:
    hello = _navq(plugin_env, "hello", "--name", "navq")
    assert hello.returncode == 0, hello.stderr
    assert json.loads(hello.stdout.strip().splitlines()[-1]) == {"hello": "navq"}
    bench = _navq(plugin_env, "bench", "fake", "--fake-n", "3")
    assert bench.returncode == 0, bench.stderr
    assert json.loads(bench.stdout.strip().splitlines()[-1]) == {"command": "bench", "fake": {"n": 3}}


def test_an_entry_point_that_does_not_load_is_reported(plugin_env: dict[str, str]) -> None:
    proc = _navq(plugin_env, "demo")
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("navq demo: error: this command did not load (ModuleNotFoundError: "
                                   "No module named 'navq_fake_missing_module'): run `make setup`")


def test_readme_command_table_names_every_option_of_each_command() -> None:
    """The README's command table and each command's --help name the same options (checked, not
    hand-synchronised): every option a parser has is in its row, and every option in a row exists."""
    import argparse

    from navq_core.cli import build_parser

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    start = text.index("| command | what it does |")
    rows = text[start:text.index("\n\n", start)].splitlines()[2:]
    subs = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    seen = set()
    for row in rows:
        cell = row.split(" | ")[0]
        name = re.match(r"\| `navq ([a-z-]+)", cell).group(1)
        seen.add(name)
        documented = set(re.findall(r"--[a-z][a-z0-9-]*", cell))
        options = {o for a in subs[name]._actions for o in a.option_strings if o.startswith("--")} - {"--help"}
        assert options == documented, (name, "not in README:", sorted(options - documented), "not in --help:", sorted(documented - options))
    assert seen == set(subs), sorted(set(subs) - seen)
