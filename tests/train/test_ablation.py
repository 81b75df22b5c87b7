"""navq ablate: the plan of jobs, the scheduler, and a tiny end-to-end run through the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from navq_core.errors import NavqInputError
from navq_core.eval import ablation

REPO = Path(__file__).resolve().parents[2]
ROWS = [{"name": "baseline", "label": "(1) history only", "overrides": ["model.future=False", "q_source=none", "qmodel="]},
        {"name": "full", "label": "(5) NavQ", "overrides": []}]


def _config(tmp_path: Path, **extra) -> Path:
    data = {"agent_config": "a.yaml", "qmodel": "q.pt", "gammas": [0.0, 0.5], "rows": ROWS, "out_dir": str(tmp_path / "abl"), **extra}
    path = tmp_path / "ablate.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_plan_orders_dependencies_and_shares_the_budget(tmp_path: Path) -> None:
    cfg = ablation.load(_config(tmp_path, agent_overrides=["pretrain_iters=3"]))
    jobs = ablation.plan(cfg)
    names = [j.name for j in jobs]
    assert names == ["qmodel:gamma_0", "train:baseline", "train:full", "train:gamma_0", "eval:baseline", "eval:full", "eval:gamma_0"]
    by = {j.name: j for j in jobs}
    assert by["train:gamma_0"].after == ("qmodel:gamma_0",) and by["eval:full"].after == ("train:full",)
    assert all("pretrain_iters=3" in j.argv for j in jobs if j.name.startswith("train:"))
    assert "gamma=0.0" in by["qmodel:gamma_0"].argv and f"qmodel={tmp_path / 'abl/qmodels/gamma_0/best.pt'}" in by["train:gamma_0"].argv
    # the row's overrides come after the shared ones (qmodel= clears the base Q-model)
    base = by["train:baseline"].argv
    assert base.index("qmodel=") > base.index("qmodel=q.pt")


def test_only_selects_rows_and_what_they_wait_on(tmp_path: Path) -> None:
    cfg = ablation.load(_config(tmp_path))
    jobs = ablation.plan(cfg)
    assert [j.name for j in ablation.select(jobs, cfg, ["full"])] == ["train:full", "eval:full"]
    assert [j.name for j in ablation.select(jobs, cfg, ["gamma_0"])] == ["qmodel:gamma_0", "train:gamma_0", "eval:gamma_0"]
    assert ablation.row_names(cfg) == ["baseline", "full", "gamma_0"]
    with pytest.raises(ValueError, match=r"unknown rows \['nope'\]"):
        ablation.select(jobs, cfg, ["full", "nope"])


def test_standard_errors_match_a_direct_computation() -> None:
    rng = np.random.default_rng(0)
    ids = [f"e{i}_0" for i in range(40)]

    def episodes(p: float) -> dict[str, dict]:
        return {i: {"instr_id": i, "success": bool(rng.random() < p), "spl": float(rng.random()), "rgs": bool(rng.random() < p / 2)}
                for i in ids}

    row, ref = episodes(0.4), episodes(0.3)
    se = ablation.standard_errors(row, {k: ref[k] for k in ids[:30]})  # the reference ran 30 of the 40
    for key, field in ablation.EPISODE_METRICS.items():
        x = 100.0 * np.array([float(row[i][field]) for i in ids])
        assert se[f"{key}_se"] == pytest.approx(x.std(ddof=1) / np.sqrt(40))
        d = 100.0 * np.array([float(row[i][field]) - float(ref[i][field]) for i in ids[:30]])
        assert se[f"{key}_diff"] == pytest.approx(d.mean()) and se[f"{key}_diff_se"] == pytest.approx(d.std(ddof=1) / np.sqrt(30))
        assert se[f"{key}_diff_se_items"] == pytest.approx(se[f"{key}_diff_se"])  # one instruction per item here
    assert se["paired_n"] == 30
    assert ablation.standard_errors(None, ref) is None and "sr_diff" not in ablation.standard_errors(row, None)


@pytest.mark.parametrize("bad, match", [({"gammas": [0.0]}, "base_gamma"), ({"rows": ROWS[:1]}, "full"),
                                        ({"rows": ROWS + ROWS[:1]}, "duplicate"), ({"jobs": 0}, "jobs")])
def test_bad_configs_are_errors(tmp_path: Path, bad: dict, match: str) -> None:
    with pytest.raises((NavqInputError, ValueError), match=match):
        ablation.load(_config(tmp_path, **bad))


def test_a_failed_job_stops_its_dependants(tmp_path: Path) -> None:
    bad = ablation.Job("train:x", ["train", "agent", "--set", "no_such_key=1"], tmp_path / "x" / "best.pt", tmp_path / "x.log")
    after = ablation.Job("eval:x", ["score", "--help"], tmp_path / "y.json", tmp_path / "y.log", ("train:x",))
    with pytest.raises(NavqInputError, match="train:x failed"):
        ablation.run_jobs([bad, after], workers=2)
    assert not after.log.exists() and "no_such_key" in bad.log.read_text()


def _evaluated(folder: Path, episodes: list[dict]) -> None:
    """What navq eval leaves in a row folder: its summary and its per-episode file."""
    folder.mkdir(parents=True)
    n = len(episodes)
    summary = {"episodes": n, "n": n, **{k: 100.0 * sum(float(e[f]) for e in episodes) / n
                                         for k, f in {"osr": "success", "sr": "success", "spl": "spl", "rgs": "rgs", "rgspl": "spl"}.items()}}
    (folder / ablation.EVAL_FILE).write_text(json.dumps(summary))
    (folder / ablation.EPISODE_FILE).write_text(json.dumps(episodes))


def test_previous_results_fill_the_rows_not_run_here(tmp_path: Path) -> None:
    rows = ROWS + [{"name": "extra", "label": "(8) extra", "overrides": []}]
    cfg = ablation.load(_config(tmp_path, rows=rows))
    out = Path(cfg.out_dir)
    ep = [{"instr_id": f"e{i}", "success": i % 2 == 0, "spl": 0.5 * (i % 2 == 0), "rgs": False} for i in range(4)]
    _evaluated(out / "rows" / "baseline", ep)  # re-evaluated here, without its training folder
    _evaluated(out / "rows" / "extra", [dict(e, success=True, spl=1.0) for e in ep])
    earlier = ablation.results(cfg)
    earlier["table4"][0]["dev"] = {"spl": 7.0}
    earlier["table4"][1].update(test={"osr": 60.0, "sr": 60.0, "spl": 40.0, "rgs": 30.0, "rgspl": 20.0, "episodes": 4, "n": 4},
                                dev={"spl": 9.0}, se={"sr_se": 1.0, "spl_se": 1.0, "rgs_se": 1.0, "paired_n": 4})
    earlier["table4"][2]["test"]["sr"] = -1.0  # the earlier run's "extra" must not replace this run's
    prev = tmp_path / "previous.json"
    prev.write_text(json.dumps(earlier))

    res = ablation.write_tables(cfg, previous=prev)
    base, full, extra = res["table4"]
    assert full["test"]["sr"] == 60.0 and full["dev"] == {"spl": 9.0} and full["from"] == str(prev)
    assert base["dev"] == {"spl": 7.0} and "from" not in base  # its own numbers, the earlier selection metrics
    assert extra["test"]["sr"] == 100.0 and extra["se"]["sr_diff"] == 50.0 and "from" not in extra
    table = (out / "table4.md").read_text()
    assert "| (5) NavQ * | 60.0 | 60.0 | 40.0 |" in table
    assert "(1) history only |" in table and "(8) extra |" in table and str(prev) in table
    se = extra["se"]
    assert f"| +50.0 ± {se['sr_diff_se']:.1f} ({se['sr_diff_se_items']:.1f}) |" in table and "clustered by instruction item" in table
    # the rows came from other episodes: an error naming the file, nothing written over
    other = dict(earlier, eval="--synthetic val_unseen")
    prev.write_text(json.dumps(other))
    with pytest.raises(NavqInputError, match="previous.json.*val_unseen"):
        ablation.write_tables(cfg, previous=prev)
    prev.write_text("{not json")
    with pytest.raises(NavqInputError, match="previous.json"):
        ablation.write_tables(cfg, previous=prev)


@pytest.mark.slow
def test_tiny_ablation_end_to_end(tmp_path: Path) -> None:
    """Q-models, agents and evals through `navq ablate`; tables with every row's numbers."""
    qrecipe = ["encoder=hash", "model.in_dim=384", "model.q_dim=384", "model.d_model=32", "model.n_head=2", "model.n_layer=1",
               "data.train_seeds=(0,4)", "data.val_seeds=(100000,100002)", "data.max_len=6", "data.val_samples=32",
               "batch_size=8", "mae_iters=2", "iters=4", "eval_every=4", "warmup_iters=1"]
    base_q = tmp_path / "q"
    subprocess.run([sys.executable, "-m", "navq_core.cli", "train", "qmodel", "--set", *qrecipe, f"out_dir={base_q}"],
                   cwd=REPO, check=True, capture_output=True)
    agent = tmp_path / "agent.yaml"
    agent.write_text(yaml.safe_dump({
        "encoder": "hash", "model": {"hidden": 32, "n_head": 2, "text_layers": 1, "pano_layers": 1, "ge_layers": 1, "le_layers": 1,
                                     "fe_layers": 1, "max_text_len": 48, "dropout": 0.0},
        "data": {"train_seeds": [0, 4], "dev_seeds": [100000, 100002], "episodes_per_house": 2, "max_dev_episodes": 4},
        "pretrain_iters": 2, "dagger_iters": 1, "batch_size": 4, "eval_every": 3, "threads": 1}))
    cfg = _config(tmp_path, agent_config=str(agent), qmodel=str(base_q / "best.pt"), qmodel_overrides=qrecipe,
                  eval_args=["--synthetic", "test_unseen", "--houses", "2", "--episodes-per-house", "1"])
    proc = subprocess.run([sys.executable, "-m", "navq_core.cli", "ablate", "--config", str(cfg)], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "abl"
    res = json.loads((out / "results.json").read_text())
    assert [r["name"] for r in res["table4"]] == ["baseline", "full"] and [g["gamma"] for g in res["gamma"]] == [0.0, 0.5]
    assert all(r["test"]["episodes"] == 2 and 0 <= r["test"]["sr"] <= 100 for r in res["table4"] + res["gamma"])
    assert res["gamma"][1]["test"] == res["table4"][1]["test"]  # the base gamma's row is the full model
    table = (out / "table4.md").read_text()
    assert "(1) history only" in table and "–" not in table and (out / "table4.png").stat().st_size > 0
    assert (out / "gamma.png").stat().st_size > 0
    assert (out / "gamma/gamma_0/job.log").read_text().startswith("$ navq train agent")
    # navq eval --per-episode wrote what the standard errors come from; it agrees with the summary
    for r in res["table4"]:
        per = json.loads((out / "rows" / r["name"] / "per_episode.json").read_text())
        assert len(per) == 2 and 100.0 * sum(e["success"] for e in per) / 2 == pytest.approx(r["test"]["sr"])
        assert r["se"]["paired_n"] == 2
    assert res["table4"][0]["se"]["spl_diff"] == 0.0 and "SE(SPL)" in table
    # a second run has nothing left to do
    again = subprocess.run([sys.executable, "-m", "navq_core.cli", "ablate", "--config", str(cfg), "--dry-run"], cwd=REPO,
                           capture_output=True, text=True, check=True)
    assert json.loads(again.stdout.strip().splitlines()[-1])["todo"] == 0
