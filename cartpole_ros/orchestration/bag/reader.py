"""Open, validate and read rosbag2 bags (no rclpy).

``open_bag(dir)`` checks the bag before anything is read and raises :class:`BagReadError`
(a :class:`~cartpole_ros.core.errors.CartpoleError`) naming the file and the problem for a
missing directory, a missing or garbled ``metadata.yaml``, a storage file that
is truncated, corrupted or was left behind by a killed recorder, and message
types that are not ROS 2 Jazzy standard types.  Messages come out as
``(topic, msgtype, log_time_ns, msg)`` tuples, deserialised with the Jazzy
typestore; :func:`cartpole_ros.orchestration.bag.series.load_series` turns the cart-pole
topics into numpy arrays.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import yaml
from rosbags.interfaces import Connection, ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.typesys.store import Typestore

from cartpole_ros.orchestration.bag.format import STORAGE_SUFFIXES, jazzy_typestore, one_line
from cartpole_ros.core.errors import CartpoleError


class BagReadError(CartpoleError):
    """A bag that cannot be read as asked: the message names the bag's file (or directory) and the problem."""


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


def _metadata_problem(meta: Path, what: str) -> BagReadError:
    return BagReadError(f"{meta}: {what}")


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
            raise BagReadError(f"{path}: storage file is empty")
        for leftover in ("-journal", "-wal"):
            side = path.with_name(path.name + leftover)
            if side.exists():
                raise BagReadError(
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


def _metadata_error(bagdir: Path, text: str) -> BagReadError | None:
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
            raise BagReadError(f"{self.path}: no such bag directory")
        if not self.path.is_dir():
            raise BagReadError(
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
    def _storage_error(self, what: str, exc: BaseException) -> BagReadError:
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
        return BagReadError(f"{self._where}: {what}: {hint} ({detail})")

    def _make_info(self, meta: dict[str, Any], files: tuple[Path, ...]) -> BagInfo:
        topics: dict[str, TopicInfo] = {}
        for conn in self._reader.connections:
            ext = conn.ext
            qos = tuple(ext.offered_qos_profiles) if isinstance(ext, ConnectionExtRosbag2) else ()
            if conn.topic in topics:
                old = topics[conn.topic]
                if old.msgtype != conn.msgtype:
                    raise BagReadError(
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
            raise BagReadError(
                f"{self.path}: no topic {', '.join(missing)} in this bag (it has: {have})"
            )
        return wanted

    def _check_types(self) -> None:
        for name in self.topics:
            msgtype = self.info.topics[name].msgtype
            if msgtype not in self._typestore.types:
                raise BagReadError(
                    f"{self.path}: topic {name} has message type {msgtype!r}, which is not a "
                    "ROS 2 Jazzy standard message type (unknown type)"
                )

    def _connections(self, topics: Iterable[str] | None) -> list[Connection]:
        names = self.topics if topics is None else tuple(topics)
        unknown = [t for t in names if t not in self.topics]
        if unknown:
            raise BagReadError(f"{self.path}: topic {', '.join(unknown)} was not opened")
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
                raise BagReadError(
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
                raise BagReadError(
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
