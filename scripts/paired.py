"""Paired differences of two agents over the same episodes, from their per-episode files.

    PYTHONPATH=. python scripts/paired.py A_pe.json B_pe.json [--by-floor]

A and B are ``navq eval --per-episode`` / ``navq score --per-episode`` files. For SR, SPL and
RGS it prints A, B and A - B (x 100) as mean +- standard error twice: with the episodes taken
as independent (what the MANIFESTs report), and clustered by instruction item
(navq_core/eval/stats.py; ``navq ablate`` tables give both). A REVERIE item (``instr_id`` =
``<path>_<object>_<k>``) gives three instructions of one start and goal, whose outcomes go
together, so the clustered error is the honest one (about 1.5x the other on REVERIE dev-unseen). ``--by-floor`` repeats it for the
same-floor and other-floor episodes (``goal_floor``, written since ``navq score --by-floor``).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from navq_core.eval.stats import item_of, mean_se

METRICS = {"SR": "success", "SPL": "spl", "RGS": "rgs"}


def load(path: Path) -> dict[str, dict]:
    rows = json.loads(path.read_text())
    if not isinstance(rows, list) or not all(isinstance(r, dict) and "instr_id" in r for r in rows):
        raise SystemExit(f"{path}: expected a navq --per-episode file (a list of objects with instr_id)")
    return {r["instr_id"]: r for r in rows}


def rate(rows: dict[str, dict], ids: Sequence[str], field: str) -> float:
    """A metric over ``ids`` (x 100)."""
    return 100.0 * sum(float(rows[i][field]) for i in ids) / len(ids)


def report(a: dict[str, dict], b: dict[str, dict], ids: Sequence[str], name: str) -> str:
    items = {item_of(i) for i in ids}
    lines = [f"{name}: {len(ids)} episodes, {len(items)} items"]
    for label, field in METRICS.items():
        diff = {i: 100.0 * (float(a[i][field]) - float(b[i][field])) for i in ids}
        (mean, se), (_, clustered) = mean_se(diff), mean_se(diff, item_of)
        lines.append(f"  {label:<3} {rate(a, ids, field):5.1f} vs {rate(b, ids, field):5.1f}: "
                     f"{mean:+6.2f} +- {se:.2f} (episodes), +- {clustered:.2f} (items)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("a", type=Path, help="per-episode file of agent A")
    parser.add_argument("b", type=Path, help="per-episode file of agent B (the reference)")
    parser.add_argument("--by-floor", action="store_true", help="also the same-floor and other-floor episodes apart")
    args = parser.parse_args(argv)
    a, b = load(args.a), load(args.b)
    ids = sorted(a.keys() & b.keys())
    if not ids:
        raise SystemExit(f"{args.a} and {args.b} share no episode")
    print(report(a, b, ids, "all shared episodes"))
    if args.by_floor:
        if not all("goal_floor" in a[i] for i in ids):
            raise SystemExit(f"{args.a}: no goal_floor field (write it with navq score --per-episode of this version)")
        for name, keep in (("same floor", True), ("other floor", False)):
            part = [i for i in ids if (a[i]["goal_floor"] == 0) == keep]
            if part:
                print(report(a, b, part, name))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
