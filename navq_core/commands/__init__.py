"""CLI subcommands. Each module exposes ``register(subparsers)``; the parser it adds sets
``func(args) -> dict | None``, the JSON summary the CLI prints last."""

from navq_core.commands import bench, demo, qgt, score, synth

COMMANDS = [demo.register, qgt.register, score.register, synth.register, bench.register]
