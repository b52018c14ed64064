"""Constants of the bags we write (shared by recorder, player, reader, recover).

No rclpy here.
"""

from __future__ import annotations

from typing import Final

from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

#: rosbag2 metadata version we write: 9 is what ROS 2 Jazzy's rosbag2 writes
#: (offered_qos_profiles as a YAML list with named enums).
METADATA_VERSION: Final = 9

STORAGES: Final[dict[str, StoragePlugin]] = {
    "mcap": StoragePlugin.MCAP,
    "sqlite3": StoragePlugin.SQLITE3,
}

STORAGE_SUFFIXES: Final[dict[str, str]] = {"mcap": ".mcap", "sqlite3": ".db3"}

#: Suffix given to a damaged storage file that ``recover`` replaced.
DAMAGED_SUFFIX: Final = ".damaged"


def jazzy_typestore() -> Typestore:
    """The ROS 2 Jazzy message definitions (a new object each call: no global state)."""
    return get_typestore(Stores.ROS2_JAZZY)


def one_line(text: object) -> str:
    """Collapse an exception text to one line (the CLI prints errors on one line)."""
    return " ".join(str(text).split())
