"""Bad bags and bad arguments: one clear line, exit 2, no traceback (no ROS graph here)."""

from __future__ import annotations

import contextlib
import io
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_bag_support import cli, write_synthetic_bag  # noqa: E402

from cartpole_ros.orchestration.bag.reader import open_bag
from cartpole_ros.orchestration.bag.series import load_series  # noqa: E402
from cartpole_ros.cli.main import main  # noqa: E402
from cartpole_ros.orchestration.bag.recover import recover  # noqa: E402
from cartpole_ros.core.errors import CartpoleError  # noqa: E402


def _check(returncode: int, stderr: str, expect: str) -> str:
    assert returncode == 2, (returncode, stderr)
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert expect in lines[0], lines[0]
    return lines[0]


def _fails(*args: str, expect: str, subprocess: bool = False) -> str:
    """``cartpole ARGS`` fails with one line containing ``expect``.

    In-process by default (the CLI's own main(), fast); ``subprocess=True`` runs
    the real command line to see the exit status and stderr of a process.
    """
    if subprocess:
        res = cli(*args)
        return _check(res.returncode, res.stderr, expect)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(list(args))
    return _check(code, err.getvalue(), expect)


@pytest.fixture(params=["mcap", "sqlite3"])
def good_bag(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    bag = tmp_path / "bag"
    write_synthetic_bag(bag, request.param, seconds=1.0, hz=100.0)
    return bag


def _storage(bag: Path) -> Path:
    (f,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    return f


def _chunk_spans(mcap_file: Path) -> list[tuple[int, int]]:
    """(start, end) byte offsets of each chunk record, from the file's own summary (mcap library)."""
    from mcap.reader import make_reader

    with mcap_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, mcap_file
    return sorted((c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in summary.chunk_indexes)


def test_good_bag_reads(good_bag: Path) -> None:
    with open_bag(good_bag) as bag:
        assert bag.verify() == {"/cartpole/joint_states": 100, "/cartpole/reference": 10}
        first = next(bag.messages(["/cartpole/joint_states"]))
    topic, msgtype, t, msg = first
    assert (topic, msgtype, t) == ("/cartpole/joint_states", "sensor_msgs/msg/JointState", 1_700_000_000 * 10**9)
    series = load_series(good_bag)
    assert series.joint_states.x.shape == (100,)
    assert np.allclose(series.joint_states.x, 0.01 * np.arange(100))
    assert np.allclose(series.joint_states.theta, 0.001 * np.arange(100))
    assert np.array_equal(series.joint_states.t_stamp, series.joint_states.t_log)
    assert series.reference.value.tolist() == [float(i) for i in range(0, 100, 10)]
    assert series.voltage_cmd.v.shape == (0,) and series.state_estimate.states.shape == (0, 4)


def test_missing_dir(tmp_path: Path) -> None:
    _fails("play", str(tmp_path / "nope"), expect="no such bag directory")


def test_not_a_dir(tmp_path: Path) -> None:
    f = tmp_path / "file.mcap"
    f.write_bytes(b"x")
    _fails("play", str(f), expect="not a directory")


def test_missing_metadata(good_bag: Path) -> None:
    (good_bag / "metadata.yaml").unlink()
    line = _fails("play", str(good_bag), expect="metadata.yaml: missing", subprocess=True)
    assert "cartpole record --recover" in line
    # and the recovery path rebuilds it from the (complete) storage file
    result = recover(good_bag)
    assert not result.intact and result.counts == {"/cartpole/joint_states": 100, "/cartpole/reference": 10}
    with open_bag(good_bag) as bag:
        assert bag.verify()["/cartpole/joint_states"] == 100


def test_empty_dir(tmp_path: Path) -> None:
    _fails("play", str(tmp_path), expect="not a rosbag2 bag directory")


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        ("rosbag2_bagfile_information: [unclosed\n  : x", "not valid YAML"),
        ("just a string\n", "no 'rosbag2_bagfile_information'"),
        # rosbags checks the keys; it names the first one it misses
        ("rosbag2_bagfile_information:\n  version: 9\n", "rosbag2_bagfile_information has no 'relative_file_paths'"),
        ("rosbag2_bagfile_information:\n  version: 9\n  relative_file_paths: [STORAGE]\n",
         "has no 'storage_identifier'"),
    ],
)
def test_garbled_metadata(good_bag: Path, text: str, expect: str) -> None:
    (good_bag / "metadata.yaml").write_text(text.replace("STORAGE", _storage(good_bag).name))
    _fails("play", str(good_bag), expect=expect)


def test_metadata_bad_version(good_bag: Path) -> None:
    meta = good_bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("version: 9", "version: 42"))
    _fails("play", str(good_bag), expect="version 42 is not supported")


