"""NavQ vs history-only over several seeds of the pair: per seed, and the mean over seeds.

    PYTHONPATH=. python scripts/seeds.py \\
        s0=runs/navq_s0_pe.json,runs/base_s0_pe.json s1=runs/navq_s1_pe.json,runs/base_s1_pe.json

Each ``SEED=NAVQ,BASE`` names two ``navq eval --per-episode`` files of one seed, on the same
episodes (any two agents: ``--names`` renames the columns, e.g. ``--names "6 m" "8 m"``) (``.json`` or ``.json.gz``). Per seed: SR / SPL / RGS of both (x 100) and NavQ minus history-only, mean ± standard
error over episodes and, in brackets, clustered by instruction item (navq_core/eval/stats.py).
The last row (with two seeds or more): the per-episode difference averaged over the seeds, then the same
statistics (the seeds share the episodes, so this is the paired difference of the seed-averaged agents).

``--by-length 8 12`` prints instead one row per band of the shortest path's length (m: below 8, 8 to 12,
12 and more), each of the seed-averaged agents: SR, OSR, SPL and trajectory length (TL, m) of both, and
the seed-averaged ΔSR and ΔSPL with their SEs (where a foresighted agent gains or pays).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from navq_core.eval.ablation import EPISODE_METRICS, markdown_table
from navq_core.eval.stats import item_of, mean_se



def load(path: Path) -> dict[str, dict]:
    """A ``--per-episode`` file (``.json``, or gzipped ``.json.gz`` as the docs keep them), by instr_id."""
    import gzip
    import json

    rows = json.loads(gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_text())
    if not isinstance(rows, list) or not all(isinstance(r, dict) and "instr_id" in r for r in rows):
        raise SystemExit(f"{path}: expected a navq --per-episode file (a list of objects with instr_id)")
    return {r["instr_id"]: r for r in rows}


def diff_cell(diff: dict[str, float]) -> str:
    mean, se = mean_se(diff)
    return f"{mean:+.1f} ± {se:.1f} ({mean_se(diff, item_of)[1]:.1f})"


BAND_METRICS = {"sr": "success", "osr": "oracle_success", "spl": "spl"}  # table column -> EpisodeResult field, x 100


def length_bands(seeds: dict[str, tuple[dict, dict]], shared: list[str], edges: list[float], names: tuple[str, str]) -> str:
    """``--by-length``: the seed-averaged agents per band of the shortest path's length."""
    def avg(side: int, i: str, field: str) -> float:  # one episode's value, averaged over the seeds
        return sum(float(pair[side][i][field]) for pair in seeds.values()) / len(seeds)

    if any(not math.isfinite(c) or c <= 0 for c in edges) or len(set(edges)) != len(edges):
        raise SystemExit(f"--by-length {' '.join(f'{c:g}' for c in edges)}: the cuts must be distinct positive metres")
    shortest = {i: float(next(iter(seeds.values()))[0][i]["shortest"]) for i in shared}
    bounds = [0.0, *sorted(edges), math.inf]
    body = []
    for lo, hi in zip(bounds, bounds[1:]):  # [lo, hi): a path of exactly 8 m is in 8-12 m
        ids = [i for i in shared if lo <= shortest[i] < hi]
        label = f"< {hi:g} m" if lo == 0 else f">= {lo:g} m" if hi == math.inf else f"{lo:g}-{hi:g} m"
        if not ids:
            body.append([label, "0", *["–"] * (len(BAND_METRICS) + 3)])
            continue
        row = [label, str(len(ids))]
        for field in (*BAND_METRICS.values(), "tl"):
            scale = 1.0 if field == "tl" else 100.0
            row.append(" / ".join(f"{scale * sum(avg(side, i, field) for i in ids) / len(ids):.1f}" for side in (0, 1)))
        for field in (BAND_METRICS["sr"], BAND_METRICS["spl"]):
            row.append(diff_cell({i: 100.0 * (avg(0, i, field) - avg(1, i, field)) for i in ids}))
        body.append(row)
    first, second = names
    head = ["shortest path", "n", *(f"{k.upper()} {first} / {second}" for k in (*BAND_METRICS, "tl")), "ΔSR", "ΔSPL"]
    return markdown_table(head, body)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("pairs", nargs="+", metavar="SEED=NAVQ,BASE", help="a seed: its NavQ and history-only per-episode files")
    p.add_argument("--names", nargs=2, default=("NavQ", "hist."), metavar=("FIRST", "SECOND"),
                   help="the two columns' names in the header (default: NavQ hist.), e.g. '6 m' '8 m'")
    p.add_argument("--by-length", nargs="+", type=float, metavar="M",
                   help="instead: one row per band of the shortest path's length, cut at these metres (e.g. 8 12)")
    args = p.parse_args()
    seeds: dict[str, tuple[dict, dict]] = {}
    for item in args.pairs:
        seed, sep, files = item.partition("=")
        navq, comma, base = files.partition(",")
        if not sep or not comma:
            raise SystemExit(f"{item!r}: expected SEED=NAVQ_FILE,BASE_FILE")
        seeds[seed] = (load(Path(navq)), load(Path(base)))
    shared = sorted(set.intersection(*(set(n) & set(b) for n, b in seeds.values())))
    if args.by_length:
        print(length_bands(seeds, shared, args.by_length, tuple(args.names)), end="")
        return
    body = []
    diffs: dict[str, dict[str, list[float]]] = {k: {i: [] for i in shared} for k in EPISODE_METRICS}
    for seed, (navq, base) in seeds.items():
        row = [seed, str(len(shared))]
        for key, field in EPISODE_METRICS.items():
            row.append(f"{100 * sum(float(navq[i][field]) for i in shared) / len(shared):.1f} / "
                       f"{100 * sum(float(base[i][field]) for i in shared) / len(shared):.1f}")
        for key, field in EPISODE_METRICS.items():
            d = {i: 100.0 * (float(navq[i][field]) - float(base[i][field])) for i in shared}
            for i, v in d.items():
                diffs[key][i].append(v)
            row.append(diff_cell(d))
        body.append(row)
    mean_row = [f"mean of {len(seeds)}", str(len(shared))]
    for key, field in EPISODE_METRICS.items():
        n = [sum(100 * float(navq[i][field]) for i in shared) / len(shared) for navq, _ in seeds.values()]
        b = [sum(100 * float(base[i][field]) for i in shared) / len(shared) for _, base in seeds.values()]
        mean_row.append(f"{sum(n) / len(n):.1f} / {sum(b) / len(b):.1f}")
    for key in EPISODE_METRICS:
        mean_row.append(diff_cell({i: sum(v) / len(v) for i, v in diffs[key].items()}))
    if len(seeds) > 1:  # one seed: the mean row would repeat it
        body.append(mean_row)
    first, second = args.names
    head = ["seed", "n", *(f"{k.upper()} {first} / {second}" for k in EPISODE_METRICS), *(f"Δ{k.upper()}" for k in EPISODE_METRICS)]
    print(markdown_table(head, body), end="")


if __name__ == "__main__":
    main()
