"""Every private name of rclpy and rosbags that cartpole_ros uses, in one place (no rclpy at import).

Neither library offers a public way to do these, so we reach into them here and nowhere else:

| what we need | private name used | why there is no public way |
| --- | --- | --- |
| the ``-p`` / params-file values a node was started with, before declaring | ``rclpy.node.Node._parameter_overrides`` | rclpy applies overrides inside ``declare_parameter`` only |
| a subscription's queued messages as CDR bytes, with their receive time | ``Subscription.handle`` + ``handle.take_message(type, raw=True)`` | rclpy's executors take one message per callback and deserialise it |
| end the open MCAP chunk / commit SQLite while the bag stays open | ``Writer.storage``, ``McapWriter.chunk``, ``McapWriter.close_chunk()``, ``McapWriter.bio``, ``Sqlite3Writer.conn`` | rosbags writes chunks, summary and commits on ``close()`` only |
| the QoS parser of metadata.yaml | ``rosbags.rosbag2.metadata.parse_qos`` | not exported by ``rosbags.rosbag2`` |

They are known to work with the versions in :data:`PINNED` (``requirements.txt``).
:func:`check_versions` says which installed version differs; ``test/test_internals.py``
fails on any difference and probes each name, so an upgrade is seen at once.  At run
time a missing name raises :class:`InternalsError` naming the library, the version and
the name, instead of an AttributeError deep in a node.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from cartpole_ros.core.errors import CartpoleError

# distribution name -> the version the private names below were checked against
PINNED = {"rosbags": "0.11.9", "ros-rclpy": "7.1.6"}


class InternalsError(CartpoleError):
    """A private name of rclpy/rosbags is not there (the library was upgraded)."""


def installed_versions() -> dict[str, str | None]:
    """The installed version of each pinned distribution (``None``: not installed)."""
    out: dict[str, str | None] = {}
    for dist in PINNED:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def check_versions() -> list[str]:
    """One line per distribution whose installed version differs from :data:`PINNED`."""
    return [
        f"{dist} {have or 'not installed'} is installed; cartpole_ros/ros/internals.py was checked against {want}"
        for dist, want in PINNED.items()
        if (have := installed_versions()[dist]) != want
    ]


def _missing(lib: str, name: str, exc: BaseException) -> InternalsError:
    dist = "ros-rclpy" if lib == "rclpy" else lib
    have = installed_versions().get(dist)
    return InternalsError(
        f"{lib} {have}: private {name} is gone ({type(exc).__name__}: {exc}); cartpole_ros was "
        f"written against {lib} {PINNED[dist]} (see cartpole_ros/ros/internals.py)"
    )


# --------------------------------------------------------------------------- rclpy

def parameter_overrides(node: Any) -> dict[str, Any]:
    """``{name: rclpy Parameter}`` given on the command line / in params files for ``node``."""
    try:
        overrides = node._parameter_overrides
    except AttributeError as exc:
        raise _missing("rclpy", "Node._parameter_overrides", exc) from None
    return dict(overrides or {})


@contextmanager
def subscription_handle(subscription: Any) -> Iterator[Any]:
    """The subscription's rcl handle, held (``with``) while messages are taken from it."""
    try:
        handle = subscription.handle
    except AttributeError as exc:
        raise _missing("rclpy", "Subscription.handle", exc) from None
    with handle:
        yield handle


def take_serialized(subscription: Any, handle: Any) -> tuple[bytes, dict] | None:
    """One queued message of ``subscription`` as (CDR bytes, message info), or ``None``."""
    try:
        take = handle.take_message
    except AttributeError as exc:
        raise _missing("rclpy", "Subscription.handle.take_message", exc) from None
    return take(subscription.msg_type, True)


# --------------------------------------------------------------------------- rosbags

def flush_storage(writer: Any) -> None:
    """Push what ``writer`` (a rosbags ``Writer``) holds to its storage file; the bag stays open.

    MCAP: end the open chunk (if it holds a message) and flush the file; SQLite: commit.
    """
    from rosbags.rosbag2.storage_mcap import McapWriter
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

    try:
        storage = writer.storage
        if isinstance(storage, McapWriter):
            if storage.chunk.msgs:  # a chunk with at least one message
                storage.close_chunk()
            storage.bio.flush()
        elif isinstance(storage, Sqlite3Writer):
            storage.conn.commit()
        elif storage is not None:
            raise AttributeError(f"unknown storage writer {type(storage).__name__}")
    except AttributeError as exc:
        raise _missing("rosbags", "Writer.storage (chunk, close_chunk(), bio, conn)", exc) from None


def storage_file(writer: Any) -> Any | None:
    """The open MCAP file object of a rosbags ``Writer`` (``None`` for SQLite or when closed)."""
    return getattr(getattr(writer, "storage", None), "bio", None)


def parse_qos(text: object) -> list:
    """rosbags' parser of a metadata.yaml ``offered_qos_profiles`` entry (list of ``Qos``)."""
    try:
        from rosbags.rosbag2.metadata import parse_qos as _parse_qos
    except ImportError as exc:
        raise _missing("rosbags", "rosbags.rosbag2.metadata.parse_qos", exc) from None
    return _parse_qos(text)  # type: ignore[arg-type]


__all__ = [
    "PINNED", "InternalsError", "check_versions", "flush_storage", "installed_versions",
    "parameter_overrides", "parse_qos", "storage_file", "subscription_handle", "take_serialized",
]
