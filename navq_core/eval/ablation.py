"""The paper's ablations (Table 4: the future branch; Table 5: the decay ratio gamma).

An :class:`AblationConfig` (YAML, ``config/ablate_*.yaml``) names a base agent config, the
budget every row shares, the rows of Table 4 as ``--set`` overrides, and the gammas of the
gamma table. :func:`plan` turns it into jobs -- ``navq train qmodel`` (one Q-model per
gamma other than the base's), ``navq train agent`` (one per row), ``navq eval`` (each
agent's best checkpoint on the evaluation split) -- run as subprocesses of the documented
CLI, ``jobs`` at a time. A finished job leaves its CLI summary (``train.json`` /
``eval.json``) and is skipped next time; an interrupted training continues from its
``last.pt`` (``--resume``).
:func:`write_tables` writes ``table4.md``, ``gamma.md``, ``results.json`` and two PNGs.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import re

from navq_core import config
from navq_core.config import ConfigError, allowed, check_fields
from navq_core.constants import DEFAULT_GAMMA
from navq_core.errors import NavqInputError
from navq_core.eval.stats import item_of, mean_se

log = logging.getLogger(__name__)

METRIC_KEYS = ("osr", "sr", "spl", "rgs", "rgspl")
BEST_CKPT = "best.pt"
TRAIN_FILE, EVAL_FILE, PRED_FILE, LOG_FILE = "train.json", "eval.json", "predictions.json", "job.log"
EPISODE_FILE = "per_episode.json"  # navq eval --per-episode: the standard errors come from it
FULL_ROW = "full"  # the Table 4 row that is also the gamma table's row at the base gamma
REFERENCE_ROW = "baseline"  # the paired differences are taken against this row (history-only)
EPISODE_METRICS = {"sr": "success", "spl": "spl", "rgs": "rgs"}  # table column -> EpisodeResult field
ROW_NAME = re.compile(r"[A-Za-z0-9_.-]+")  # a row's name is its folder under out_dir


def _row_name_problem(name: str) -> str:
    return "" if ROW_NAME.fullmatch(name) and name not in (".", "..") else "not a folder name"


@dataclass
class AblationRow:
    name: str = allowed(check=_row_name_problem, says="a folder name (letters, digits, _ . -)")  # a short id
    label: str = allowed(says="the table's row label")
    overrides: tuple[str, ...] = allowed((), says="agent --set overrides")  # agent --set overrides on top of the shared ones

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class AblationConfig:
    agent_config: str = allowed("config/agent_synthetic.yaml", says="an agent config file")
    agent_overrides: tuple[str, ...] = allowed((), says="agent --set overrides")  # shared by every row (the budget)
    qmodel: str = allowed("checkpoints/synthetic/qmodel.pt", says="a Q-model checkpoint path")  # the base Q-model (trained with base_gamma)
    base_gamma: float = allowed(DEFAULT_GAMMA, ge=0.0, le=1.0)
    qmodel_config: str = allowed("config/qmodel_small.yaml", says="a Q-model config file")  # recipe of the gamma table's Q-models
    qmodel_overrides: tuple[str, ...] = allowed((), says="Q-model --set overrides")  # (should reproduce the base Q-model's recipe)
    gammas: tuple[float, ...] = allowed((), ge=0.0, le=1.0)  # the paper: 0, 0.3, 0.5, 0.7
    eval_args: tuple[str, ...] = allowed(("--synthetic", "test_unseen", "--houses", "40", "--episodes-per-house", "2"), says="navq eval arguments")
    rows: tuple[AblationRow, ...] = ()
    out_dir: str = allowed("runs/ablate", says="a folder")
    jobs: int = allowed(2, ge=1)  # jobs run side by side (one torch thread each)

    def __post_init__(self) -> None:
        check_fields(self)
        names = [r.name for r in self.rows]
        if len(set(names)) != len(names):
            raise ConfigError("rows", names, "row names must be unique (a duplicate)")
        if self.gammas and FULL_ROW not in names:
            raise ConfigError("rows", names, f"the gamma table needs a row named {FULL_ROW!r} (the full model)")
        if self.base_gamma not in self.gammas and self.gammas:
            raise ConfigError("gammas", self.gammas, f"must include base_gamma ({self.base_gamma})")


def load(path: str | Path, overrides: Sequence[str] = ()) -> AblationConfig:
    return config.load_config(AblationConfig, path, overrides)


@dataclass
class Job:
    """One CLI call; its JSON summary is written to ``output`` when it succeeds (= done)."""

    name: str
    argv: list[str]
    output: Path
    log: Path
    after: tuple[str, ...] = ()  # jobs that must finish first

    @property
    def done(self) -> bool:
        return self.output.is_file()

    def command(self) -> str:
        return " ".join(["navq", *self.argv])


def gamma_name(gamma: float) -> str:
    return f"gamma_{gamma:g}".replace(".", "p")


def plan(cfg: AblationConfig) -> list[Job]:
    """Every job of the ablation, in dependency order."""
    out = Path(cfg.out_dir)
    jobs: list[Job] = []
    agents: list[tuple[str, Path]] = []  # (job name, run folder)

    def agent(name: str, folder: Path, overrides: Sequence[str], after: tuple[str, ...] = ()) -> None:
        argv = ["train", "agent", "--config", cfg.agent_config, "--resume", "--set", *cfg.agent_overrides, *overrides, f"out_dir={folder}"]
        jobs.append(Job(f"train:{name}", argv, folder / TRAIN_FILE, folder / LOG_FILE, after))
        agents.append((name, folder))

    others = [g for g in cfg.gammas if g != cfg.base_gamma]
    for gamma in others:  # first: the gamma table's agents wait on these
        qdir = out / "qmodels" / gamma_name(gamma)
        argv = ["train", "qmodel", "--config", cfg.qmodel_config, "--resume", "--set", *cfg.qmodel_overrides, f"gamma={gamma}", f"out_dir={qdir}"]
        jobs.append(Job(f"qmodel:{gamma_name(gamma)}", argv, qdir / TRAIN_FILE, qdir / LOG_FILE))
    for row in cfg.rows:
        agent(row.name, out / "rows" / row.name, [f"qmodel={cfg.qmodel}", *row.overrides])
    full = next((r for r in cfg.rows if r.name == FULL_ROW), None)
    for gamma in others:
        g, qdir = gamma_name(gamma), out / "qmodels" / gamma_name(gamma)
        agent(g, out / "gamma" / g, [*full.overrides, f"qmodel={qdir / BEST_CKPT}", f"gamma={gamma}"], (f"qmodel:{g}",))
    for name, folder in agents:
        argv = ["eval", *cfg.eval_args, "--checkpoint", str(folder / BEST_CKPT), "--out", str(folder / PRED_FILE),
                "--per-episode", str(folder / EPISODE_FILE)]
        jobs.append(Job(f"eval:{name}", argv, folder / EVAL_FILE, folder / "eval.log", (f"train:{name}",)))
    return jobs


def row_names(cfg: AblationConfig) -> list[str]:
    """What ``--only`` accepts: the Table 4 rows and the gamma table's rows."""
    return [r.name for r in cfg.rows] + [gamma_name(g) for g in cfg.gammas if g != cfg.base_gamma]


