"""navq: the command line.

Examples::

    navq qgt --connectivity-dir ../shared/data/reverie/connectivity --features random:512 --out /tmp/q.npz
    navq score --data-dir ../shared/data/reverie --split val_seen --preds preds.json
    navq synth --seed 3 --describe --png /tmp/house3.png
    navq bench qgt

Every command prints a one-line JSON summary as its last line. Bad input (a malformed
file, unknown ids, NaN features) is reported as one line on stderr with exit code 2.
demo, robot-demo, launch, soak, start-episode, bench ros and bench flood come with navq's ROS 2 package
(entry points navq.commands and navq.benches).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from navq_core.errors import NavqInputError

if TYPE_CHECKING:
    from navq_core.commands.bench import Bench

EXIT_BAD_INPUT = 2  # the conventional "usage / bad input" status (argparse uses it too)
EXIT_INTERRUPTED = 130  # 128 + SIGINT: the shell's status for a command that Ctrl-C ended

# Commands and benchmarks from outside the core, found through these entry-point groups
# (the pattern of ros2cli's ``ros2cli.command``): ``name = module:register`` adds the
# command ``name`` (``register(subparsers)``, like navq_core.commands); ``name = module``
# adds ``navq bench name`` (a module, or ``module:object``, with ``add_arguments(parser)`` and ``run(args) -> dict``).
COMMAND_GROUP = "navq.commands"
BENCH_GROUP = "navq.benches"
# What navq's ROS 2 package provides through them: only the names, for the help listing
# and the message when it is missing (the core never imports ROS).
ROS_COMMANDS = ("demo", "robot-demo", "launch", "soak", "start-episode")
ROS_BENCHES = ("ros", "flood")
NOT_INSTALLED = "comes with navq's ROS 2 package, which is not installed in this Python: run `make setup`"

Register = Callable[[argparse._SubParsersAction], None]


@dataclass(frozen=True)
class Plugins:
    """Commands and benchmarks from outside navq_core, by name, and the ones that failed to load."""

    commands: Mapping[str, Register] = field(default_factory=dict)
    benches: Mapping[str, Bench] = field(default_factory=dict)
    broken: Mapping[str, str] = field(default_factory=dict)  # "demo" / "bench ros" -> why its entry point did not load


def discover_plugins() -> Plugins:
    """The plugins that installed packages register in COMMAND_GROUP and BENCH_GROUP."""
    from importlib.metadata import entry_points  # 20 ms, only when a parser is built

    found: dict[str, dict[str, object]] = {COMMAND_GROUP: {}, BENCH_GROUP: {}}
    broken: dict[str, str] = {}
    for group, into in found.items():
        seen: set[str] = set()
        for ep in entry_points(group=group):
            if ep.name in seen:  # the same name registered twice on sys.path: the first one wins, as for imports
                continue
            seen.add(ep.name)
            try:
                into[ep.name] = ep.load()
            except (ImportError, AttributeError) as err:  # stale metadata of an older install, a missing dependency
                broken[ep.name if group == COMMAND_GROUP else f"bench {ep.name}"] = f"{type(err).__name__}: {err}"
    return Plugins(found[COMMAND_GROUP], found[BENCH_GROUP], broken)


def missing_reason(name: str, plugins: Plugins) -> str:
    """Why the plugin command or benchmark ``name`` (e.g. "demo", "bench ros") is not there."""
    if name in plugins.broken:
        return f"did not load ({plugins.broken[name]}): run `make setup`"
    return NOT_INSTALLED


def _register_missing(sub: argparse._SubParsersAction, name: str, plugins: Plugins) -> None:
    """A placeholder for a plugin command that is not installed: listed in --help, one-line error when run."""
    reason = missing_reason(name, plugins)
    # No option prefix (NUL never occurs in argv), so whatever options follow are taken as
    # plain arguments and the placeholder, not argparse, reports the problem.
    p = sub.add_parser(name, help="(not available: comes with navq's ROS 2 package)", add_help=False, prefix_chars="\0")
    p.add_argument("args", nargs="*")

    def run(args: argparse.Namespace) -> None:
        raise NavqInputError(f"this command {reason}")

    p.set_defaults(func=run)


def build_parser(plugins: Plugins | None = None) -> argparse.ArgumentParser:
    """The parser of every command; ``plugins`` defaults to those the installed packages register."""
    from navq_core.commands import COMMANDS, bench

    plugins = discover_plugins() if plugins is None else plugins
    parser = argparse.ArgumentParser(prog="navq", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in ROS_COMMANDS:  # navq's main job first, as `make demo` runs it
        if name in plugins.commands:
            plugins.commands[name](sub)
        else:
            _register_missing(sub, name, plugins)
    for register in COMMANDS:
        register(sub)
    bench.register(sub, plugins.benches, {name: missing_reason(f"bench {name}", plugins) for name in ROS_BENCHES if name not in plugins.benches})
    for name, register in plugins.commands.items():
        if name not in ROS_COMMANDS:
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None, plugins: Plugins | None = None) -> int:
    parser = build_parser(plugins)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        summary = args.func(args)
    except NavqInputError as err:
        print(f"navq {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as stop:  # CommandInterrupted carries what the command finished
        print(f"navq {args.command}: interrupted", file=sys.stderr)
        partial = getattr(stop, "summary", None) or {"command": args.command}
        print(json.dumps({**partial, "interrupted": True}, sort_keys=True))
        return EXIT_INTERRUPTED
    if summary is not None:
        print(json.dumps(summary, sort_keys=True))
    return 0


def entry(argv: Sequence[str] | None = None, plugins: Plugins | None = None) -> None:
    """The ``navq`` executable: :func:`main`, then its status as the process's.

    A command that used ROS 2 (rclpy imported) has its process exit bounded
    (:func:`navq_core.exit_bound.bound_exit`): the interpreter's exit after it can hang in the
    middleware while the last rclpy handles are collected, as a node's can (the ROS package's
    shutdown module). Then faulthandler prints the stacks and the process leaves with the
    command's status ``EXIT_TIMEOUT_S`` later, instead of never. In-process callers use :func:`main`.
    """
    code = main(argv, plugins)
    if "rclpy" in sys.modules:
        from navq_core.exit_bound import bound_exit

        bound_exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
