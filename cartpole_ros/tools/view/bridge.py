"""``cartpole view``: serve a running graph over the Foxglove WebSocket protocol (foxglove-sdk).

The bridge is its own process (``cartpole view``, or the non-essential ``view`` process that
``cartpole launch --view`` / ``cartpole play --view`` start), so the loop never waits for it:

* every loop topic and /diagnostics is forwarded as it came off the wire: a *raw* rclpy
  subscription gives the CDR bytes, which go to a Foxglove channel with the message's ROS 2
  schema (``ros2msg`` text from the rosbags type store, the same text MCAP bags carry) and
  ``cdr`` encoding -- nothing is decoded and re-encoded;
* the subscriptions are **best effort**: a reliable loop publisher sends to this reader without
  keeping anything for it or waiting for acknowledgements (a reliable reader that falls behind
  would cost the publishers retransmissions);
* the process lowers its own priority (nice +10) and, when the launcher pins the nodes, runs on
  the other CPUs (``--cpu-affinity``);
* a slow client: foxglove-sdk keeps a bounded per-client queue (``--backlog`` messages) and
  drops the oldest data message when it is full -- it never blocks the logging call.  The SDK
  reports each time a client's queue overflows ("outbox ... full"); the bridge counts those
  events per client and publishes, once a second, what it logged per channel and those counts
  on the JSON channel ``/cartpole/view_status`` (a client that compares what it received with
  what was logged knows exactly how many frames it lost), and prints them at exit.

The 3D scene (:mod:`cartpole_ros.tools.view.scene`) is made from /cartpole/joint_states at
``--scene-rate`` Hz: a ``foxglove.SceneUpdate`` on /cartpole/scene and a
``foxglove.FrameTransforms`` on /cartpole/scene_tf, both stamped with the joint-state sample
they show; the reference marker follows /cartpole/reference.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from cartpole_ros.ros import topics
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import RigParams
from cartpole_ros.tools.view import scene

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_SCENE_RATE_HZ = 50.0
DEFAULT_DERIVED_RATE_HZ = 100.0
DEFAULT_BACKLOG = 1024
STATUS_TOPIC = "/cartpole/view_status"
# Derived signals Foxglove's message paths cannot compute across topics (JSON channel):
# the estimation error (true state - estimate, or measurement - estimate without a simulator)
# and the amplifier's voltage limit (a line on the u plot).
DERIVED_TOPIC = "/cartpole/view/derived"
ROBOT_DESCRIPTION = "/robot_description"

# (topic, ROS 2 type) served by the bridge: the loop topics, /diagnostics, the robot model.
SERVED_TOPICS: tuple[tuple[str, str], ...] = (
    (topics.JOINT_STATES, "sensor_msgs/msg/JointState"),
    (topics.STATE_ESTIMATE, "sensor_msgs/msg/JointState"),
    (topics.VOLTAGE_CMD, "sensor_msgs/msg/JointState"),
    (topics.APPLIED_VOLTAGE, "sensor_msgs/msg/JointState"),
    (topics.TRUE_STATE, "sensor_msgs/msg/JointState"),
    (topics.REFERENCE, "std_msgs/msg/Float64"),
    (topics.CLOCK, "rosgraph_msgs/msg/Clock"),
    (topics.DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray"),
    (ROBOT_DESCRIPTION, "std_msgs/msg/String"),
)


class ViewError(CartpoleError):
    """A bad option of the viewer, or its server could not start."""


@dataclass
class ViewOptions:
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    rig: RigParams = field(default_factory=RigParams)
    reference: float | None = 0.0  # shown until a /cartpole/reference message arrives
    scene_rate_hz: float = DEFAULT_SCENE_RATE_HZ
    derived_rate_hz: float = DEFAULT_DERIVED_RATE_HZ  # estimation-error samples per second
    backlog: int = DEFAULT_BACKLOG
    duration: float | None = None  # wall seconds, then exit 0 (tests); None: until SIGINT/SIGTERM
    nice: int = 10
    cpu_affinity: set[int] | None = None
    name: str = "cartpole_ros"
    namespace: str = "/"  # the graph's namespace (cartpole launch --namespace): /NS/cartpole/... topics

    def __post_init__(self) -> None:
        if not (0 <= int(self.port) <= 65535):
            raise ViewError(f"--view/--port: {self.port} is not a TCP port (0-65535; 0 = any free port)")
        if not (math.isfinite(self.scene_rate_hz) and self.scene_rate_hz > 0):
            raise ViewError(f"--scene-rate: must be > 0 Hz, got {self.scene_rate_hz!r}")
        if int(self.backlog) < 1:
            raise ViewError(f"--backlog: must be >= 1 message, got {self.backlog!r}")


def ros2msg_schema(typename: str) -> bytes:
    """The ``ros2msg`` schema text of a ROS 2 type (with its dependencies, MCAP style)."""
    from cartpole_ros.orchestration.bag.format import jazzy_typestore

    text, _ = jazzy_typestore().generate_msgdef(typename, ros_version=2)
    return text.encode()


def parse_view_port(text: str) -> int:
    """``--view [PORT]`` / ``--port``: an integer 0-65535."""
    try:
        port = int(text)
    except (TypeError, ValueError):
        raise ViewError(f"--view: PORT must be an integer 0-65535, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise ViewError(f"--view: PORT must be 0-65535, got {port}")
    return port


def open_hint(host: str, port: int, app_url: str | None = None) -> str:
    """The one line printed at start: how to open the view."""
    where = f"ws://{host}:{port}"
    line = (f"view: Foxglove WebSocket server on {where} -- open Foxglove, 'Open connection' -> "
            f"'Foxglove WebSocket' -> {where}; layout: cartpole view --layout (docs/view.md)")
    if app_url:
        line += f"; or {app_url}"
    return line


class SlowClientCounter(logging.Handler):
    """Counts foxglove-sdk's 'outbox for client ... full' reports (a client's queue overflowed:
    its oldest data messages are being dropped) per client address."""

    def __init__(self) -> None:
        super().__init__(level=logging.DEBUG)
        self.events: dict[str, int] = {}
        self._lock = threading.Lock()

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if "outbox for client" in msg and "full" in msg:
            client = msg.split("outbox for client", 1)[1].replace("full", "").strip()
            with self._lock:
                self.events[client] = self.events.get(client, 0) + 1

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.events)


def cdr_header_stamp(data: bytes) -> int | None:
    """``header.stamp`` (ns) of a serialized message whose first field is a std_msgs/Header, read
    straight from the CDR bytes (4-byte encapsulation, then int32 sec, uint32 nanosec), so that a
    message is fully deserialized only when it is drawn or paired.  None if not little-endian CDR."""
    if len(data) < 12 or data[1] != 0x01:  # 0x0001 = CDR_LE (what rmw_fastrtps writes)
        return None
    sec, nsec = struct.unpack_from("<iI", data, 4)
    return sec * 1_000_000_000 + nsec


class EstimationError:
    """Pairs estimates with the true state (else the measurement) of the same stamp.

    Keeps the last ``keep`` true-state and measurement messages by stamp, as they came (raw);
    ``decode(raw) -> (x, theta)`` is applied only to the partner of an estimate that is used.
    """

    def __init__(self, decode=lambda pair: pair, keep: int = 64) -> None:
        self.decode = decode
        self.keep = keep
        self.truth: dict[int, object] = {}
        self.measured: dict[int, object] = {}

    def _put(self, table: dict, stamp: int, raw) -> None:
        table[stamp] = raw
        if len(table) > self.keep:
            del table[next(iter(table))]

    def true_state(self, stamp: int, raw) -> None:
        self._put(self.truth, stamp, raw)

    def measurement(self, stamp: int, raw) -> None:
        self._put(self.measured, stamp, raw)

    def estimate(self, stamp: int, pair) -> dict | None:
        """{"error_x", "error_theta", "against"} for this estimate, or None without a partner."""
        raw = self.truth.get(stamp)
        against = "true_state"
        if raw is None:
            raw = self.measured.get(stamp)
            against = "joint_states"
        ref = self.decode(raw) if raw is not None else None
        if ref is None:
            return None
        return {"error_x": ref[0] - pair[0], "error_theta": ref[1] - pair[1], "against": against}


class SceneThrottle:
    """Decides which joint-state samples become a scene frame: at most ``rate_hz`` by wall time."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = int(1e9 / rate_hz)
        self.next_ns = 0

    def due(self, now_ns: int) -> bool:
        if now_ns < self.next_ns:
            return False
        # Next frame one period after this one (not after the schedule: no catch-up bursts).
        self.next_ns = now_ns + self.period_ns
        return True


