"""Create bags with rosbags' Writer, and make what was written survive a kill (no rclpy).

rosbags writes the MCAP summary/footer and ``metadata.yaml`` only on close,
keeps the open MCAP chunk (up to 1 MiB) in memory and, for SQLite, commits only
on close.  :func:`checkpoint` is called periodically by the recorder: it ends
the open MCAP chunk and flushes it to the file, or commits the SQLite
transaction, so a SIGKILL loses at most the messages since the last
checkpoint.  It reaches into rosbags' storage objects, through
:func:`cartpole_ros.ros.internals.flush_storage` (pinned rosbags 0.11.9);
``test/test_bag_roundtrip.py`` checks the guarantee.
"""

from __future__ import annotations

from pathlib import Path

from rosbags.rosbag2 import Writer, WriterError

from cartpole_ros.orchestration.bag.format import METADATA_VERSION, STORAGES, one_line
from cartpole_ros import __version__
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.ros.internals import flush_storage


def open_writer(path: Path, storage: str, creator: str) -> Writer:
    """An open Writer for a new bag directory ``path``; never overwrites.

    ``creator`` goes into the metadata's custom_data (``cartpole.created_by``), which
    also keeps custom_data a mapping rather than null for strict YAML readers.
    """
    if storage not in STORAGES:
        raise CartpoleError(f"{path}: unknown storage {storage!r} (choose {', '.join(STORAGES)})")
    if path.exists() or path.is_symlink():
        raise CartpoleError(f"{path}: output directory already exists; not overwriting it")
    if not path.parent.is_dir():
        raise CartpoleError(f"{path}: parent directory {path.parent} does not exist")
    writer = Writer(path, version=METADATA_VERSION, storage_plugin=STORAGES[storage])
    writer.set_custom_data("cartpole.created_by", f"cartpole_ros {__version__} {creator}")
    try:
        writer.open()
    except (WriterError, OSError) as exc:
        raise CartpoleError(f"{path}: cannot create bag: {one_line(exc)}") from exc
    return writer


def checkpoint(writer: Writer) -> None:
    """Push everything written so far to the storage file (see module doc)."""
    flush_storage(writer)