def select(jobs: list[Job], cfg: AblationConfig, names: Sequence[str]) -> list[Job]:
    """The jobs of the named rows and the jobs they wait on (a gamma row's Q-model)."""
    unknown = sorted(set(names) - set(row_names(cfg)))
    if unknown:
        raise ValueError(f"--only: unknown rows {unknown}; the config's rows are {row_names(cfg)}")
    by_name = {j.name: j for j in jobs}
    keep = {j.name for j in jobs if j.name.split(":", 1)[1] in names}
    stack = list(keep)
    while stack:
        for dep in by_name[stack.pop()].after:
            if dep not in keep:
                keep.add(dep)
                stack.append(dep)
    return [j for j in jobs if j.name in keep]


def _run(job: Job) -> dict:
    """Run one job (``python -m navq_core.cli``); its JSON summary becomes its output."""
    job.log.parent.mkdir(parents=True, exist_ok=True)
    with open(job.log, "w", encoding="utf-8") as f:
        f.write(f"$ {job.command()}\n")
        f.flush()
        proc = subprocess.run([sys.executable, "-m", "navq_core.cli", *job.argv], stdout=subprocess.PIPE, stderr=f, text=True)
        f.write(proc.stdout)
    if proc.returncode != 0:
        raise NavqInputError(f"{job.name} failed with exit status {proc.returncode}; see its log", job.log)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    job.output.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def run_jobs(jobs: list[Job], workers: int, progress=None) -> None:
    """Run the jobs that are not done, ``workers`` at a time, each once its dependencies are done.

    A failed job stops new starts; the running ones finish, then its error is raised.
    """
    by_name = {j.name: j for j in jobs}
    for job in jobs:
        unknown = [d for d in job.after if d not in by_name]
        if unknown:
            raise NavqInputError(f"{job.name} depends on {unknown}, which no job produces", "ablation plan")
    todo = [j for j in jobs if not j.done]
    for job in jobs:
        if job.done:
            log.info("skip %s (done: %s)", job.name, job.output)
    running: dict = {}
    error: BaseException | None = None
    with ThreadPoolExecutor(max_workers=workers) as pool:
        while (todo and error is None) or running:
            ready = [j for j in todo if all(by_name[d].done for d in j.after)]
            while error is None and ready and len(running) < workers:
                job = ready.pop(0)
                todo.remove(job)
                log.info("start %s: %s", job.name, job.command())
                running[pool.submit(_run, job)] = job
            if not running:
                raise NavqInputError(f"jobs {[j.name for j in todo]} wait on jobs that did not produce their output", "ablation plan")
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                job = running.pop(fut)
                if fut.exception() is not None:
                    error = error or fut.exception()
                elif progress is not None:
                    progress(job)
    if error is not None:
        raise error


