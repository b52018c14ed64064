"""Timing experiments behind the benchmark's recommendations (issue 5).

    python -m cartpole_ros.bench.experiments msg   [--domain-id 63]
        cost (µs) of building a JointState in the ways a node can, of stamping it,
        and of publishing it (no subscriber / one matched subscriber).
    python -m cartpole_ros.bench.experiments hop   [--executor events|single] [--cross-process]
        one hop = half a ping-pong round trip between two nodes, composed in one
        process (one executor) or in two processes.
    python -m cartpole_ros.bench.experiments ring  [--rate 500] [--seconds 10]
        the floor ring (bench.floor's plant/observer/controller) composed into ONE
        process on one executor: compare with ``python -m cartpole_ros.bench.floor``.
    python -m cartpole_ros.bench.experiments matrix [--seconds 10] [--reps 1]
        the floor (separate processes) for the issue's configurations:
        500 Hz events/single x pinned to core 0/unpinned, 1000 Hz events pinned
        and unpinned; runs interleaved (rep by rep) so that background load
        hits every configuration alike; one JSON line per run, then a table.
    python -m cartpole_ros.bench.experiments all
        msg, hop (both), ring, events executor, one JSON line each.

Every command takes --cpu-affinity LIST (pins this process, and the pong child)
and --domain-id (default 63).  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST is forced.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
import timeit
from pathlib import Path

from cartpole_ros.bench.floor import (
    JOINT_NAMES, MOTOR_NAMES, _Controller, _make_executor, _Observer, _Plant,
    _qos, parse_cpu_list,
)
from cartpole_ros.bench.stats import percentile

PING_TOPIC = "/bench_exp/ping"
PONG_TOPIC = "/bench_exp/pong"
DEFAULT_DOMAIN = 63


def _setup_env(domain_id: int, cpu_affinity: str | None) -> None:
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    cpus = parse_cpu_list(cpu_affinity)
    if cpus:
        os.sched_setaffinity(0, cpus)


def _init():
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    if not rclpy.ok():
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    return rclpy


def _us_per_call(fn, number: int = 20000, repeat: int = 5) -> float:
    """Best-of-repeat mean cost of fn() in microseconds (least disturbed run)."""
    best = min(timeit.repeat(fn, number=number, repeat=repeat))
    return best / number * 1e6


def _wait_matched(ex, checks, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not all(c() for c in checks):
        if time.monotonic() > deadline:
            raise RuntimeError("discovery timed out")
        ex.spin_once(timeout_sec=0.01)


# --------------------------------------------------------------------------- msg

def exp_msg() -> dict:
    import array

    rclpy = _init()
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState

    node = rclpy.create_node("bench_exp_msg")
    clock = node.get_clock()
    names = list(JOINT_NAMES)
    out: dict = {"experiment": "msg"}

    def build_empty():
        JointState()

    def build_fields():
        m = JointState()
        m.name = names
        m.position = [0.1, 0.2]
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)

    def build_kwargs():
        JointState(name=names, position=[0.1, 0.2])

    def build_est():
        m = JointState()
        m.name = names
        m.position = [0.1, 0.2]
        m.velocity = [0.3, 0.4]

    reuse = JointState()
    reuse.name = names
    reuse.position = [0.0, 0.0]

    def reuse_list():
        reuse.position = [0.1, 0.2]
        st = reuse.header.stamp
        st.sec, st.nanosec = divmod(time.time_ns(), 1_000_000_000)

    pos = reuse.position  # array('d') owned by the message

    def reuse_inplace():
        pos[0] = 0.1
        pos[1] = 0.2
        st = reuse.header.stamp
        st.sec, st.nanosec = divmod(time.time_ns(), 1_000_000_000)

    def reuse_array():
        reuse.position = array.array("d", (0.1, 0.2))

    def stamp_clock():
        reuse.header.stamp = clock.now().to_msg()

    def stamp_time_ns():
        s, ns = divmod(time.time_ns(), 1_000_000_000)
        reuse.header.stamp = Time(sec=s, nanosec=ns)

    def stamp_fields():
        st = reuse.header.stamp
        st.sec, st.nanosec = divmod(time.time_ns(), 1_000_000_000)

    out["build_empty_us"] = _us_per_call(build_empty)
    out["build_fields_us"] = _us_per_call(build_fields)
    out["build_kwargs_us"] = _us_per_call(build_kwargs)
    out["build_estimate_us"] = _us_per_call(build_est)
    out["reuse_assign_list_us"] = _us_per_call(reuse_list)
    out["reuse_inplace_us"] = _us_per_call(reuse_inplace)
    out["reuse_assign_array_us"] = _us_per_call(reuse_array)
    out["stamp_clock_now_to_msg_us"] = _us_per_call(stamp_clock)
    out["stamp_time_ns_Time_us"] = _us_per_call(stamp_time_ns)
    out["stamp_set_fields_us"] = _us_per_call(stamp_fields)
    out["clock_now_us"] = _us_per_call(clock.now)
    out["time_time_ns_us"] = _us_per_call(time.time_ns)

    qos = _qos()
    pub = node.create_publisher(JointState, "/bench_exp/msg", qos)
    out["publish_no_sub_us"] = _us_per_call(lambda: pub.publish(reuse), number=5000)
    out["build_and_publish_no_sub_us"] = _us_per_call(
        lambda: (build_fields(), pub.publish(reuse)), number=5000)

    # One matched subscriber in another node of this process (never spun: the
    # keep-last queue just overwrites), and one in this node.
    other = rclpy.create_node("bench_exp_msg_sub")
    sub = other.create_subscription(JointState, "/bench_exp/msg", lambda m: None, qos)
    ex = _make_executor("single")
    ex.add_node(node)
    ex.add_node(other)
    _wait_matched(ex, [lambda: pub.get_subscription_count() >= 1,
                       lambda: sub.get_publisher_count() >= 1])
    out["publish_one_sub_us"] = _us_per_call(lambda: pub.publish(reuse), number=5000)
    ex.shutdown()
    other.destroy_node()
    node.destroy_node()
    return out


# --------------------------------------------------------------------------- hop

def _pong_child(executor: str) -> int:
    """Child process for the cross-process hop: relays ping -> pong until SIGINT."""
    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__("flag", True))
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("flag", True))
    rclpy = _init()
    from sensor_msgs.msg import JointState

    node = rclpy.create_node("bench_exp_pong")
    qos = _qos()
    pub = node.create_publisher(JointState, PONG_TOPIC, qos)

    def on_ping(msg):
        out = JointState()
        out.header.stamp = msg.header.stamp
        out.name = list(MOTOR_NAMES)
        out.effort = [0.0]
        pub.publish(out)

    node.create_subscription(JointState, PING_TOPIC, on_ping, qos)
    ex = _make_executor(executor)
    ex.add_node(node)
    while not stop["flag"]:
        ex.spin_once(timeout_sec=0.05)
    ex.shutdown()
    node.destroy_node()
    return 0


def exp_hop(executor: str = "events", cross_process: bool = False, n: int = 3000,
            warmup: int = 200, cpu_affinity: str | None = None) -> dict:
    """Back-to-back ping-pong; hop = round trip / 2."""
    rclpy = _init()
    from sensor_msgs.msg import JointState

    qos = _qos()
    node_a = rclpy.create_node("bench_exp_ping")
    pub_ping = node_a.create_publisher(JointState, PING_TOPIC, qos)
    rtts: list[int] = []
    state = {"sent": 0, "t": 0}
    total = n + warmup

    def send():
        m = JointState()
        m.name = list(JOINT_NAMES)
        m.position = [0.0, 0.0]
        state["t"] = time.perf_counter_ns()
        state["sent"] += 1
        pub_ping.publish(m)

    def on_pong(msg):
        rtts.append(time.perf_counter_ns() - state["t"])
        if state["sent"] < total:
            send()

    sub_pong = node_a.create_subscription(JointState, PONG_TOPIC, on_pong, qos)
    ex = _make_executor(executor)
    ex.add_node(node_a)
    child = None
    node_b = None
    try:
        if cross_process:
            env = os.environ.copy()
            root = str(Path(__file__).resolve().parents[2])
            env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"]
                                        if env.get("PYTHONPATH") else "")
            cmd = [sys.executable, "-m", "cartpole_ros.bench.experiments", "pong",
                   "--executor", executor, "--domain-id", env["ROS_DOMAIN_ID"]]
            if cpu_affinity:
                cmd += ["--cpu-affinity", cpu_affinity]
            child = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL,
                                     start_new_session=True)
        else:
            node_b = rclpy.create_node("bench_exp_pong")
            pub_pong = node_b.create_publisher(JointState, PONG_TOPIC, qos)

            def on_ping(msg):
                out = JointState()
                out.header.stamp = msg.header.stamp
                out.name = list(MOTOR_NAMES)
                out.effort = [0.0]
                pub_pong.publish(out)

            node_b.create_subscription(JointState, PING_TOPIC, on_ping, qos)
            ex.add_node(node_b)
        _wait_matched(ex, [lambda: pub_ping.get_subscription_count() >= 1,
                           lambda: sub_pong.get_publisher_count() >= 1])
        # The child's own subscription/publisher can match a little later than
        # ours: resend until the first pong comes back.
        deadline = time.monotonic() + 20.0
        while not rtts:
            if time.monotonic() > deadline:
                raise RuntimeError("no pong came back")
            state["sent"] = 0
            send()
            t_end = time.monotonic() + 0.2
            while not rtts and time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.05)
        cpu0, t0 = time.process_time(), time.perf_counter()
        deadline = time.monotonic() + 60.0
        while len(rtts) < total and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        cpu1, t1 = time.process_time(), time.perf_counter()
    finally:
        if child is not None:
            try:
                os.killpg(child.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                child.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                os.killpg(child.pid, signal.SIGKILL)
                child.wait()
        ex.shutdown()
        if node_b is not None:
            node_b.destroy_node()
        node_a.destroy_node()
    hops_us = [r / 2 / 1e3 for r in rtts[warmup + 1:]]
    return {
        "experiment": "hop",
        "executor": executor,
        "cross_process": cross_process,
        "cpu_affinity": cpu_affinity,
        "n": len(hops_us),
        "hop_p50_us": percentile(hops_us, 50) if hops_us else math.nan,
        "hop_p99_us": percentile(hops_us, 99) if hops_us else math.nan,
        "hop_max_us": max(hops_us) if hops_us else math.nan,
        "roundtrips_per_s": len(hops_us) / (t1 - t0) if t1 > t0 else math.nan,
        "parent_cpu_pct": 100.0 * (cpu1 - cpu0) / (t1 - t0) if t1 > t0 else math.nan,
    }


# --------------------------------------------------------------------------- ring

def exp_ring(rate_hz: float = 500.0, seconds: float = 10.0, executor: str = "events",
             warmup_s: float = 1.0, reuse_msg: bool = False,
             cpu_affinity: str | None = None) -> dict:
    """bench.floor's three roles composed into one process on one executor."""
    rclpy = _init()
    nodes = [rclpy.create_node(f"bench_exp_ring_{r}") for r in ("plant", "observer", "controller")]
    plant = _Plant(nodes[0], rate_hz, seconds, warmup_s, 20.0, reuse_msg)
    _Observer(nodes[1], reuse_msg)
    _Controller(nodes[2], reuse_msg)
    marks: dict = {}

    def emit(ev):
        marks[ev["event"]] = (time.process_time(), time.perf_counter())

    plant.emit = emit
    ex = _make_executor(executor)
    for nd in nodes:
        ex.add_node(nd)
    try:
        _wait_matched(ex, [plant.matched])
        plant.start_timer()
        deadline = time.monotonic() + 30.0 + warmup_s + seconds
        while not plant.finished:
            if time.monotonic() > deadline or plant.ring_timeout_error():
                raise RuntimeError("composed ring did not finish")
            ex.spin_once(timeout_sec=0.05)
        res = plant.result()
    finally:
        ex.shutdown()
        for nd in nodes:
            nd.destroy_node()
    (c0, w0), (c1, w1) = marks["window_start"], marks["window_end"]
    res.update({"experiment": "ring", "executor": executor, "reuse_msg": reuse_msg,
                "cpu_affinity": cpu_affinity, "process_cpu_pct": 100.0 * (c1 - c0) / (w1 - w0)})
    del res["event"]
    return res


