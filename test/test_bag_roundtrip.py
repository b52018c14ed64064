"""Record with `cartpole record`, read back (rosbags and the independent mcap readers),
and what a SIGKILLed recorder leaves (salvaged with `cartpole record --recover`).

The SIGKILL of a recording process runs for mcap in `make test` and for sqlite3 in the soak tier (issue 24): the
same kill of the same process; what each storage's checkpoint leaves and its salvage are checked for both
storages in-process in test_bag_errors.py (test_checkpoint_bounds_what_a_kill_loses)."""

from __future__ import annotations

import json
import signal
import time
import sqlite3
import sys
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_bag_support import DOMAINS, Child, cli, joint_state, ros_node, wait_until  # noqa: E402

from cartpole_ros.orchestration.bag.reader import open_bag  # noqa: E402
from cartpole_ros.orchestration.launch.processes import STACK_DUMP_SIGNAL, catches  # noqa: E402

N = 200
JS = "/cartpole/joint_states"
REF = "/cartpole/reference"
LATE = "/cartpole/true_state"


def _publishers(node, depth: int = 1000):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    return (
        node.create_publisher(JointState, JS, depth),
        node.create_publisher(Float64, REF, depth),
    )


def _acked(*pubs) -> None:
    from rclpy.duration import Duration

    for pub in pubs:
        assert pub.wait_for_all_acked(Duration(seconds=10)), "recorder did not acknowledge"


