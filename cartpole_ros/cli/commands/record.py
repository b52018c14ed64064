"""``cartpole record``: record topics into a rosbag2 bag (or ``--recover`` a killed one)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cartpole_ros.core.errors import CartpoleError


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "record",
        help="record topics into a rosbag2 bag (mcap or sqlite3)",
        description=(
            "Record topics into a new rosbag2 bag directory. Default topics: every "
            "/cartpole/* topic plus /clock and /diagnostics, re-checked every 0.5 s. "
            "Stop with Ctrl-C or SIGTERM: the bag is closed cleanly and per-topic counts "
            "are printed. See docs/bags.md."
        ),
    )
    parser.add_argument("topics", nargs="*", metavar="TOPIC", help="topics to record (default: see above)")
    parser.add_argument("-o", "--output", type=Path, metavar="DIR", help="bag directory to create (must not exist)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="storage plugin (default mcap)")
    parser.add_argument(
        "--wait-for",
        action="append",
        default=[],
        metavar="TOPIC[:TYPE],...",
        help="topics that must be subscribed (and matched to the publishers seen so far) "
        "before --ready-file is written; with TYPE (not needed for the contract topics) the "
        "subscription is made before any publisher exists",
    )
    parser.add_argument(
        "--subscribe",
        action="append",
        default=[],
        metavar="TOPIC[:TYPE],...",
        help="also subscribe to these topics at start-up, before any publisher exists (like --wait-for), "
        "without making --ready-file wait for them (e.g. /cartpole/reference, which may never get a publisher)",
    )
    parser.add_argument(
        "--ready-file", type=Path, metavar="PATH", help="file written (JSON) once the --wait-for topics are subscribed"
    )
    parser.add_argument(
        "--ready-when",
        choices=("subscribed", "matched"),
        default="subscribed",
        help="subscribed (default): ready before the publishers exist; matched: each --wait-for "
        "topic also has a matched publisher (no first-message loss; see docs/bags.md)",
    )
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--flush-period", type=float, default=1.0, metavar="S",
        help="push data to the file every S seconds: a SIGKILL loses at most this much (default 1)",
    )
    parser.add_argument("--depth", type=int, default=1000, metavar="N", help="subscription queue depth (default 1000)")
    parser.add_argument(
        "--recover",
        type=Path,
        metavar="DIR",
        help="do not record: rebuild a readable bag and its metadata.yaml from what a killed "
        "recorder left in DIR",
    )
    parser.set_defaults(func=run)


def _split(items: list[str]) -> tuple[str, ...]:
    return tuple(t for item in items for t in item.split(",") if t.strip())


def run(args: argparse.Namespace) -> int:
    if args.recover is not None:
        if args.output is not None or args.topics:
            raise CartpoleError("--recover DIR takes no -o or TOPIC arguments")
        return _recover(args.recover)
    if args.output is None:
        raise CartpoleError("-o/--output DIR is required")
    from cartpole_ros.orchestration.bag.recorder import RecordOptions, run_recorder

    options = RecordOptions(
        output=args.output,
        storage=args.storage,
        topics=tuple(args.topics),
        wait_for=_split(args.wait_for),
        early=_split(args.subscribe),
        ready_file=args.ready_file,
        ready_when=args.ready_when,
        duration=args.duration,
        flush_period=args.flush_period,
        depth=args.depth,
    )
    run_recorder(options)
    return 0


def _recover(bagdir: Path) -> int:
    from cartpole_ros.orchestration.bag.recover import recover
    from cartpole_ros.orchestration.progress import Progress

    size_mb = sum(f.stat().st_size for f in Path(bagdir).glob("*.mcap")) / 1e6 if Path(bagdir).is_dir() else 0.0
    with Progress("recover", total=size_mb or None, unit="MB", fmt=".1f") as bar:  # terminal only (MCAP: by bytes)
        result = recover(bagdir, progress=lambda pos: bar.update(pos / 1e6))
    if result.intact:
        total = sum(result.counts.values())
        print(f"{bagdir}: bag is intact ({total} messages); nothing to recover")
        return 0
    total = sum(result.counts.values())
    print(f"{bagdir}: recovered {total} messages ({result.storage}); {result.note}")
    width = max((len(t) for t in result.counts), default=0)
    for topic, n in sorted(result.counts.items()):
        print(f"  {topic:<{width}}  {n}")
    for topic, why in sorted(result.skipped.items()):
        print(f"  {topic}  skipped: {why}", file=sys.stderr)
    print(f"  damaged original kept as {result.damaged_file}")
    return 0
