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
CPU time over the window from /proc/<pid>/stat (100 % = one core).

Usage
    python -m cartpole_ros.tools.bench.floor --rate 500 --seconds 10 [--executor events|single]
                                       [--cpu-affinity 0] [--domain-id 60]
runs the driver (``run_floor``) and prints its dict as JSON; the three children
are started as ``python -m cartpole_ros.tools.bench.floor --role plant|observer|controller``.

Child -> driver protocol: each child writes JSON lines on stdout.  The plant
writes {"event": "window_start"}, {"event": "window_end"}, then one
{"event": "result", ...} line (or {"event": "error", ...}); every child writes
{"event": "exit", "cpu_user_s": .., "cpu_sys_s": ..} when it is SIGINTed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterable

from cartpole_ros.core.statistics import percentile

NAMESPACE = "/bench_floor"
MEAS_TOPIC = f"{NAMESPACE}/joint_states"
EST_TOPIC = f"{NAMESPACE}/state_estimate"
CMD_TOPIC = f"{NAMESPACE}/voltage_cmd"
JOINT_NAMES = ("cart", "pendulum")
MOTOR_NAMES = ("cart_motor",)
QOS_DEPTH = 10
ROLES = ("plant", "observer", "controller")
EXECUTORS = ("events", "single")

# How long the plant keeps its timer going after the window so that late
# answers to the last window samples still count (at least 20 periods).
DRAIN_MIN_S = 0.2
SPIN_TIMEOUT_S = 0.05
LOCKSTEP_RESEND_S = 0.25  # as the graph's plant (nodes/plant_lockstep.LOCKSTEP_RESEND_S)


class FloorError(RuntimeError):
    """The floor ring could not be run (a child died, discovery timed out...)."""


# --------------------------------------------------------------------------- helpers

def parse_cpu_list(text: str | Iterable[int] | None) -> set[int] | None:
    """'0' / '0,1' / '0-1' / [0, 1] -> {0, 1}; None or '' -> None (no pinning)."""
    if text is None:
        return None
    if not isinstance(text, str):
        cpus = {int(c) for c in text}
        if not cpus:
            raise ValueError("empty CPU list")
        return cpus
    text = text.strip()
    if not text:
        return None
    cpus: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise ValueError(f"bad CPU list {text!r}")
        if "-" in part:
            lo_s, hi_s = part.split("-", 1)
            lo, hi = int(lo_s), int(hi_s)
            if hi < lo:
                raise ValueError(f"bad CPU range {part!r} in {text!r}")
            cpus.update(range(lo, hi + 1))
        else:
            cpus.add(int(part))
    if any(c < 0 for c in cpus):
        raise ValueError(f"bad CPU list {text!r}")
    return cpus


def format_cpu_list(cpus: set[int] | None) -> str:
    return "" if not cpus else ",".join(str(c) for c in sorted(cpus))


