"""navq_ros.share: ``package://`` paths through the ament index; every other path unchanged."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip("ament_index_python", reason="ament_index_python is not installed (run `make setup`)")

from navq_core.errors import NavqInputError  # noqa: E402
from navq_ros import share  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture()
def prefix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An ament prefix with one package, navq_test_pkg, that installs data/x.txt; first on AMENT_PREFIX_PATH."""
    (tmp_path / share.MARKERS).mkdir(parents=True)
    (tmp_path / share.MARKERS / "navq_test_pkg").write_text("")
    (tmp_path / "share" / "navq_test_pkg" / "data").mkdir(parents=True)
    (tmp_path / "share" / "navq_test_pkg" / "data" / "x.txt").write_text("x")
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path}:{sys.prefix}")
    return tmp_path


def test_package_uri_resolves_in_the_share_directory(prefix: Path) -> None:
    assert share.resolve("package://navq_test_pkg/data/x.txt") == prefix / "share" / "navq_test_pkg" / "data" / "x.txt"
    # argparse's type=Path collapses the "//"; that form resolves the same
    assert share.resolve(Path("package://navq_test_pkg/data/x.txt")) == prefix / "share" / "navq_test_pkg" / "data" / "x.txt"


def test_other_paths_are_unchanged(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert share.resolve("checkpoints/synthetic/navq.pt") == Path("checkpoints/synthetic/navq.pt")  # the caller's cwd
    assert share.resolve(Path("/abs/a.pt")) == Path("/abs/a.pt")


def test_clear_errors(prefix: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(NavqInputError, match=r"package://navq_test_pkg/data/missing.pt: not installed: .*has no data/missing.pt"):
        share.resolve("package://navq_test_pkg/data/missing.pt")
    with pytest.raises(NavqInputError, match=r"package 'no_such_pkg' is not installed in any ament prefix"):
        share.resolve("package://no_such_pkg/a.pt")
    with pytest.raises(NavqInputError, match=r"expected package://<package>/<path>"):
        share.resolve("package://navq_test_pkg")
    monkeypatch.delenv("AMENT_PREFIX_PATH")  # nothing sourced: this interpreter's prefix, then the error
    with pytest.raises(NavqInputError, match=r"AMENT_PREFIX_PATH: unset"):
        share.resolve("package://navq_test_pkg/data/x.txt")


def test_navq_ros_from_this_checkout_resolves_in_the_checkout() -> None:
    """The tests import navq_ros from the repository: its files are the ones that install."""
    assert share.resolve("package://navq_ros/checkpoints/synthetic/navq.pt") == REPO / "checkpoints" / "synthetic" / "navq.pt"
    assert share.resolve("package://navq_ros/config/navq.yaml") == REPO / "config" / "navq.yaml"
