"""``cartpole design``: the design for a rig (a profile name or a file); report, JSON or a gains file."""

from __future__ import annotations

import argparse
import json
import sys

# From core.defaults, not core.design: building the CLI parser must not import python-control
# (~1 s); design.py is imported only when `design` runs.
from cartpole_ros.core.defaults import DEFAULT_OBSERVER_POLES, DEFAULT_Q, DEFAULT_R, DEFAULT_RATE_HZ
from cartpole_ros.core.errors import CartpoleError


def register(sub) -> None:
    p = sub.add_parser(
        "design",
        help="compute K, Nbar, L for a rig; print its design report",
        description="LQR state feedback, pre-gain and observer for the rig, continuous and discrete "
        "(see docs/design.md). Prints the rig's figures and the design (with the paper's printed numbers "
        "beside ours for the paper's rig, or with --paper); --json prints the design; -o writes the ROS 2 "
        "parameter file the nodes load (write it to a path of your own, not into the package).",
    )
    p.add_argument("--rig", metavar="NAME|FILE",
                   help="rig profile name (user rigs in $CARTPOLE_RIGS or ~/.config/cartpole_ros/rigs, then the "
                   "package's config/rigs: paper_table1, quanser_ip02) or a rig file (default: paper_table1)")
    p.add_argument("--paper", action="store_true",
                   help="compare with the paper's printed numbers even for a rig that is not Table 1's")
    p.add_argument("--q", metavar="q1,q2,q3,q4", default=",".join(f"{v:g}" for v in DEFAULT_Q),
                   help="diagonal of Q: weights on x, theta, xdot, thetadot (default %(default)s)")
    p.add_argument("--r", metavar="R", type=float, default=DEFAULT_R, help="weight R on v_a^2 (default %(default)s)")
    p.add_argument("--observer-poles", metavar="p1,p2,p3,p4",
                   default=",".join(f"{v:g}" for v in DEFAULT_OBSERVER_POLES),
                   help="continuous observer poles, rad/s (default %(default)s)")
    p.add_argument("--observer", choices=("place", "kalman"), default="place",
                   help="Luenberger by pole placement (default) or steady-state Kalman (LQE)")
    p.add_argument("--rate", metavar="HZ", type=float, default=DEFAULT_RATE_HZ,
                   help="loop rate for the discrete design, Hz (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    p.add_argument("-o", "--output", metavar="FILE", help="write the ROS 2 parameter file (gains.yaml) here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cartpole_ros.core.design import design, parse_floats
    from cartpole_ros.core.gains import write_gains
    from cartpole_ros.tools.report import design_json, render_report

    from cartpole_ros.core.rigs import display_rig_path, resolve_rig

    ref = resolve_rig(args.rig)
    q = parse_floats(args.q, 4, "--q")
    poles = parse_floats(args.observer_poles, 4, "--observer-poles")
    d = design(ref.rig, q, args.r, poles, args.rate, args.observer)
    if args.output:
        try:
            write_gains(d, args.output, rig_file=display_rig_path(ref), rig_sha256=ref.sha256, rig_name=ref.name)
        except OSError as exc:
            raise CartpoleError(f"{args.output}: cannot write gains file: {exc.strerror or exc}") from None
        print(f"wrote {args.output}: gains for rig {ref.describe()} at {d.rate_hz:g} Hz "
              f"(use: cartpole launch --params {args.output})", file=sys.stderr)
    if args.json:
        print(json.dumps(design_json(d)))
    elif not args.output:
        print(render_report(d, display_rig_path(ref), paper=True if args.paper else None, rig_name=ref.name), end="")
    return 0
