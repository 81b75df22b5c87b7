"""navq_core.eval.stats: standard errors over episodes and clustered by instruction item."""

from __future__ import annotations

import math
import statistics

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navq_core.eval.stats import item_of, mean_se


def test_item_of_drops_the_instruction_index() -> None:
    assert item_of("4182_163_2") == "4182_163" and item_of("synth100000_1_0") == "synth100000_1"
    with pytest.raises(ValueError, match="no values"):
        mean_se({})


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-100, 100), min_size=2, max_size=30))
def test_singleton_clusters_give_the_sample_standard_error(xs) -> None:
    values = {f"{k}_1_0": x for k, x in enumerate(xs)}  # one instruction per item
    mean, se = mean_se(values)
    _, clustered = mean_se(values, item_of)
    assert mean == pytest.approx(statistics.fmean(xs), abs=1e-9)
    assert se == pytest.approx(statistics.stdev(xs) / math.sqrt(len(xs)), abs=1e-9)
    assert clustered == pytest.approx(se, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-100, 100), min_size=2, max_size=20), st.integers(2, 4))
def test_copies_within_an_item_widen_only_the_clustered_error(xs, copies) -> None:
    """k identical instructions per item: the item-clustered SE is the items' own (brute force:
    cluster sums of deviations), the per-episode one shrinks as if there were k x more data."""
    values = {f"{k}_7_{j}": x for k, x in enumerate(xs) for j in range(copies)}
    _, clustered = mean_se(values, item_of)
    n, m, g = len(values), statistics.fmean(xs), len(xs)
    brute = math.sqrt(g / (g - 1) * sum((copies * (x - m)) ** 2 for x in xs)) / n
    assert clustered == pytest.approx(brute, abs=1e-9)
    if statistics.pstdev(xs) > 1e-6:
        assert clustered > mean_se(values)[1]
