"""The timing-benchmark floor (issue 5, item 3a).

Three bare rclpy processes relay the real graph's message types around the
real graph's ring, with the same executor and QoS and nothing else in them:

    P (plant)      timer at RATE Hz -> JointState [cart, pendulum] positions,
                   header.stamp = now                 -> /bench_floor/joint_states
    O (observer)   on each measurement -> JointState positions + velocities,
                   stamp copied                       -> /bench_floor/state_estimate
    C (controller) on each estimate -> JointState [cart_motor] effort [0.0],
                   stamp copied                       -> /bench_floor/voltage_cmd
    P              on each command: latency = now - stamp (sample -> command)

Whatever the real graph costs above these numbers is the graph's own doing.

Measured over a window that starts ``warmup_s`` after the first command came
back (discovery is waited for by matched counts, never a fixed sleep):
latency p50/p99/max, and missed periods = samples whose command arrived after
the next sample was taken (overrun) or never (lost), plus periods the timer
skipped altogether; the timer's own period jitter |dt - period|; each child's
user + system CPU time over the window, read with psutil (100 % = one core).

Usage
    python -m cartpole_ros.tools.bench.floor --rate 500 --seconds 10 [--executor events|single]
                                       [--cpu-affinity 0] [--domain-id 60]
runs the driver (``run_floor``) and prints its dict as JSON; the three children
are started as ``python -m cartpole_ros.tools.bench.floor --role plant|observer|controller``
(their code: :mod:`cartpole_ros.tools.bench.floor_roles`).

Child -> driver protocol: each child writes JSON lines on stdout.  The plant
writes {"event": "window_start"}, {"event": "window_end"}, then one
{"event": "result", ...} line (or {"event": "error", ...}); every child writes
{"event": "exit", "cpu_user_s": .., "cpu_sys_s": ..} when it is SIGINTed.
"""

from __future__ import annotations

import argparse
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

from cartpole_ros.core.cpus import format_cpu_list
from cartpole_ros.orchestration.procs import cpu_seconds
from cartpole_ros.tools.bench.common import (
    DRAIN_MIN_S, EXECUTORS, check_cpus, check_run_args, cpu_pct, output_tail, parse_lines, print_json_result, stop_all,
)
from cartpole_ros.tools.bench.floor_roles import ROLES, run_role


class FloorError(RuntimeError):
    """The floor ring could not be run (a child died, discovery timed out...)."""


# --------------------------------------------------------------------------- driver

