"""The navq commands that run ROS 2: ``demo``, ``robot-demo``, ``launch``, ``soak``, ``start-episode``,
``navq bench ros`` and ``navq bench flood``.

navq_core's CLI finds them through the ``navq.commands`` / ``navq.benches`` entry points
(:mod:`navq_ros.entry_points`); ``python -m navq_ros.cli`` adds them without the installed
metadata. Importing these modules imports no rclpy, so ``navq --help`` stays fast: each
``run`` imports the ROS side when it runs.
"""

from __future__ import annotations

import importlib.util
import sys

from navq_core.errors import CommandInterrupted, NavqInputError

ROS_MODULES = ("rclpy", "navq_msgs")  # what every ROS command needs in this Python


def require_ros() -> None:
    """A one-line error (exit 2) instead of a traceback where rclpy or navq_msgs cannot be imported."""
    missing = [m for m in ROS_MODULES if importlib.util.find_spec(m) is None]
    if missing:
        raise NavqInputError(f"needs {' and '.join(missing)}, which this Python cannot import: run `make setup` "
                             "(ROS 2 Jazzy's Python packages and navq_msgs, built into the venv)")


def run_isolated(command: str, args, work):
    """``work(tags)`` (a command's summary dict) inside :func:`navq_ros.isolation.isolated` as
    ``args`` asks (``--domain-id`` / ``--network``); the domain is printed first, and ``tags``
    (``ros_domain_id``, ``discovery``) join the summary (``work`` puts them in its --metrics file too)."""
    from navq_ros.isolation import isolated

    with isolated(args.domain_id, args.network) as iso:
        print(f"navq {command}: {iso.describe()}", file=sys.stderr, flush=True)
        try:
            summary = work(iso.as_dict())
        except CommandInterrupted as e:
            e.summary.update(iso.as_dict())
            raise
    return {**summary, **iso.as_dict()}