def _check_values(bagdir: Path, n_js: int, n_ref: int) -> None:
    with open_bag(bagdir) as bag:
        assert bag.verify()[JS] == n_js
        js = list(bag.messages([JS]))
        ref = list(bag.messages([REF])) if REF in bag.topics else []
    assert len(js) == n_js and len(ref) == n_ref
    for i, (_topic, msgtype, _t, msg) in enumerate(js):
        want = joint_state(i)
        assert msgtype == "sensor_msgs/msg/JointState"
        assert list(msg.name) == ["cart", "pendulum"]
        assert list(msg.position) == list(want.position)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (
            want.header.stamp.sec,
            want.header.stamp.nanosec,
        )
    assert [m.msg.data for m in ref] == [0.5 * i for i in range(n_ref)]
    times = [m.log_time_ns for m in js]
    assert times == sorted(times)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_record_roundtrip(tmp_path: Path, storage: str) -> None:
    from std_msgs.msg import Float64

    domain = DOMAINS[f"roundtrip_{storage}"]
    bagdir = tmp_path / "bag"
    ready = tmp_path / "ready"
    with ros_node(domain, "bag_test_pub") as node:
        js_pub, ref_pub = _publishers(node)
        stray = node.create_publisher(Float64, "/not_cartpole", 10)
        rec = Child(
            tmp_path,
            "record",
            ["record", "-o", str(bagdir), "--storage", storage,
             "--wait-for", f"{JS},{REF}", "--ready-file", str(ready)],
            domain,
        )
        try:
            wait_until(ready.exists, 30, "the recorder's ready file", rec)
            wait_until(
                lambda: js_pub.get_subscription_count() >= 1 and ref_pub.get_subscription_count() >= 1,
                30, "publishers matched to the recorder",
            )
            for i in range(N):
                js_pub.publish(joint_state(i))
                ref_pub.publish(Float64(data=0.5 * i))
                stray.publish(Float64(data=1.0))
            _acked(js_pub, ref_pub)
            # a topic that appears after the recorder started is picked up by the rescan
            late = node.create_publisher(type(joint_state(0)), LATE, 10)
            wait_until(lambda: late.get_subscription_count() >= 1, 30, "recorder subscribed late topic", rec)
            for i in range(5):
                late.publish(joint_state(i))
            _acked(late)
        finally:  # SIGINT for one storage, SIGTERM for the other: both close the bag
            rc = rec.stop(sig=signal.SIGINT if storage == "mcap" else signal.SIGTERM)
    assert rc == 0, rec.stderr
    out = rec.stdout
    print(out)
    assert f"recorded {2 * N + 5} messages" in out
    counts = dict(line.split() for line in out.splitlines()[1:])
    assert counts == {JS: str(N), REF: str(N), LATE: "5"}
    assert "Traceback" not in rec.stderr

    meta = yaml.safe_load((bagdir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == storage
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert set(topics) == {JS, REF, LATE}  # the stray topic is not recorded
    qos = topics[JS]["topic_metadata"]["offered_qos_profiles"]
    assert isinstance(qos, list) and qos[0]["reliability"] == "reliable"
    assert qos[0]["durability"] == "volatile"
    assert topics[JS]["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    assert topics[LATE]["message_count"] == 5

    _check_values(bagdir, N, N)

    if storage == "mcap":
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        (mcap_file,) = bagdir.glob("*.mcap")
        with mcap_file.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            assert reader.get_header().profile == "ros2"
            summary = reader.get_summary()
            assert summary is not None and summary.statistics.message_count == 2 * N + 5
            positions = []
            refs = []
            for _schema, channel, _message, ros in reader.iter_decoded_messages(topics=[JS, REF]):
                if channel.topic == JS:
                    positions.append(list(ros.position))
                else:
                    refs.append(ros.data)
        assert positions == [list(joint_state(i).position) for i in range(N)]
        assert refs == [0.5 * i for i in range(N)]
    else:
        (db,) = bagdir.glob("*.db3")
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
            assert con.execute("SELECT count(*) FROM messages").fetchone()[0] == 2 * N + 5


def _publish_paced(pub, n: int) -> None:
    for i in range(n):  # at 500 Hz, like the plant
        pub.publish(joint_state(i))
        time.sleep(0.002)
    _acked(pub)


def test_ready_before_publisher(tmp_path: Path) -> None:
    """The launcher path: --wait-for a contract topic is ready before its publisher exists.

    DDS discovery is asymmetric: the publisher sees the recorder (its subscription
    count) tens of ms before the recorder's subscription matches the publisher, and
    what a depth-10 publisher sends in between is lost.  The recorder logs
    'matched TOPIC' when its side matches; after both, nothing is lost."""
    domain = DOMAINS["presubscribe"]
    bagdir = tmp_path / "bag"
    ready = tmp_path / "ready"
    with ros_node(domain, "bag_test_late_pub") as node:
        rec = Child(
            tmp_path, "record",
            ["record", "-o", str(bagdir), "--wait-for", JS, "--ready-file", str(ready), JS],
            domain,
        )
        try:
            wait_until(ready.exists, 30, "ready file with no publisher yet", rec)
            assert json.loads(ready.read_text())["topics"] == [JS]
            # the launcher's SIGUSR1 before a SIGKILL dumps its stacks (faulthandler), not kills it
            assert catches(rec.proc.pid, STACK_DUMP_SIGNAL)
            (js_pub, _ref) = _publishers(node, depth=10)  # the contract QoS
            wait_until(lambda: js_pub.get_subscription_count() >= 1, 30, "publisher matched", rec)
            wait_until(lambda: f"matched {JS}: 1 publisher" in rec.stderr, 30, "recorder matched", rec)
            _publish_paced(js_pub, 50)
        finally:
            rc = rec.stop()
    assert rc == 0, rec.stderr
    with open_bag(bagdir) as bag:
        assert set(bag.info.topics) == {JS}
        assert bag.verify() == {JS: 50}
        assert bag.info.topics[JS].offered_qos[0].reliability.name == "RELIABLE"
    _check_values(bagdir, 50, 0)


def test_ready_when_matched(tmp_path: Path) -> None:
    """--ready-when matched: the ready file waits for a matched publisher on every topic."""
    domain = DOMAINS["ready_matched"]
    bagdir = tmp_path / "bag"
    ready = tmp_path / "ready"
    with ros_node(domain, "bag_test_matched_pub") as node:
        rec = Child(
            tmp_path, "record",
            ["record", "-o", str(bagdir), "--wait-for", f"{JS},{REF}", "--ready-when", "matched",
             "--ready-file", str(ready)],
            domain,
        )
        try:
            from sensor_msgs.msg import JointState
            from std_msgs.msg import Float64

            wait_until(lambda: f"subscribed {REF}" in rec.stderr, 30, "recorder subscribed", rec)
            # One topic matched, the other without a publisher: not ready.  The recorder logs the
            # match from the loop that checks readiness, after discovery (0.5-2.5 s): by then a
            # recorder that took "subscribed" for "ready" would long have written the file.
            js_pub = node.create_publisher(JointState, JS, 10)
            wait_until(lambda: f"matched {JS}: 1 publisher" in rec.stderr, 30, "recorder matched " + JS, rec)
            assert not ready.exists(), rec.stderr
            ref_pub = node.create_publisher(Float64, REF, 10)
            wait_until(ready.exists, 30, "ready file once both publishers are matched", rec)
            wait_until(
                lambda: js_pub.get_subscription_count() >= 1 and ref_pub.get_subscription_count() >= 1,
                30, "publishers matched", rec,
            )
            _publish_paced(js_pub, 50)  # no wait on the recorder's log: the ready file was enough
        finally:
            rc = rec.stop()
    assert rc == 0, rec.stderr
    with open_bag(bagdir) as bag:
        assert bag.verify() == {JS: 50, REF: 0}


def _mcap_flushed(path: Path) -> int:
    from cartpole_ros.orchestration.bag import mcap_scan

    report = mcap_scan.ScanReport()
    files = list(path.glob("*.mcap"))
    if not files:
        return 0
    with files[0].open("rb") as f:
        for _ in mcap_scan.scan(f, report):
            pass
    return report.messages


def _sqlite_committed(path: Path) -> int:
    files = list(path.glob("*.db3"))
    if not files:
        return 0
    try:
        with sqlite3.connect(f"file:{files[0]}?mode=ro", uri=True, timeout=0.1) as con:
            return int(con.execute("SELECT count(*) FROM messages").fetchone()[0])
    except sqlite3.Error:
        return 0


@pytest.mark.parametrize("storage", ["mcap", pytest.param("sqlite3", marks=pytest.mark.soak)])
def test_sigkill_then_recover(tmp_path: Path, storage: str) -> None:
    """SIGKILL: what was flushed before the kill (every --flush-period) is salvaged."""
    from std_msgs.msg import Float64

    domain = DOMAINS[f"kill_{storage}"]
    bagdir = tmp_path / "bag"
    ready = tmp_path / "ready"
    n1, n2 = 300, 300
    flushed = _mcap_flushed if storage == "mcap" else _sqlite_committed
    with ros_node(domain, "bag_test_kill_pub") as node:
        js_pub, ref_pub = _publishers(node)
        rec = Child(
            tmp_path, "record",
            ["record", "-o", str(bagdir), "--storage", storage, "--flush-period", "0.2",
             "--wait-for", f"{JS},{REF}", "--ready-file", str(ready)],
            domain,
        )
        try:
            wait_until(ready.exists, 30, "ready file", rec)
            wait_until(
                lambda: js_pub.get_subscription_count() >= 1 and ref_pub.get_subscription_count() >= 1,
                30, "publishers matched",
            )
            for i in range(n1):
                js_pub.publish(joint_state(i))
                ref_pub.publish(Float64(data=0.5 * i))
            _acked(js_pub, ref_pub)
            # the first batch reaches the file at the next checkpoint (0.2 s)
            wait_until(lambda: flushed(bagdir) >= 2 * n1, 10, "first batch flushed", rec)
            for i in range(n1, n1 + n2):
                js_pub.publish(joint_state(i))
                ref_pub.publish(Float64(data=0.5 * i))
            _acked(js_pub, ref_pub)
            rec.send(signal.SIGKILL)
            rec.wait(10)
        finally:
            rec.stop()
    assert rec.proc.returncode == -signal.SIGKILL
    assert not (bagdir / "metadata.yaml").exists()

    # the bag is not readable as is: one clear line pointing at --recover
    res = cli("play", str(bagdir))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "--recover" in res.stderr and len(res.stderr.strip().splitlines()) == 1

    res = cli("record", "--recover", str(bagdir))
    assert res.returncode == 0, res.stderr
    print(res.stdout)
    assert "recovered" in res.stdout
    with open_bag(bagdir) as bag:
        counts = bag.verify()
    print(f"{storage}: salvaged {counts} of {n1 + n2} per topic published before SIGKILL")
    assert n1 <= counts[JS] <= n1 + n2
    assert n1 <= counts[REF] <= n1 + n2
    _check_values(bagdir, counts[JS], counts[REF])  # a prefix of what was sent, values intact
    damaged = list(bagdir.glob("*.damaged"))
    assert damaged, "the damaged original is kept"

    if storage == "mcap":  # the salvaged file is a complete MCAP for other tools too
        from mcap.reader import make_reader

        (mcap_file,) = bagdir.glob("*.mcap")
        with mcap_file.open("rb") as f:
            stats = make_reader(f).get_summary().statistics
        assert stats.message_count == counts[JS] + counts[REF]

    res = cli("record", "--recover", str(bagdir))
    assert res.returncode == 0 and "intact" in res.stdout
