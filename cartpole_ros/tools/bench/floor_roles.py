"""The floor ring's three children (:mod:`cartpole_ros.tools.bench.floor`): bare rclpy processes,
started as ``python -m cartpole_ros.tools.bench.floor --role plant|observer|controller``.

P (plant)      timer at RATE Hz (or lockstep) -> JointState positions, stamped; on each command
               the latency sample -> command, and the window's figures at the end
O (observer)   on each measurement -> JointState positions + velocities, stamp copied
C (controller) on each estimate -> JointState effort [0.0], stamp copied

Each writes JSON event lines on stdout (protocol: :mod:`cartpole_ros.tools.bench.floor`).
"""

from __future__ import annotations

import math
import os
import signal
import time

from cartpole_ros.core.cpus import parse_cpu_list
from cartpole_ros.tools.bench.common import DRAIN_MIN_S, EXECUTORS, emit, spread_ms, window_figures

NAMESPACE = "/bench_floor"
MEAS_TOPIC = f"{NAMESPACE}/joint_states"
EST_TOPIC = f"{NAMESPACE}/state_estimate"
CMD_TOPIC = f"{NAMESPACE}/voltage_cmd"
JOINT_NAMES = ("cart", "pendulum")
MOTOR_NAMES = ("cart_motor",)
QOS_DEPTH = 10
ROLES = ("plant", "observer", "controller")

SPIN_TIMEOUT_S = 0.05
LOCKSTEP_RESEND_S = 0.25  # as the graph's plant (nodes/plant_lockstep.LOCKSTEP_RESEND_S)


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
    """The nodes' executor of that kind (:func:`cartpole_ros.ros.nodes.spin.make_executor`)."""
    if kind not in EXECUTORS:
        raise ValueError(f"unknown executor {kind!r} (choose from {', '.join(EXECUTORS)})")
    from cartpole_ros.ros.nodes.spin import make_executor

    return make_executor(kind)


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
        self.emit = emit  # window markers; the composed experiment silences them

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
        emit({"event": "scheduling", "role": role, "scheduling": rt.outcome.value})

        if role == "plant":
            deadline = time.monotonic() + discovery_timeout_s
            while not stop["flag"] and not obj.matched():
                if time.monotonic() > deadline:
                    emit({"event": "error", "error":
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
                        emit(obj.result())
                        reported = True
                    else:
                        err = obj.ring_timeout_error()
                        if err:
                            emit({"event": "error", "error": err})
                            if obj.timer is not None:
                                obj.timer.cancel()
                            code = 3
                            reported = True
        else:
            while not stop["flag"]:
                spin_step()
    finally:
        t = os.times()
        emit({"event": "exit", "role": role, "pid": os.getpid(),
               "cpu_user_s": t.user, "cpu_sys_s": t.system})
        try:
            ex.shutdown()
        except Exception:  # noqa: BLE001 - best effort teardown
            pass
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code
