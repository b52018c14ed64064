"""``cartpole play``: republish a bag with its original timing."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "play",
        help="replay a rosbag2 bag with its original timing",
        description=(
            "Republish the serialized messages of a bag at the times they were logged "
            "(scaled by 1/RATE), with the QoS the recorded publishers offered. Waits up to "
            "--wait seconds for subscribers to be matched before the first message. "
            "See docs/bags.md."
        ),
    )
    parser.add_argument("bag", type=Path, metavar="DIR", help="bag directory (with metadata.yaml)")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    parser.add_argument("--loop", action="store_true", help="play again from the start until stopped")
    parser.add_argument("--start", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    parser.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="play only these topics")
    parser.add_argument(
        "--remap", action="append", default=[], metavar="FROM:=TO", help="publish topic FROM as TO"
    )
    parser.add_argument(
        "--clock",
        nargs="?",
        type=float,
        const=100.0,
        default=None,
        metavar="HZ",
        help="publish /clock with the bag time at HZ (default 100); a recorded /clock is not replayed",
    )
    parser.add_argument(
        "--wait", type=float, default=3.0, metavar="S",
        help="wait at most S seconds for subscribers before starting (default 3; 0: do not wait)",
    )
    from cartpole_ros.tools.view.process import add_view_arguments

    add_view_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cartpole_ros.orchestration.bag.player import PlayOptions, run_player
    from cartpole_ros.tools.view.process import Viewer

    with Viewer.from_args(args, params=args.bag / "params.yaml"):  # --view: the live view, its own process
        _play(args, PlayOptions, run_player)
    return 0


def _play(args, PlayOptions, run_player) -> None:
    run_player(
        PlayOptions(
            bagdir=args.bag,
            rate=args.rate,
            loop=args.loop,
            start=args.start,
            topics=tuple(args.topics),
            remaps=tuple(args.remap),
            clock_hz=args.clock,
            wait=args.wait,
        )
    )
