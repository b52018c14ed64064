"""Salvage a bag whose recorder was killed (``cartpole record --recover DIR``; no rclpy).

A killed recorder leaves no ``metadata.yaml``, and its storage file is not
finished: an MCAP file has no summary or footer, a SQLite file may have a hot
rollback journal.  :func:`recover` reads what was flushed (MCAP: every whole
chunk; SQLite: every committed transaction), writes it as a new, ordinary bag
in the same directory under the same file name, and keeps the original file
beside it with a ``.damaged`` suffix.  Nothing is deleted.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import Writer
from rosbags.typesys.store import Typestore

from cartpole_ros.orchestration.bag import mcap_scan
from cartpole_ros.orchestration.bag.format import DAMAGED_SUFFIX, METADATA_VERSION, STORAGE_SUFFIXES, jazzy_typestore, one_line
from cartpole_ros.orchestration.bag.reader import open_bag, storage_files
from cartpole_ros.orchestration.bag.writer import open_writer
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.ros.internals import parse_qos

_WORKDIR = ".recovering"


@dataclass
class RecoverResult:
    """What :func:`recover` did."""

    bagdir: Path
    storage: str
    intact: bool  # the bag was fine; nothing was changed
    counts: dict[str, int] = field(default_factory=dict)
    damaged_file: Path | None = None
    skipped: dict[str, str] = field(default_factory=dict)  # topic -> why it was not salvaged
    note: str = ""  # how the damaged file ended


def _qos(text: object) -> list[Qos]:
    try:
        return parse_qos(text) if isinstance(text, (str, list)) else []  # type: ignore[arg-type]
    except Exception:  # a damaged QoS string must not stop the salvage
        return []


class _Salvage:
    """Adds connections lazily and copies messages into a new bag."""

    def __init__(self, writer: Writer, typestore: Typestore, result: RecoverResult) -> None:
        self.writer = writer
        self.typestore = typestore
        self.result = result
        self.conns: dict[int, Connection | None] = {}

    def connection(
        self, key: int, topic: str, msgtype: str, fmt: str, qos: list[Qos]
    ) -> Connection | None:
        if key in self.conns:
            return self.conns[key]
        conn: Connection | None = None
        if msgtype not in self.typestore.types:
            self.result.skipped[topic] = f"message type {msgtype!r} is not a Jazzy standard type"
        elif fmt != "cdr":
            self.result.skipped[topic] = f"serialization format {fmt!r} is not cdr"
        else:
            conn = self.writer.add_connection(
                topic, msgtype, typestore=self.typestore, serialization_format=fmt,
                offered_qos_profiles=qos,
            )
            self.result.counts.setdefault(topic, 0)
        self.conns[key] = conn
        return conn

    def write(self, conn: Connection | None, log_time: int, data: bytes) -> None:
        if conn is not None:
            self.writer.write(conn, log_time, data)
            self.result.counts[conn.topic] += 1


def _salvage_mcap(src: Path, salvage: _Salvage, progress=None) -> str:
    report = mcap_scan.ScanReport()
    schemas: dict[int, mcap_scan.Schema] = {}
    channels: dict[int, mcap_scan.Channel] = {}
    orphans = 0
    with src.open("rb") as bio:
        for rec, chan, schema in mcap_scan.scan_messages(bio, report, schemas, channels):
            if chan is None or schema is None:
                orphans += 1
                continue
            conn = salvage.connection(
                chan.id, chan.topic, schema.name, chan.message_encoding,
                _qos(chan.metadata.get("offered_qos_profiles", "")),
            )
            salvage.write(conn, rec.log_time, rec.data)
            if progress is not None:
                progress(bio.tell())  # bytes read so far (cartpole_ros.orchestration.progress on a terminal)
    if report.clean_end:
        note = "MCAP file was complete"
    else:
        lost = report.file_size - report.good_bytes
        note = f"MCAP file: {report.stop_reason}; {lost} trailing bytes not salvaged"
    if orphans:
        note += f"; {orphans} messages without their channel/schema record dropped"
    return note


def _salvage_sqlite(src: Path, work: Path, salvage: _Salvage) -> str:
    copy = work / "salvage.db3"
    shutil.copyfile(src, copy)
    sidecars = []
    for leftover in ("-journal", "-wal"):
        side = src.with_name(src.name + leftover)
        if side.exists():
            shutil.copyfile(side, copy.with_name(copy.name + leftover))
            sidecars.append(leftover[1:])
    try:
        db = sqlite3.connect(copy)  # read-write: SQLite rolls back a hot journal on open
        try:
            topics = db.execute(
                "SELECT id, name, type, serialization_format, offered_qos_profiles FROM topics"
            ).fetchall()
            meta = {tid: (name, typ, fmt, qos) for tid, name, typ, fmt, qos in topics}
            cursor = db.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
            for tid, stamp, data in cursor:
                if tid not in meta:
                    continue
                name, typ, fmt, qos = meta[tid]
                conn = salvage.connection(tid, name, typ, fmt, _qos(qos))
                salvage.write(conn, int(stamp), bytes(data))
        finally:
            db.close()
    except sqlite3.DatabaseError as exc:
        raise CartpoleError(f"{src}: SQLite database cannot be salvaged: {one_line(exc)}") from exc
    if sidecars:
        return f"SQLite file: uncommitted transaction rolled back ({', '.join(sidecars)} file)"
    return "SQLite file: no uncommitted transaction"


def _aside(path: Path) -> Path:
    target = path.with_name(path.name + DAMAGED_SUFFIX)
    if target.exists():
        raise CartpoleError(f"{target}: exists already (an earlier recovery?); move it away first")
    path.rename(target)
    return target


def recover(bagdir: Path | str, progress=None) -> RecoverResult:
    """Rebuild a readable bag (and its metadata.yaml) from what a killed recorder left."""
    bagdir = Path(bagdir)
    if not bagdir.is_dir():
        raise CartpoleError(f"{bagdir}: no such bag directory")
    files = storage_files(bagdir)
    if not files:
        raise CartpoleError(f"{bagdir}: no storage file (*.mcap or *.db3) to recover from")
    if len(files) > 1:
        names = ", ".join(f.name for f in files)
        raise CartpoleError(f"{bagdir}: several storage files ({names}); recover handles one")
    src = files[0]
    storage = next(k for k, v in STORAGE_SUFFIXES.items() if v == src.suffix)
    if (bagdir / "metadata.yaml").exists():
        try:
            with open_bag(bagdir) as bag:
                counts = bag.verify()
        except CartpoleError:
            pass  # damaged despite a metadata.yaml: salvage it
        else:
            return RecoverResult(bagdir, storage, intact=True, counts=counts)

    free = _free_bytes(bagdir)
    needed = src.stat().st_size + COPY_MARGIN_BYTES
    if free is not None and free < needed:
        if storage != "mcap":
            raise CartpoleError(f"{bagdir}: not enough space to recover ({free} bytes free, a copy of the "
                                f"SQLite file needs about {needed}); free some space and run it again")
        return _recover_mcap_in_place(bagdir, src, free)

    work = bagdir / _WORKDIR
    if work.exists():
        shutil.rmtree(work)  # our own scratch directory from an interrupted recovery
    result = RecoverResult(bagdir, storage, intact=False)
    try:
        work.mkdir()
        typestore = jazzy_typestore()
        newbag = work / src.stem
        writer = open_writer(newbag, storage, "record --recover")
        try:
            salvage = _Salvage(writer, typestore, result)
            writer.set_custom_data("cartpole.recovered_from", src.name + DAMAGED_SUFFIX)
            if storage == "mcap":
                result.note = _salvage_mcap(src, salvage, progress)
            else:
                result.note = _salvage_sqlite(src, work, salvage)
            writer.close()
        except BaseException:
            try:
                writer.abort()
            except Exception:  # noqa: BLE001 - a full disk fails the abort's flush too
                pass
            raise
    except OSError as exc:
        shutil.rmtree(work, ignore_errors=True)  # never a half-made directory left behind
        raise CartpoleError(f"{bagdir}: recovery failed, nothing changed: {one_line(exc)}") from None
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise

    result.damaged_file = _aside(src)
    for leftover in ("-journal", "-wal"):
        side = src.with_name(src.name + leftover)
        if side.exists():
            _aside(side)
    old_meta = bagdir / "metadata.yaml"
    if old_meta.exists():
        _aside(old_meta)
    (newbag / src.name).rename(src)
    (newbag / "metadata.yaml").rename(old_meta)
    shutil.rmtree(work)
    return result


# --------------------------------------------------------------------------- in place (full disk)

COPY_MARGIN_BYTES = 1 << 20  # the copy's metadata, MCAP summary and indexes, with room to spare
# MCAP Footer record (opcode 0x02, length 20: summary_start 0 = no summary, summary_offset_start 0,
# summary_crc 0) followed by the magic: the smallest valid end of an MCAP file.
_MCAP_FOOTER = b"\x02" + (20).to_bytes(8, "little") + bytes(20) + b"\x89MCAP0\r\n"


def _free_bytes(path: Path) -> int | None:
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


def _recover_mcap_in_place(bagdir: Path, src: Path, free: int) -> RecoverResult:
    """No room for a copy: end the MCAP file in place after its last whole record and write
    metadata.yaml beside it.

    rosbags can write a bag but not finish someone else's, so this is by hand: the file is cut
    after the last record read whole (what follows is an unfinished record, unreadable anyway)
    and given a Footer without a summary, which MCAP allows and readers answer by scanning
    (rosbags, the mcap library); metadata.yaml is the one rosbags' Writer would write, built
    from that scan.  If even metadata.yaml does not fit, the file is still a valid MCAP file and
    the one-line error says how much space is missing.
    """
    result = RecoverResult(bagdir, "mcap", intact=False)
    report = mcap_scan.ScanReport()
    schemas: dict[int, mcap_scan.Schema] = {}
    channels: dict[int, mcap_scan.Channel] = {}
    counts: dict[int, int] = {}
    first = last = None
    with src.open("rb") as bio:
        for rec, _chan, _schema in mcap_scan.scan_messages(bio, report, schemas, channels):
            counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
            first = rec.log_time if first is None else min(first, rec.log_time)
            last = rec.log_time if last is None else max(last, rec.log_time)
    if report.clean_end:
        # Already a whole MCAP file: ended in place by an earlier call whose metadata.yaml did not
        # fit ("free some space and run --recover again"), or a file whose metadata.yaml was lost.
        # Nothing to cut; only metadata.yaml to write.
        lost = 0
        done = "the MCAP file was already complete (nothing cut)"
    else:
        cut = report.good_bytes
        lost = report.file_size - cut
        try:
            with src.open("r+b") as bio:
                bio.truncate(cut)  # frees the unfinished record's space before anything is written
                bio.seek(cut)
                bio.write(_MCAP_FOOTER)
                bio.flush()
                os.fsync(bio.fileno())
        except OSError as exc:
            raise CartpoleError(f"{src}: cannot end the MCAP file in place: {one_line(exc)} "
                                f"({_free_bytes(bagdir)} bytes free)") from None
        done = f"{report.stop_reason}; {lost} trailing bytes of an unfinished record cut"
    topics = []
    for cid, chan in sorted(channels.items()):
        schema = schemas.get(chan.schema_id)
        if schema is None:
            result.skipped[chan.topic] = "no schema record"
            continue
        n = counts.get(cid, 0)
        result.counts[chan.topic] = result.counts.get(chan.topic, 0) + n
        topics.append({"topic_metadata": {"name": chan.topic, "type": schema.name,
                                          "serialization_format": chan.message_encoding,
                                          "offered_qos_profiles": chan.metadata.get("offered_qos_profiles", ""),
                                          "type_description_hash": ""},
                       "message_count": n})
    total = sum(counts.get(cid, 0) for cid in channels)
    start = first or 0
    duration = (last - first + 1) if first is not None else 0
    info = {
        "version": METADATA_VERSION, "storage_identifier": "mcap", "relative_file_paths": [src.name],
        "duration": {"nanoseconds": duration}, "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total, "topics_with_message_count": topics, "compression_format": "",
        "compression_mode": "", "files": [{"path": src.name, "starting_time": {"nanoseconds_since_epoch": start},
                                           "duration": {"nanoseconds": duration}, "message_count": total}],
        "custom_data": {"cartpole.recovered_in_place": done},
        "ros_distro": "rosbags",
    }
    text = yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)
    meta = bagdir / "metadata.yaml"
    tmp = bagdir / "metadata.yaml.tmp"
    try:
        if meta.exists():
            _aside(meta)
        tmp.write_text(text)
        tmp.replace(meta)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise CartpoleError(f"{meta}: no room for it ({_free_bytes(bagdir)} bytes free, {len(text)} needed); the "
                            f"MCAP file itself was ended in place and is readable; free some space and run "
                            f"--recover again: {one_line(exc)}") from None
    result.note = f"MCAP file ended in place (no space for a copy: {free} bytes free): {done}"
    return result