def _qos():
    """The /cartpole contract QoS: reliable, volatile, keep-last 10.

    Experiment-only knob: CARTPOLE_BENCH_RELIABILITY=best_effort (inherited by
    the children) measures what reliability costs; never use it for the floor.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    rel = os.environ.get("CARTPOLE_BENCH_RELIABILITY", "reliable")
    return QoSProfile(
        reliability=(ReliabilityPolicy.BEST_EFFORT if rel == "best_effort"
                     else ReliabilityPolicy.RELIABLE),
        durability=DurabilityPolicy.VOLATILE,
        history=HistoryPolicy.KEEP_LAST,
        depth=QOS_DEPTH,
    )


def _make_executor(kind: str):
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    if kind == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()
    raise ValueError(f"unknown executor {kind!r} (choose from {', '.join(EXECUTORS)})")


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


# --------------------------------------------------------------------------- child roles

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


class _Plant:
    """Timer -> measurement; command -> latency.  Owns the measurement window."""

    def __init__(self, node, rate_hz: float, seconds: float, warmup_s: float,
                 discovery_timeout_s: float, reuse_msg: bool, lockstep: bool = False):
        from sensor_msgs.msg import JointState

        # lockstep: no timer; the next sample goes out the moment the command for the last one is
        # back (as the graph's plant does in lockstep), so the ring runs as fast as rclpy carries it.
        self.lockstep = lockstep

        self.node = node
        self.JointState = JointState
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.period_ns = int(round(1e9 / rate_hz))
        self.seconds = seconds
        self.warmup_ns = int(warmup_s * 1e9)
        self.window_ns = int(seconds * 1e9)
        self.drain_ns = int(max(DRAIN_MIN_S, 20 * self.period_s) * 1e9)
        self.discovery_timeout_s = discovery_timeout_s
        self.reuse_msg = reuse_msg
        qos = _qos()
        self.pub = node.create_publisher(JointState, MEAS_TOPIC, qos)
        self.sub = node.create_subscription(JointState, CMD_TOPIC, self.on_command, qos)
        self.timer = None
        self.msg = JointState()
        self.msg.name = list(JOINT_NAMES)
        self.msg.position = [0.0, 0.0]
        # Per sample k: stamp (wall ns, == header.stamp), timer entry (monotonic ns),
        # command arrival (wall ns or None).
        self.stamp_ns: list[int] = []
        self.tick_mono_ns: list[int] = []
        self.recv_ns: list[int | None] = []
        self.k_of_stamp: dict[int, int] = {}
        self.first_cmd_ns: int | None = None
        self.window_k0: int | None = None
        self.window_k1: int | None = None  # exclusive
        self.window_t0: int | None = None
        self.unknown_cmds = 0
        self.finished = False
        self.emit = _emit  # window markers; the composed experiment silences them

    # -- discovery (matched counts, no fixed sleeps)
    def matched(self) -> bool:
        return (self.pub.get_subscription_count() >= 1
                and self.sub.get_publisher_count() >= 1
                and self.node.count_publishers(CMD_TOPIC) >= 1)

    def start_timer(self) -> None:
        if self.lockstep:
            self.on_timer()
            return
        self.timer = self.node.create_timer(self.period_s, self.on_timer)

    def lockstep_resend(self) -> None:
        """Lockstep: a first sample sent before every link had matched is lost; send a new one
        after LOCKSTEP_RESEND_S without an answer (the graph's plant re-sends the same way)."""
        if self.lockstep and not self.finished and self.stamp_ns and self.recv_ns[-1] is None \
                and time.monotonic_ns() - self.tick_mono_ns[-1] > LOCKSTEP_RESEND_S * 1e9:
            self.on_timer()

    # -- hot path
    def on_timer(self) -> None:
        mono = time.monotonic_ns()
        now = time.time_ns()
        if self.reuse_msg:
            msg = self.msg
        else:
            msg = self.JointState()
            msg.name = list(JOINT_NAMES)
        msg.position = [0.0, 0.0]
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(now, 1_000_000_000)
        self.pub.publish(msg)
        k = len(self.stamp_ns)
        self.stamp_ns.append(now)
        self.tick_mono_ns.append(mono)
        self.recv_ns.append(None)
        self.k_of_stamp[now] = k
        self._advance_phase(k, now)

    def on_command(self, msg) -> None:
        now = time.time_ns()
        st = msg.header.stamp
        k = self.k_of_stamp.pop(st.sec * 1_000_000_000 + st.nanosec, None)
        if k is None:
            self.unknown_cmds += 1
            return
        self.recv_ns[k] = now
        if self.first_cmd_ns is None:
            self.first_cmd_ns = now
        if self.lockstep and not self.finished and k == len(self.stamp_ns) - 1:
            self.on_timer()

    # -- window bookkeeping (runs in the timer callback, after publishing)
    def _advance_phase(self, k: int, now: int) -> None:
        if self.window_k0 is None:
            if self.first_cmd_ns is not None and now - self.first_cmd_ns >= self.warmup_ns:
                self.window_k0 = k
                self.window_t0 = now
                self.emit({"event": "window_start", "k": k})
        elif self.window_k1 is None:
            if now - self.window_t0 >= self.window_ns:
                self.window_k1 = k
                self.emit({"event": "window_end", "k": k})
        elif now - self.stamp_ns[self.window_k1] >= self.drain_ns:
            if self.timer is not None:
                self.timer.cancel()
            self.finished = True

    def ring_timeout_error(self) -> str | None:
        """An error text when the ring never closed (no command at all)."""
        if self.first_cmd_ns is None and self.stamp_ns:
            waited = (time.time_ns() - self.stamp_ns[0]) / 1e9
            if waited > self.discovery_timeout_s:
                return (f"no command came back within {self.discovery_timeout_s:.1f} s of the "
                        f"first measurement ({len(self.stamp_ns)} sent)")
        return None

    def result(self) -> dict:
        k0, k1 = self.window_k0, self.window_k1
        lat = []
        lost = overruns = 0
        for k in range(k0, k1):
            r = self.recv_ns[k]
            if r is None:
                lost += 1
                continue
            lat.append(r - self.stamp_ns[k])
            if r > self.stamp_ns[k + 1]:
                overruns += 1
        n_window = k1 - k0
        # rcl timers skip a period that is already over when the callback runs
        # late: those samples were never taken, and count as missed too.
        expected = int(round((self.tick_mono_ns[k1] - self.tick_mono_ns[k0]) / self.period_ns))
        skipped = max(0, expected - n_window)
        intervals = [self.tick_mono_ns[k + 1] - self.tick_mono_ns[k] for k in range(k0, k1)]
        jitter = [abs(dt - self.period_ns) / 1e6 for dt in intervals]
        lat_ms = [v / 1e6 for v in lat]
        if self.lockstep:
            window_s = (self.stamp_ns[k1] - self.stamp_ns[k0]) / 1e9
            return {"event": "result", "lockstep": True, "n": n_window, "lost": lost, "window_s": window_s,
                    "cycles_per_s": n_window / window_s if window_s > 0 else math.nan,
                    **spread_ms("cycle", [dt / 1e6 for dt in intervals])}
        return {
            **window_figures(self.rate_hz, (self.stamp_ns[k1] - self.stamp_ns[k0]) / 1e9, n_window, lat_ms,
                             lost, overruns, skipped),
            "period_mean_ms": (sum(intervals) / len(intervals) / 1e6) if intervals else math.nan,
            **spread_ms("timer_jitter", jitter),
            "unknown_cmds": self.unknown_cmds,
        }


class _Relay:
    """The floor's observer or controller: answers each message on ``in_topic`` with a message of the
    same stamp on ``out_topic`` (the estimate's positions, or a 0 V command), doing no maths."""

    def __init__(self, node, reuse_msg: bool, in_topic: str, out_topic: str, names, fill):
        from sensor_msgs.msg import JointState

        self.JointState = JointState
        self.reuse_msg = reuse_msg
        self.names = list(names)
        self.fill = fill
        qos = _qos()
        self.pub = node.create_publisher(JointState, out_topic, qos)
        self.sub = node.create_subscription(JointState, in_topic, self.on_message, qos)
        self.msg = JointState()
        self.msg.name = list(self.names)
        self.finished = False

    def on_message(self, msg) -> None:
        if self.reuse_msg:
            out = self.msg
        else:
            out = self.JointState()
            out.name = list(self.names)
        out.header.stamp = msg.header.stamp
        self.fill(out, msg)
        self.pub.publish(out)


def _fill_estimate(out, msg) -> None:
    pos = msg.position
    out.position = [pos[0], pos[1]]
    out.velocity = [0.0, 0.0]


def _fill_command(out, msg) -> None:  # noqa: ARG001
    out.effort = [0.0]


def run_role(role: str, rate_hz: float = 500.0, seconds: float = 10.0,
             executor: str = "events", cpu_affinity: str | None = None,
             warmup_s: float = 1.0, discovery_timeout_s: float = 20.0,
             reuse_msg: bool = False, spin: str = "once", lockstep: bool = False) -> int:
    """Body of one child process.  Returns the process exit code.

    Pinning happens before rclpy is imported so every DDS thread inherits it.
    Runs until SIGINT/SIGTERM; then prints its exit line (CPU time used).
    """
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}")
    cpus = parse_cpu_list(cpu_affinity)
    if cpus:
        os.sched_setaffinity(0, cpus)

    stop = {"flag": False}

    def _on_signal(signum, frame):  # noqa: ARG001
        stop["flag"] = True

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"bench_floor_{role}")
    ex = _make_executor(executor)
    if spin == "until":
        # Stay inside the executor's C++ loop for SPIN_TIMEOUT_S at a time
        # (a future that never completes; the timeout is mandatory, see docs).
        from rclpy.task import Future

        never = Future()

        def spin_step():
            ex.spin_until_future_complete(never, timeout_sec=SPIN_TIMEOUT_S)
    elif spin == "once":
        def spin_step():
            ex.spin_once(timeout_sec=SPIN_TIMEOUT_S)
    else:
        raise ValueError(f"unknown spin mode {spin!r} (once|until)")
    code = 0
    try:
        if role == "plant":
            obj = _Plant(node, rate_hz, seconds, warmup_s, discovery_timeout_s, reuse_msg, lockstep)
        elif role == "observer":
            obj = _Relay(node, reuse_msg, MEAS_TOPIC, EST_TOPIC, JOINT_NAMES, _fill_estimate)
        else:
            obj = _Relay(node, reuse_msg, EST_TOPIC, CMD_TOPIC, MOTOR_NAMES, _fill_command)
        ex.add_node(node)
        # The graph's scheduling (nodes/realtime.py: SCHED_FIFO at $CARTPOLE_RT_PRIORITY, default 50, on
        # every thread, memory locked, GC off the hot path), so graph / floor compares like with like.
        from cartpole_ros.ros.nodes import realtime

        rt = realtime.setup(realtime.default_priority(os.environ), True, manage_gc=False)
        _emit({"event": "scheduling", "role": role, "scheduling": rt.outcome.value})

        if role == "plant":
            deadline = time.monotonic() + discovery_timeout_s
            while not stop["flag"] and not obj.matched():
                if time.monotonic() > deadline:
                    _emit({"event": "error", "error":
                           f"discovery timed out after {discovery_timeout_s:.1f} s "
                           f"(measurement subscribers={obj.pub.get_subscription_count()}, "
                           f"command publishers={obj.sub.get_publisher_count()})"})
                    code = 3
                    stop["flag"] = True
                    break
                ex.spin_once(timeout_sec=0.01)
            if not stop["flag"]:
                obj.start_timer()
            reported = False
            while not stop["flag"]:
                spin_step()
                obj.lockstep_resend()
                if not reported:
                    if obj.finished:
                        _emit(obj.result())
                        reported = True
                    else:
                        err = obj.ring_timeout_error()
                        if err:
                            _emit({"event": "error", "error": err})
                            if obj.timer is not None:
                                obj.timer.cancel()
                            code = 3
                            reported = True
        else:
            while not stop["flag"]:
                spin_step()
    finally:
        t = os.times()
        _emit({"event": "exit", "role": role, "pid": os.getpid(),
               "cpu_user_s": t.user, "cpu_sys_s": t.system})
        try:
            ex.shutdown()
        except Exception:  # noqa: BLE001 - best effort teardown
            pass
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


