"""Subcommands of the ``cartpole`` command line, one module each.

Each module defines ``register(subparsers)``, which adds its parser and sets
``func`` to a callable ``run(args) -> int`` (the exit status).  Its name and the
``help=`` line it registers are also in ``cartpole_ros.cli.main.COMMANDS``, so that
``cartpole --help`` lists the commands without importing them (test_packaging.py
checks the two agree); ``cartpole COMMAND`` imports that command's module only.
"""