def _own_threads() -> list[int]:
    from cartpole_ros.orchestration.procs import thread_ids

    try:
        return thread_ids()
    except OSError:  # unreadable: the calling thread only
        return [0]


def _lower_priority(options: ViewOptions) -> None:
    """Nice and CPU affinity for every thread of this process.  Linux applies both per thread, and
    threads exist before this runs (numpy's BLAS pool, started at import): os.nice() and
    sched_setaffinity(0) alone would leave those at the loop's priority and on its CPU.  Threads
    started later (rclpy, DDS, the SDK's server) inherit from the main thread."""
    threads = _own_threads()
    if options.nice:
        try:
            target = os.nice(int(options.nice))
            for tid in threads:
                if tid and tid != threading.get_native_id():
                    os.setpriority(os.PRIO_PROCESS, tid, target)
        except OSError:
            pass
    if options.cpu_affinity:
        try:
            for tid in threads:
                os.sched_setaffinity(tid, options.cpu_affinity)
        except OSError as exc:
            print(f"view: cannot pin to CPUs {sorted(options.cpu_affinity)} ({exc.strerror}); not pinned",
                  flush=True)


def run_view(options: ViewOptions, out=None) -> int:
    """Run the bridge until SIGINT/SIGTERM (or ``options.duration``); 0 on a clean stop."""
    out = out or sys.stdout
    _lower_priority(options)

    counter = SlowClientCounter()
    sdk_log = logging.getLogger("foxglove")
    sdk_log.addHandler(counter)
    sdk_log.setLevel(logging.INFO)
    sdk_log.propagate = False  # the SDK's own INFO lines (client connected ...) stay out of the launcher output

    import foxglove
    from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

    foxglove.set_log_level("INFO")
    context = foxglove.Context()
    def full(topic: str) -> str:  # the name in the graph's namespace (/clock, /diagnostics stay absolute)
        return topics.in_namespace(topic, options.namespace)

    channels = {}
    for topic, typename in SERVED_TOPICS:
        channels[topic] = foxglove.Channel(
            full(topic), message_encoding="cdr", context=context,
            schema=foxglove.Schema(name=typename, encoding="ros2msg", data=ros2msg_schema(typename)))
    scene_channel = SceneUpdateChannel(full(scene.SCENE_TOPIC), context=context)
    tf_channel = FrameTransformsChannel(full(scene.TRANSFORMS_TOPIC), context=context)
    status_channel = foxglove.Channel(full(STATUS_TOPIC), message_encoding="json", context=context, schema={
        "type": "object", "properties": {
            "logged": {"type": "object"}, "slow_client_events": {"type": "object"},
            "ros_received": {"type": "object"}}})

    derived_channel = foxglove.Channel(full(DERIVED_TOPIC), message_encoding="json", context=context, schema={
        "type": "object", "properties": {
            "stamp_ns": {"type": "integer"}, "error_x": {"type": "number"}, "error_theta": {"type": "number"},
            "against": {"type": "string"}, "voltage_limit": {"type": "number"},
            "minus_voltage_limit": {"type": "number"}}})
    latest_description: list[bytes] = []

    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client, channel) -> None:  # noqa: D401 - SDK callback
            # /robot_description is latched in ROS (transient local); give a client that
            # subscribes later the model too.
            if channel.topic == full(ROBOT_DESCRIPTION) and latest_description:
                channels[ROBOT_DESCRIPTION].log(latest_description[-1], log_time=time.time_ns())

    try:
        server = foxglove.start_server(name=options.name, host=options.host, port=int(options.port),
                                       context=context, message_backlog_size=int(options.backlog),
                                       server_listener=Listener())
    except Exception as exc:  # noqa: BLE001 - the SDK raises a RuntimeError with the OS reason
        raise ViewError(f"cannot start the Foxglove server on {options.host}:{options.port}: "
                        f"{' '.join(str(exc).split())}") from None

    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from cartpole_ros.ros.nodes.common import make_executor

    logged = {t: 0 for t, _ in SERVED_TOPICS}
    logged[scene.SCENE_TOPIC] = 0
    logged[scene.TRANSFORMS_TOPIC] = 0
    logged[DERIVED_TOPIC] = 0

    def decode_pair(raw: bytes):
        return topics.read_measurement(deserialize_message(raw, JointState))

    errors = EstimationError(decode_pair)
    derived_throttle = SceneThrottle(options.derived_rate_hz)
    vlim = float(options.rig.voltage_limit)
    geom = scene.geometry_from_rig(options.rig)
    throttle = SceneThrottle(options.scene_rate_hz)
    reference = [options.reference]

    rclpy.init(args=["--ros-args", "--disable-stdout-logs"])
    node = rclpy.create_node("cartpole_view")
    stream_qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
                            history=HistoryPolicy.KEEP_LAST, depth=topics.QOS_DEPTH)
    latched_qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST, depth=1)

    def forwarder(topic):
        channel = channels[topic]

        def on_raw(data: bytes) -> None:
            now = time.time_ns()
            channel.log(data, log_time=now)
            logged[topic] += 1
            if topic in (topics.JOINT_STATES, topics.TRUE_STATE, topics.STATE_ESTIMATE):
                # Full deserialization only for what is drawn (scene rate) or plotted (derived rate).
                stamp = cdr_header_stamp(data)
                if stamp is None:
                    return
                if topic == topics.TRUE_STATE:
                    errors.true_state(stamp, data)
                elif topic == topics.JOINT_STATES:
                    errors.measurement(stamp, data)
                    if throttle.due(now):
                        pair = decode_pair(data)
                        if pair is not None:
                            scene_channel.log(scene.scene_update(geom, stamp, pair[0], pair[1], reference[0]),
                                              log_time=now)
                            tf_channel.log(scene.frame_transforms(geom, stamp, pair[0], pair[1]), log_time=now)
                            logged[scene.SCENE_TOPIC] += 1
                            logged[scene.TRANSFORMS_TOPIC] += 1
                elif derived_throttle.due(now):
                    pair = decode_pair(data)
                    err = errors.estimate(stamp, pair) if pair is not None else None
                    if err is not None:
                        err.update(stamp_ns=stamp, voltage_limit=vlim, minus_voltage_limit=-vlim)
                        derived_channel.log(err, log_time=now)
                        logged[DERIVED_TOPIC] += 1
            elif topic == topics.REFERENCE:
                value = deserialize_message(data, Float64).data
                if math.isfinite(value):
                    reference[0] = value
            elif topic == ROBOT_DESCRIPTION:
                latest_description[:] = [data]

        return on_raw

    import importlib

    for topic, typename in SERVED_TOPICS:
        pkg, _, name = typename.split("/")
        msgtype = getattr(importlib.import_module(f"{pkg}.msg"), name)
        node.create_subscription(msgtype, full(topic), forwarder(topic),
                                 latched_qos if topic == ROBOT_DESCRIPTION else stream_qos, raw=True)

    def publish_status() -> None:
        status_channel.log({"logged": dict(logged), "slow_client_events": counter.snapshot()},
                           log_time=time.time_ns())

    node.create_timer(1.0, publish_status)

    print(open_hint(options.host, server.port, _app_url(server))
          + (f"; namespace {options.namespace}" if options.namespace.strip("/") else ""), file=out, flush=True)

    stop = threading.Event()

    def on_signal(signum, frame):  # noqa: ARG001
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    executor = make_executor("events")
    executor.add_node(node)
    deadline = None if options.duration is None else time.monotonic() + options.duration
    try:
        while not stop.is_set() and rclpy.ok():
            if deadline is not None and time.monotonic() >= deadline:
                break
            executor.spin_once(timeout_sec=0.1)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        try:
            executor.remove_node(node)
            node.destroy_node()
        except Exception:  # noqa: BLE001 - context may be gone after a signal
            pass
        if rclpy.ok():
            rclpy.shutdown()
        server.stop()
        events = counter.snapshot()
        print("view: stopped; messages logged: "
              + ", ".join(f"{t} {n}" for t, n in logged.items() if n)
              + f"; slow-client queue overflows: {sum(events.values())}"
              + (f" ({', '.join(f'{c} {n}' for c, n in events.items())})" if events else ""),
              file=out, flush=True)
    return 0