# --------------------------------------------------------------------------- driver

def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a process (all its threads) in seconds, from /proc/<pid>/stat."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            data = fh.read().decode()
    except OSError:
        return None
    fields = data[data.rindex(")") + 2:].split()
    # fields[0] is field 3 (state); utime/stime are fields 14/15.
    ticks = int(fields[11]) + int(fields[12])
    return ticks / os.sysconf("SC_CLK_TCK")


def output_tail(fh, limit: int = 2000) -> str:
    try:
        fh.flush()
        fh.seek(0)
        text = fh.read().decode(errors="replace")
    except (OSError, ValueError):
        return ""
    text = text.strip()
    return text[-limit:]


def stop_all(procs: dict, grace_s: float) -> dict:
    """SIGINT every child's process group, SIGKILL what is left after grace_s.

    Returns role -> stdout text produced after the last read (exit lines).
    """
    outs: dict[str, str] = {}
    for p in procs.values():
        try:
            os.killpg(p.pid, signal.SIGINT)
        except (ProcessLookupError, PermissionError):
            pass
    deadline = time.monotonic() + grace_s
    for role, p in procs.items():
        try:
            out, _ = p.communicate(timeout=max(0.05, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            out, _ = p.communicate()
        except ValueError:  # stdout already closed
            out = b""
            p.wait()
        outs[role] = (out or b"").decode(errors="replace")
    # Anything else that might have been left in the groups.
    for p in procs.values():
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    return outs


def check_run_args(executor: str, rate_hz: float, seconds: float, seconds_name: str = "seconds") -> None:
    """ValueError naming the argument when a benchmark run's executor, rate or length is unusable."""
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r} (choose from {', '.join(EXECUTORS)})")
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    if not (seconds > 0 and math.isfinite(seconds)):
        raise ValueError(f"{seconds_name} must be positive, got {seconds}")


def stop_and_collect(procs: dict, logs: dict, grace_s: float) -> dict[str, str]:
    """Stop every child (see :func:`stop_all`) and return each one's output: what it printed at the stop
    and the tail of its log file (closed here)."""
    outs = stop_all(procs, grace_s)
    texts = {}
    for name, fh in logs.items():
        texts[name] = outs.get(name, "") + "\n" + output_tail(fh, 20000)
        fh.close()
    return texts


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
    cpus = parse_cpu_list(cpu_affinity)
    if cpus:
        allowed = os.sched_getaffinity(0)
        if not cpus <= allowed:
            raise ValueError(f"CPUs {sorted(cpus - allowed)} not available "
                             f"(allowed: {sorted(allowed)})")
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
                        cpu0 = {r: proc_cpu_s(p.pid) for r, p in procs.items()}
                        if on_window_start:
                            on_window_start(dict(pids))
                    elif kind == "window_end":
                        t1 = time.monotonic()
                        cpu1 = {r: proc_cpu_s(p.pid) for r, p in procs.items()}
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

    cpu_pct = {}
    for role in ROLES:
        if cpu0 and cpu1 and cpu0.get(role) is not None and cpu1.get(role) is not None \
                and t1 and t0 and t1 > t0:
            cpu_pct[role] = 100.0 * (cpu1[role] - cpu0[role]) / (t1 - t0)
        else:
            cpu_pct[role] = math.nan
    if lockstep:
        return {
            "floor_scheduling": scheduling,
            "floor_lockstep_cycles_per_s": result["cycles_per_s"],
            "floor_lockstep_cycle_p50_ms": result["cycle_p50_ms"],
            "floor_lockstep_cycle_p99_ms": result["cycle_p99_ms"],
            "floor_lockstep_cycles": result["n"],
            "floor_lockstep_unanswered": result["lost"],
            "floor_cpu_pct": cpu_pct,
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
        "floor_cpu_pct": cpu_pct,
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
