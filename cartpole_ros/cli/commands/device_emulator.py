"""``cartpole device-emulator``: the home-built rig's firmware on a pseudo-terminal (docs/hardware.md)."""

from __future__ import annotations

import argparse
import signal
import sys


def _floats4(text: str):
    from cartpole_ros.core.numbers import parse_floats

    return parse_floats(text, 4, "--initial-state")


def register(sub) -> None:
    p = sub.add_parser(
        "device-emulator",
        help="emulate the serial rig's firmware on a pseudo-terminal (simulator physics inside)",
        description="Opens a pseudo-terminal, prints its path and speaks the serial protocol of "
        "docs/hardware.md like the rig's microcontroller: integer encoder counts, PWM of --pwm-max steps on "
        "--supply-v volts, --latency-us answer latency, a device watchdog; the physics is the simulator's "
        "(the rig file's parameters). Physics time starts at the first PWM command. Fault times are seconds "
        "from then.",
    )
    p.add_argument("--rig", metavar="FILE", help="rig parameter file (default: config/rig.yaml of the package)")
    p.add_argument("--link", metavar="PATH", help="keep a symlink PATH pointing at the current pty (the pty's "
                   "name changes when a dropped line comes back; give the driver PATH)")
    p.add_argument("--initial-state", metavar="X,TH,XD,THD", default="0,0.02,0,0",
                   help="initial state (m, rad, m/s, rad/s; default %(default)s)")
    p.add_argument("--pwm-max", type=int, default=1000, help="PWM steps for full supply (default %(default)s)")
    p.add_argument("--supply-v", type=float, default=12.0, help="H-bridge supply, V (default %(default)s)")
    p.add_argument("--latency-us", type=int, default=200,
                   help="firmware answer latency, us (default %(default)s)")
    p.add_argument("--watchdog-ms", type=int, default=100,
                   help="device watchdog: PWM off after this long without a PWM command (default %(default)s)")
    p.add_argument("--physics-rate", type=float, default=5000.0, help="RK4 rate, Hz (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise and of the byte corruption")
    p.add_argument("--corrupt", type=float, default=0.0, metavar="FRACTION",
                   help="flip this fraction of all bytes, both directions (e.g. 0.01)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="scheduled fault (repeatable): drop@T:S (line gone S s), stall@T:MS (firmware stuck MS "
                   "ms, PWM held), corrupt@T:S:FRACTION; T in seconds from the first non-zero PWM command")
    p.add_argument("--duration", type=float, default=0.0, help="exit after S seconds (default: until Ctrl-C)")
    p.add_argument("--rt-priority", type=int, default=RT_PRIORITY, metavar="N",
                   help="SCHED_FIFO priority of the emulator (default %(default)s: above the nodes' 50 -- a "
                   "microcontroller is its own CPU, the host's load does not delay it); 0 = normal scheduling; "
                   "not permitted: one-line notice, normal scheduling")
    p.add_argument("--state-file", metavar="PATH",
                   help="keep PATH a JSON snapshot (every 20 ms) of the true state, the PWM applied and the "
                   "counters (what an observer beside the rig would see; for tests)")
    p.set_defaults(func=run)


RT_PRIORITY = 60


def run(args: argparse.Namespace) -> int:
    from cartpole_ros.hardware.emulator import DeviceFirmware, EmulatorError, PtyDevice, parse_fault
    from cartpole_ros.ros.nodes.realtime import apply_scheduling
    from cartpole_ros.core.rig import default_rig_path, load_rig

    if not 0 <= args.rt_priority <= 99:
        raise EmulatorError(f"--rt-priority {args.rt_priority}: must be 0..99 (0 = normal scheduling)")

    rig = load_rig(args.rig or default_rig_path())
    faults = [parse_fault(s) for s in args.fault]
    fw = DeviceFirmware(rig, pwm_max=args.pwm_max, supply_v=args.supply_v, latency_us=args.latency_us,
                        watchdog_ms=args.watchdog_ms, physics_rate_hz=args.physics_rate,
                        initial_state=_floats4(args.initial_state), seed=args.seed)
    dev = PtyDevice(fw, link=args.link, faults=faults, corrupt_fraction=args.corrupt, seed=args.seed,
                    state_file=args.state_file)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(1))
    # SIGUSR1: the operator puts the fallen pendulum back upright (docs/hardware.md, recovery).
    signal.signal(signal.SIGUSR1, lambda *_: setattr(dev, "rearm_requested", True))
    outcome = apply_scheduling(args.rt_priority, lock_memory=args.rt_priority > 0)
    print(f"device-emulator: {outcome.line}", flush=True)
    print(f"device-emulator: {dev.path}" + (f" (link {args.link})" if args.link else "")
          + f": {rig.encoder_counts_cart}/{rig.encoder_counts_pendulum} counts/rev, PWM {args.pwm_max} steps on "
          f"{args.supply_v:g} V, latency {args.latency_us} us, watchdog {args.watchdog_ms} ms", flush=True)
    try:
        dev.run(args.duration, stop=lambda: bool(stopping))
    finally:
        print(dev.summary(), flush=True)
        dev.close()
    return 0


def main(argv=None) -> int:
    """``python -m cartpole_ros.cli.commands.device_emulator``: this command alone (the full CLI imports every
    command, seconds on a loaded machine before the pty exists); errors as the CLI's, one line, exit 2."""
    from cartpole_ros.core.errors import CartpoleError

    parser = argparse.ArgumentParser(prog="cartpole")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["device-emulator", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(run(args) or 0)
    except CartpoleError as exc:
        print(f"cartpole device-emulator: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
