"""``cartpole analyze``: step-response, estimation, latency and rate metrics of a bag."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "analyze",
        help="step-response metrics, estimation error, loop latency and topic rates of a bag",
        description=(
            "Analyse a recorded run: rise time (10-90 %), 2 % settling time, overshoot and "
            "steady-state error of the cart's step response (the step: the last change of "
            "/cartpole/reference, or the controller's reference parameter), max |theta|, max |u|, "
            "RMS estimation error against /cartpole/true_state (matched by stamp), loop latency "
            "(voltage_cmd log time - stamp; not applicable in lockstep mode) and per-topic "
            "rates and gaps. The reference parameter comes from --params FILE, else "
            "DIR/params.yaml, else the shipped config/gains.yaml. See docs/bags.md."
        ),
    )
    parser.add_argument("bag", type=Path, metavar="DIR", help="bag directory (with metadata.yaml)")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON (NaN as null)")
    parser.add_argument("--params", type=Path, metavar="FILE", help="parameter file of the run")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cartpole_ros.orchestration.bag.analysis import analyze_bag, dumps, format_report

    report = analyze_bag(args.bag, args.params)
    print(dumps(report) if args.json else format_report(report))
    return 0
