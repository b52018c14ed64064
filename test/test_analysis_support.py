"""Helpers for the analysis tests (no tests here): synthetic bags written with rosbags.

No ROS graph: every bag is written directly with rosbags' Writer, with signals
whose metrics are known.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
T0_NS = 1_700_000_000 * 10**9  # a wall-clock epoch for real-time bags
JOINT = "sensor_msgs/msg/JointState"
FLOAT = "std_msgs/msg/Float64"
CLOCK = "rosgraph_msgs/msg/Clock"


def _store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _qos():
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    inf = QosTime(9223372036, 854775807)
    return Qos(QosHistory.UNKNOWN, 0, QosReliability.RELIABLE, QosDurability.VOLATILE,
               inf, inf, QosLiveliness.AUTOMATIC, inf, False)


class BagBuilder:
    """Collect (topic, log_ns, message) and write them in log-time order."""

    def __init__(self) -> None:
        self.store = _store()
        self.items: list[tuple[int, int, str, str, Any]] = []

    def _time(self, ns: int):
        Time = self.store.types["builtin_interfaces/msg/Time"]
        return Time(sec=int(ns) // 10**9, nanosec=int(ns) % 10**9)

    def joint(self, topic: str, log_ns: int, stamp_ns: int, names: Iterable[str],
              position=(), velocity=(), effort=()) -> None:
        JointState = self.store.types[JOINT]
        Header = self.store.types["std_msgs/msg/Header"]
        msg = JointState(
            header=Header(stamp=self._time(stamp_ns), frame_id=""),
            name=list(names),
            position=np.asarray(position, dtype=np.float64),
            velocity=np.asarray(velocity, dtype=np.float64),
            effort=np.asarray(effort, dtype=np.float64),
        )
        self.items.append((int(log_ns), len(self.items), topic, JOINT, msg))

    def measurement(self, log_ns: int, stamp_ns: int, x: float, theta: float) -> None:
        self.joint("/cartpole/joint_states", log_ns, stamp_ns, ["cart", "pendulum"], position=[x, theta])

    def state(self, topic: str, log_ns: int, stamp_ns: int, s) -> None:
        self.joint(topic, log_ns, stamp_ns, ["cart", "pendulum"], position=[s[0], s[1]], velocity=[s[2], s[3]])

    def voltage(self, log_ns: int, stamp_ns: int, v: float) -> None:
        self.joint("/cartpole/voltage_cmd", log_ns, stamp_ns, ["cart_motor"], effort=[v])

    def reference(self, log_ns: int, value: float) -> None:
        Float64 = self.store.types[FLOAT]
        self.items.append((int(log_ns), len(self.items), "/cartpole/reference", FLOAT, Float64(data=float(value))))

    def clock(self, log_ns: int, sim_ns: int) -> None:
        Clock = self.store.types[CLOCK]
        self.items.append((int(log_ns), len(self.items), "/clock", CLOCK, Clock(clock=self._time(sim_ns))))

    def write(self, path: Path, storage: str = "mcap") -> Path:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        conns: dict[str, Any] = {}
        with Writer(path, version=9, storage_plugin=plugin) as writer:
            for log_ns, _, topic, msgtype, msg in sorted(self.items, key=lambda i: (i[0], i[1])):
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=self.store,
                                                         offered_qos_profiles=[_qos()])
                writer.write(conns[topic], log_ns, self.store.serialize_cdr(msg, msgtype))
        return path


def simulated_bag(path: Path, design, result, *, log_delay_ns: int = 1_000_000, t0_ns: int = T0_NS,
                  storage: str = "mcap", topics: tuple[str, ...] | None = None,
                  reference: Iterable[tuple[float, float]] = ()) -> Path:
    """A bag from :func:`cartpole_ros.core.simulate.simulate` output, stamps = t0 + k Ts (exact ns).

    ``reference``: (t s, value m) messages on /cartpole/reference, logged just before the sample at t.
    """
    period_ns = int(round(1e9 / design.rate_hz))
    b = BagBuilder()
    for t, value in reference:
        b.reference(t0_ns + int(round(t * 1e9)) - 100_000, value)
    want = topics or ("joint_states", "voltage_cmd", "state_estimate", "true_state")
    for k in range(len(result.t)):
        st = t0_ns + k * period_ns
        if "joint_states" in want:
            b.measurement(st + log_delay_ns, st, *result.measured[k])
        if "true_state" in want:
            b.state("/cartpole/true_state", st + log_delay_ns, st, result.state[k])
        if "state_estimate" in want:
            b.state("/cartpole/state_estimate", st + 2 * log_delay_ns, st, result.estimate[k])
        if "voltage_cmd" in want:
            b.voltage(st + 3 * log_delay_ns, st, result.voltage[k])
    return b.write(path, storage)


def run_main(*args: str) -> tuple[int, str, str]:
    """``cartpole ARGS`` in-process: (exit status, stdout, stderr)."""
    from cartpole_ros.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(args))
    return code, out.getvalue(), err.getvalue()


def main_result(*args: str) -> subprocess.CompletedProcess[str]:
    """``cartpole ARGS`` through the CLI's own main() in this process, as a CompletedProcess: exit status
    (argparse's SystemExit, for --help or a refused option, included), stdout, stderr."""
    from cartpole_ros.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    return subprocess.CompletedProcess(["cartpole", *args], code, out.getvalue(), err.getvalue())


def run_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """``cartpole ARGS`` as a process (no ROS graph is started by these commands)."""
    return subprocess.run([sys.executable, "-m", "cartpole_ros.cli.main", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, start_new_session=True)


def one_line_error(code: int, stderr: str, expect: str) -> str:
    assert code == 2, (code, stderr)
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert expect in lines[0], lines[0]
    return lines[0]
