"""navq_core.paths: user paths unchanged, shipped config/ and checkpoints/ files found from anywhere,
package:// URIs through the installed resolver (both resolvers replaced here by small fakes)."""

from __future__ import annotations

from pathlib import Path

import pytest

from navq_core import paths
from navq_core.config import load_config
from navq_core.errors import NavqInputError
from navq_core.train.stage1 import Stage1Config


@pytest.fixture()
def installed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An 'installed' tree with config/q.yaml; the working directory an empty other folder."""
    share = tmp_path / "share"
    (share / "config").mkdir(parents=True)
    (share / "config" / "q.yaml").write_text("iters: 7\n")
    fakes = {paths.SHIPPED: lambda rel: (share / rel) if (share / rel).exists() else None,
             paths.SCHEME: lambda uri: share / uri.split("/", 3)[3]}
    monkeypatch.setattr(paths, "_resolver", fakes.get)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return share


def test_an_existing_or_other_path_is_used_as_given(installed: Path) -> None:
    Path("config").mkdir()
    Path("config/q.yaml").write_text("iters: 3\n")  # the user's own file wins over the installed one
    assert paths.resolve("config/q.yaml") == Path("config/q.yaml")
    assert load_config(Stage1Config, "config/q.yaml").iters == 3
    for p in ("runs/best.pt", "/abs/config/q.yaml", "q.yaml", "config/missing.yaml"):
        assert paths.resolve(p) == Path(p)  # not shipped: unchanged, for the caller's error to name


def test_a_shipped_path_missing_here_is_the_installed_copy(installed: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level("INFO", logger=paths.__name__):
        assert paths.resolve("config/q.yaml") == installed / "config" / "q.yaml"
    assert "using the installed" in caplog.text
    assert load_config(Stage1Config, "config/q.yaml").iters == 7


def test_package_uris(installed: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert paths.resolve("package://pkg/config/q.yaml") == installed / "config" / "q.yaml"
    assert paths.is_uri(Path("package://pkg/config/q.yaml")) and not paths.is_uri("config/q.yaml")
    monkeypatch.setattr(paths, "_resolver", lambda name: None)  # nothing installed registers a resolver
    with pytest.raises(NavqInputError, match=r"package://pkg/a.pt: package:// paths need navq's ROS 2 package"):
        paths.resolve("package://pkg/a.pt")
    assert paths.resolve("config/q.yaml") == Path("config/q.yaml")  # no installed copies: as given
