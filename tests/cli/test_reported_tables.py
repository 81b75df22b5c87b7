"""The seeds table in docs/ablation_reverie_sightline/README.md is what scripts/seeds.py makes of
the per-episode files kept beside it: a reported number is one measured, and stays so."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs" / "ablation_reverie_sightline"


def test_the_sightline_seeds_table_is_made_from_its_per_episode_files() -> None:
    block = re.search(r"<!-- seeds-table -->\n(.*?)<!-- /seeds-table -->", (DOCS / "README.md").read_text(), re.S).group(1)
    seeds = [row.split("|")[1].strip() for row in block.splitlines()[2:] if not row.startswith("| mean")]
    assert seeds == ["s0", "s1", "s2"], seeds
    pairs = [f"{s}={DOCS / 'per_episode' / f'navq_{s}.json.gz'},{DOCS / 'per_episode' / f'base_{s}.json.gz'}" for s in seeds]
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "seeds.py"), *pairs], cwd=REPO, capture_output=True, text=True,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout == block, (proc.stdout, block)
