"""Subcommands of the ``cartpole`` command line, one module each.

Each module defines ``register(subparsers)``, which adds its parser and sets
``func`` to a callable ``run(args) -> int`` (the exit status).
"""
