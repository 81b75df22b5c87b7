"""navq's whole command line from this package: navq_core's CLI with navq_ros's commands.

The installed ``navq`` (``navq_core.cli:entry``) finds the ROS commands through the entry
points setup.py writes from :mod:`navq_ros.entry_points`. This module loads the same table
itself, so a source checkout runs them even where the installed metadata is older or
absent (the tests do)::

    python -m navq_ros.cli demo --episodes 4
    python -m navq_ros.cli bench ros --ros-episodes 2

Importing it imports no rclpy: the commands import ROS when they run.
"""

from __future__ import annotations

import pkgutil
from collections.abc import Sequence

from navq_core import cli
from navq_ros.entry_points import BENCHES, COMMANDS


def plugins() -> cli.Plugins:
    """navq_ros's commands and benchmarks, loaded from the table (not from installed metadata)."""
    return cli.Plugins(commands={name: pkgutil.resolve_name(target) for name, target in COMMANDS.items()},
                       benches={name: pkgutil.resolve_name(target) for name, target in BENCHES.items()})


def main(argv: Sequence[str] | None = None) -> int:
    return cli.main(argv, plugins())


if __name__ == "__main__":
    cli.entry(plugins=plugins())  # the installed navq's exit, bounded as there
