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
BLOCKS = {
    "seeds-table": ({s: (f"navq_{s}", f"base_{s}") for s in ("s0", "s1", "s2")}, NAVQ_VS_HISTORY),  # 8 m
    "seeds-6m-table": ({"s0": ("navq6", "base6"), "s1": ("navq6_s1", "base6_s1")}, NAVQ_VS_HISTORY),
    "seeds-6m-vs-8m-navq": ({"s0": ("navq6", "navq_s0"), "s1": ("navq6_s1", "navq_s1")}, SIX_VS_EIGHT),
    "seeds-6m-vs-8m-history-only": ({"s0": ("base6", "base_s0"), "s1": ("base6_s1", "base_s1")}, SIX_VS_EIGHT),
    "dw-vs-plain-history-only": ({"s0": ("base_dw", "base_s0")}, WORDS_VS_PLAIN),  # one seed: no mean row
    "dw-vs-plain-navq": ({"s0": ("navq_dw", "navq_s0")}, WORDS_VS_PLAIN),
    "dw-table": ({"s0": ("navq_dw", "base_dw")}, NAVQ_VS_HISTORY),
}
# block marker -> the seeds' (NavQ, history-only) per-episode files of a `seeds.py --by-length` table
LENGTH_CUTS = ("8", "12")  # metres: a third of dev-unseen's shortest paths are under 8 m, under a quarter 12 m or more
LENGTH_BLOCKS = {
    "by-length-8m": {s: (f"navq_{s}", f"base_{s}") for s in ("s0", "s1", "s2")},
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
