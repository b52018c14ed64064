"""Where the package's data files (config/*.yaml) are at run time.

One lookup for the whole package: :func:`cartpole_ros.core.ament_env.share_dir`
(ament index first, as ROS does, then the source checkout).
"""

from __future__ import annotations

from pathlib import Path

from cartpole_ros.core.ament_env import share_dir
from cartpole_ros.core.errors import CartpoleError


def config_path(name: str) -> Path:
    """Absolute path of ``config/<name>`` shipped with the package; CartpoleError if absent."""
    path = share_dir() / "config" / name
    if not path.is_file():
        raise CartpoleError(f"cannot find config/{name} of cartpole_ros (looked in {path.parent}); pass the file explicitly")
    return path


def read_yaml(path, what: str, error_cls):
    """The YAML document at ``path``; an unreadable file or malformed YAML raises ``error_cls``
    with one line naming the path and ``what`` the file is (e.g. "parameter file")."""
    import yaml

    try:
        return yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise error_cls(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise error_cls(f"{path}: malformed YAML: {exc}".replace("\n", " ")) from None
