"""The ``cartpole`` command: one subcommand per module in ``cartpole_ros.cli.commands``.

``cartpole COMMAND ...`` imports that command's module only.  The top-level parser lists every
command from :data:`COMMANDS` (its name and the one-line help its module registers, kept equal by
test_packaging.py); once the command is known, its module alone builds its parser.  Everything
argparse prints (``cartpole --help``, ``cartpole COMMAND --help``, an unknown command, a bad
option) and every exit status are what one parser holding all the commands gives:
:func:`build_parser` is that parser, importing every command (for tools and tests).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from cartpole_ros.core.errors import CartpoleError

# Name -> the help line shown by `cartpole --help`, in that order.  A command whose module is
# missing (a feature not installed) is left out rather than breaking every other subcommand.
COMMANDS = {
    "design": "compute K, Nbar, L for a rig; print its design report",
    "launch": "run the plant, observer and controller nodes as separate processes",
    "reset": "recover the rig: reset the plant, the observer and the controller (their ~/reset services)",
    "record": "record topics into a rosbag2 bag (mcap or sqlite3)",
    "play": "replay a rosbag2 bag with its original timing",
    "reestimate": "re-run the observer offline over a bag's measurements and voltages",
    "analyze": "step-response metrics, estimation error, loop latency and topic rates of a bag",
    "plot": "plot a recorded run (cart position, pendulum angle, voltage, estimation error)",
    "paper": "run the paper's experiments through the graph (lockstep), record them, draw Figs. 8-11 "
             "(the paper's rig, Table 1, only)",
    "bench": "timing benchmark: the bare rclpy floor vs the real graph, lockstep speed, core step",
    "montecarlo": "how often does a design hold the pendulum over rigs drawn from tolerances (Dask)",
    "sweep": "a grid of designs / rigs / loop conditions (one design per grid point), on Dask",
    "view": "live view in Foxglove: serve the graph's topics and a 3D scene of the rig over WebSocket",
    "animate": "animate a recorded run: the cart and pendulum to scale, x, theta, u beside it (GIF or MP4)",
    "device-emulator": "emulate the serial rig's firmware on a pseudo-terminal (simulator physics inside)",
    "conformance": "check a running rig driver against the topic contract (pass/fail per check, measured figures)",
}
SUBCOMMANDS = tuple(COMMANDS)


def module_name(command: str) -> str:
    """The module of ``command``: ``device-emulator`` -> ``cartpole_ros.cli.commands.device_emulator``."""
    return f"cartpole_ros.cli.commands.{command.replace('-', '_')}"


def installed_commands() -> list[str]:
    """The commands whose module is there (found, not imported)."""
    return [name for name in COMMANDS if importlib.util.find_spec(module_name(name)) is not None]


def _parser(commands: list[str], real: tuple[str, ...] | list[str]) -> argparse.ArgumentParser:
    """The top-level parser; the commands in ``real`` get their module's parser, the others a stand-in
    with their help line only (it takes any arguments, so that a first pass can find the command)."""
    parser = argparse.ArgumentParser(
        prog="cartpole",
        description="Cart-inverted-pendulum rig emulator on ROS 2: design, run, record, replay.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in commands:
        if name in real:
            importlib.import_module(module_name(name)).register(sub)
        else:
            sub.add_parser(name, help=COMMANDS[name], add_help=False)
    return parser


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command (imports all of them)."""
    names = installed_commands()
    return _parser(names, names)


def command_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser for ``cartpole ARGV``: the top-level one with only the command named in ``argv`` imported.

    A first pass with stand-ins finds the command; it ends the program itself where the full parser
    would, with the same text (``--help`` before the command, no command, an unknown one)."""
    names = installed_commands()
    first, _rest = _parser(names, ()).parse_known_args(argv)
    return _parser(names, (first.command,))


# The commands whose process joins the ROS graph itself (the launcher's watcher, the recorder,
# the player, the viewer, the conformance probe, reset).  Their participants take the nodes'
# transport -- UDP on loopback, no shared memory -- from the start of the process, before any
# participant exists (Fast DDS reads its profiles file once per process): rmw's own LOCALHOST
# set-up adds shared memory, whose port check can stall a participant's sends for 333 ms when
# another participant joins (docs/reliability.md, "Stalls when participants join").
GRAPH_COMMANDS = frozenset({"launch", "reset", "record", "play", "view", "conformance"})


def _graph_transport() -> None:
    import os

    from cartpole_ros.ros import dds_transport

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # as each of these commands does
    dds_transport.apply(os.environ)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = command_parser(argv)  # imports the one command: seconds for some on a loaded machine
    except KeyboardInterrupt:  # Ctrl-C before anything started: no traceback
        return 130
    args = parser.parse_args(argv)
    try:
        if args.command in GRAPH_COMMANDS:
            _graph_transport()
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
