"""cartpole_ros.ros.internals: the private rclpy/rosbags names still exist and still do what we use them for.

Fails loudly after an upgrade of rclpy or rosbags: first the version check (against
requirements.txt, read here), then a probe of each private name on a real object.
"""

from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rosgraph import unique_domain_id  # noqa: E402

from cartpole_ros.ros import internals  # noqa: E402

REQUIREMENTS = Path(__file__).resolve().parent.parent / "requirements.txt"


def test_pins_match_requirements_and_the_installed_versions() -> None:
    pins = dict(re.findall(r"^([A-Za-z0-9_.-]+)==(\S+)$", REQUIREMENTS.read_text(), re.M))
    for dist, version in internals.PINNED.items():
        assert pins.get(dist) == version, f"requirements.txt pins {dist}=={pins.get(dist)}, internals {version}"
    problems = internals.check_versions()
    assert problems == [], (
        "an upgraded library: re-check every private name in cartpole_ros/ros/internals.py, then update PINNED\n"
        + "\n".join(problems)
    )


def test_version_check_reports_a_difference(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(internals.PINNED, "rosbags", "0.0.1")
    (line,) = internals.check_versions()
    assert line.startswith("rosbags 0.11.9 is installed") and "0.0.1" in line


def test_missing_names_raise_one_clear_error() -> None:
    class Bare:
        msg_type = None

    for call, name in (
        (lambda: internals.parameter_overrides(Bare()), "Node._parameter_overrides"),
        (lambda: internals.take_serialized(Bare(), Bare()), "take_message"),
        (lambda: internals.flush_storage(Bare()), "Writer.storage"),
    ):
        with pytest.raises(internals.InternalsError, match=name) as err:
            call()
        assert "see cartpole_ros/ros/internals.py" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_flush_storage_puts_messages_in_the_file_while_open(tmp_path: Path, storage: str) -> None:
    """After flush_storage the file on disk holds the messages, read by an independent reader."""
    import shutil
    import sqlite3

    from rosbags.typesys import Stores, get_typestore

    from cartpole_ros.orchestration.bag.writer import open_writer

    store = get_typestore(Stores.ROS2_JAZZY)
    Float64 = store.types["std_msgs/msg/Float64"]
    writer = open_writer(tmp_path / "live", storage, "test")
    conn = writer.add_connection("/x", "std_msgs/msg/Float64", typestore=store)
    for i in range(7):
        writer.write(conn, 100 + i, store.serialize_cdr(Float64(data=float(i)), "std_msgs/msg/Float64"))
    internals.flush_storage(writer)
    copy = tmp_path / "copy"
    shutil.copytree(tmp_path / "live", copy)  # what a kill now would leave
    writer.close()
    if storage == "mcap":
        from mcap.records import Message
        from mcap.stream_reader import StreamReader

        with (copy / "live.mcap").open("rb") as f:
            n = 0
            try:
                for rec in StreamReader(f).records:  # no footer yet: ends in an error after the chunk
                    n += isinstance(rec, Message)
            except Exception:  # noqa: BLE001 - the end of an unfinished file
                pass
        assert n == 7
    else:
        with sqlite3.connect(copy / "live.db3") as db:
            assert db.execute("SELECT count(*) FROM messages").fetchone()[0] == 7


def test_parse_qos_reads_a_bags_qos() -> None:
    text = ("- history: 1\n  depth: 10\n  reliability: 1\n  durability: 2\n  deadline: {sec: 0, nsec: 0}\n"
            "  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n"
            "  avoid_ros_namespace_conventions: false\n")
    (qos,) = internals.parse_qos(text)
    assert qos.depth == 10 and qos.reliability.name == "RELIABLE"


def test_rclpy_overrides_and_raw_take() -> None:
    """A real node: its -p override is seen before declaring; a raw subscription's message is taken as CDR."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from rosbags.typesys import Stores, get_typestore
    from std_msgs.msg import Float64

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = Context()
    rclpy.init(context=context, domain_id=unique_domain_id(), signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node("internals_probe", context=context,
                                 cli_args=["--ros-args", "-p", "answer:=42"])
        overrides = internals.parameter_overrides(node)
        assert overrides["answer"].value == 42
        sub = node.create_subscription(Float64, "/internals_probe", lambda _m: None, 10, raw=True)
        pub = node.create_publisher(Float64, "/internals_probe", 10)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "publisher never matched its own node's subscription"
            time.sleep(0.01)
        pub.publish(Float64(data=2.5))
        taken = None
        while taken is None:  # the message is delivered asynchronously: wait for it, bounded
            assert time.monotonic() < deadline, "message never arrived"
            with internals.subscription_handle(sub) as handle:
                taken = internals.take_serialized(sub, handle)
            time.sleep(0.005)
        data, info = taken
        msg = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(bytes(data), "std_msgs/msg/Float64")
        assert msg.data == 2.5 and int(info["received_timestamp"]) > 0
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
