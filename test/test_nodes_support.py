"""Helpers for the node tests (a probe node, starting the real node processes) + unit tests of
cartpole_ros.ros.topics and the nodes' instrumentation (no ROS graph).

The graph tests (test_nodes_*.py) start each node as its own process
(``python -m cartpole_ros.ros.nodes.<name>``, own process group, own ROS_DOMAIN_ID,
LOCALHOST discovery; stopped by rosgraph.processes() even when a test fails)
and watch them from a :class:`Probe`: an rclpy node in the test process, in its
own context, spun by a SingleThreadedExecutor (``spin_once(timeout_sec)``) in a
background thread.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from rosgraph import REPO, processes, ros_env, start, unique_domain_id, wait_until

from cartpole_ros.ros import topics

PARAMS = str(REPO / "config" / "gains.yaml")
NODE_NAMES = ("plant_node", "observer_node", "controller_node")


def node_cmd(name: str, *extra: str, params: str | None = PARAMS) -> list[str]:
    cmd = [sys.executable, "-m", f"cartpole_ros.ros.nodes.{name}", "--ros-args"]
    if params:
        cmd += ["--params-file", params]
    return cmd + list(extra)


class Graph:
    """Node processes of one test (logs in files: a chatty node never blocks on a full pipe)."""

    def __init__(self, started: list, tmp_path: Path, domain: int):
        self.started = started
        self.tmp = tmp_path
        self.domain = domain
        self.env = ros_env(domain)
        self.procs: dict = {}
        self.logs: dict = {}

    def start(self, name: str, *extra: str, params: str | None = PARAMS, env: dict | None = None):
        log = self.tmp / f"{name}.{len(self.logs)}.log"
        fh = open(log, "w")
        proc = start(node_cmd(name, *extra, params=params), env or self.env, stdout=fh)
        fh.close()
        self.started.append(proc)
        self.procs[name] = proc
        self.logs[name] = log
        return proc

    def log(self, name: str) -> str:
        return self.logs[name].read_text()


@contextmanager
def graph(tmp_path: Path):
    domain = unique_domain_id()
    with processes() as started:
        yield Graph(started, tmp_path, domain)


class Probe:
    """Test-side rclpy node: records /cartpole topics, diagnostics; publishes; sets parameters."""

    def __init__(self, domain: int, record=(), depth: int = 100, name: str = "test_probe", raw: bool = False,
                 executor: str = "single"):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(args=[], context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.lock = threading.Lock()
        self.records: dict[str, list] = {t: [] for t in record}
        self.diagnostics: dict[str, dict] = {}
        self.diag_messages: dict[str, str] = {}
        self.diag_received: dict[str, int] = {}  # wall ns of the last status per node
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                         history=HistoryPolicy.KEEP_LAST, depth=depth)
        from sensor_msgs.msg import JointState

        self.raw = raw  # record serialized bytes (cheap in the callback; see decoded())
        self.subs = {}
        for t in record:
            cb = self.records[t].append if raw else self._recorder(t)
            self.subs[t] = self.node.create_subscription(JointState, t, cb, qos, raw=raw)
        from diagnostic_msgs.msg import DiagnosticArray

        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, 50)
        self._pubs = {}
        if executor == "events":  # cheaper dispatch; always spun with a timeout (see _spin)
            from rclpy.experimental import EventsExecutor

            self.executor = EventsExecutor(context=self.ctx)
        else:
            self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _recorder(self, topic):
        recs = self.records[topic]
        if topic in (topics.VOLTAGE_CMD, topics.APPLIED_VOLTAGE):
            def cb(m):
                recs.append((topics.stamp_ns(m), tuple(m.effort)))
        elif topic == topics.JOINT_STATES:
            def cb(m):
                recs.append((topics.stamp_ns(m), tuple(m.position)))
        else:
            def cb(m):
                recs.append((topics.stamp_ns(m), tuple(m.position) + tuple(m.velocity)))
        return cb

    def decoded(self, topic: str) -> list:
        """(stamp, values) records of a raw-recorded topic (values as the non-raw recorder makes them)."""
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState

        out = []
        for data in list(self.records[topic]):
            m = deserialize_message(data, JointState)
            if topic == topics.VOLTAGE_CMD:
                out.append((topics.stamp_ns(m), tuple(m.effort)))
            elif topic == topics.JOINT_STATES:
                out.append((topics.stamp_ns(m), tuple(m.position)))
            else:
                out.append((topics.stamp_ns(m), tuple(m.position) + tuple(m.velocity)))
        return out

    def _on_diag(self, msg):
        for st in msg.status:
            name = st.name.split(": ")[-1]
            with self.lock:
                self.diagnostics[name] = {kv.key: kv.value for kv in st.values}
                self.diag_messages[name] = st.message
                self.diag_received[name] = time.time_ns()

    def diag(self, node: str) -> dict:
        with self.lock:
            return dict(self.diagnostics.get(node, {}))

    def diag_after(self, node: str, t_ns: int) -> dict:
        """The node's latest diagnostics if received after wall time ``t_ns``, else {}."""
        with self.lock:
            if self.diag_received.get(node, 0) <= t_ns:
                return {}
            return dict(self.diagnostics.get(node, {}))

    def subscribers_matched(self, wanted: dict) -> bool:
        """{(node, topic): n}: each node's publisher of topic reports >= n matched subscribers."""
        for (node, topic), n in wanted.items():
            if int(self.diag(node).get(f"subscribers {topic}", -1)) < n:
                return False
        return True

    # -- publishing ----------------------------------------------------------
    def publisher(self, msg_type, topic: str):
        if topic not in self._pubs:
            self._pubs[topic] = self.node.create_publisher(msg_type, topic, topics.qos_profile())
        return self._pubs[topic]

    def now_ns(self) -> int:
        return time.time_ns()

    # -- parameters ----------------------------------------------------------
    def _call(self, srv_type, service: str, request, timeout: float = 10.0):
        client = self.node.create_client(srv_type, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise AssertionError(f"service {service} not available")
            future = client.call_async(request)
            done = threading.Event()
            future.add_done_callback(lambda _f: done.set())
            if not done.wait(timeout):
                raise AssertionError(f"no answer from {service}")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def set_parameters(self, node: str, **values):
        """SetParameters on ``node``; returns the list of SetParametersResult."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return self._call(SetParameters, f"/{node}/set_parameters", req).results

    def get_parameters(self, node: str, *names):
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        req = GetParameters.Request()
        req.names = list(names)
        res = self._call(GetParameters, f"/{node}/get_parameters", req)
        return [parameter_value_to_python(v) for v in res.values]

    def trigger(self, service: str):
        from std_srvs.srv import Trigger

        return self._call(Trigger, service, Trigger.Request())

    def matched(self, *topics_: str) -> bool:
        return all(self.subs[t].get_publisher_count() >= 1 for t in topics_)

    def close(self):
        self._stop.set()
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.ctx.try_shutdown()


@contextmanager
def probe(domain: int, **kw):
    p = Probe(domain, **kw)
    try:
        yield p
    finally:
        p.close()


def summary(log: str, node: str) -> str:
    return "\n".join(line for line in log.splitlines() if line.startswith(f"{node} summary:"))


# =========================================================================== unit tests (no graph)

def watchdog_cutoff(readback, volts: float, not_before_ns: int) -> tuple[int, int, dict]:
    """The plant's watchdog delay measured from /cartpole/applied_voltage alone (real time).

    ``readback``: [(stamp, (V,))]; ``volts``: the last accepted command's voltage as applied;
    ``not_before_ns``: a time the command cannot have arrived before (its stamp, its publish time).
    The plant applies a command when it arrives and takes every sample at its stamp, so the
    arrival lies in (the last sample before it without ``volts``, the first with it], and the
    0 V instant in [the last sample with it, the first with 0 V).  Returns the bounds (lo, hi)
    of the delay "0 V instant - arrival" (ns) and the stamps used: the docs' "0 V exactly when
    the last command is command_timeout_s old" holds iff lo <= command_timeout_s < hi; each bound
    is off by the spacing of the samples it comes from (one period when none is lost).
    """
    rb = sorted((s, v[0]) for s, v in readback)
    i_zero = next(i for i in range(1, len(rb)) if rb[i - 1][0] >= not_before_ns and rb[i][1] == 0.0
                  and rb[i - 1][1] == volts)
    i_on = i_zero - 1
    while i_on > 0 and rb[i_on - 1][1] == volts and rb[i_on - 1][0] >= not_before_ns:
        i_on -= 1
    assert i_on > 0 and rb[i_on - 1][1] != volts, f"{volts} V already on the readback before {not_before_ns}"
    s_on, s_last, s_zero = rb[i_on][0], rb[i_zero - 1][0], rb[i_zero][0]
    s_before = max(not_before_ns, rb[i_on - 1][0])
    lo, hi = s_last - s_on, s_zero - s_before  # arrival in (s_before, s_on]; 0 V instant in [s_last, s_zero)
    return lo, hi, {"first_with": s_on, "last_with": s_last, "first_0V": s_zero, "arrived_after": s_before}

def test_topic_builders_and_readers_round_trip():
    js = topics.make_joint_states()
    assert list(js.name) == ["cart", "pendulum"] and len(js.velocity) == 0 and len(js.effort) == 0
    topics.write_measurement(js, 3 * topics.NS + 7, 0.25, -0.01)
    assert (js.header.stamp.sec, js.header.stamp.nanosec) == (3, 7)
    assert topics.stamp_ns(js) == 3 * topics.NS + 7
    assert topics.read_measurement(js) == (0.25, -0.01)
    est = topics.make_state_estimate()
    topics.write_state(est, 5, (1.0, 2.0, 3.0, 4.0))
    assert topics.read_state(est) == (1.0, 2.0, 3.0, 4.0)
    cmd = topics.make_voltage_cmd()
    assert list(cmd.name) == ["cart_motor"] and len(cmd.position) == 0
    topics.write_voltage(cmd, 9, -4.5)
    assert topics.read_voltage(cmd) == -4.5 and topics.stamp_ns(cmd) == 9
    # Another joint order (a driver's) is read by name; a wrong form is None.
    from sensor_msgs.msg import JointState

    other = JointState(name=["pendulum", "cart"], position=[0.1, 0.2])
    assert topics.read_measurement(other) == (0.2, 0.1)
    assert topics.read_measurement(JointState(name=["cart"], position=[0.1])) is None
    assert topics.read_voltage(JointState(name=["wheel"], effort=[1.0])) is None
    assert topics.read_voltage(JointState(effort=[2.0])) == 2.0
    assert topics.read_voltage(JointState(name=["cart_motor"], effort=[])) is None
    assert math.isnan(topics.read_voltage(JointState(name=["cart_motor"], effort=[math.nan])))


def test_qos_profile():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    q = topics.qos_profile()
    assert q.reliability == ReliabilityPolicy.RELIABLE and q.durability == DurabilityPolicy.VOLATILE
    assert q.history == HistoryPolicy.KEEP_LAST and q.depth == 10
    assert topics.QOS is q


def test_stat_percentiles():
    from cartpole_ros.ros.nodes.common import Stat

    s = Stat()
    for v in range(1, 1001):
        s.add(float(v))
    n, p50, p99, mx = s.take_window()
    assert (n, mx) == (1000, 1000.0) and p50 == pytest.approx(500.5) and p99 == pytest.approx(990.01)
    assert s.percentile(50) == pytest.approx(500, rel=0.01) and s.percentile(99) == pytest.approx(990, rel=0.01)
    assert s.take_window()[0] == 0 and s.n == 1000


def test_precheck_args(tmp_path):
    from cartpole_ros.ros.nodes.common import precheck_args

    bad = tmp_path / "bad.yaml"
    bad.write_text("controller_node:\n  ros__parameters:\n    K: [1.0, 2.0\n")
    assert "malformed YAML" in precheck_args(["x", "--ros-args", "--params-file", str(bad)])
    assert "cannot read" in precheck_args(["x", "--ros-args", "--params-file", str(tmp_path / "none.yaml")])
    assert "'K'" in precheck_args(["x", "--ros-args", "-p", "K:=[1.0"])
    assert precheck_args(["x", "--ros-args", "--params-file", PARAMS, "-p", "lockstep:=true"]) is None
