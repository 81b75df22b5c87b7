"""`make setup` refuses a disk that cannot hold the venv before pip starts, in one line naming the place."""

from __future__ import annotations

import importlib.util
import shutil
from collections import namedtuple
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("check_disk", REPO / "scripts" / "check_disk.py")
check_disk = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(check_disk)
Usage = namedtuple("Usage", "total used free")


def _with_free(monkeypatch: pytest.MonkeyPatch, gib: float) -> None:
    monkeypatch.setattr(shutil, "disk_usage", lambda _path: Usage(0, 0, int(gib * check_disk.GIB)))


def test_a_fresh_venv_needs_room_for_all_packages(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    venv = tmp_path / ".venv"  # not made yet: a fresh clone's first `make`
    _with_free(monkeypatch, check_disk.FRESH_VENV_GIB - 0.5)
    assert check_disk.main(str(venv)) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(venv) in err and "GiB free" in err, err
    _with_free(monkeypatch, check_disk.FRESH_VENV_GIB + 0.5)
    assert check_disk.main(str(venv)) == 0


def test_a_venv_with_torch_only_tops_up(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    torch = tmp_path / ".venv" / "lib" / "python3.11" / "site-packages" / "torch"
    torch.mkdir(parents=True)
    (torch / "__init__.py").write_text("")
    _with_free(monkeypatch, check_disk.TOP_UP_GIB + 0.5)
    assert check_disk.main(str(tmp_path / ".venv")) == 0
    _with_free(monkeypatch, check_disk.TOP_UP_GIB - 0.5)
    assert check_disk.main(str(tmp_path / ".venv")) == 1
