"""Who may talk to whom: the node names that messages carry and the nodes check.

An episode source (sim_node, map_bridge_node) stamps its fully-qualified node name on each
``Instruction.source``; agent_node stamps its own on each ``Decision.source``. agent_node takes
episodes only from its ``episode_sources``, sim_node and map_bridge_node take decisions only from
their ``decision_source``. A name is relative to the checking node's namespace (``sim_node``
from ``/robot1/agent_node`` is ``/robot1/sim_node``) or absolute; ``*`` takes any.

This stops accidents (a second system on the same domain and namespace with other node names,
a stray ``ros2 topic pub``), not a deliberate attacker, who can write any name: that needs DDS
Security, which the ROS wheels' Fast DDS is built without (README, "Running beside other systems").
rclpy on Jazzy hands a subscription no publisher id, so the name travels in the message.
"""

from __future__ import annotations

import re

from navq_ros.params import Param

ANY_SOURCE = "*"
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def check_source_name(name: str) -> str:
    """Why ``name`` is not a node name (relative or absolute) or ``*`` ("" when it is)."""
    if name == ANY_SOURCE:
        return ""
    tokens = name[1:].split("/") if name.startswith("/") else name.split("/")
    if not name or not all(_TOKEN.fullmatch(t) for t in tokens):
        return f"{name!r} is not a node name (e.g. sim_node or /robot1/sim_node) or {ANY_SOURCE}"
    return ""


def check_source_names(names: tuple[str, ...]) -> str:
    """:func:`check_source_name` of each of ``names`` (at least one)."""
    if not names:
        return "name at least one node (or *)"
    return next((why for why in map(check_source_name, names) if why), "")


def qualify(name: str, namespace: str) -> str:
    """``name`` resolved against ``namespace`` (``/`` for the root)."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


def from_source(stamped: str, expected: str | tuple[str, ...], namespace: str) -> bool:
    """Whether a message stamped ``stamped`` (a fully-qualified name) comes from ``expected`` (one name, or any of several)."""
    names = (expected,) if isinstance(expected, str) else expected
    return any(name == ANY_SOURCE or stamped == qualify(name, namespace) for name in names)


DECISION_SOURCE = Param(  # sim_node's and map_bridge_node's parameter
    "decision_source", "agent_node", "the node whose decisions drive the episode (Decision.source: a name relative to this "
    "node's namespace, or absolute); decisions from any other are refused before anything else (counted, logged "
    "throttled), so they never end an episode or become goals; * takes any", check=check_source_name)

__all__ = ["ANY_SOURCE", "DECISION_SOURCE", "check_source_name", "check_source_names", "from_source", "qualify"]
