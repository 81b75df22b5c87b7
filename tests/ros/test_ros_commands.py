"""navq_ros's commands in navq's CLI: the entry-point table, and what happens without ROS (no ROS graph here)."""

from __future__ import annotations

import argparse
import pkgutil

import pytest

import navq_ros.bench
import navq_ros.commands
import navq_ros.share
from navq_core import cli, paths
from navq_ros import entry_points
from navq_ros.commands import bench as bench_command
from navq_ros.cli import main, plugins


def test_the_table_provides_what_the_core_expects() -> None:
    assert (entry_points.COMMAND_GROUP, entry_points.BENCH_GROUP) == (cli.COMMAND_GROUP, cli.BENCH_GROUP)
    assert set(entry_points.COMMANDS) == set(cli.ROS_COMMANDS)
    assert set(entry_points.BENCHES) == set(cli.ROS_BENCHES)
    assert set(entry_points.BRINGUP) | set(entry_points.ROBOT_NODES) == set(entry_points.NODES)
    assert entry_points.RESOLVER_GROUP == paths.RESOLVER_GROUP and set(entry_points.RESOLVERS) == {paths.SCHEME, paths.SHIPPED}
    assert pkgutil.resolve_name(entry_points.RESOLVERS[paths.SCHEME]) is navq_ros.share.resolve
    assert pkgutil.resolve_name(entry_points.RESOLVERS[paths.SHIPPED]) is navq_ros.share.shipped


def test_every_command_of_the_table_registers_under_its_name() -> None:
    sub = argparse.ArgumentParser().add_subparsers()
    for name, target in entry_points.COMMANDS.items():
        pkgutil.resolve_name(target)(sub)
        assert name in sub.choices, (name, target)
    for target in entry_points.BENCHES.values():
        module = pkgutil.resolve_name(target)
        assert callable(module.add_arguments) and callable(module.run)


def test_bench_ros_and_flood_defaults_are_the_benchmarks() -> None:
    import navq_ros.flood

    assert bench_command.DEFAULT_EPISODES == navq_ros.bench.DEFAULT_EPISODES
    assert bench_command.FLOOD_EPISODES == navq_ros.flood.DEFAULT_EPISODES
    assert bench_command.FLOOD_MESSAGES == navq_ros.flood.FLOOD_MESSAGES


def test_the_parser_has_the_ros_commands_and_options() -> None:
    parser = cli.build_parser(plugins())
    args = parser.parse_args(["bench", "ros", "--ros-episodes", "2"])
    assert args.which == ["ros"] and args.ros_episodes == 2
    assert parser.parse_args(["launch"]).nodes == list(entry_points.BRINGUP)


@pytest.mark.parametrize("argv", [["demo", "--episodes", "1"], ["robot-demo"], ["launch"], ["soak"], ["bench", "ros"], ["bench", "flood"]])
def test_without_rclpy_a_ros_command_says_so(argv: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setattr(navq_ros.commands, "ROS_MODULES", ("navq_no_such_module",))
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "navq_no_such_module" in err and "`make setup`" in err, err
