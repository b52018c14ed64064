"""``cartpole launch``: start the node graph (each node its own process) and supervise it."""

from __future__ import annotations

import argparse
import os
import json
import signal
import sys

from cartpole_ros.orchestration.launch import NODES, Launcher, format_summary, parse_reference_step
from cartpole_ros.orchestration.launch.params import parse_param_overrides, parse_remaps

THETA_TRIP_RAD = 0.35  # the controller's default theta_trip_rad: beyond it the loop has given up


def add_launch_arguments(p: argparse.ArgumentParser, duration_default: float | None = None) -> None:
    """The options shared by ``cartpole launch`` and ``cartpole demo``."""
    p.add_argument("--params", metavar="FILE",
                   help="ROS 2 parameter file for the nodes (a gains file of `cartpole design -o`); refused when "
                   "it was designed for another rig file (sha256) or rate, or is incomplete (default: the gains "
                   "for --rig)")
    p.add_argument("--rig", metavar="NAME|FILE",
                   help="rig profile name or rig file (default paper_table1): its gains are the package's design, a "
                   "cached design, or designed now (and cached); with --params, the file must be made for this rig")
    p.add_argument("--rate", metavar="HZ", type=float,
                   help="loop rate of the gains (default 500 Hz when designing; with --params, it must match)")
    p.add_argument("--duration", metavar="S", type=float, default=duration_default,
                   help="stop the nodes after S seconds and exit 0: wall seconds from the start; simulated "
                   "seconds with --lockstep; seconds since the loop closed with --reference-step/--summary"
                   + (" (default %(default)s)" if duration_default is not None else "; default: run until Ctrl-C"))
    p.add_argument("--nodes", metavar="LIST", default=",".join(NODES),
                   help="comma-separated subset of plant,observer,controller to start here (default: all), "
                   "e.g. run the plant or a hardware driver on another computer")
    p.add_argument("--lockstep", action="store_true",
                   help="deterministic simulated time: the plant publishes /clock and advances one sample "
                   "only when the command for the previous one has arrived")
    p.add_argument("--reference-step", metavar="M@S", action="append", default=[], type=_step,
                   help="reference M metres from S seconds after the first sample (repeatable), e.g. 0.5@3: "
                   "published on /cartpole/reference in real time; in lockstep the controller's "
                   "reference_schedule (simulated time: repeatable runs). Refused beyond the rail less the controller's reference_margin_m (0.2 m)")
    p.add_argument("--cpu-affinity", metavar="LIST", default="auto",
                   help="pin the node processes to these CPUs (e.g. 0, 0-1), or 'none'; default 'auto': all "
                   "nodes on one CPU, the lowest allowed that holds the fewest nodes of other graphs on this machine (a "
                   "second rig's graph goes beside the first, not onto its CPU; on a 2-core machine: p99 sample->command latency "
                   "1.9 vs 2.9 ms, late commands 0.8 vs 2.0 %%, 13 %% less CPU than unpinned; medians of 10 runs each); above "
                   "500 Hz every allowed CPU (at 1 kHz the three nodes need 92 %% of one CPU: late commands 19 %% on one, "
                   "0.7 %% on two, beside two CPU-bound processes)")
    p.add_argument("--rt-priority", metavar="N", type=_rt_priority, default=None,
                   help="SCHED_FIFO priority of every node's threads, 1..99, or 0 for normal scheduling "
                   "(default 50, as ros2_control_node; not permitted: one notice line per node and normal "
                   "scheduling; sets $CARTPOLE_RT_PRIORITY for the nodes; docs/reliability.md)")
    p.add_argument("-p", "--param", metavar="NODE:NAME:=VALUE", action="append", default=[],
                   help="extra parameter for one node, e.g. plant:initial_state:=[0.0,0.05,0.0,0.0] (repeatable)")
    p.add_argument("--remap", metavar="NODE:FROM:=TO", action="append", default=[],
                   help="remap a topic of one node, e.g. controller:/cartpole/state_estimate:=/cartpole/true_state "
                   "(state feedback from the simulator's true state, without the observer in the loop; repeatable)")
    p.add_argument("--grace", metavar="S", type=float, default=5.0,
                   help="seconds a node gets to exit after SIGINT before it is killed (default %(default)s)")
    p.add_argument("--plant", metavar="SPEC", default="sim",
                   help="what plays the plant: sim (default: plant_node with the simulator), serial:PORT[,BAUD] "
                   "(plant_node with the serial rig backend, -p rig_backend:=serial:PORT[,BAUD]) or exec:PATH "
                   "(a third-party driver executable started in place of plant_node, with --ros-args)")
    p.add_argument("--namespace", metavar="NS",
                   help="run the graph in namespace NS (-r __ns:=/NS for every node; topics /NS/cartpole/...), "
                   "e.g. a second rig on the same ROS_DOMAIN_ID")
    p.add_argument("--respawn", metavar="NODE,...", nargs="?", const="", default=None,
                   help="restart these loop nodes (default with no list: all three) when they exit on their own, "
                   "then reset the loop so it closes again by itself (as ros2 launch's respawn=True)")
    p.add_argument("--respawn-delay", metavar="S", type=float, default=0.0,
                   help="with --respawn: seconds between a node's exit and its restart (default %(default)s)")
    p.add_argument("--respawn-limit", metavar="N", type=int, default=3,
                   help="with --respawn: restarts per node before its exit ends the run (default %(default)s)")


