"""Where the package's data files (config/*.yaml) are at run time."""

from __future__ import annotations

from pathlib import Path

from cartpole_ros.errors import CartpoleError

PACKAGE = "cartpole_ros"


def _candidates() -> list[Path]:
    found = []
    # Source tree / editable install: config/ sits next to the package directory.
    found.append(Path(__file__).resolve().parent.parent / "config")
    try:  # colcon install, or a prefix made by cartpole_ros.ament_env
        from ament_index_python.packages import get_package_share_directory

        found.append(Path(get_package_share_directory(PACKAGE)) / "config")
    except Exception:  # noqa: BLE001 - no ament index: fall through to the other candidates
        pass
    import sys

    found.append(Path(sys.prefix) / "share" / PACKAGE / "config")
    return found


def config_path(name: str) -> Path:
    """Absolute path of ``config/<name>`` shipped with the package."""
    for directory in _candidates():
        if (directory / name).is_file():
            return directory / name
    raise CartpoleError(
        f"cannot find config/{name} of {PACKAGE} (looked in: {', '.join(map(str, _candidates()))}); "
        "pass the file explicitly"
    )
