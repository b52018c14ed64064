"""Forward scan of a possibly truncated MCAP file (no rclpy).

Used by :mod:`cartpole_ros.bag.recover` to salvage what a killed recorder left:
an MCAP file without its summary and footer.  Records are read front to back;
the scan stops at the first record that is incomplete or does not parse, and
everything before it is reported.  A chunk is taken whole or not at all.

Only the records a ros2 bag needs are decoded (schema, channel, message,
chunk); the rest are skipped by their length.  Format: the MCAP specification
(records are ``opcode:u8 length:u64 body``, little endian).
"""

from __future__ import annotations

import struct
import sys
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import BinaryIO, NamedTuple

if sys.version_info >= (3, 14):  # pragma: no cover
    from compression import zstd
else:
    from backports import zstd

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_DATA_END = 0x0F

# A record larger than this is taken as a corrupted length field.
_MAX_RECORD = 1 << 31


class Schema(NamedTuple):
    id: int
    name: str
    encoding: str
    data: bytes


class Channel(NamedTuple):
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


class Message(NamedTuple):
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


Record = Schema | Channel | Message


class _Bad(Exception):
    """A record that does not parse (internal)."""


@dataclass
class ScanReport:
    """How a scan ended."""

    file_size: int = 0
    good_bytes: int = 0  # offset after the last record that was read whole
    clean_end: bool = False  # reached DataEnd/Footer (the file was closed properly)
    stop_reason: str = ""
    chunks: int = 0
    messages: int = 0
    skipped_records: dict[int, int] = field(default_factory=dict)


class _Buf:
    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise _Bad(f"field of {n} bytes runs past the end of its record")
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return int(struct.unpack("<H", self.take(2))[0])

    def u32(self) -> int:
        return int(struct.unpack("<I", self.take(4))[0])

    def u64(self) -> int:
        return int(struct.unpack("<Q", self.take(8))[0])

    def string(self) -> str:
        raw = self.take(self.u32())
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise _Bad("string is not UTF-8") from exc

    def rest(self) -> bytes:
        return self.take(len(self.data) - self.pos)


def _parse(op: int, body: bytes) -> Record | None:
    buf = _Buf(body)
    if op == OP_SCHEMA:
        sid = buf.u16()
        name = buf.string()
        enc = buf.string()
        data = buf.take(buf.u32())
        return Schema(sid, name, enc, data)
    if op == OP_CHANNEL:
        cid = buf.u16()
        sid = buf.u16()
        topic = buf.string()
        enc = buf.string()
        meta_buf = _Buf(buf.take(buf.u32()))
        meta: dict[str, str] = {}
        while meta_buf.pos < len(meta_buf.data):
            key = meta_buf.string()
            meta[key] = meta_buf.string()
        return Channel(cid, sid, topic, enc, meta)
    if op == OP_MESSAGE:
        cid = buf.u16()
        seq = buf.u32()
        log_time = buf.u64()
        pub_time = buf.u64()
        return Message(cid, seq, log_time, pub_time, buf.rest())
    return None


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        out = data
    elif compression == "zstd":
        try:
            out = zstd.decompress(data)
        except Exception as exc:
            raise _Bad(f"zstd chunk does not decompress: {exc}") from exc
    elif compression == "lz4":
        import lz4.frame

        try:
            out = lz4.frame.decompress(data)
        except Exception as exc:
            raise _Bad(f"lz4 chunk does not decompress: {exc}") from exc
    else:
        raise _Bad(f"unknown chunk compression {compression!r}")
    if len(out) != size:
        raise _Bad(f"chunk holds {len(out)} bytes, its header says {size}")
    return out


def _chunk_records(body: bytes) -> list[Record]:
    buf = _Buf(body)
    buf.u64()  # message_start_time
    buf.u64()  # message_end_time
    size = buf.u64()
    crc = buf.u32()
    compression = buf.string()
    data = _decompress(compression, buf.take(buf.u64()), size)
    if crc and zlib.crc32(data) != crc:
        raise _Bad("chunk CRC mismatch")
    inner = _Buf(data)
    out: list[Record] = []
    while inner.pos < len(data):
        op = inner.take(1)[0]
        length = inner.u64()
        rec = _parse(op, inner.take(length))
        if op == OP_CHUNK:
            raise _Bad("nested chunk")
        if rec is not None:
            out.append(rec)
    return out


def scan(bio: BinaryIO, report: ScanReport) -> Iterator[Record]:
    """Yield schema, channel and message records in file order; fill ``report``.

    Never raises for damaged content: the scan stops and ``report.stop_reason``
    says why.
    """
    bio.seek(0, 2)
    report.file_size = bio.tell()
    bio.seek(0)
    if bio.read(len(MAGIC)) != MAGIC:
        report.stop_reason = "no MCAP magic at the start of the file"
        return
    report.good_bytes = len(MAGIC)
    while True:
        offset = bio.tell()
        head = bio.read(9)
        if not head:
            report.stop_reason = "file ends without a footer (not closed: truncated)"
            return
        if len(head) < 9:
            report.stop_reason = f"incomplete record header at byte {offset}"
            return
        op = head[0]
        (length,) = struct.unpack("<Q", head[1:])
        if length > _MAX_RECORD or offset + 9 + length > report.file_size:
            report.stop_reason = f"record at byte {offset} is incomplete (truncated)"
            return
        body = bio.read(length)
        try:
            if op == OP_CHUNK:
                records = _chunk_records(body)
                report.chunks += 1
            elif op in (OP_DATA_END, OP_FOOTER):
                report.good_bytes = offset + 9 + length
                report.clean_end = True
                return
            else:
                rec = _parse(op, body)
                records = [rec] if rec is not None else []
                if rec is None:
                    report.skipped_records[op] = report.skipped_records.get(op, 0) + 1
        except _Bad as exc:
            report.stop_reason = f"record at byte {offset} is damaged: {exc}"
            return
        report.good_bytes = offset + 9 + length
        for rec in records:
            if isinstance(rec, Message):
                report.messages += 1
            yield rec