def register(sub) -> None:
    p = sub.add_parser(
        "launch",
        help="run the plant, observer and controller nodes as separate processes",
        description="A plain Python launcher (no ROS launch): starts each node as its own OS process with "
        "the parameter file, prefixes each output line with the node's name (a console that does not keep up "
        "loses lines, never stalls a node; every line is in the run's log directory, named at start: "
        "$ROS_LOG_DIR/<run>, else $ROS_HOME/log/<run>, else ~/.ros/log/<run>), forwards SIGINT/SIGTERM and "
        "waits for a clean exit (kills after --grace), stops the rest and exits 1 if a loop node dies (unless "
        "--respawn), keeps the loop running but exits 1 at the end if the recorder dies, exits 0 after "
        "--duration. The nodes die with the launcher, even on kill -9. Refuses (exit 2) to start a second graph "
        "on the same domain and namespace. ROS_AUTOMATIC_DISCOVERY_RANGE defaults to LOCALHOST.",
    )
    add_launch_arguments(p)
    p.add_argument("--summary", action="store_true",
                   help="watch the topics and print a summary at the end (final error, max |theta|, max |u|, "
                   "latency, max |x| against the rail, max |u| over the first second; from the recorded bag when there is one); "
                   "exit 1 if the pendulum was not held up (max |theta| >= the run's theta_trip_rad) or the cart reached the rail")
    p.add_argument("--json", action="store_true", help="with --summary: print the summary as one JSON line")
    p.add_argument("--record", metavar="DIR",
                   help="record the run into the new bag directory DIR (cartpole record): the plant is held "
                   "(paused) until the recorder is subscribed and matched on every loop topic and every loop "
                   "publisher has matched it, so no first message is lost; the parameter file used (with the -p "
                   "overrides) is written to DIR/params.yaml; the bag is closed at the end (docs/bags.md)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap",
                   help="with --record: storage of the bag (default %(default)s)")
    from cartpole_ros.tools.view.process import add_view_arguments

    add_view_arguments(p)
    p.set_defaults(func=run)


def _rt_priority(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer 0..99, got {text!r}") from None
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"must be within 0..99 (0 = normal scheduling), got {value}")
    return value


def _step(text: str):
    try:
        return parse_reference_step(text)
    except Exception as exc:  # noqa: BLE001 - argparse shows the message
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--reference-step: ")) from None


def launcher_from_args(args: argparse.Namespace, monitor: bool = False) -> Launcher:
    return Launcher(
        params=args.params,
        nodes=args.nodes,
        duration=args.duration,
        lockstep=args.lockstep,
        node_params=parse_param_overrides(args.param),
        reference_steps=args.reference_step,
        cpu_affinity=args.cpu_affinity,
        grace=args.grace,
        monitor=monitor,
        remaps=parse_remaps(getattr(args, "remap", [])),
        record=getattr(args, "record", None),
        storage=getattr(args, "storage", "mcap"),
        plant=getattr(args, "plant", "sim"),
        namespace=getattr(args, "namespace", None),
        respawn=getattr(args, "respawn", None),
        respawn_delay=getattr(args, "respawn_delay", 0.0),
        respawn_limit=getattr(args, "respawn_limit", 3),
    )


def held_up_verdict(summary: dict, theta_trip: float = THETA_TRIP_RAD) -> str | None:
    """None when the pendulum was held up; else why not (for the exit status)."""
    if "max_abs_theta_rad" not in summary:
        return "no sample of the pendulum was seen"
    if summary["max_abs_theta_rad"] >= theta_trip:
        return (f"the pendulum was not held up (max |theta| {summary['max_abs_theta_rad']:.3f} rad >= "
                f"{theta_trip:g} rad)")
    return None


def run(args: argparse.Namespace) -> int:
    from cartpole_ros.orchestration import experiment

    if getattr(args, "rt_priority", None) is not None:  # the nodes' rt_priority default (nodes/realtime.py)
        os.environ["CARTPOLE_RT_PRIORITY"] = str(args.rt_priority)
    plan, tmp_bag = experiment.prepare_args(args)  # everything refused here starts nothing (exit 2)
    print(f"[launch] {plan.banner}", flush=True)
    # A Ctrl-C / SIGTERM from here on is a clean stop, also while the launcher is being made.
    early: list[int] = []
    restore = {sig: signal.signal(sig, lambda signum, _frame: early.append(signum))
               for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        launcher = launcher_from_args(args, monitor=args.summary)
        from cartpole_ros.tools.view.process import view_extra_process

        view = view_extra_process(args, launcher.options.cpus)  # --view: the live Foxglove view, non-essential
        if view is not None:
            launcher.options.extra = [*launcher.options.extra, view]
    except BaseException:
        for sig, handler in restore.items():
            signal.signal(sig, handler)
        experiment.cleanup(tmp_bag)
        raise
    for sig in restore:
        signal.signal(sig, lambda signum, _frame: launcher.request_stop(f"got {signal.Signals(signum).name}"))
    for signum in early:
        launcher.request_stop(f"got {signal.Signals(signum).name}")
    try:
        status = launcher.run()
        summary = experiment.finish(args, plan, launcher, status, tmp_bag)
    finally:
        for sig, handler in restore.items():
            signal.signal(sig, handler)
        experiment.cleanup(tmp_bag)
    if args.summary:
        problem = experiment.verdict(summary, plan)
        if problem and status == 0:
            status = 1
        summary["exit_status"] = status
        if problem:
            summary["problem"] = problem
        if args.json:
            print(json.dumps(summary))
        else:
            print("\n".join([format_summary(summary), *experiment.format_extra(summary)]))
            if problem:
                print(f"FAILED: {problem}")
    sys.stdout.flush()
    return status
