"""navq: the command line.

Examples::

    navq qgt --connectivity-dir ../shared/data/reverie/connectivity --features random:512 \
        --gamma 0.5 --out /tmp/q.npz
    navq score --data-dir ../shared/data/reverie --split val_seen --preds preds.json
    navq synth --seed 3 --describe --png /tmp/house3.png
    navq bench qgt

Every command prints a one-line JSON summary as its last line. Bad input (a malformed
file, unknown ids, NaN features) is reported as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence

from navq_core.errors import NavqInputError

EXIT_BAD_INPUT = 2  # the conventional "usage / bad input" status (argparse uses it too)


def build_parser() -> argparse.ArgumentParser:
    from navq_core.commands import COMMANDS

    parser = argparse.ArgumentParser(prog="navq", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for register in COMMANDS:
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        summary = args.func(args)
    except NavqInputError as err:
        print(f"navq {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"navq {args.command}: interrupted", file=sys.stderr)
        return 130
    if summary is not None:
        print(json.dumps(summary, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
