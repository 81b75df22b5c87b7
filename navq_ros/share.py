"""``package://`` paths: files a ROS package installs, found from any working directory.

The shipped checkpoints, the params file and the launch files install to
``<prefix>/share/navq_ros/`` (setup.py's data_files, for ``pip install .`` and colcon
alike). Every default that names one of them is written as a ROS resource URI,
``package://navq_ros/checkpoints/synthetic/navq.pt``, and :func:`resolve` turns it into
the file under the package's share directory; any other path is left as it is (relative
to the caller's working directory). The nodes and commands call it where they open files;
navq_core reaches :func:`resolve` and :func:`shipped` through the ``navq.resolvers`` entry
points (navq_core.paths), so ``navq eval --checkpoint checkpoints/reverie_text/navq.pt`` and
``navq train agent --config config/agent_reverie.yaml`` find the installed files too.

Which share directory: the one of the navq_ros that is running. Imported from a source
checkout (``python -m navq_ros...`` with the repository on PYTHONPATH, as the tests do),
that is the checkout itself, whose ``config/``, ``launch/`` and ``checkpoints/`` are what
installs; otherwise the ament index's (``get_package_share_directory``: the sourced
workspace on ``AMENT_PREFIX_PATH``), and last this interpreter's prefix (the venv built
from PyPI wheels is its own ROS prefix and nothing sources a setup script there).

Example::

    resolve("package://navq_ros/checkpoints/synthetic/navq.pt")  # .../share/navq_ros/checkpoints/synthetic/navq.pt
    resolve("my/agent.pt")                                        # Path("my/agent.pt"), relative to the cwd
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from navq_core.errors import NavqInputError

SCHEME = "package://"
PACKAGE = "navq_ros"
MARKERS = Path("share") / "ament_index" / "resource_index" / "packages"  # under a prefix: one file per package


def _source_checkout() -> Path | None:
    """The repository root when navq_ros is imported from a source checkout (its package.xml beside it)."""
    root = Path(__file__).resolve().parents[1]
    manifest = root / "package.xml"
    if manifest.is_file() and f"<name>{PACKAGE}</name>" in manifest.read_text(errors="replace"):
        return root
    return None


def share_directory(package: str) -> Path:
    """The share directory of ``package`` (navq_ros: the running copy's; see the module docstring).

    Raises:
        NavqInputError: no ament prefix (AMENT_PREFIX_PATH, then this interpreter's) has the package.
    """
    if package == PACKAGE and (checkout := _source_checkout()) is not None:
        return checkout
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        return Path(get_package_share_directory(package))
    except (PackageNotFoundError, OSError):  # OSError: AMENT_PREFIX_PATH unset
        pass
    if (Path(sys.prefix) / MARKERS / package).is_file():
        return Path(sys.prefix) / "share" / package
    searched = os.environ.get("AMENT_PREFIX_PATH") or "unset"
    raise NavqInputError(f"package {package!r} is not installed in any ament prefix (AMENT_PREFIX_PATH: {searched}; "
                         f"nor in {sys.prefix}): source your workspace's install/setup.bash, or install navq (make setup)")


def resolve(path: str | Path) -> Path:
    """The file that ``path`` names: ``package://PKG/REL`` under PKG's share directory, else ``path`` unchanged.

    Raises:
        NavqInputError: a malformed ``package://`` URI, an unknown package, or a file its share directory lacks.
    """
    text = str(path)
    if not text.startswith("package:/"):
        return Path(path)
    # "package:/" too: a Path (an argparse type=Path) collapses the URI's "//"
    package, _, relative = text[len("package:"):].lstrip("/").partition("/")
    if not package or not relative.strip("/"):
        raise NavqInputError(f"expected {SCHEME}<package>/<path>", text)
    share = share_directory(package)
    full = share / relative
    if not full.exists():
        raise NavqInputError(f"not installed: {package}'s share directory {share} has no {relative} "
                             "(reinstall the package: make setup, or colcon build)", text)
    return full


def shipped(relative: str) -> Path | None:
    """navq_core.paths' ``shipped`` lookup: navq_ros's installed copy of ``relative`` (a
    checkout path such as ``config/agent_reverie.yaml``), None if it has none."""
    try:
        full = share_directory(PACKAGE) / relative
    except NavqInputError:
        return None
    return full if full.exists() else None


__all__ = ["PACKAGE", "SCHEME", "resolve", "share_directory", "shipped"]
