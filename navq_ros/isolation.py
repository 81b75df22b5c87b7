"""Runs that cannot hear each other: a DDS domain of their own, discovery on this machine only.

``navq demo``, ``navq soak``, ``navq bench ros`` and ``navq robot-demo`` bring up nodes for
themselves. Left on the user's default domain with the package's topic names they would meet
every other ROS 2 system on the network (and two demos on one machine would answer each
other's episodes). So by default :func:`isolated` gives the run, before ``rclpy.init``:

- ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: nothing off this machine discovers its nodes;
- ``ROS_DOMAIN_ID`` = a domain that no other navq run here holds (a lock file per id, held for
  the run's life) and that no other DDS participant here uses (its RTPS unicast ports are free).

The nodes it starts inherit both (they are its child processes). ``--domain-id N`` picks the
domain; ``--network`` keeps the user's own discovery range (and domain, unless ``--domain-id``),
e.g. to watch a demo from RViz on another machine.

This is isolation, not security: the ROS wheels' Fast DDS has no DDS Security (README,
"Running beside other systems").
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import socket
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from navq_core.errors import NavqInputError

DOMAIN_ENV = "ROS_DOMAIN_ID"
RANGE_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
LOCALHOST = "LOCALHOST"
# Domains a run may take: 0 is everybody's default; above 101 the RTPS ports (7400 + 250 * id)
# run into Linux's ephemeral port range (32768-60999), where DDS itself advises against.
DOMAIN_IDS = range(1, 102)
MAX_DOMAIN_ID = 232  # the last id whose RTPS ports fit in 16 bits
RTPS_PORT_BASE, RTPS_DOMAIN_GAIN = 7400, 250  # RTPS well-known ports: PB + DG * domain + offset
RTPS_UNICAST_OFFSET, RTPS_PARTICIPANT_GAIN = 10, 2  # d1 and PG: participant k listens on PB + DG*d + 10 + 2k
PROBED_PARTICIPANTS = 4  # a domain with any of its first participants' ports taken is in use here
LOCK_DIR = Path(tempfile.gettempdir()) / "navq-domains"


@dataclass(frozen=True)
class Isolation:
    """What a run's nodes see of the network."""

    domain_id: int
    localhost: bool  # discovery stays on this machine

    def describe(self) -> str:
        where = "this machine only" if self.localhost else "the network (the user's discovery range)"
        return f"ROS domain {self.domain_id}, discovery on {where}"

    def as_dict(self) -> dict:
        return {"ros_domain_id": self.domain_id, "discovery": "localhost" if self.localhost else "network"}


def rtps_ports(domain_id: int, participants: int = PROBED_PARTICIPANTS) -> list[int]:
    """The metatraffic unicast ports of a domain's first ``participants`` participants on one host."""
    base = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain_id + RTPS_UNICAST_OFFSET
    return [base + RTPS_PARTICIPANT_GAIN * k for k in range(participants)]


def port_taken(port: int) -> bool:
    """Whether a UDP socket on this host holds ``port``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError as e:
            return e.errno == errno.EADDRINUSE
    return False


def _lock(domain_id: int):
    """An open, exclusively flock-ed lock file for ``domain_id``, or None when another run holds it."""
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    handle = open(LOCK_DIR / f"{domain_id}.lock", "w")  # noqa: SIM115 (held for the run's life)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle


def claim_free_domain(start: int | None = None):
    """(domain id, its held lock file) of a domain free on this machine, searched from ``start``
    (default: spread by this process's id, so runs started together rarely race for one)."""
    ids = list(DOMAIN_IDS)
    first = (os.getpid() if start is None else start) % len(ids)
    for domain_id in ids[first:] + ids[:first]:
        if any(port_taken(p) for p in rtps_ports(domain_id)):
            continue
        handle = _lock(domain_id)
        if handle is not None:
            return domain_id, handle
    raise NavqInputError(f"no free ROS domain among {DOMAIN_IDS.start}-{DOMAIN_IDS.stop - 1} on this machine", "--domain-id")


@contextlib.contextmanager
def isolated(domain_id: int | None = None, network: bool = False) -> Iterator[Isolation]:
    """Set this process's (and so its children's) DDS domain and discovery range for the run;
    restore the environment afterwards. Enter it before ``rclpy.init``.

    Raises:
        NavqInputError: ``domain_id`` outside 0-232, or no free domain.
    """
    if domain_id is not None and not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise NavqInputError(f"must lie in [0, {MAX_DOMAIN_ID}], got {domain_id}", "--domain-id")
    saved = {k: os.environ.get(k) for k in (DOMAIN_ENV, RANGE_ENV)}
    handle = None
    try:
        if domain_id is None and not network:
            domain_id, handle = claim_free_domain()
        elif domain_id is None:
            domain_id = int(os.environ.get(DOMAIN_ENV) or 0)
        os.environ[DOMAIN_ENV] = str(domain_id)
        if not network:
            os.environ[RANGE_ENV] = LOCALHOST
        yield Isolation(domain_id, localhost=os.environ.get(RANGE_ENV) == LOCALHOST)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        if handle is not None:
            handle.close()


NAMESPACE_TOKEN = re.compile(r"[A-Za-z][A-Za-z0-9_]*")  # rcl's rule for one token of a name


def normalize_namespace(namespace: str) -> str:
    """``robot1`` or ``/lab/robot1`` as an absolute ROS namespace ("" stays the root).

    Raises:
        NavqInputError: not a valid namespace (tokens of letters, digits and _, each starting with a letter).
    """
    tokens = namespace.strip().strip("/").split("/") if namespace.strip("/ ") else []
    bad = [t for t in tokens if not NAMESPACE_TOKEN.fullmatch(t)]
    if bad:
        raise NavqInputError(f"{namespace!r} is not a ROS namespace (bad part {bad[0]!r}: letters, digits and _, "
                             "starting with a letter)", "--namespace")
    return "/" + "/".join(tokens) if tokens else ""


def add_arguments(parser) -> None:
    """``--domain-id`` and ``--network`` for a command that brings up its own nodes."""
    parser.add_argument("--domain-id", type=int, default=None, metavar="N",
                        help="ROS domain of this run's nodes (default: a free one on this machine, printed)")
    parser.add_argument("--network", action="store_true",
                        help="let DDS discovery reach the network (default: this machine only, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)")


__all__ = ["Isolation", "add_arguments", "claim_free_domain", "isolated", "normalize_namespace", "port_taken", "rtps_ports"]
