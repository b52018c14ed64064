"""``cartpole reestimate``: re-run the observer over a bag with the gains of a params file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "reestimate",
        help="re-run the observer offline over a bag's measurements and voltages",
        description=(
            "Run the discrete observer of a parameter file over a bag's measured x, theta "
            "(/cartpole/joint_states) and the voltage that answered each sample "
            "(/cartpole/voltage_cmd, clamped), without ROS timing. Prints the RMS error of the "
            "new estimates against the recorded estimates and, where recorded, the true state. "
            "Gains: --params FILE, else DIR/params.yaml, else the shipped config/gains.yaml "
            "(with a notice). See docs/bags.md."
        ),
    )
    parser.add_argument("bag", type=Path, metavar="DIR", help="bag directory (with metadata.yaml)")
    parser.add_argument("--params", type=Path, metavar="FILE", help="parameter file with the gains to use")
    parser.add_argument(
        "-o", "--output", type=Path, metavar="OUT",
        help="write the new estimates: OUT.csv -> CSV, anything else -> a new bag directory with "
        "/cartpole/state_estimate_reestimated added (never overwrites; default: print only)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cartpole_ros.orchestration.bag.analysis import find_params
    from cartpole_ros.orchestration.bag.reestimate_bag import (
        TOPIC_REESTIMATED, check_output, format_rms, reestimate_bag, write_bag, write_csv)

    out: Path | None = args.output
    if out is not None:
        check_output(out)  # before any work
    params, notice = find_params(args.bag, args.params)
    if notice:
        print(f"cartpole reestimate: {notice}", file=sys.stderr)
    res = reestimate_bag(args.bag, params)
    for w in res.warnings:
        print(f"cartpole reestimate: warning: {w}", file=sys.stderr)
    n = res.stamp_ns.size
    print(f"re-estimated {n} samples of {args.bag} with {params}")
    print(f"  {res.answered} answered by a recorded command, {res.predicted_through} missing sample(s) predicted through")
    print(format_rms(res))
    if out is None:
        print("(no -o: the new estimates were not written)")
    elif out.suffix.lower() == ".csv":
        cols = write_csv(res, out)
        print(f"wrote {out}: {n} rows, columns {', '.join(cols)}")
    else:
        counts = write_bag(res, out)
        print(f"wrote bag {out}: {counts.get(TOPIC_REESTIMATED, 0)} messages on {TOPIC_REESTIMATED} "
              f"plus the {sum(counts.values()) - counts.get(TOPIC_REESTIMATED, 0)} messages of the source bag")
    return 0
