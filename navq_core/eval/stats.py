"""Standard errors of per-episode metrics: over episodes, and clustered by instruction item.

A REVERIE item (``instr_id`` = ``<path>_<object>_<k>``) gives three instructions of one start
and goal, whose outcomes go together; taking its episodes as independent understates the
error (about 1.5x on REVERIE dev-unseen). Synthetic episodes have one instruction per item, so
there both errors agree.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Mapping


def item_of(instr_id: str) -> str:
    """The instruction item an episode belongs to: its ``instr_id`` without the instruction index."""
    return instr_id.rsplit("_", 1)[0]


def mean_se(values: Mapping[str, float], cluster: Callable[[str], str] | None = None) -> tuple[float, float]:
    """Mean of ``values`` (episode id -> value) and its standard error: the sample one, or with
    ``cluster`` the cluster-robust one, sqrt(G / (G - 1) * sum_g (sum_i in g (x_i - mean))^2) / n."""
    n = len(values)
    if n == 0:
        raise ValueError("mean_se: no values")
    mean = sum(values.values()) / n
    if n < 2:
        return mean, 0.0
    if cluster is None:
        return mean, math.sqrt(sum((x - mean) ** 2 for x in values.values()) / (n - 1) / n)
    sums: dict[str, float] = defaultdict(float)
    for key, x in values.items():
        sums[cluster(key)] += x - mean
    groups = len(sums)
    return mean, (math.sqrt(groups / (groups - 1) * sum(s * s for s in sums.values())) / n if groups > 1 else 0.0)


__all__ = ["item_of", "mean_se"]