def run_floor(rate_hz: float, seconds: float, executor: str = "events",
              cpu_affinity=None, domain_id: int | None = None, warmup_s: float = 1.0,
              *, discovery_timeout_s: float = 20.0, grace_s: float = 3.0,
              reuse_msg: bool = False, spin: str = "once", lockstep: bool = False,
              on_started: Callable[[dict], None] | None = None,
              on_window_start: Callable[[dict], None] | None = None) -> dict:
    """Run the three-process floor ring and return its timing.

    rate_hz, seconds    plant timer rate and measurement-window length.
    executor            'events' (rclpy.experimental.EventsExecutor) or 'single'.
    cpu_affinity        None (no pinning), '0', '0,1', '0-1' or an iterable of ints;
                        applied to all three children.
    domain_id           ROS_DOMAIN_ID for the children; None: this process's
                        ROS_DOMAIN_ID, else 0.
    warmup_s            time after the first command comes back before the window.
    reuse_msg           children reuse one message object instead of building one
                        per publish (default: build one, like an ordinary node).
    lockstep            no timer: the plant sends the next sample as soon as the last
                        one's command is back; returns floor_lockstep_cycles_per_s and
                        floor_lockstep_cycle_* (ms) instead of the latency figures.
    spin                'once': children loop on spin_once(timeout_sec=0.05);
                        'until': spin_until_future_complete(never, timeout_sec=0.05).
    on_started(pids), on_window_start(pids)   hooks (role -> pid), for tests.

    Returns a dict with floor_p50_ms, floor_p99_ms, floor_max_ms,
    floor_missed_period_pct, floor_samples, floor_cpu_pct (role -> % of one core
    over the window) and extra detail keys.  Raises FloorError if a child dies
    or the ring never closes; the children are always stopped (SIGINT to their
    process groups, SIGKILL after grace_s).
    """
    check_run_args(executor, rate_hz, seconds)
    cpus = check_cpus(cpu_affinity)
    if domain_id is None:
        domain_id = int(os.environ.get("ROS_DOMAIN_ID", "0"))

    env = os.environ.copy()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["PYTHONUNBUFFERED"] = "1"
    root = str(Path(__file__).resolve().parents[3])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")

    base = [sys.executable, "-m", "cartpole_ros.tools.bench.floor",
            "--rate", repr(float(rate_hz)), "--seconds", repr(float(seconds)),
            "--executor", executor, "--warmup", repr(float(warmup_s)),
            "--discovery-timeout", repr(float(discovery_timeout_s))]
    if cpus:
        base += ["--cpu-affinity", format_cpu_list(cpus)]
    if reuse_msg:
        base += ["--reuse-msg"]
    if spin not in ("once", "until"):
        raise ValueError(f"unknown spin mode {spin!r} (once|until)")
    base += ["--spin", spin]
    if lockstep:
        base += ["--lockstep"]

    procs: dict[str, subprocess.Popen] = {}
    errs: dict[str, object] = {}
    plant_events: list[dict] = []
    cpu0 = cpu1 = None
    t0 = t1 = None
    result = None
    exit_events: dict[str, dict] = {}
    try:
        for role in ("observer", "controller", "plant"):
            errs[role] = tempfile.TemporaryFile()
            procs[role] = subprocess.Popen(
                base + ["--role", role], env=env, stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=errs[role], start_new_session=True)
        pids = {role: p.pid for role, p in procs.items()}
        if on_started:
            on_started(dict(pids))

        fd = procs["plant"].stdout.fileno()
        buf = b""
        deadline = (time.monotonic() + 2 * discovery_timeout_s + warmup_s + seconds
                    + max(DRAIN_MIN_S, 20.0 / rate_hz) + 15.0)
        scheduling = None
        while result is None:
            for role, p in procs.items():
                rc = p.poll()
                if rc is not None:
                    raise FloorError(
                        f"floor {role} (pid {p.pid}) exited early with code {rc}"
                        + (f"; stderr: {output_tail(errs[role])}" if output_tail(errs[role]) else ""))
            if time.monotonic() > deadline:
                raise FloorError("floor ring timed out waiting for the plant's result")
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            chunk = os.read(fd, 65536)
            if not chunk:
                continue  # EOF: the poll above reports the exit
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                evs = parse_lines(line.decode(errors="replace"))
                for ev in evs:
                    plant_events.append(ev)
                    kind = ev.get("event")
                    if kind == "window_start":
                        t0 = time.monotonic()
                        cpu0 = {r: cpu_seconds(p.pid) for r, p in procs.items()}
                        if on_window_start:
                            on_window_start(dict(pids))
                    elif kind == "window_end":
                        t1 = time.monotonic()
                        cpu1 = {r: cpu_seconds(p.pid) for r, p in procs.items()}
                    elif kind == "scheduling":
                        scheduling = ev.get("scheduling")
                    elif kind == "result":
                        result = ev
                    elif kind == "error":
                        raise FloorError(f"floor plant: {ev.get('error')}")
    finally:
        outs = stop_all(procs, grace_s)
        for role, text in outs.items():
            for ev in parse_lines(text):
                if ev.get("event") == "exit":
                    exit_events[role] = ev
        for fh in errs.values():
            fh.close()

    cpu = cpu_pct(cpu0, cpu1, t0, t1, ROLES)
    if lockstep:
        return {
            "floor_scheduling": scheduling,
            "floor_lockstep_cycles_per_s": result["cycles_per_s"],
            "floor_lockstep_cycle_p50_ms": result["cycle_p50_ms"],
            "floor_lockstep_cycle_p99_ms": result["cycle_p99_ms"],
            "floor_lockstep_cycles": result["n"],
            "floor_lockstep_unanswered": result["lost"],
            "floor_cpu_pct": cpu,
            "executor": executor,
            "cpu_affinity": format_cpu_list(cpus) or None,
            "domain_id": int(domain_id),
        }
    return {
        "floor_scheduling": scheduling,
        "floor_p50_ms": result["p50_ms"],
        "floor_p99_ms": result["p99_ms"],
        "floor_max_ms": result["max_ms"],
        "floor_missed_period_pct": result["missed_period_pct"],
        "floor_samples": result["n"],
        "floor_cpu_pct": cpu,
        "floor_mean_ms": result["mean_ms"],
        "floor_min_ms": result["min_ms"],
        "floor_sent": result["sent"],
        "floor_lost": result["lost"],
        "floor_overruns": result["overruns"],
        "floor_skipped": result["skipped"],
        "floor_period_mean_ms": result["period_mean_ms"],
        "floor_timer_jitter_p50_ms": result["timer_jitter_p50_ms"],
        "floor_timer_jitter_p99_ms": result["timer_jitter_p99_ms"],
        "floor_timer_jitter_max_ms": result["timer_jitter_max_ms"],
        "floor_window_s": result["window_s"],
        "floor_cpu_total_s": {r: (e.get("cpu_user_s", 0.0) + e.get("cpu_sys_s", 0.0))
                              for r, e in exit_events.items()},
        "rate_hz": float(rate_hz),
        "seconds": float(seconds),
        "executor": executor,
        "cpu_affinity": format_cpu_list(cpus) or None,
        "reuse_msg": bool(reuse_msg),
        "spin": spin,
        "domain_id": int(domain_id),
        "pids": pids,
    }


