"""The seeds tables in docs/ablation_reverie_sightline/README.md are what scripts/seeds.py makes of
the per-episode files kept beside them: a reported number is one measured, and stays so."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs" / "ablation_reverie_sightline"

# block marker -> ({seed: (first, second)} per-episode files, seeds.py's --names; Δ = first − second)
NAVQ_VS_HISTORY = ("NavQ", "hist.")
SIX_VS_EIGHT = ("6 m", "8 m")
WORDS_VS_PLAIN = ("words", "plain")  # sightline:8:distance-words against sightline:8
RETRAINED_VS_FIRST = ("retrained", "first")  # the shipped seed-0 6 m runs against those of 2026-12-24
# the three seeds' (NavQ, history-only) per-episode files at 8 m and at 6 m
SEEDS_8M = {s: (f"navq_{s}", f"base_{s}") for s in ("s0", "s1", "s2")}
SEEDS_6M = {"s0": ("navq6", "base6"), "s1": ("navq6_s1", "base6_s1"), "s2": ("navq6_s2", "base6_s2")}
BLOCKS = {
    "seeds-table": (SEEDS_8M, NAVQ_VS_HISTORY),
    "seeds-6m-table": (SEEDS_6M, NAVQ_VS_HISTORY),
    "seeds-6m-vs-8m-navq": ({"s0": ("navq6", "navq_s0"), "s1": ("navq6_s1", "navq_s1"), "s2": ("navq6_s2", "navq_s2")}, SIX_VS_EIGHT),
    "seeds-6m-vs-8m-history-only": ({"s0": ("base6", "base_s0"), "s1": ("base6_s1", "base_s1"), "s2": ("base6_s2", "base_s2")}, SIX_VS_EIGHT),
    "dw-vs-plain-history-only": ({"s0": ("base_dw", "base_s0")}, WORDS_VS_PLAIN),  # one seed: no mean row
    "dw-vs-plain-navq": ({"s0": ("navq_dw", "navq_s0")}, WORDS_VS_PLAIN),
    "dw-table": ({"s0": ("navq_dw", "base_dw")}, NAVQ_VS_HISTORY),
    # the shipped 6 m pair (PREREG rules 14-16): against each other, their first seed-0 runs, the 8 m pair they replace
    "shipped-6m-table": ({"s0": ("navq6_ship", "base6_ship")}, NAVQ_VS_HISTORY),
    "retrained-vs-first-navq": ({"s0": ("navq6_ship", "navq6")}, RETRAINED_VS_FIRST),
    "retrained-vs-first-history-only": ({"s0": ("base6_ship", "base6")}, RETRAINED_VS_FIRST),
    "shipped-6m-vs-8m-navq": ({"s0": ("navq6_ship", "navq_s0")}, SIX_VS_EIGHT),
    "shipped-6m-vs-8m-history-only": ({"s0": ("base6_ship", "base_s0")}, SIX_VS_EIGHT),
}
# block marker -> the seeds' (NavQ, history-only) per-episode files of a `seeds.py --by-length` table
LENGTH_CUTS = ("8", "12")  # metres: a third of dev-unseen's shortest paths are under 8 m, under a quarter 12 m or more
LENGTH_BLOCKS = {
    "by-length-8m": SEEDS_8M,
    "by-length-6m": SEEDS_6M,
}


def _block(marker: str) -> str:
    found = re.search(rf"<!-- {marker} -->\n(.*?)<!-- /{marker} -->", (DOCS / "README.md").read_text(), re.S)
    assert found, f"no <!-- {marker} --> block in {DOCS / 'README.md'}"
    return found.group(1)


def _seeds_py(seeds: dict[str, tuple[str, str]], *args: str) -> str:
    pairs = [f"{s}={DOCS / 'per_episode' / f'{a}.json.gz'},{DOCS / 'per_episode' / f'{b}.json.gz'}" for s, (a, b) in seeds.items()]
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "seeds.py"), *pairs, *args], cwd=REPO, capture_output=True, text=True,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


@pytest.mark.parametrize("marker", BLOCKS)
def test_a_seeds_table_is_made_from_its_per_episode_files(marker: str) -> None:
    block, (seeds, names) = _block(marker), BLOCKS[marker]
    assert [row.split("|")[1].strip() for row in block.splitlines()[2:] if not row.startswith("| mean")] == list(seeds)
    made = _seeds_py(seeds, "--names", *names)
    assert made == block, (made, block)


@pytest.mark.parametrize("marker", LENGTH_BLOCKS)
def test_a_length_table_is_made_from_its_per_episode_files(marker: str) -> None:
    block = _block(marker)
    made = _seeds_py(LENGTH_BLOCKS[marker], "--by-length", *LENGTH_CUTS)
    assert made == block, (made, block)
    n = sum(int(row.split("|")[2]) for row in block.splitlines()[2:])
    assert n == 1604, f"{marker}: the bands hold {n} episodes, not the 1,604 of dev-unseen"


def _seeds_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("seeds_script", REPO / "scripts" / "seeds.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_length_bands_are_half_open_average_the_seeds_and_show_an_empty_band() -> None:
    """Against a hand count: paths of exactly 8 and 12 m open their bands, cuts come in any order."""
    seeds_py = _seeds_module()

    def ep(instr: str, shortest: float, success: bool, tl: float) -> dict:
        return {"instr_id": instr, "shortest": shortest, "success": success, "oracle_success": success,
                "spl": float(success), "tl": tl}

    lengths = {"1_1_0": 5.0, "2_1_0": 8.0, "3_1_0": 12.0, "4_1_0": 13.0}
    first = {i: ep(i, s, s >= 8.0, 10.0) for i, s in lengths.items()}  # succeeds from 8 m on
    second = {i: ep(i, s, s < 12.0, 20.0) for i, s in lengths.items()}  # succeeds below 12 m
    both_fail = {i: ep(i, s, False, 20.0) for i, s in lengths.items()}
    table = seeds_py.length_bands({"s0": (first, second), "s1": (both_fail, second)}, sorted(lengths), [12.0, 8.0, 30.0], ("A", "B"))
    rows = [[c.strip() for c in row.split("|")[1:-1]] for row in table.splitlines()[2:]]
    assert [r[:2] for r in rows] == [["< 8 m", "1"], ["8-12 m", "1"], ["12-30 m", "2"], [">= 30 m", "0"]]
    # 8 m: A succeeds in one seed of two (50), B in both (100); TL 15 (10 and 20 averaged) against 20
    assert rows[1][2:6] == ["50.0 / 100.0", "50.0 / 100.0", "50.0 / 100.0", "15.0 / 20.0"]
    assert rows[2][2] == "50.0 / 0.0" and rows[2][7].startswith("+50.0 ± 0.0")
    assert rows[3][2:] == ["–"] * 6


@pytest.mark.parametrize("cuts", [[0.0, 8.0], [8.0, 8.0], [-1.0]])
def test_length_bands_refuse_cuts_that_are_not_distinct_positive_metres(cuts: list[float]) -> None:
    with pytest.raises(SystemExit, match="distinct positive metres"):
        _seeds_module().length_bands({"s0": ({}, {})}, [], cuts, ("A", "B"))
