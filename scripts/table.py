"""A Markdown table of agents evaluated on the same episodes, with paired differences to a reference row.

    PYTHONPATH=. python scripts/table.py --reference history-only \\
        history-only=runs/base_pe.json NavQ=runs/navq_pe.json text-frontier=runs/tf_pe.json

Each ``LABEL=FILE`` is a ``navq eval --per-episode`` / ``navq score --per-episode`` file. Columns:
OSR, SR, SPL, RGS, RGSPL (x 100, over the file's episodes), n, SPL's standard error, and SR / SPL /
RGS minus the reference row's over the episodes both ran, mean ± standard error over episodes and,
in brackets, clustered by instruction item (navq_core/eval/stats.py): the same columns as
``navq ablate``'s tables (navq_core/eval/ablation.py).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from navq_core.eval.ablation import format_se_columns, markdown_table, standard_errors

COLUMNS = {"OSR": "oracle_success", "SR": "success", "SPL": "spl", "RGS": "rgs", "RGSPL": "rgspl"}


def load(path: Path) -> dict[str, dict]:
    rows = json.loads(path.read_text())
    if not isinstance(rows, list) or not all(isinstance(r, dict) and "instr_id" in r for r in rows):
        raise SystemExit(f"{path}: expected a navq --per-episode file (a list of objects with instr_id)")
    return {r["instr_id"]: r for r in rows}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rows", nargs="+", metavar="LABEL=FILE", help="a row: its label and its per-episode file")
    p.add_argument("--reference", required=True, help="the label of the row the differences are to")
    args = p.parse_args()
    rows = {}
    for item in args.rows:
        label, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"{item!r}: expected LABEL=FILE")
        rows[label] = load(Path(path))
    if args.reference not in rows:
        raise SystemExit(f"--reference {args.reference!r} is none of the rows {list(rows)}")
    ref = rows[args.reference]
    body = []
    for label, eps in rows.items():
        means = [f"{100.0 * sum(float(e[f]) for e in eps.values()) / len(eps):.1f}" for f in COLUMNS.values()]
        body.append([label, *means, str(len(eps)), *format_se_columns(standard_errors(eps, ref))])
    head = ["", *COLUMNS, "n", "SE(SPL)", f"ΔSR vs {args.reference}", f"ΔSPL vs {args.reference}", f"ΔRGS vs {args.reference}"]
    print(markdown_table(head, body), end="")


if __name__ == "__main__":
    main()