# ----------------------------------------------------------------------------- tables
def _metrics(folder: Path) -> dict | None:
    path = folder / EVAL_FILE
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    return {k: float(data[k]) for k in METRIC_KEYS} | {"episodes": int(data.get("episodes", 0)), "n": int(data.get("n", data.get("episodes", 0)))}


def _dev(folder: Path) -> dict | None:
    """The dev metrics of the selected checkpoint (the best dev SPL in metrics.jsonl)."""
    path = folder / "metrics.jsonl"
    if not path.is_file():
        return None
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return max((r["dev"] for r in rows), key=lambda m: m["spl"], default=None)


def _episodes(folder: Path) -> dict[str, dict] | None:
    path = folder / EPISODE_FILE
    if not path.is_file():
        return None
    return {e["instr_id"]: e for e in json.loads(path.read_text())}


def standard_errors(episodes: dict[str, dict] | None, reference: dict[str, dict] | None) -> dict | None:
    """Per metric (x 100): the row's standard error and, over the episodes both rows ran,
    the paired difference to the reference row with its standard error, over episodes
    (``_diff_se``) and clustered by instruction item (``_diff_se_items``, the honest one on
    REVERIE: an item's three instructions share a start and a goal)."""
    if not episodes:
        return None
    out: dict = {}
    shared = sorted(set(episodes) & set(reference)) if reference else []
    for key, field in EPISODE_METRICS.items():
        _, out[f"{key}_se"] = mean_se({i: 100.0 * float(e[field]) for i, e in episodes.items()})
        if shared:
            diff = {i: 100.0 * (float(episodes[i][field]) - float(reference[i][field])) for i in shared}
            out[f"{key}_diff"], out[f"{key}_diff_se"] = mean_se(diff)
            out[f"{key}_diff_se_items"] = mean_se(diff, item_of)[1]
    out["paired_n"] = len(shared)
    return out


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def _fmt(m: dict | None) -> list[str]:
    return [f"{m[k]:.1f}" for k in METRIC_KEYS] if m else ["–"] * len(METRIC_KEYS)


def format_se_columns(se: dict | None) -> list[str]:
    """The SE columns: SPL's standard error, and SR / SPL / RGS minus the reference row's."""
    if not se:
        return ["–"] * 4
    cols = [f"{se['spl_se']:.1f}"]
    for key in EPISODE_METRICS:
        if key + "_diff" not in se:
            cols.append("–")
            continue
        by_item = se.get(key + "_diff_se_items")  # absent in results.json of before it was added
        cols.append(f"{se[key + '_diff']:+.1f} ± {se[key + '_diff_se']:.1f}" + (f" ({by_item:.1f})" if by_item is not None else ""))
    return cols


def results(cfg: AblationConfig) -> dict:
    out = Path(cfg.out_dir)
    reference = _episodes(out / "rows" / REFERENCE_ROW)

    def entry(folder: Path) -> dict:
        return {"test": _metrics(folder), "dev": _dev(folder), "se": standard_errors(_episodes(folder), reference)}

    table4 = [{"name": r.name, "label": r.label, **entry(out / "rows" / r.name)} for r in cfg.rows]
    gamma = []
    for g in cfg.gammas:
        folder = out / "rows" / FULL_ROW if g == cfg.base_gamma else out / "gamma" / gamma_name(g)
        gamma.append({"gamma": g, **entry(folder)})
    return {"eval": " ".join(cfg.eval_args), "reference": REFERENCE_ROW, "table4": table4, "gamma": gamma}