# --------------------------------------------------------------------------- matrix

MATRIX = (
    (500, "events", None),
    (500, "events", "0"),
    (500, "single", None),
    (500, "single", "0"),
    (1000, "events", "0"),
    (1000, "events", None),
)


def exp_matrix(seconds: float = 10.0, reps: int = 1, domain_id: int = 61,
               out=sys.stdout) -> list[dict]:
    from cartpole_ros.bench.floor import run_floor

    rows = []
    for rep in range(reps):
        for rate, executor, aff in MATRIX:
            res = run_floor(rate, seconds, executor=executor, cpu_affinity=aff,
                            domain_id=domain_id)
            res["rep"] = rep
            rows.append(res)
            print(json.dumps(res), file=out, flush=True)
    print(f"{'rate':>5} {'executor':8} {'pin':4} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
          f"{'missed%':>7} {'n':>6}  cpu% plant/obs/ctl", file=out)
    for r in rows:
        c = r["floor_cpu_pct"]
        print(f"{r['rate_hz']:5.0f} {r['executor']:8} {r['cpu_affinity'] or '-':4} "
              f"{r['floor_p50_ms']:7.3f} {r['floor_p99_ms']:7.3f} {r['floor_max_ms']:7.2f} "
              f"{r['floor_missed_period_pct']:7.2f} {r['floor_samples']:6d}  "
              f"{c['plant']:.1f}/{c['observer']:.1f}/{c['controller']:.1f}", file=out)
    return rows