def test_metadata_missing_storage_file(good_bag: Path) -> None:
    _storage(good_bag).unlink()
    _fails("play", str(good_bag), expect="which does not exist")


def test_truncated_storage(good_bag: Path) -> None:
    f = _storage(good_bag)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) * 6 // 10])
    line = _fails("play", str(good_bag), expect=str(f), subprocess=True)
    assert "truncated" in line
    with pytest.raises(CartpoleError, match="truncated"):
        with open_bag(good_bag) as bag:
            bag.verify()


def test_corrupted_bytes(good_bag: Path) -> None:
    f = _storage(good_bag)
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 256] = b"\xff" * 256
    f.write_bytes(bytes(data))
    line = _fails("play", str(good_bag), expect=str(f))
    assert "corrupted" in line


def test_corrupted_header(good_bag: Path) -> None:
    f = _storage(good_bag)
    data = bytearray(f.read_bytes())
    data[0:16] = b"\x00" * 16
    f.write_bytes(bytes(data))
    _fails("play", str(good_bag), expect=str(f))


def test_undeserialisable_message(tmp_path: Path) -> None:
    """Valid storage, but a payload that is not the recorded type: named message, clear error."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/cartpole/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        w.write(c, 5, b"\x00\x01\x00\x00\xff\xff\xff\x7f")
    with pytest.raises(CartpoleError, match=r"message 0 .* is not a valid sensor_msgs/msg/JointState"):
        load_series(bag)


def test_unknown_type(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg("float64 value\n", "my_pkg/msg/Foo"))
    Foo = store.types["my_pkg/msg/Foo"]
    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/foo", "my_pkg/msg/Foo", typestore=store)
        w.write(c, 1, store.serialize_cdr(Foo(value=1.0), "my_pkg/msg/Foo"))
    line = _fails("play", str(bag), expect="/foo")
    assert "my_pkg/msg/Foo" in line and "unknown type" in line
    with pytest.raises(CartpoleError, match="unknown type"):
        open_bag(bag)


def test_recorder_refuses_existing_output(tmp_path: Path) -> None:
    out = tmp_path / "exists"
    out.mkdir()
    _fails("record", "-o", str(out), expect="already exists", subprocess=True)
    assert list(out.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["record"], "-o/--output"),
        (["record", "--recover", "/nonexistent/bag"], "no such bag directory"),
        (["record", "-o", "/nonexistent/dir/bag"], "parent directory"),
        (["record", "-o", "x", "--ready-file", "r"], "--ready-file needs --wait-for"),
        (["record", "-o", "x", "--wait-for", "/a:notatype"], "pkg/msg/Name"),
        (["record", "-o", "x", "bad topic!"], "not a valid ROS topic name"),
    ],
)
def test_record_bad_arguments(tmp_path: Path, args: list[str], expect: str) -> None:
    args = [str(tmp_path / a) if a in ("x", "r") else a for a in args]
    _fails(*args, expect=expect)


@pytest.mark.parametrize(
    ("extra", "expect"),
    [
        (["--rate", "0"], "--rate must be positive"),
        (["--start", "5"], "past the end"),
        (["--remap", "nonsense"], "expected FROM:=TO"),
        (["--remap", "/other:=/x"], "not a topic being played"),
        (["--topics", "/nope"], "no topic /nope"),
    ],
)
def test_play_bad_arguments(good_bag: Path, extra: list[str], expect: str) -> None:
    _fails("play", str(good_bag), *extra, expect=expect)


def test_recover_no_storage(tmp_path: Path) -> None:
    _fails("record", "--recover", str(tmp_path), expect="no storage file")


def test_recover_truncated_mcap(tmp_path: Path) -> None:
    """A truncated MCAP (without index) keeps every whole chunk; the rest is reported."""
    bag = tmp_path / "bag"
    write_synthetic_bag(bag, "mcap", seconds=1.0)
    (bag / "metadata.yaml").unlink()
    f = _storage(bag)
    data = f.read_bytes()
    chunks = _chunk_spans(f)
    assert len(chunks) == 1
    end = chunks[0][1]  # cut half-way between the end of the data chunk and the end of the file
    f.write_bytes(data[: end + (len(data) - end) // 2])  # into the indexes/summary: the chunk is whole
    res = cli("record", "--recover", str(bag))
    assert res.returncode == 0, res.stderr
    assert "recovered 110 messages" in res.stdout
    shutil.rmtree(bag / ".recovering", ignore_errors=True)
    with open_bag(bag) as b:
        assert b.verify() == {"/cartpole/joint_states": 100, "/cartpole/reference": 10}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_checkpoint_bounds_what_a_kill_loses(tmp_path: Path, storage: str) -> None:
    """In-process kill: write, checkpoint, write more, copy the files as they are on disk."""
    from rosbags.typesys import Stores, get_typestore

    from cartpole_ros.orchestration.bag.writer import checkpoint, open_writer

    store = get_typestore(Stores.ROS2_JAZZY)
    Float64 = store.types["std_msgs/msg/Float64"]
    live = tmp_path / "live"
    writer = open_writer(live, storage, "test")
    conn = writer.add_connection("/cartpole/reference", "std_msgs/msg/Float64", typestore=store)
    for i in range(150):
        writer.write(conn, 1000 + i, store.serialize_cdr(Float64(data=float(i)), "std_msgs/msg/Float64"))
        if i in (49, 99):
            checkpoint(writer)
    killed = tmp_path / "killed"
    killed.mkdir()
    for f in live.iterdir():  # what a SIGKILL right now would leave
        shutil.copyfile(f, killed / f.name)
    writer.close()
    assert not (killed / "metadata.yaml").exists()
    _fails("play", str(killed), expect="--recover")

    result = recover(killed)
    assert result.counts == {"/cartpole/reference": 100}, result.note
    with open_bag(killed) as bag:
        values = [m.msg.data for m in bag.messages()]
    assert values == [float(i) for i in range(100)]
    assert (killed / f"live{'.mcap' if storage == 'mcap' else '.db3'}{'.damaged'}").exists()


def test_recover_mcap_cut_inside_a_chunk(tmp_path: Path) -> None:
    """A cut through the last chunk drops that chunk whole, keeps the earlier ones."""
    from rosbags.typesys import Stores, get_typestore

    from cartpole_ros.orchestration.bag.writer import checkpoint, open_writer

    store = get_typestore(Stores.ROS2_JAZZY)
    Float64 = store.types["std_msgs/msg/Float64"]
    live = tmp_path / "live"
    writer = open_writer(live, "mcap", "test")
    conn = writer.add_connection("/cartpole/reference", "std_msgs/msg/Float64", typestore=store)
    for i in range(100):
        writer.write(conn, 1000 + i, store.serialize_cdr(Float64(data=float(i)), "std_msgs/msg/Float64"))
        if i in (39, 99):
            checkpoint(writer)
    data = (live / "live.mcap").read_bytes()
    writer.close()
    spans = _chunk_spans(live / "live.mcap")  # the closed file's index says where the chunks are
    assert len(spans) == 2
    cut = tmp_path / "cut"
    cut.mkdir()
    start, end = spans[1]  # the second chunk (60 messages): cut through its middle
    (cut / "cut.mcap").write_bytes(data[: (start + end) // 2])
    result = recover(cut)
    assert result.counts == {"/cartpole/reference": 40}
    assert "incomplete" in result.note or "damaged" in result.note


def _three_chunk_mcap(path: Path) -> tuple[bytes, list[tuple[int, int]]]:
    """An MCAP bag of 30 Float64 messages in three chunks of 10; its bytes and chunk spans."""
    from rosbags.typesys import Stores, get_typestore

    from cartpole_ros.orchestration.bag.writer import checkpoint, open_writer

    store = get_typestore(Stores.ROS2_JAZZY)
    Float64 = store.types["std_msgs/msg/Float64"]
    writer = open_writer(path, "mcap", "test")
    conn = writer.add_connection("/cartpole/reference", "std_msgs/msg/Float64", typestore=store)
    for i in range(30):
        writer.write(conn, 1000 + i, store.serialize_cdr(Float64(data=float(i)), "std_msgs/msg/Float64"))
        if i % 10 == 9:
            checkpoint(writer)
    writer.close()
    f = path / f"{path.name}.mcap"
    return f.read_bytes(), _chunk_spans(f)


def test_mcap_scan_every_cut(tmp_path: Path) -> None:
    """Cut anywhere: the scan never raises, and yields exactly the messages of the chunks that are whole."""
    from cartpole_ros.orchestration.bag import mcap_scan

    data, spans = _three_chunk_mcap(tmp_path / "b")
    assert len(spans) == 3
    cuts = sorted({0, 3, 8, 9, 20, len(data) - 1, len(data)} | {a + d for a, b in spans for d in (-1, 0, 1, 9, (b - a) // 2, b - a - 1, b - a)})
    for cut in cuts:
        report = mcap_scan.ScanReport()
        values = [m.data for m in mcap_scan.scan(io.BytesIO(data[:cut]), report) if isinstance(m, mcap_scan.Message)]
        whole = sum(1 for _, end in spans if end <= cut)
        assert len(values) == 10 * whole == report.messages, (cut, report)
        assert report.good_bytes <= cut, (cut, report)
        # clean_end: the DataEnd record was reached, which comes after the last chunk
        assert report.clean_end or report.stop_reason, (cut, report)
        if cut <= spans[-1][1]:
            assert not report.clean_end, (cut, report)
    report = mcap_scan.ScanReport()
    assert sum(1 for _ in mcap_scan.scan(io.BytesIO(data), report)) == 32  # schema + channel + 30
    assert report.clean_end and report.chunks == 3


def test_mcap_scan_damaged_chunk(tmp_path: Path) -> None:
    """A garbled length field in the second chunk's header: that chunk and what follows are not taken.

    (rosbags writes chunks uncompressed and without a CRC, so damage inside a message
    payload cannot be seen by any reader; a header field can.)"""
    from cartpole_ros.orchestration.bag import mcap_scan

    data, spans = _three_chunk_mcap(tmp_path / "b")
    start, end = spans[1]
    bad = bytearray(data)
    # chunk record: opcode u8, length u64, start u64, end u64, uncompressed size u64, crc u32,
    # then the compression string's u32 length (MCAP specification): make that length huge
    bad[start + 9 + 28 : start + 9 + 32] = b"\xff\xff\xff\x7f"
    report = mcap_scan.ScanReport()
    n = sum(isinstance(r, mcap_scan.Message) for r in mcap_scan.scan(io.BytesIO(bytes(bad)), report))
    assert n == 10 and report.good_bytes <= start, report
    assert report.good_bytes == start and str(start) in report.stop_reason, report
    assert not report.clean_end


@pytest.mark.parametrize("leftover", ["-journal", "-wal"])
def test_sqlite_leftover_is_refused_before_opening(tmp_path: Path, leftover: str) -> None:
    """docs/bags.md: a SQLite -journal / -wal left behind is refused (rosbags would roll it back)."""
    bag = tmp_path / "bag"
    write_synthetic_bag(bag, "sqlite3", seconds=0.2, hz=100.0)
    db = _storage(bag)
    side = db.with_name(db.name + leftover)
    side.write_bytes(b"\x00" * 512)
    before = db.read_bytes()
    line = _fails("play", str(bag), expect=str(db))
    assert f"SQLite {leftover[1:]} file {side.name} left behind" in line and f"--recover {bag}" in line
    assert side.exists() and db.read_bytes() == before  # nothing was opened, rolled back or removed


def test_empty_storage_file(good_bag: Path) -> None:
    f = _storage(good_bag)
    f.write_bytes(b"")
    _fails("play", str(good_bag), expect=f"{f}: storage file is empty")
