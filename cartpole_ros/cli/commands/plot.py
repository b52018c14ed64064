"""``cartpole plot``: a report figure of a recorded run (PNG)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "plot",
        help="plot a recorded run (cart position, pendulum angle, voltage, estimation error)",
        description=(
            "Draw a recorded run against time: cart position (true, measured, estimated, "
            "reference), pendulum angle (true, measured, estimated), the voltage command and the "
            "estimation error, titled with the bag name and the step-response metrics of "
            "`cartpole analyze`. Written as PNG (matplotlib, Agg). See docs/bags.md."
        ),
    )
    parser.add_argument("bag", type=Path, metavar="DIR", help="bag directory (with metadata.yaml)")
    parser.add_argument("-o", "--output", type=Path, metavar="PNG", help="output file (default DIR/plot.png; replaced if it exists)")
    parser.add_argument("--params", type=Path, metavar="FILE", help="parameter file of the run (reference, voltage limit)")
    parser.add_argument("--dpi", type=int, default=150, help="resolution (default 150)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cartpole_ros.orchestration.bag.plotting import plot_bag

    out = args.output if args.output is not None else args.bag / "plot.png"
    plot_bag(args.bag, out, params=args.params, dpi=args.dpi)
    print(f"wrote {out}")
    return 0