def _app_url(server) -> str | None:
    try:
        return server.app_url()
    except Exception:  # noqa: BLE001 - only a hint
        return None


def rig_from_params_file(path: str | os.PathLike | None) -> tuple[RigParams, float | None]:
    """The rig (``rig.*`` under /**) and the controller's ``reference`` of a parameter file."""
    import yaml

    from cartpole_ros.core.rig import FIELDS, validate_rig_dict

    if path is None:
        from cartpole_ros.orchestration.launch import default_params_path

        path = default_params_path()
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ViewError(f"{p}: cannot read parameter file: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ViewError(f"{p}: malformed YAML: {' '.join(str(exc).split())}") from None
    merged: dict = {}

    def flatten(prefix: str, mapping: dict) -> None:  # ROS 2 nests "rig: {M: ...}" as rig.M
        for key, value in mapping.items():
            if isinstance(value, dict):
                flatten(f"{prefix}{key}.", value)
            else:
                merged[f"{prefix}{key}"] = value

    if isinstance(doc, dict):
        for block in doc.values():
            if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
                flatten("", block["ros__parameters"])
    values = {k: merged[f"rig.{k}"] for k in FIELDS if f"rig.{k}" in merged}
    if len(values) != len(FIELDS):
        raise ViewError(f"{p}: no complete rig.* parameters (written by `cartpole design -o`)")
    rig = validate_rig_dict(values, f"{p} rig.*")
    ref = merged.get("reference", 0.0)
    return rig, float(ref) if isinstance(ref, (int, float)) else None