# --------------------------------------------------------------------------- CLI

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m cartpole_ros.tools.bench.floor",
        description="Timing floor: three bare rclpy relay processes around the cartpole ring.")
    p.add_argument("--role", choices=ROLES,
                   help="run one child process (used by the driver); omit to run the driver")
    p.add_argument("--rate", type=float, default=500.0, help="plant rate, Hz (default 500)")
    p.add_argument("--seconds", type=float, default=10.0, help="measurement window, s")
    p.add_argument("--executor", choices=EXECUTORS, default="events")
    p.add_argument("--cpu-affinity", default=None, metavar="LIST",
                   help="pin all three processes, e.g. 0 or 0,1 or 0-1 (default: unpinned)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 0)")
    p.add_argument("--warmup", type=float, default=1.0,
                   help="seconds after the ring closes before the window starts")
    p.add_argument("--discovery-timeout", type=float, default=20.0)
    p.add_argument("--spin", choices=("once", "until"), default="once",
                   help="children spin with spin_once(timeout) in a Python loop (default) "
                        "or spin_until_future_complete(never, timeout)")
    p.add_argument("--reuse-msg", action="store_true",
                   help="reuse one message object per publisher instead of building one")
    p.add_argument("--lockstep", action="store_true",
                   help="no timer: the next sample as soon as the last command is back (the lockstep floor)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.role:
        return run_role(args.role, rate_hz=args.rate, seconds=args.seconds,
                        executor=args.executor, cpu_affinity=args.cpu_affinity,
                        warmup_s=args.warmup, discovery_timeout_s=args.discovery_timeout,
                        reuse_msg=args.reuse_msg, spin=args.spin, lockstep=args.lockstep)
    return print_json_result("bench floor", lambda: run_floor(
        args.rate, args.seconds, executor=args.executor, cpu_affinity=args.cpu_affinity,
        domain_id=args.domain_id, warmup_s=args.warmup, discovery_timeout_s=args.discovery_timeout,
        reuse_msg=args.reuse_msg, spin=args.spin, lockstep=args.lockstep), (FloorError, ValueError))

if __name__ == "__main__":
    sys.exit(main())
