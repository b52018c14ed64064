"""Open, validate and read rosbag2 bags (no rclpy).

``open_bag(dir)`` checks the bag before anything is read and raises
:class:`~cartpole_ros.core.errors.CartpoleError` naming the file and the problem for a
missing directory, a missing or garbled ``metadata.yaml``, a storage file that
is truncated, corrupted or was left behind by a killed recorder, and message
types that are not ROS 2 Jazzy standard types.  Messages come out as
``(topic, msgtype, log_time_ns, msg)`` tuples, deserialised with the Jazzy
typestore; :func:`load_series` turns the cart-pole topics into numpy arrays.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import yaml
from rosbags.interfaces import Connection, ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.typesys.store import Typestore

from cartpole_ros.ros import topics
from cartpole_ros.orchestration.bag.format import STORAGE_SUFFIXES, jazzy_typestore, one_line
from cartpole_ros.core.errors import CartpoleError

# The topic contract (docs/interfaces.md), defined once in cartpole_ros.ros.topics; the bag
# modules' names for it.
TOPIC_JOINT_STATES = topics.JOINT_STATES
TOPIC_VOLTAGE_CMD = topics.VOLTAGE_CMD
TOPIC_STATE_ESTIMATE = topics.STATE_ESTIMATE
TOPIC_TRUE_STATE = topics.TRUE_STATE
TOPIC_REFERENCE = topics.REFERENCE



class BagMessage(NamedTuple):
    """One deserialised message."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any


