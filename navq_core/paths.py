"""Paths to files a user names, and to the files navq ships, from any working directory.

The shipped configs and checkpoints (``config/*.yaml``, ``checkpoints/*/``) install with
navq's ROS 2 package under its share directory; the defaults and the README write them as
they lie in a checkout, ``config/agent_reverie.yaml`` or ``checkpoints/reverie_text/qmodel.pt``.
:func:`resolve` returns a path unchanged when it exists (relative to the working
directory, as always); a relative path under ``config/`` or ``checkpoints/`` that does not
exist there is looked up among the installed files instead, and a ``package://PKG/REL``
URI (the ROS resource URI the nodes' parameters use) is resolved as the nodes do.

navq_core never imports ROS: the package that installs the files registers both lookups in
the ``navq.resolvers`` entry-point group (``shipped``: ``f(relative) -> Path | None``;
``package``: ``f(uri) -> Path``). Without it installed, paths are used as given.

Example::

    resolve("config/agent_reverie.yaml")  # ./config/agent_reverie.yaml in a checkout, else the installed copy
    resolve("runs/q/best.pt")             # Path("runs/q/best.pt"), relative to the cwd
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from pathlib import Path

from navq_core.errors import NavqInputError

RESOLVER_GROUP = "navq.resolvers"
SCHEME = "package"  # package://PKG/REL, the ROS resource URI
SHIPPED = "shipped"  # the lookup of an installed config/ or checkpoints/ file
SHIPPED_DIRS = ("config", "checkpoints")  # the checkout's folders that install (setup.py data_files)

log = logging.getLogger(__name__)


@functools.cache
def _resolver(name: str) -> Callable | None:
    """The first installed resolver called ``name`` (None when no installed package registers one)."""
    from importlib.metadata import entry_points

    for ep in entry_points(group=RESOLVER_GROUP):
        if ep.name == name:
            try:
                return ep.load()
            except (ImportError, AttributeError) as err:  # stale metadata of an older install
                raise NavqInputError(f"the {name!r} path resolver {ep.value} did not load ({type(err).__name__}: {err}): "
                                     "run `make setup`", RESOLVER_GROUP) from err
    return None


def is_uri(path: str | Path) -> bool:
    """Whether ``path`` is a ``package://`` URI ("package:/" too: a Path collapses the "//")."""
    return str(path).startswith(f"{SCHEME}:/")


def relative_hint(path: str | Path) -> str:
    """For a "not found" error: where a relative path was looked for ("" for an absolute one)."""
    return "" if Path(path).is_absolute() else f" (a relative path: resolved against the current directory, {Path.cwd()})"


def resolve(path: str | Path) -> Path:
    """The file ``path`` names (see the module docstring); a path found nowhere comes back
    unchanged, for the caller's error to name it.

    Raises:
        NavqInputError: a ``package://`` URI and no installed resolver, or the resolver's own
            error (an unknown package, a file its share directory lacks).
    """
    if is_uri(path):
        resolver = _resolver(SCHEME)
        if resolver is None:
            raise NavqInputError(f"{SCHEME}:// paths need navq's ROS 2 package installed in this Python "
                                 "(it registers their resolver): run `make setup`, or give a file path", str(path))
        return Path(resolver(str(path)))
    given = Path(path)
    if given.exists() or given.is_absolute() or not given.parts or given.parts[0] not in SHIPPED_DIRS:
        return given
    shipped = _resolver(SHIPPED)
    found = shipped(given.as_posix()) if shipped is not None else None
    if found is None:
        return given
    log.info("%s is not in %s: using the installed %s", given, Path.cwd(), found)
    return Path(found)


__all__ = ["RESOLVER_GROUP", "SCHEME", "SHIPPED", "SHIPPED_DIRS", "is_uri", "resolve"]
