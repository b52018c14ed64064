"""Helpers for the bag tests (no tests here).

Graph rules (CONTRIBUTING.md, "Rules the code keeps"): each test has its own ROS_DOMAIN_ID (rosgraph.unique_domain_id),
discovery is LOCALHOST, child processes get their own process group and are
SIGINTed then SIGKILLed on teardown; waits are on matched counts / files, with a
timeout, never fixed sleeps for discovery.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from rosgraph import unique_domain_id

REPO = Path(__file__).resolve().parents[1]

# One ROS_DOMAIN_ID per graph test, each this pytest process's own (rosgraph.unique_domain_id).
DOMAINS = {name: unique_domain_id() for name in (
    "roundtrip_mcap", "roundtrip_sqlite3", "presubscribe", "kill_mcap", "kill_sqlite3", "play_rate1",
    "play_rate2", "play_loop", "ready_matched")}


def ros_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def cli(*args: str, env: dict[str, str] | None = None, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    """Run ``cartpole ARGS`` to completion (for commands that start no graph)."""
    return subprocess.run(
        [sys.executable, "-m", "cartpole_ros.cli.main", *args],
        cwd=REPO,
        env=env if env is not None else ros_env(unique_domain_id()),
        capture_output=True,
        text=True,
        timeout=timeout,
        start_new_session=True,
    )


class Child:
    """A ``cartpole`` subprocess in its own process group, output to files."""

    def __init__(self, tmp: Path, name: str, args: list[str], domain_id: int) -> None:
        self.out_path = tmp / f"{name}.stdout"
        self.err_path = tmp / f"{name}.stderr"
        self._out = self.out_path.open("w")
        self._err = self.err_path.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cartpole_ros.cli.main", *args],
            cwd=REPO,
            env=ros_env(domain_id),
            stdout=self._out,
            stderr=self._err,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )

    def send(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, sig)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)

    def stop(self, grace: float = 10.0, sig: int = signal.SIGINT) -> int | None:
        """``sig`` (SIGINT) to the group; SIGKILL it after ``grace`` seconds."""
        if self.proc.poll() is None:
            self.send(sig)
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                self.send(signal.SIGKILL)
                self.proc.wait(timeout=10)
        self.send(signal.SIGKILL)  # anything left in the group
        self._out.close()
        self._err.close()
        return self.proc.returncode

    @property
    def stdout(self) -> str:
        return self.out_path.read_text()

    @property
    def stderr(self) -> str:
        return self.err_path.read_text()


def wait_until(pred: Callable[[], bool], timeout: float, what: str, child: Child | None = None) -> None:
    """Poll ``pred`` (every 10 ms) until true; fail with ``what`` after ``timeout``."""
    end = time.monotonic() + timeout
    while not pred():
        if child is not None and child.proc.poll() is not None:
            raise AssertionError(f"{what}: child exited {child.proc.returncode}: {child.stderr}")
        if time.monotonic() > end:
            extra = f"; child stderr: {child.stderr}" if child is not None else ""
            raise AssertionError(f"timed out waiting for {what}{extra}")
        time.sleep(0.01)


@contextlib.contextmanager
def ros_node(domain_id: int, name: str) -> Iterator[Any]:
    """An rclpy node in a fresh context on ``domain_id`` (LOCALHOST discovery)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    # The rule for every ROS process, so it stays set in the test process.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = Context()
    rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name, context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def spin_until(node: Any, pred: Callable[[], bool], timeout: float, what: str) -> None:
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    end = time.monotonic() + timeout
    try:
        while not pred():
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {what}")
            executor.spin_once(timeout_sec=0.02)
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)


def joint_state(i: int) -> Any:
    """The i-th test JointState (values known from i)."""
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp.sec = 1000 + i // 100
    msg.header.stamp.nanosec = (i % 100) * 10_000_000
    msg.name = ["cart", "pendulum"]
    msg.position = [0.001 * i, -0.0005 * i]
    return msg


def write_synthetic_bag(
    path: Path, storage: str = "mcap", seconds: float = 3.0, hz: float = 100.0, with_ref: bool = True
) -> tuple[int, int]:
    """A bag written with rosbags directly: joint_states at ``hz`` (+ reference at 10 Hz).

    Returns (number of joint_states, number of reference messages).
    """
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    JointState = store.types["sensor_msgs/msg/JointState"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Float64 = store.types["std_msgs/msg/Float64"]
    inf = QosTime(9223372036, 854775807)
    qos = Qos(
        QosHistory.UNKNOWN, 0, QosReliability.RELIABLE, QosDurability.VOLATILE,
        inf, inf, QosLiveliness.AUTOMATIC, inf, False,
    )
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    t0 = 1_700_000_000 * 10**9
    n = int(round(seconds * hz))
    nref = 0
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        js = writer.add_connection(
            "/cartpole/joint_states", JointState.__msgtype__, typestore=store, offered_qos_profiles=[qos]
        )
        ref = writer.add_connection(
            "/cartpole/reference", Float64.__msgtype__, typestore=store, offered_qos_profiles=[qos]
        )
        for i in range(n):
            t = t0 + int(round(i * 1e9 / hz))
            msg = JointState(
                header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=""),
                name=["cart", "pendulum"],
                position=np.array([0.01 * i, 0.001 * i]),
                velocity=np.array([], dtype=np.float64),
                effort=np.array([], dtype=np.float64),
            )
            writer.write(js, t, store.serialize_cdr(msg, JointState.__msgtype__))
            if with_ref and i % max(1, int(hz // 10)) == 0:
                writer.write(ref, t + 1000, store.serialize_cdr(Float64(data=float(i)), Float64.__msgtype__))
                nref += 1
    return n, nref
