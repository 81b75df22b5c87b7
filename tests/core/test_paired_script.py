"""scripts/paired.py: paired differences with episode and item-clustered standard errors."""

from __future__ import annotations

import importlib.util
import json
import math
import statistics
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("paired", REPO / "scripts" / "paired.py")  # scripts/: no package
paired = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(paired)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-100, 100), min_size=2, max_size=30))
def test_singleton_clusters_give_the_sample_standard_error(xs) -> None:
    values = {f"{k}_1_0": x for k, x in enumerate(xs)}  # one instruction per item
    mean, se = paired.mean_se(values)
    _, clustered = paired.mean_se(values, paired.item_of)
    assert mean == pytest.approx(statistics.fmean(xs), abs=1e-9)
    assert se == pytest.approx(statistics.stdev(xs) / math.sqrt(len(xs)), abs=1e-9)
    assert clustered == pytest.approx(se, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-100, 100), min_size=2, max_size=20), st.integers(2, 4))
def test_copies_within_an_item_widen_only_the_clustered_error(xs, copies) -> None:
    """k identical instructions per item: the item-clustered SE is the items' own (brute force:
    cluster sums of deviations), the per-episode one shrinks as if there were k x more data."""
    values = {f"{k}_7_{j}": x for k, x in enumerate(xs) for j in range(copies)}
    _, clustered = paired.mean_se(values, paired.item_of)
    n, m, g = len(values), statistics.fmean(xs), len(xs)
    brute = math.sqrt(g / (g - 1) * sum((copies * (x - m)) ** 2 for x in xs)) / n
    assert clustered == pytest.approx(brute, abs=1e-9)
    if statistics.pstdev(xs) > 1e-6:
        assert clustered > paired.mean_se(values)[1]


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
