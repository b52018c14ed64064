"""Where the package's data files (config/*.yaml) are at run time.

One lookup for the whole package: :func:`cartpole_ros.ament_env.share_dir`
(ament index first, as ROS does, then the source checkout).
"""

from __future__ import annotations

from pathlib import Path

from cartpole_ros.ament_env import share_dir
from cartpole_ros.errors import CartpoleError


def config_path(name: str) -> Path:
    """Absolute path of ``config/<name>`` shipped with the package; CartpoleError if absent."""
    path = share_dir() / "config" / name
    if not path.is_file():
        raise CartpoleError(f"cannot find config/{name} of cartpole_ros (looked in {path.parent}); pass the file explicitly")
    return path
