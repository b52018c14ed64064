"""The cart-pole topics of a bag as numpy arrays (no rclpy).

:func:`load_series` reads a bag once (through :func:`~cartpole_ros.orchestration.bag.reader.open_bag`,
which validates it) into one array series per topic of the contract (docs/interfaces.md); a message
whose joint names or array lengths do not fit raises
:class:`~cartpole_ros.orchestration.bag.reader.BagReadError` naming the bag, the topic and the message.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cartpole_ros.ros import topics
from cartpole_ros.orchestration.bag.reader import BagReadError, open_bag

# The topic contract (docs/interfaces.md), defined once in cartpole_ros.ros.topics; the bag
# modules' names for it.
TOPIC_JOINT_STATES = topics.JOINT_STATES
TOPIC_VOLTAGE_CMD = topics.VOLTAGE_CMD
TOPIC_STATE_ESTIMATE = topics.STATE_ESTIMATE
TOPIC_TRUE_STATE = topics.TRUE_STATE
TOPIC_REFERENCE = topics.REFERENCE

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class JointSeries:
    """/cartpole/joint_states: the encoder readings."""

    t_log: IntArray  # receive (log) time, ns since the epoch
    t_stamp: IntArray  # header.stamp = sample time, ns
    x: FloatArray  # cart position, m
    theta: FloatArray  # pendulum angle, rad


@dataclass(frozen=True)
class VoltageSeries:
    """/cartpole/voltage_cmd: the controller output."""

    t_log: IntArray
    t_stamp: IntArray  # stamp of the joint_states sample it answers
    v: FloatArray  # armature voltage, V


@dataclass(frozen=True)
class StateSeries:
    """/cartpole/state_estimate or /cartpole/true_state: [x, theta, xdot, thetadot]."""

    t_log: IntArray
    t_stamp: IntArray
    states: FloatArray  # shape (N, 4): x, theta, xdot, thetadot

    @property
    def x(self) -> FloatArray:
        return self.states[:, 0]

    @property
    def theta(self) -> FloatArray:
        return self.states[:, 1]

    @property
    def xdot(self) -> FloatArray:
        return self.states[:, 2]

    @property
    def thetadot(self) -> FloatArray:
        return self.states[:, 3]


@dataclass(frozen=True)
class ScalarSeries:
    """/cartpole/reference: std_msgs/Float64 (no header: log time only)."""

    t_log: IntArray
    value: FloatArray


@dataclass(frozen=True)
class BagSeries:
    """The cart-pole topics of one bag; a topic absent from the bag gives empty arrays."""

    path: Path
    start_ns: int  # log time of the bag's first message (a convenient time origin)
    joint_states: JointSeries
    voltage_cmd: VoltageSeries
    state_estimate: StateSeries
    true_state: StateSeries
    reference: ScalarSeries
    present: frozenset[str]  # which of the topics were in the bag


_JOINT_TYPE = "sensor_msgs/msg/JointState"
_FLOAT_TYPE = "std_msgs/msg/Float64"
_SERIES_TYPES = {
    TOPIC_JOINT_STATES: _JOINT_TYPE,
    TOPIC_VOLTAGE_CMD: _JOINT_TYPE,
    TOPIC_STATE_ESTIMATE: _JOINT_TYPE,
    TOPIC_TRUE_STATE: _JOINT_TYPE,
    TOPIC_REFERENCE: _FLOAT_TYPE,
}


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


class _Columns:
    """Accumulates rows of one topic; checks joint names and array lengths."""

    def __init__(self, where: str, topic: str, joints: tuple[str, ...], fields: tuple[str, ...]):
        self.where = where
        self.topic = topic
        self.joints = joints
        self.fields = fields  # JointState arrays to take, e.g. ("position", "velocity")
        self.t_log: list[int] = []
        self.t_stamp: list[int] = []
        self.rows: list[list[float]] = []
        self._names: list[str] | None = None
        self._index: list[int] = []

    def add(self, log_ns: int, msg: Any) -> None:
        names = list(msg.name)
        if names != self._names:
            missing = [j for j in self.joints if j not in names]
            if missing:
                raise BagReadError(
                    f"{self.where}: {self.topic} message {len(self.rows)} has joint names "
                    f"{names}, missing {missing}"
                )
            self._names = names
            self._index = [names.index(j) for j in self.joints]
        row: list[float] = []
        for field in self.fields:
            values = getattr(msg, field)
            if len(values) != len(names):
                raise BagReadError(
                    f"{self.where}: {self.topic} message {len(self.rows)} has {len(values)} "
                    f"{field} values for {len(names)} joint names"
                )
            row.extend(float(values[i]) for i in self._index)
        self.t_log.append(log_ns)
        self.t_stamp.append(_stamp_ns(msg))
        self.rows.append(row)

    def arrays(self) -> tuple[IntArray, IntArray, FloatArray]:
        width = len(self.joints) * len(self.fields)
        return (
            np.asarray(self.t_log, dtype=np.int64),
            np.asarray(self.t_stamp, dtype=np.int64),
            np.asarray(self.rows, dtype=np.float64).reshape(len(self.rows), width),
        )


def load_series(bagdir: Path | str, namespace: str = "/") -> BagSeries:
    """Per-topic numpy arrays of the cart-pole topics of a bag (one pass).

    ``namespace``: the rig's namespace in the bag (``cartpole launch --namespace rig2`` records
    /rig2/cartpole/...); the series and ``present`` keep the default topic names."""
    recorded = {t: topics.in_namespace(t, namespace) for t in _SERIES_TYPES}  # default -> name in the bag
    with open_bag(bagdir) as probe:
        present = [t for t in _SERIES_TYPES if recorded[t] in probe.info.topics]
        start_ns = probe.info.start_ns
        for topic in present:
            have = probe.info.topics[recorded[topic]].msgtype
            if have != _SERIES_TYPES[topic]:
                raise BagReadError(
                    f"{probe.path}: topic {recorded[topic]} has type {have}, expected {_SERIES_TYPES[topic]}"
                )
    where = str(bagdir)
    joints = _Columns(where, recorded[TOPIC_JOINT_STATES], ("cart", "pendulum"), ("position",))
    volts = _Columns(where, recorded[TOPIC_VOLTAGE_CMD], ("cart_motor",), ("effort",))
    est = _Columns(where, recorded[TOPIC_STATE_ESTIMATE], ("cart", "pendulum"), ("position", "velocity"))
    true = _Columns(where, recorded[TOPIC_TRUE_STATE], ("cart", "pendulum"), ("position", "velocity"))
    by_topic = {
        TOPIC_JOINT_STATES: joints,
        TOPIC_VOLTAGE_CMD: volts,
        TOPIC_STATE_ESTIMATE: est,
        TOPIC_TRUE_STATE: true,
    }
    ref_t: list[int] = []
    ref_v: list[float] = []
    default_name = {recorded[t]: t for t in present}
    with open_bag(bagdir, [recorded[t] for t in present]) as bag:
        for name, _msgtype, log_ns, msg in bag.messages():
            topic = default_name[name]
            if topic == TOPIC_REFERENCE:
                ref_t.append(log_ns)
                ref_v.append(float(msg.data))
            else:
                by_topic[topic].add(log_ns, msg)

    jt, js, jv = joints.arrays()
    vt, vs, vv = volts.arrays()
    et, es, ev = est.arrays()
    tt, tsn, tv = true.arrays()
    # arrays() gives (x, theta, xdot, thetadot) order because fields are position then
    # velocity and joints are cart then pendulum.
    return BagSeries(
        path=Path(bagdir),
        start_ns=start_ns,
        joint_states=JointSeries(jt, js, jv[:, 0].copy(), jv[:, 1].copy()),
        voltage_cmd=VoltageSeries(vt, vs, vv[:, 0].copy()),
        state_estimate=StateSeries(et, es, ev),
        true_state=StateSeries(tt, tsn, tv),
        reference=ScalarSeries(
            np.asarray(ref_t, dtype=np.int64), np.asarray(ref_v, dtype=np.float64)
        ),
        present=frozenset(present),
    )
