"""CLI subcommands. Each module exposes ``register(subparsers)``; the parser it adds sets
``func(args) -> dict | None``, the JSON summary the CLI prints last.

Importing these modules stays cheap (``navq --help`` imports them all): each command
imports what it runs (torch, networkx, ...) inside its ``run``. ``bench`` is registered
apart, with the benchmarks plugins add (see :mod:`navq_core.cli`).
"""

from navq_core.commands import ablate, augment, eval, qgt, score, synth, train

COMMANDS = [train.register, eval.register, ablate.register, score.register, qgt.register, synth.register, augment.register]
