"""A bad config value is one line on stderr and exit 2 (no traceback), for every config layer."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("config", "override", "message"), [
    ("agent_synthetic.yaml", "model.n_head=5", "model.hidden=128: must be divisible by n_head (5)"),
    ("agent_synthetic.yaml", "model.q_into_ge=True", "model.q_into_ge=True: replaces FE"),
    ("qmodel_small.yaml", "model.n_head=7", "model.d_model=128: must be a multiple of n_head (7)"),
    # found by a new user (issue #33): each died after the feature store with a traceback, or trained without a word
    ("agent_synthetic.yaml", "batch_size=0", "agent_synthetic.yaml --set: batch_size=0: must be >= 1"),
    ("agent_synthetic.yaml", "model.hidden=0", "agent_synthetic.yaml --set: model.hidden=0: must be >= 1"),
    ("agent_synthetic.yaml", "lr=-1.0", "agent_synthetic.yaml --set: lr=-1.0: must be > 0"),
    ("agent_synthetic.yaml", "gamma=2.0", "agent_synthetic.yaml --set: gamma=2.0: must lie in [0, 1]"),
    ("agent_synthetic.yaml", "pretrain_iters=-5", "agent_synthetic.yaml --set: pretrain_iters=-5: must be >= 0"),
    ("qmodel_small.yaml", "gamma=1.5", "qmodel_small.yaml --set: gamma=1.5: must lie in [0, 1]"),
])
def test_a_bad_model_override_is_one_line_and_exit_2(tmp_path: Path, config: str, override: str, message: str) -> None:
    stage = "agent" if config.startswith("agent") else "qmodel"
    proc = subprocess.run([sys.executable, "-m", "navq_core.cli", "train", stage, "--config", str(REPO / "config" / config),
                           "--set", override, f"out_dir={tmp_path / 'run'}"], capture_output=True, text=True, cwd=tmp_path, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "run").exists()  # nothing was trained or written


@pytest.mark.parametrize(("text", "what"), [("", "is empty"), ("# only a comment\n", "is empty"), ("{}\n", "is empty"),
                                           ("- a\n- b\n", "holds a list"), ("just words\n", "holds a str")])
def test_an_empty_or_non_mapping_config_file_is_refused(tmp_path: Path, text: str, what: str) -> None:
    from navq_core.config import load_config
    from navq_core.errors import NavqInputError
    from navq_core.train.agent_train import AgentTrainConfig

    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    with pytest.raises(NavqInputError, match=f"non-empty mapping of keys; this one {what}") as err:
        load_config(AgentTrainConfig, path)
    assert str(path) in str(err.value)