# --------------------------------------------------------------------------- CLI

def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cartpole_ros.bench.experiments",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=("msg", "hop", "ring", "matrix", "all", "pong"))
    p.add_argument("--executor", choices=("events", "single"), default="events")
    p.add_argument("--cross-process", action="store_true")
    p.add_argument("--cpu-affinity", default=None, metavar="LIST")
    p.add_argument("--domain-id", type=int, default=DEFAULT_DOMAIN)
    p.add_argument("--rate", type=float, default=500.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--reuse-msg", action="store_true")
    p.add_argument("-n", type=int, default=3000, help="hop: round trips")
    p.add_argument("--reps", type=int, default=1, help="matrix: repetitions")
    args = p.parse_args(argv)
    if args.what == "matrix":
        domain = args.domain_id if args.domain_id != DEFAULT_DOMAIN else 61
        exp_matrix(args.seconds, args.reps, domain)
        return 0
    _setup_env(args.domain_id, args.cpu_affinity)
    if args.what == "pong":
        return _pong_child(args.executor)
    runs = []
    if args.what in ("msg", "all"):
        runs.append(lambda: exp_msg())
    if args.what in ("hop", "all"):
        runs.append(lambda: exp_hop(args.executor, args.cross_process, n=args.n,
                                    cpu_affinity=args.cpu_affinity))
    if args.what == "all":
        runs.append(lambda: exp_hop(args.executor, not args.cross_process, n=args.n,
                                    cpu_affinity=args.cpu_affinity))
    if args.what in ("ring", "all"):
        runs.append(lambda: exp_ring(args.rate, args.seconds, args.executor,
                                     reuse_msg=args.reuse_msg, cpu_affinity=args.cpu_affinity))
    try:
        for run in runs:
            print(json.dumps(run()), flush=True)
    finally:
        import rclpy

        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
