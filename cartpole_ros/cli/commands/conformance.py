"""``cartpole conformance``: run the conformance suite against a running rig driver (docs/hardware.md)."""

from __future__ import annotations

import argparse
import os
import sys


def register(sub) -> None:
    p = sub.add_parser(
        "conformance",
        help="check a running rig driver against the topic contract (pass/fail per check, measured figures)",
        description="Plays the controller against a running driver (run it alone: no observer/controller): "
        "answers its samples, injects non-finite / malformed / stale / future / unpublished-stamp commands, "
        "drives past the voltage limit, goes silent for the watchdog, calls ~/reset, and judges the "
        "applied-voltage readback, the stamps, the rate and /diagnostics. Exit 0 when every check passed, "
        "1 otherwise. ROS_AUTOMATIC_DISCOVERY_RANGE defaults to LOCALHOST.",
    )
    p.add_argument("--namespace", metavar="NS", default="", help="the driver's namespace (topics NS/cartpole/...)")
    p.add_argument("--sign-pulse", action="store_true",
                   help="also check the sign convention with a short bounded pulse (+S, -S, +S for 25, 50, 25 samples: "
                   "0.2 s at 500 Hz, never more than 1.2 s; the cart moves about a millimetre): opt-in, the rig must "
                   "be free to move, best with the pendulum hanging down")
    p.add_argument("--sign-pulse-v", type=float, metavar="V",
                   help="pulse voltage S (default half the declared voltage limit)")
    p.add_argument("--discovery-timeout", type=float, default=20.0, metavar="S",
                   help="seconds to wait for the driver (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON line after the table")
    p.add_argument("--loaded-host", action="store_true",
                   help="judge rate_jitter with the limits for a shared or overloaded computer (CI): the median "
                   "period still within 3 %% of the declared one, the mean rate within 50 %%, up to 50 %% gaps, p99 "
                   "jitter not judged (docs/hardware.md); the default limits are for the rig's own computer")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from cartpole_ros.tools.conformance.checks import Thresholds, evaluate, report
    from cartpole_ros.core.errors import CartpoleError

    if args.sign_pulse_v is not None and not (0 < args.sign_pulse_v < 1e3):
        raise CartpoleError(f"--sign-pulse-v {args.sign_pulse_v:g}: must be > 0 V")
    if not args.discovery_timeout > 0:
        raise CartpoleError(f"--discovery-timeout {args.discovery_timeout:g}: must be > 0")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from cartpole_ros.tools.conformance.probe import Probe

    probe = Probe(args.namespace, sign_pulse=args.sign_pulse, sign_pulse_v=args.sign_pulse_v,
                  discovery_timeout_s=args.discovery_timeout)
    try:
        rec = probe.run()
    finally:
        probe.close()
    results = evaluate(rec, Thresholds.loaded() if args.loaded_host else None)
    print(report(results), flush=True)
    if args.json:
        print(json.dumps({r.name: {"passed": r.passed, "figure": r.figure} for r in results}))
    return 0 if all(r.passed is not False for r in results) else 1


if __name__ == "__main__":
    from cartpole_ros.cli.main import main

    sys.exit(main(["conformance", *sys.argv[1:]]))
