"""Forward scan of a possibly truncated MCAP file (no rclpy), on the ``mcap`` library.

Used by :mod:`cartpole_ros.orchestration.bag.recover` to salvage what a killed recorder left:
an MCAP file without its summary and footer.  ``mcap``'s ``StreamReader`` parses
the records (and ``breakup_chunk`` decompresses and checks the chunks); what it
lacks, and this module adds:

- where the last whole record ends (``ScanReport.good_bytes``): ``StreamReader``
  does not report offsets, so the file is read through :class:`_Counted`;
- a truncated last record is an error, not a short record: ``mcap``'s stream
  returns the bytes that are there, and a message cut short would be yielded
  with a short payload.  :class:`_Counted` refuses a short read;
- a chunk is taken whole or not at all (``emit_chunks=True``, then
  ``breakup_chunk`` of the whole chunk before any of its records is yielded);
- the scan never raises for damaged content: it stops, and the report says why.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.exceptions import InvalidMagic
from mcap.stream_reader import MAGIC_SIZE, StreamReader, breakup_chunk

__all__ = ["Channel", "Message", "Schema", "ScanReport", "scan", "scan_messages"]

Record = Schema | Channel | Message

# A record larger than this is taken as a corrupted length field.
_MAX_RECORD = 1 << 31


class _Truncated(Exception):
    """The file ends inside a record."""


class _Counted:
    """A read-only file that counts what was read and refuses a short read."""

    def __init__(self, bio: BinaryIO) -> None:
        self.bio = bio
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        data = self.bio.read(n)
        self.pos += len(data)
        if n > 0 and len(data) < n:
            raise _Truncated(f"the file ends inside a record (at byte {self.pos})")
        return data


@dataclass
class ScanReport:
    """How a scan ended."""

    file_size: int = 0
    good_bytes: int = 0  # offset after the last record that was read whole
    clean_end: bool = False  # reached DataEnd/Footer (the file was closed properly)
    stop_reason: str = ""
    chunks: int = 0
    messages: int = 0
    skipped_records: dict[str, int] = field(default_factory=dict)  # record type -> count


def scan(bio: BinaryIO, report: ScanReport) -> Iterator[Record]:
    """Yield schema, channel and message records in file order; fill ``report``.

    Never raises for damaged content: the scan stops and ``report.stop_reason``
    says why.
    """
    bio.seek(0, 2)
    report.file_size = bio.tell()
    bio.seek(0)
    counted = _Counted(bio)
    records = StreamReader(counted, emit_chunks=True, record_size_limit=_MAX_RECORD).records  # type: ignore[arg-type]
    start = 0
    while True:
        try:
            record = next(records)
            out: list[Record]
            if isinstance(record, Chunk):
                out = [r for r in breakup_chunk(record, validate_crc=True) if isinstance(r, Record)]
                report.chunks += 1
            elif isinstance(record, (Schema, Channel, Message)):
                out = [record]
            elif isinstance(record, (DataEnd, Footer)):
                report.good_bytes = counted.pos
                report.clean_end = True
                return
            else:
                out = []
                kind = type(record).__name__
                report.skipped_records[kind] = report.skipped_records.get(kind, 0) + 1
        except StopIteration:  # pragma: no cover - StreamReader stops only after a Footer
            report.stop_reason = "file ends without a footer"
            return
        except _Truncated:
            if counted.pos < MAGIC_SIZE:
                report.stop_reason = "no MCAP magic at the start of the file (too short)"
                return
            start = max(start, MAGIC_SIZE)
            report.good_bytes = start
            report.stop_reason = (
                "file ends without a footer (not closed: truncated)" if start == report.file_size
                else f"record at byte {start} is incomplete (truncated)"
            )
            return
        except Exception as exc:  # mcap raises struct, CRC, decompression, UTF-8 errors
            if isinstance(exc, InvalidMagic):
                report.stop_reason = "no MCAP magic at the start of the file"
                return
            start = report.good_bytes = max(start, MAGIC_SIZE)
            what = f"record at byte {start} is damaged"
            report.stop_reason = f"{what}: {type(exc).__name__}: {exc}".rstrip(": ")
            return
        report.good_bytes = start = counted.pos
        for rec in out:
            if isinstance(rec, Message):
                report.messages += 1
            yield rec


def scan_messages(
    bio: BinaryIO, report: ScanReport, schemas: dict[int, Schema], channels: dict[int, Channel]
) -> Iterator[tuple[Message, Channel | None, Schema | None]]:
    """The messages of :func:`scan`, each with its channel and schema (``None``: not seen before it).

    ``schemas`` and ``channels`` are filled as their records are read (id -> record).
    """
    for rec in scan(bio, report):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        else:
            chan = channels.get(rec.channel_id)
            yield rec, chan, schemas.get(chan.schema_id) if chan is not None else None
