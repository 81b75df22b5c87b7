"""CLI subcommands. Each module exposes ``register(subparsers)``; the parser it adds sets
``func(args) -> dict | None``, the JSON summary the CLI prints last."""

from navq_core.commands import ablate, bench, demo, eval, launch, qgt, robot_demo, score, synth, train

COMMANDS = [demo.register, robot_demo.register, launch.register, train.register, eval.register, ablate.register, score.register, qgt.register, synth.register, bench.register]
