"""``navq ablate``: the paper's ablation tables, trained and evaluated from one config.

    navq ablate --config config/ablate_synthetic.yaml            # train + eval every row, write tables
    navq ablate --config config/ablate_synthetic.yaml --dry-run  # print the commands only
    navq ablate --config config/ablate_synthetic.yaml --tables-only
    navq ablate --config config/ablate_reverie_text.yaml --only fe_only gt_fe   # some rows only
    navq ablate --config config/ablate_reverie_text.yaml --tables-only --previous docs/ablation_reverie_text/results.json

Each row is ``navq train agent`` with the row's overrides then ``navq eval`` of its best
checkpoint; the gamma table adds a ``navq train qmodel`` per gamma. Jobs whose output
exists are skipped, so an interrupted run continues where it stopped. Writes
``table4.md``, ``gamma.md``, ``results.json``, ``table4.png`` and ``gamma.png`` in out_dir;
the tables give each row's standard error and its paired difference to the history-only
row (``baseline``) over the same episodes, from the per-episode files the evals write.
``--previous`` fills the rows this out_dir has not evaluated from an earlier run's
``results.json`` (marked * in the tables): rows measured in another session stay in the table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from navq_core.errors import CommandInterrupted, NavqInputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ablate", help="train and evaluate the paper's ablation rows, write the tables", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, required=True, help="ablation YAML (see config/ablate_synthetic.yaml)")
    p.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE", help="config overrides, e.g. --set jobs=1 out_dir=runs/abl")
    p.add_argument("--only", nargs="+", default=None, metavar="ROW", help="run only these rows (Table 4 names, or gamma_0p3 ...) and what they wait on; the tables show every finished row")
    p.add_argument("--dry-run", action="store_true", help="print the jobs and their commands, run nothing")
    p.add_argument("--tables-only", action="store_true", help="write the tables from the finished jobs, run nothing")
    p.add_argument("--previous", type=Path, default=None, metavar="RESULTS_JSON",
                   help="an earlier run's results.json (same eval episodes): its rows fill the ones not evaluated here, marked *")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from navq_core.eval import ablation

    cfg = ablation.load(args.config, args.overrides)
    jobs = ablation.plan(cfg)
    if args.only:
        try:
            jobs = ablation.select(jobs, cfg, args.only)
        except ValueError as err:
            raise NavqInputError(str(err), args.config) from None
    if args.dry_run:
        for job in jobs:
            print(f"{'done' if job.done else 'todo'}  {job.name:24s} {job.command()}")
        return {"command": "ablate", "jobs": len(jobs), "todo": sum(not j.done for j in jobs)}
    interrupted = False
    if not args.tables_only:
        todo = [j for j in jobs if not j.done]
        try:  # Ctrl-C: the tables of the rows that finished, then exit 130 (a rerun continues the rest)
            with tqdm(total=len(todo), desc="ablation jobs", unit="job") as bar:
                ablation.run_jobs(jobs, cfg.jobs, progress=lambda job: bar.update(1))
        except KeyboardInterrupt:
            interrupted = True
    res = ablation.write_tables(cfg, previous=args.previous)
    print((Path(cfg.out_dir) / "table4.md").read_text())
    print((Path(cfg.out_dir) / "gamma.md").read_text())
    summary = {"command": "ablate", "out_dir": cfg.out_dir, "rows": len(res["table4"]), "gammas": len(res["gamma"])}
    if interrupted:
        raise CommandInterrupted(summary)
    return summary
