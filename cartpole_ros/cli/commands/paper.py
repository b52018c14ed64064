"""``cartpole paper``: the paper's experiments through the graph; Figures 8-11 and a metrics table."""

from __future__ import annotations

import argparse
from pathlib import Path

from cartpole_ros.core.errors import CartpoleError

# Repeated from cartpole_ros.tools.paper so that building the parser imports nothing heavy.
DEFAULT_OUT = "cartpole_paper"
DEFAULT_Q1 = "1,5,15"
DEFAULT_DURATION_S = 30.0
DEFAULT_STEP_M = 1.0


def register(sub) -> None:
    p = sub.add_parser(
        "paper",
        help="run the paper's experiments through the graph (lockstep), record them, draw Figs. 8-11 "
        "(the paper's rig, Table 1, only)",
        description="The paper's rig only (config/rigs/paper_table1.yaml, Table 1): the figures are the paper's. "
        "For q1 in {1, 5, 15}: LQR state feedback without N-bar (u = r - Kx), with N-bar, and with "
        "the full-state observer (poles -40...-43), each a recorded lockstep run of the three nodes "
        "(`cartpole launch --lockstep --record`) from rest with a unit reference step at t = 0. Writes "
        "DIR/bags/<run>/ (bag + params.yaml), DIR/logs/, Figures 8-11 as PNGs, metrics.md and metrics.csv "
        "(settling time, overshoot, steady-state error, max |theta|, max |u|), runs.json. See docs/paper.md.",
    )
    p.add_argument("-o", "--output", metavar="DIR", default=DEFAULT_OUT,
                   help="output directory (default %(default)s; created)")
    p.add_argument("--q1", metavar="LIST", default=DEFAULT_Q1,
                   help="comma-separated q1 weights (default %(default)s); Q = diag(q1, 1, 0, 0), R = 1")
    p.add_argument("--duration", metavar="S", type=float, default=DEFAULT_DURATION_S,
                   help="simulated seconds per run (default %(default)s)")
    p.add_argument("--step", metavar="M", type=float, default=DEFAULT_STEP_M,
                   help="reference step, m (default %(default)s)")
    p.add_argument("--reuse", action="store_true",
                   help="take the bags already under DIR/bags instead of refusing them (re-draw, re-tabulate)")
    p.add_argument("--dpi", metavar="N", type=int, default=120, help="figure resolution (default %(default)s)")
    p.set_defaults(func=run)


def _q1s(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise CartpoleError(f"--q1 {text!r}: expected numbers like 1,5,15") from None
    if not values or any(not (v > 0) or v != v or v == float("inf") for v in values):
        raise CartpoleError(f"--q1 {text!r}: weights must be positive and finite")
    return tuple(dict.fromkeys(values))


def run(args: argparse.Namespace) -> int:
    from cartpole_ros.orchestration.bag.common import ros_environment
    from cartpole_ros.tools.paper import paper

    q1s = _q1s(args.q1)
    if not 20 <= args.dpi <= 1200:
        raise CartpoleError(f"--dpi {args.dpi}: choose 20..1200")
    out = Path(args.output)
    print(f"cartpole paper: {3 * len(q1s)} lockstep runs of {args.duration:g} s into {out} "
          f"({ros_environment()})", flush=True)
    from cartpole_ros.orchestration.progress import Progress

    with Progress("paper", total=3 * len(q1s), unit="runs", tick=1.0) as bar:  # terminal only
        paper(out, q1s, args.duration, args.step, args.reuse, args.dpi, log=bar.print,
              progress=lambda done, total: bar.update(done, total))
    print((out / "metrics.md").read_text(), end="")
    return 0