class RawMessage(NamedTuple):
    """One serialised (CDR) message."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicInfo:
    """A topic as listed in metadata.yaml."""

    name: str
    msgtype: str
    count: int
    offered_qos: tuple[Qos, ...]


@dataclass(frozen=True)
class BagInfo:
    """What metadata.yaml says about a bag."""

    path: Path
    storage: str
    version: int
    files: tuple[Path, ...]
    start_ns: int
    end_ns: int
    message_count: int
    topics: dict[str, TopicInfo]

    @property
    def duration_ns(self) -> int:
        """Log time from the first to the last message."""
        return max(0, self.end_ns - self.start_ns)


def _metadata_problem(meta: Path, what: str) -> CartpoleError:
    return CartpoleError(f"{meta}: {what}")


def storage_files(bagdir: Path) -> list[Path]:
    """Storage files (``*.mcap`` / ``*.db3``) in a bag directory, damaged copies excluded."""
    suffixes = set(STORAGE_SUFFIXES.values())
    return sorted(p for p in bagdir.iterdir() if p.is_file() and p.suffix in suffixes)


def _precheck(bagdir: Path) -> None:
    """What rosbags' ``Reader`` does not check before it opens the storage.

    rosbags validates metadata.yaml itself (YAML, keys, version, storage plugin, listed
    files: :func:`_metadata_error` words its errors); it does not say how to rebuild a
    missing metadata.yaml, and opening a SQLite file would silently roll back (or apply)
    the journal a killed recorder left behind, so that must be refused first.
    """
    meta = bagdir / "metadata.yaml"
    files = storage_files(bagdir)
    if not meta.is_file():
        if files:
            raise _metadata_problem(
                meta,
                "missing (the recording was not closed cleanly?); rebuild it from the "
                f"storage file with `cartpole record --recover {bagdir}`",
            )
        raise _metadata_problem(meta, "missing: this is not a rosbag2 bag directory")
    for path in files:
        if path.stat().st_size == 0:
            raise CartpoleError(f"{path}: storage file is empty")
        for leftover in ("-journal", "-wal"):
            side = path.with_name(path.name + leftover)
            if side.exists():
                raise CartpoleError(
                    f"{path}: SQLite {leftover[1:]} file {side.name} left behind (the recording "
                    f"was not closed cleanly); salvage it with `cartpole record --recover {bagdir}`"
                )


# rosbags' ReaderError texts for a bad metadata.yaml (rosbags 0.11), in our words; anything
# else is passed on with the paths shortened.  internals.check_versions() pins rosbags.
_METADATA_ERRORS = (
    (re.compile(r"Could not load YAML from \S+: (?P<d>.*)", re.S), "not valid YAML: {d}"),
    (re.compile(r"A metadata key is missing (KeyError\()?'(?P<d>rosbag2_bagfile_information)'\)?\.?"),
     "has no '{d}' mapping"),
    (re.compile(r"A metadata key is missing (KeyError\()?'(?P<d>[^']*)'\)?\.?"), "rosbag2_bagfile_information has no '{d}'"),
    (re.compile(r"Invalid bag metadata: (string|list) indices must be integers.*"), "has no 'rosbag2_bagfile_information' mapping"),
    (re.compile(r"Rosbag2 version (?P<d>\S+) not supported.*"), "version {d} is not supported (1..9)"),
    (re.compile(r"Some database files are missing: \[\'(?P<d>[^']*)\'.*"), "lists storage file {d}, which does not exist"),
    (re.compile(r"Storage plugin (?P<d>\S+) not supported.*"), "storage_identifier {d} is not one of ['mcap', 'sqlite3']"),
)


def _metadata_error(bagdir: Path, text: str) -> CartpoleError | None:
    """Our one line for a rosbags error about metadata.yaml; ``None`` if it is not one."""
    for pattern, words in _METADATA_ERRORS:
        m = pattern.fullmatch(text.strip())
        if m:
            detail = m.groupdict().get("d", "")
            if "database files" in pattern.pattern:
                detail = Path(detail).name
            return _metadata_problem(bagdir / "metadata.yaml", words.format(d=one_line(detail)))
    return None


class BagReader:
    """A validated, open bag.  Use as a context manager or call :meth:`close`.

    ``topics`` restricts reading (and the message-type check) to those topics;
    ``None`` means every topic in the bag.  Asking for a topic the bag does not
    have is an error.
    """

    def __init__(
        self,
        bagdir: Path | str,
        topics: Iterable[str] | None = None,
        *,
        typestore: Typestore | None = None,
    ) -> None:
        self.path = Path(bagdir)
        if not self.path.exists():
            raise CartpoleError(f"{self.path}: no such bag directory")
        if not self.path.is_dir():
            raise CartpoleError(
                f"{self.path}: not a directory (a rosbag2 bag is a directory with metadata.yaml)"
            )
        _precheck(self.path)
        self._typestore = typestore if typestore is not None else jazzy_typestore()
        files = tuple(storage_files(self.path))
        self._where = str(files[0]) if len(files) == 1 else f"{self.path} (storage files)"
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # rosbags raises many types on damaged files
            if isinstance(exc, ReaderError) and (bad := _metadata_error(self.path, str(exc))):
                raise bad from exc
            raise self._storage_error("cannot be opened", exc) from exc
        try:
            # rosbags checked metadata.yaml but keeps neither the version nor the file list
            meta = yaml.safe_load((self.path / "metadata.yaml").read_text(encoding="utf-8"))
            meta = meta["rosbag2_bagfile_information"]
            files = tuple(self.path / Path(f).name for f in meta["relative_file_paths"])
            self._where = str(files[0]) if len(files) == 1 else f"{self.path} (storage files)"
            self.info = self._make_info(meta, files)
            self.topics = self._select(topics)
            self._check_types()
        except BaseException:
            self.close()
            raise

    # -- context manager -------------------------------------------------
    def __enter__(self) -> BagReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the storage files (idempotent)."""
        if self._reader.is_open:
            self._reader.close()

    # -- validation ------------------------------------------------------
    def _storage_error(self, what: str, exc: BaseException) -> CartpoleError:
        detail = one_line(exc) or type(exc).__name__
        for path in sorted(self.path.iterdir(), key=lambda p: -len(str(p))):
            detail = detail.replace(f"Cannot open database {path}: ", "").replace(str(path), path.name)
        low = detail.lower()
        if "end magic" in low or "footer" in low:
            hint = (
                "the file is truncated (recorder killed?); salvage what was flushed with "
                f"`cartpole record --recover {self.path}`"
            )
        else:
            hint = "the file is corrupted or truncated"
        return CartpoleError(f"{self._where}: {what}: {hint} ({detail})")

    def _make_info(self, meta: dict[str, Any], files: tuple[Path, ...]) -> BagInfo:
        topics: dict[str, TopicInfo] = {}
        for conn in self._reader.connections:
            ext = conn.ext
            qos = tuple(ext.offered_qos_profiles) if isinstance(ext, ConnectionExtRosbag2) else ()
            if conn.topic in topics:
                old = topics[conn.topic]
                if old.msgtype != conn.msgtype:
                    raise CartpoleError(
                        f"{self.path / 'metadata.yaml'}: topic {conn.topic} is listed with two "
                        f"types, {old.msgtype} and {conn.msgtype}"
                    )
                topics[conn.topic] = TopicInfo(
                    conn.topic, conn.msgtype, old.count + conn.msgcount, old.offered_qos + qos
                )
            else:
                topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, conn.msgcount, qos)
        count = self._reader.message_count
        start = self._reader.start_time if count else 0
        end = self._reader.end_time - 1 if count else 0
        return BagInfo(
            path=self.path,
            storage=str(meta["storage_identifier"]),
            version=int(meta["version"]),
            files=files,
            start_ns=start,
            end_ns=end,
            message_count=count,
            topics=topics,
        )

    def _select(self, topics: Iterable[str] | None) -> tuple[str, ...]:
        if topics is None:
            return tuple(sorted(self.info.topics))
        wanted = tuple(dict.fromkeys(topics))
        missing = [t for t in wanted if t not in self.info.topics]
        if missing:
            have = ", ".join(sorted(self.info.topics)) or "none"
            raise CartpoleError(
                f"{self.path}: no topic {', '.join(missing)} in this bag (it has: {have})"
            )
        return wanted

    def _check_types(self) -> None:
        for name in self.topics:
            msgtype = self.info.topics[name].msgtype
            if msgtype not in self._typestore.types:
                raise CartpoleError(
                    f"{self.path}: topic {name} has message type {msgtype!r}, which is not a "
                    "ROS 2 Jazzy standard message type (unknown type)"
                )

    def _connections(self, topics: Iterable[str] | None) -> list[Connection]:
        names = self.topics if topics is None else tuple(topics)
        unknown = [t for t in names if t not in self.topics]
        if unknown:
            raise CartpoleError(f"{self.path}: topic {', '.join(unknown)} was not opened")
        wanted = set(names)
        return [c for c in self._reader.connections if c.topic in wanted]

    # -- reading ---------------------------------------------------------
    def raw_messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None
    ) -> Iterator[RawMessage]:
        """Serialised messages in log-time order (``start_ns``: skip earlier ones)."""
        conns = self._connections(topics)
        if not conns:
            return
        gen = self._reader.messages(connections=conns, start=start_ns)
        while True:
            try:
                conn, stamp, data = next(gen)
            except StopIteration:
                return
            except Exception as exc:  # damaged storage: any rosbags/sqlite/struct error
                raise self._storage_error("cannot be read", exc) from exc
            yield RawMessage(conn.topic, conn.msgtype, stamp, bytes(data))

    def messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None
    ) -> Iterator[BagMessage]:
        """Deserialised messages in log-time order."""
        for index, raw in enumerate(self.raw_messages(topics, start_ns)):
            try:
                msg = self._typestore.deserialize_cdr(raw.data, raw.msgtype)
            except Exception as exc:
                raise CartpoleError(
                    f"{self._where}: message {index} (topic {raw.topic}, log time "
                    f"{raw.log_time_ns} ns) is not a valid {raw.msgtype}: {one_line(exc)} "
                    "(corrupted bag?)"
                ) from exc
            yield BagMessage(raw.topic, raw.msgtype, raw.log_time_ns, msg)

    def verify(self) -> dict[str, int]:
        """Read every selected message once; check the counts against metadata.yaml.

        Returns the per-topic counts.  Catches truncation and corruption that
        opening the bag cannot see (it reads only the index).
        """
        counts = dict.fromkeys(self.topics, 0)
        for raw in self.raw_messages():
            counts[raw.topic] += 1
        for topic, n in counts.items():
            listed = self.info.topics[topic].count
            if n != listed:
                raise CartpoleError(
                    f"{self._where}: metadata.yaml lists {listed} messages on {topic} but the "
                    f"storage file holds {n} (truncated or corrupted?)"
                )
        return counts


def open_bag(
    bagdir: Path | str, topics: Iterable[str] | None = None, *, typestore: Typestore | None = None
) -> BagReader:
    """Open and validate a bag (see :class:`BagReader`)."""
    return BagReader(bagdir, topics, typestore=typestore)


def iter_messages(bagdir: Path | str, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """``(topic, msgtype, log_time_ns, msg)`` for every message (or those of ``topics``)."""
    with open_bag(bagdir, topics) as bag:
        yield from bag.messages()


# --------------------------------------------------------------------------
# Series: the cart-pole topics as numpy arrays
# --------------------------------------------------------------------------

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
                raise CartpoleError(
                    f"{self.where}: {self.topic} message {len(self.rows)} has joint names "
                    f"{names}, missing {missing}"
                )
            self._names = names
            self._index = [names.index(j) for j in self.joints]
        row: list[float] = []
        for field in self.fields:
            values = getattr(msg, field)
            if len(values) != len(names):
                raise CartpoleError(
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
                raise CartpoleError(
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
