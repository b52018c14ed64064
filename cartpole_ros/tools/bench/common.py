"""What the benchmark drivers and their children share (:mod:`~cartpole_ros.tools.bench.floor`,
:mod:`~cartpole_ros.tools.bench.graph`, :mod:`~cartpole_ros.tools.bench.lockstep`).

The window's figures (one definition for the floor and the graph), the checks of a run's
arguments, the children's JSON event lines and log tails, and stopping the children (SIGINT to
each one's process group, SIGKILL after the grace period: :func:`cartpole_ros.orchestration.process_group.stop_groups`).
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
from typing import Callable

from cartpole_ros.core.cpus import parse_cpu_list
from cartpole_ros.core.statistics import percentile
from cartpole_ros.orchestration.process_group import stop_groups

EXECUTORS = ("events", "single")

# How long the plant keeps its timer going after the window so that late
# answers to the last window samples still count (at least 20 periods).
DRAIN_MIN_S = 0.2
KILL_WAIT_S = 5.0  # after the SIGKILL of a child that outlived its grace period


def emit(obj: dict) -> None:
    """One JSON event line on stdout (a child -> its driver)."""
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


# --------------------------------------------------------------------------- the window's figures

def spread_ms(prefix: str, values_ms: list[float]) -> dict:
    """``{prefix}_p50_ms``, ``_p99_ms``, ``_max_ms`` of a list of durations in ms (nan when empty)."""
    nan = math.nan
    return {
        f"{prefix}_p50_ms": percentile(values_ms, 50) if values_ms else nan,
        f"{prefix}_p99_ms": percentile(values_ms, 99) if values_ms else nan,
        f"{prefix}_max_ms": max(values_ms) if values_ms else nan,
    }


def window_figures(rate_hz: float, window_s: float, sent: int, lat_ms: list[float],
                   lost: int, overruns: int, skipped: int) -> dict:
    """The figures of one measurement window that the floor and the graph report alike.

    ``lat_ms``: sample -> command latencies (ms) of the answered samples; ``lost``: samples never
    answered; ``overruns``: answers later than the next sample; ``skipped``: periods the sampler
    never ran. A missed period is any of the three, as a share of all periods of the window.
    """
    nan = math.nan
    periods = sent + skipped
    return {
        "event": "result",
        "rate_hz": rate_hz,
        "window_s": window_s,
        "sent": sent,
        "n": len(lat_ms),
        "p50_ms": percentile(lat_ms, 50) if lat_ms else nan,
        "p99_ms": percentile(lat_ms, 99) if lat_ms else nan,
        "max_ms": max(lat_ms) if lat_ms else nan,
        "min_ms": min(lat_ms) if lat_ms else nan,
        "mean_ms": sum(lat_ms) / len(lat_ms) if lat_ms else nan,
        "lost": lost,
        "overruns": overruns,
        "skipped": skipped,
        "missed_period_pct": 100.0 * (lost + overruns + skipped) / periods if periods else nan,
    }


def print_json_result(label: str, compute: Callable[[], dict], errors: tuple[type[BaseException], ...]) -> int:
    """A benchmark module's ``main`` tail: the result as one JSON line (exit 0), or one error line (exit 2)."""
    try:
        res = compute()
    except errors as exc:
        print(f"{label}: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


# --------------------------------------------------------------------------- a run's arguments

def check_run_args(executor: str, rate_hz: float, seconds: float, seconds_name: str = "seconds") -> None:
    """ValueError naming the argument when a benchmark run's executor, rate or length is unusable."""
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r} (choose from {', '.join(EXECUTORS)})")
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    if not (seconds > 0 and math.isfinite(seconds)):
        raise ValueError(f"{seconds_name} must be positive, got {seconds}")


def check_cpus(cpu_affinity) -> set[int] | None:
    cpus = parse_cpu_list(cpu_affinity)
    if cpus:
        allowed = os.sched_getaffinity(0)
        if not cpus <= allowed:
            raise ValueError(f"CPUs {sorted(cpus - allowed)} not available (allowed: {sorted(allowed)})")
    return cpus


# --------------------------------------------------------------------------- the children's output

def output_tail(fh, limit: int = 2000) -> str:
    try:
        fh.flush()
        fh.seek(0)
        text = fh.read().decode(errors="replace")
    except (OSError, ValueError):
        return ""
    text = text.strip()
    return text[-limit:]


def parse_lines(text: str) -> list[dict]:
    events = []
    for line in text.splitlines():
        line = line.strip()
        if not line.startswith("{"):
            continue
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return events


def read_events(proc: subprocess.Popen, buf: bytearray, timeout_s: float) -> list[dict]:
    """JSON event lines the child wrote on stdout since the last call (waits up to timeout_s)."""
    fd = proc.stdout.fileno()
    ready, _, _ = select.select([fd], [], [], timeout_s)
    if not ready:
        return []
    chunk = os.read(fd, 65536)
    if not chunk:
        return []
    buf += chunk
    out = []
    while b"\n" in buf:
        i = buf.index(b"\n")
        line = bytes(buf[:i])
        del buf[:i + 1]
        out += [ev for ev in parse_lines(line.decode(errors="replace")) if "event" in ev]
    return out


def summary_lines(text: str) -> list[str]:
    """The ``<node> summary: ...`` lines a node prints when it exits."""
    return [ln.strip() for ln in text.splitlines() if " summary: " in ln and ln.split(" summary: ")[0].endswith("_node")]


def cpu_pct(cpu0: dict | None, cpu1: dict | None, t0: float | None, t1: float | None, names) -> dict:
    out = {}
    for n in names:
        if cpu0 and cpu1 and cpu0.get(n) is not None and cpu1.get(n) is not None and t0 and t1 and t1 > t0:
            out[n] = 100.0 * (cpu1[n] - cpu0[n]) / (t1 - t0)
        else:
            out[n] = math.nan
    return out


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """A benchmark child's command line split at ``--ros-args``: (its own options, the ROS arguments)."""
    argv = list(argv)
    if "--ros-args" not in argv:
        return argv, []
    i = argv.index("--ros-args")
    return argv[:i], argv[i:]


# --------------------------------------------------------------------------- stopping the children

def stop_all(procs: dict, grace_s: float) -> dict:
    """SIGINT every child's process group, SIGKILL what is left after grace_s.

    Returns role -> stdout text produced after the last read (exit lines).
    """
    stop_groups(list(procs.values()), ((signal.SIGINT, grace_s), (signal.SIGKILL, KILL_WAIT_S)))
    outs: dict[str, str] = {}
    for role, p in procs.items():
        try:
            out, _ = p.communicate()
        except ValueError:  # stdout already closed
            out = b""
            p.wait()
        outs[role] = (out or b"").decode(errors="replace")
    return outs


def stop_and_collect(procs: dict, logs: dict, grace_s: float) -> dict[str, str]:
    """Stop every child (see :func:`stop_all`) and return each one's output: what it printed at the stop
    and the tail of its log file (closed here)."""
    outs = stop_all(procs, grace_s)
    texts = {}
    for name, fh in logs.items():
        texts[name] = outs.get(name, "") + "\n" + output_tail(fh, 20000)
        fh.close()
    return texts