def merge_previous(res: dict, previous: dict, source: str) -> None:
    """Fill, in place, the rows this run has not evaluated from an earlier run's ``results.json``.

    A row (by name; gamma rows by gamma) with no test metrics here takes the earlier entry
    whole, marked ``"from": source``; a row evaluated here keeps its own numbers and only
    borrows the earlier selection (dev) metrics when it has none (an eval of a shipped
    checkpoint, without its training folder). The earlier run must have evaluated the same
    episodes: its paired differences are to its own reference row.

    Raises:
        NavqInputError: the earlier run evaluated other episodes or against another reference row.
    """
    if previous.get("eval") != res["eval"] or previous.get("reference") != res["reference"]:
        raise NavqInputError(f"evaluated with `{previous.get('eval')}` against {previous.get('reference')!r}, "
                             f"not this config's `{res['eval']}` against {res['reference']!r}", source)

    def fill(rows: list[dict], earlier: list[dict], key: str) -> None:
        by_key = {r[key]: r for r in earlier}
        for row in rows:
            old = by_key.get(row[key])
            if old is None or not old.get("test"):
                continue
            if row["test"] is None:
                row.update(test=old["test"], dev=old.get("dev"), se=old.get("se"), **{"from": source})
            elif row["dev"] is None:
                row["dev"] = old.get("dev")

    fill(res["table4"], previous.get("table4", []), "name")
    fill(res["gamma"], previous.get("gamma", []), "gamma")


def write_tables(cfg: AblationConfig, previous: str | Path | None = None) -> dict:
    """table4.md, gamma.md, results.json, table4.png, gamma.png under out_dir.

    ``previous``: an earlier run's ``results.json`` whose rows fill the ones not run here
    (:func:`merge_previous`); the tables mark them.
    """
    out = Path(cfg.out_dir)
    res = results(cfg)
    if previous is not None:
        try:
            earlier = json.loads(Path(previous).read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise NavqInputError(f"cannot read an earlier ablation's results: {err}", previous) from None
        merge_previous(res, earlier, str(previous))
    ref = res["reference"]
    head = ["", *[k.upper() for k in METRIC_KEYS], "n", "SE(SPL)", *[f"Δ{k.upper()} vs {ref}" for k in EPISODE_METRICS]]
    note = (f"SE: standard error over episodes; Δ: the paired difference to the `{ref}` row over the same episodes "
            "(mean ± standard error over episodes, and in brackets clustered by instruction item). "
            "Dashes: not run, or no per-episode file.")
    if previous is not None:
        note += f" Rows marked * come from an earlier run ({previous})."

    def cells(r: dict) -> list[str]:
        return [*_fmt(r["test"]), str(r["test"]["n"]) if r["test"] else "–", *format_se_columns(r["se"])]

    def mark(r: dict) -> str:  # a row read back from the earlier run
        return " *" if "from" in r else ""

    t4 = markdown_table(head, [[r["label"] + mark(r), *cells(r)] for r in res["table4"]])
    (out / "table4.md").write_text(f"Table 4 (future branch), `navq eval {res['eval']}`:\n\n{t4}\n{note}\n")
    gt = markdown_table(["gamma", *head[1:]], [[f"{g['gamma']:g}" + mark(g), *cells(g)] for g in res["gamma"]])
    (out / "gamma.md").write_text(f"Decay ratio gamma (Q-model and agent retrained per gamma), `navq eval {res['eval']}`:\n\n{gt}\n{note}\n")
    (out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    _plot(res, out)
    return res


def _plot(res: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = [r for r in res["table4"] if r["test"]]
    if rows:
        fig, ax = plt.subplots(figsize=(9, 4))
        x = np.arange(len(rows))
        for k, key in enumerate(("sr", "spl", "rgs")):
            errors = [r["se"][f"{key}_se"] if r.get("se") else 0.0 for r in rows]  # one standard error
            ax.bar(x + (k - 1) * 0.27, [r["test"][key] for r in rows], 0.27, yerr=errors, capsize=3, label=key.upper())
        ax.set_xticks(x, [r["name"] for r in rows], rotation=20)
        ax.set(title="future-branch ablation (error bars: 1 SE over episodes)", ylabel="%")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "table4.png")
        plt.close(fig)
    pts = [g for g in res["gamma"] if g["test"]]
    if pts:
        fig, ax = plt.subplots(figsize=(5, 4))
        for key in ("sr", "spl", "rgs"):
            ax.plot([g["gamma"] for g in pts], [g["test"][key] for g in pts], marker="o", label=key.upper())
        ax.set(title="decay ratio", xlabel="gamma", ylabel="%")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "gamma.png")
        plt.close(fig)


__all__ = ["AblationConfig", "AblationRow", "Job", "load", "merge_previous", "plan", "results", "row_names", "run_jobs", "select",
           "standard_errors", "write_tables"]
