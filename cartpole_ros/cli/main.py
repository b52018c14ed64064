"""The ``cartpole`` command: one subcommand per module in ``cartpole_ros.cli.commands``."""

from __future__ import annotations

import argparse
import importlib
import sys

# Order is the order shown by --help.  A module that is missing (a feature not
# installed) is skipped rather than breaking every other subcommand.
SUBCOMMANDS = (
    "design",
    "launch",
    "reset",
    "record",
    "play",
    "reestimate",
    "analyze",
    "plot",
    "paper",
    "bench",
    "montecarlo",
    "sweep",
    "view",
    "animate",
    "device-emulator",
    "conformance",
)


from cartpole_ros.core.errors import CartpoleError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cartpole",
        description="Cart-inverted-pendulum rig emulator on ROS 2: design, run, record, replay.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"cartpole_ros.cli.commands.{name.replace('-', '_')}")
        except ModuleNotFoundError as exc:
            if exc.name == f"cartpole_ros.cli.commands.{name.replace('-', '_')}":
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        parser = build_parser()  # imports every command: seconds on a loaded machine
    except KeyboardInterrupt:  # Ctrl-C before anything started: no traceback
        return 130
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CartpoleError as exc:
        print(f"cartpole {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # `cartpole analyze | head`: the reader went away; not an error of ours.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
