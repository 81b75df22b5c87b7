"""The one-home refactors (issue #35) changed no walk: the shipped agents walk exactly as they did
before them.

``navq eval`` of the code at BEFORE (taken from this repository's history with ``git archive``)
and of this checkout, side by side on this machine, the same checkpoints and episodes: every
episode's trajectory must be identical, viewpoint for viewpoint. (The ROS nodes walk as this
checkout's evaluator does: tests/ros compare them episode by episode, so they too walk as before.)
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BEFORE = "69c6d1a"  # the tree the file:line references were read from, before its refactors
SYNTHETIC = ["--synthetic", "test_unseen", "--houses", "10", "--episodes-per-house", "2"]
DEV_SCANS = ["1pXnuDYAj8r", "GdvgFV5R1Z5", "S9hNv5qa7GM", "SN83YJsR3w2", "ULsKaCPVFJR", "VVfe2KiqLaN", "Vvot9Ly1tCj",
             "p5wJjkQkbXX", "s8pcmisQ38h", "sT4fr6TAbpF"]  # config/agent_reverie.yaml's dev_scans
REVERIE_SLICE = 40  # dev-unseen episodes, a seeded subset (as tests/cli/test_shipped_checkpoint.py)


@pytest.fixture(scope="module")
def before_tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """navq_core as it was at BEFORE."""
    git = subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", BEFORE, "navq_core"], capture_output=True)
    if git.returncode != 0:
        pytest.fail(f"git archive {BEFORE} failed (a shallow clone? fetch its history): {git.stderr.decode()[-500:]}")
    root = tmp_path_factory.mktemp("before")
    with tarfile.open(fileobj=io.BytesIO(git.stdout)) as tar:
        tar.extractall(root, filter="data")
    return root


def _walks(source: Path, args: list[str], out: Path) -> dict[str, list[str]]:
    """instr_id -> the viewpoints walked, from ``navq eval`` run with ``source``'s navq_core."""
    proc = subprocess.run([sys.executable, "-c", "import sys; from navq_core.cli import main; sys.exit(main(sys.argv[1:]))",
                           "eval", *args, "--out", str(out)], cwd=out.parent, capture_output=True, text=True, timeout=900,
                          env={**os.environ, "PYTHONPATH": str(source), "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    preds = json.loads(out.read_text())
    return {p["instr_id"]: [vp[0] for vp in p["trajectory"]] for p in preds}


def _same(before_tree: Path, tmp_path: Path, args: list[str], n: int) -> None:
    old = _walks(before_tree, args, tmp_path / "before.json")
    new = _walks(REPO, args, tmp_path / "after.json")
    assert len(new) == n and set(old) == set(new)
    changed = sorted(i for i in new if new[i] != old[i])
    assert not changed, f"{len(changed)} of {n} walks changed, e.g. {changed[0]}: {old[changed[0]]} -> {new[changed[0]]}"


@pytest.mark.slow
@pytest.mark.parametrize("file", ["navq.pt", "baseline.pt"])
def test_the_synthetic_agents_walk_as_before(before_tree: Path, tmp_path: Path, file: str) -> None:
    _same(before_tree, tmp_path, [*SYNTHETIC, "--checkpoint", str(REPO / "checkpoints" / "synthetic" / file)], 20)


@pytest.mark.slow
@pytest.mark.parametrize("file", ["navq.pt", "baseline.pt"])
def test_the_reverie_text_agents_walk_as_before(before_tree: Path, tmp_path: Path, reverie_dir: Path, file: str) -> None:
    args = ["--data-dir", str(reverie_dir), "--split", "train", "--scans", *DEV_SCANS, "--max-episodes", str(REVERIE_SLICE),
            "--checkpoint", str(REPO / "checkpoints" / "reverie_text" / file)]
    _same(before_tree, tmp_path, args, REVERIE_SLICE)
