"""The shipped agents still score what their MANIFEST says on a fixed slice of episodes.

checkpoints/synthetic: NavQ on 20 test_unseen episodes; checkpoints/reverie_text and
checkpoints/reverie_sightline: NavQ and history-only on 40 dev-unseen episodes (a featurization or model regression shows here). In
process (``navq eval``, no ROS), with the MANIFEST's command. A different torch or BLAS may
flip an episode, so each rate may move by one episode of the slice. And each folder's two
agents were trained with one recipe, but for what a MANIFEST states.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "checkpoints" / "synthetic" / "navq.pt"
MANIFEST = REPO / "checkpoints" / "synthetic" / "MANIFEST.md"
HOUSES, EPISODES_PER_HOUSE = 10, 2
TOLERANCE = 100.0 / (HOUSES * EPISODES_PER_HOUSE)  # points: one episode of 20
REVERIE_SLICE = 40  # dev-unseen episodes of the reverie_text check (navq eval --max-episodes: a seeded subset)
REVERIE_TOLERANCE = 100.0 / REVERIE_SLICE  # points: one episode of 40


def manifest_row(title: str, agent: str, manifest: Path = MANIFEST) -> dict[str, float]:
    """The metrics of ``agent`` in the MANIFEST table that follows the line starting with ``title``."""
    lines = manifest.read_text().splitlines()
    start = next(k for k, ln in enumerate(lines) if ln.startswith(title))
    header = next(ln for ln in lines[start:] if ln.startswith("| agent"))
    row = next(ln for ln in lines[start:] if ln.startswith(f"| {agent} |"))
    names = [c.strip().lower() for c in header.strip("|").split("|")][1:]
    return {n: float(v) for n, v in zip(names, [c.strip() for c in row.strip("|").split("|")][1:])}


@pytest.mark.slow
@pytest.mark.skipif(not SHIPPED.is_file(), reason="the shipped synthetic checkpoint is not in this checkout")
def test_the_shipped_agent_scores_its_manifest_on_20_test_unseen_episodes(tmp_path: Path) -> None:
    expected = manifest_row("test_unseen, 10 houses x 2 episodes = 20 episodes", "NavQ")
    assert set(expected) == {"sr", "osr", "spl", "rgs", "rgspl"}
    cmd = re.search(r"`(navq eval --synthetic test_unseen --houses 10 [^`]*)`", MANIFEST.read_text()).group(1)
    assert cmd.split()[1:] == ["eval", "--synthetic", "test_unseen", "--houses", str(HOUSES), "--episodes-per-house",
                               str(EPISODES_PER_HOUSE), "--checkpoint", "checkpoints/synthetic/navq.pt", "--out", "PREDS.json"]
    proc = subprocess.run([sys.executable, "-m", "navq_core.cli", *cmd.split()[1:-1], str(tmp_path / "preds.json")],
                          cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["n"] == HOUSES * EPISODES_PER_HOUSE and got["invalid"] == 0 and got["missing"] == 0
    for key, value in expected.items():
        assert got[key] == pytest.approx(value, abs=TOLERANCE), (key, got[key], value)


@pytest.mark.slow
@pytest.mark.parametrize("folder", ["reverie_text", "reverie_sightline"])
@pytest.mark.parametrize("agent, file", [("NavQ", "navq.pt"), ("history-only", "baseline.pt")])
def test_the_shipped_reverie_agents_score_their_manifest_on_40_dev_unseen_episodes(
        tmp_path: Path, reverie_dir: Path, folder: str, agent: str, file: str) -> None:
    """Each REVERIE agent on its own observations (the checkpoint's: bbox, sightline:6)."""
    manifest = REPO / "checkpoints" / folder / "MANIFEST.md"
    text = manifest.read_text()
    expected = manifest_row(f"dev-unseen check, {REVERIE_SLICE} episodes", agent, manifest)
    assert set(expected) == {"sr", "osr", "spl", "rgs", "rgspl"}
    cmd = re.search(r"`(navq eval --data-dir \.\./shared/data/reverie --split train --scans [^`]* --max-episodes [^`]*)`", text).group(1).split()
    scans = cmd[cmd.index("--scans") + 1: cmd.index("--max-episodes")]
    dev_scans = re.search(r"dev_scans: \[([^\]]*)\]", (REPO / "config" / "agent_reverie.yaml").read_text()).group(1)
    assert scans == [s.strip() for s in dev_scans.split(",")]  # the slice is dev-unseen (never trained on)
    assert cmd[cmd.index("--max-episodes") + 1:] == [str(REVERIE_SLICE), "--checkpoint", f"checkpoints/{folder}/navq.pt", "--out", "PREDS.json"]
    args = [*cmd[1:cmd.index("--checkpoint")], "--checkpoint", str(REPO / "checkpoints" / folder / file), "--out", str(tmp_path / "p.json")]
    args[args.index("--data-dir") + 1] = str(reverie_dir)
    proc = subprocess.run([sys.executable, "-m", "navq_core.cli", *args], cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["n"] == REVERIE_SLICE and got["invalid"] == 0 and got["missing"] == 0
    for key, value in expected.items():
        assert got[key] == pytest.approx(value, abs=REVERIE_TOLERANCE), (key, got[key], value)


# Train-config keys in which a history-only twin differs from its NavQ by construction: the future
# branch and what feeds it (out_dir only names the run).
ARM_KEYS = frozenset({"model.future", "model.fe_layers", "model.q_into_ge", "q_source", "qmodel", "gamma", "out_dir"})
# Where a run executes, not what it learns: the thread count and device change only the order of reductions
# (checkpoints/reverie_sightline: history-only at 1 thread beside the Q-model, NavQ at 2 after it).
EXECUTION_KEYS = frozenset({"threads", "device"})
# Recipe differences a shipped pair still has, each stated in its MANIFEST ({key: (NavQ's, history-only's)}).
KNOWN_RECIPE_GAPS = {
    "synthetic": {},
    # baseline.pt (2026-12-21) ran 60 DAgger iterations after its 700 offline ones (its selection kept iteration
    # 700, before DAgger); navq.pt (2026-12-22) ran none: checkpoints/reverie_text/MANIFEST.md, "Commands".
    "reverie_text": {"dagger_iters": (0, 60)},
    "reverie_sightline": {},  # one recipe: config/agent_reverie_sightline.yaml
}


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in d.items():
        out.update(_flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
    return out


@pytest.mark.parametrize("folder", sorted(KNOWN_RECIPE_GAPS))
def test_each_shipped_pair_was_trained_with_one_recipe(folder: str) -> None:
    """navq.pt and baseline.pt of a folder differ in their training configs only where the history-only twin
    must (ARM_KEYS) and where the MANIFEST says so, so a NavQ - history-only gap compares like with like."""
    import dataclasses

    from navq_core.checkpoints import AGENT_KIND, load_checkpoint
    from navq_core.train.agent_train import AgentTrainConfig

    defaults = _flat(dataclasses.asdict(AgentTrainConfig()))  # a key an older file lacks had its default
    navq, base = (defaults | _flat(load_checkpoint(REPO / "checkpoints" / folder / f, AGENT_KIND).train_config)
                  for f in ("navq.pt", "baseline.pt"))
    assert navq["model.future"] and not base["model.future"] and base["q_source"] == "none"
    diff = {k: (navq.get(k), base.get(k)) for k in navq.keys() | base.keys() if k not in ARM_KEYS | EXECUTION_KEYS and navq.get(k) != base.get(k)}
    assert diff == KNOWN_RECIPE_GAPS[folder]
