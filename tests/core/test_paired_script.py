"""scripts/paired.py: paired differences of two per-episode files, by floor."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("paired", REPO / "scripts" / "paired.py")  # scripts/: no package
paired = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(paired)


def test_the_cli_reports_each_floor_slice(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rows = lambda succ: [{"instr_id": f"{k}_1_{j}", "success": s, "spl": 0.5 * s, "rgs": s, "goal_floor": k % 2}  # noqa: E731
                         for k, s in enumerate(succ) for j in range(2)]
    (tmp_path / "a.json").write_text(json.dumps(rows([1, 1, 0, 1])))
    (tmp_path / "b.json").write_text(json.dumps(rows([0, 1, 0, 0])))
    assert paired.main([str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--by-floor"]) == 0
    out = capsys.readouterr().out
    assert "all shared episodes: 8 episodes, 4 items" in out and "SR   75.0 vs  25.0:" in out
    assert "same floor: 4 episodes, 2 items" in out and "other floor: 4 episodes, 2 items" in out
    with pytest.raises(SystemExit, match="share no episode"):
        (tmp_path / "c.json").write_text(json.dumps([{"instr_id": "x_1_0", "success": 1, "spl": 1, "rgs": 1}]))
        paired.main([str(tmp_path / "a.json"), str(tmp_path / "c.json")])
