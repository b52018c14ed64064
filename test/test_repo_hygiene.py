"""The repository ships no paths of one machine (docs, bags, params files, tests, code).

Every tracked file (``git ls-files``; a tree walk outside a git checkout) is read as
bytes — the committed bags included — and searched for absolute paths that only exist
on the machine that wrote them: a checkout under /work or /root, a home directory, a
pytest temporary directory.  The patterns are written so that this file does not match
itself.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# Checkouts under the work and root directories, a home directory, pytest's tmp_path.
MACHINE_PATH = re.compile(rb"(?<![\w.~])/(?:work|root)/[\w.-]|(?<![\w.~])/home/[a-z_][\w-]*/|/tmp/pytest[-]of")

_SKIP_DIRS = {".git", ".venv", "build", "install", "log", "__pycache__", ".pytest_cache"}


def _tracked_files() -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True, timeout=60
        ).stdout
    except (OSError, subprocess.CalledProcessError):  # an sdist or a copy without .git
        return [p for p in ROOT.rglob("*") if p.is_file() and not _SKIP_DIRS & set(p.relative_to(ROOT).parts)
                and not p.name.endswith(".egg-info")]
    return [ROOT / name for name in out.decode().split("\0") if name]


def machine_paths(files: list[Path]) -> list[str]:
    """``file:line: match`` for every machine path in ``files``."""
    hits = []
    for path in files:
        if not path.is_file():  # deleted in the working tree, not yet committed
            continue
        data = path.read_bytes()
        for m in MACHINE_PATH.finditer(data):
            line = data.count(b"\n", 0, m.start()) + 1
            hits.append(f"{path.relative_to(ROOT)}:{line}: {m.group().decode(errors='replace')}")
    return hits


def test_no_machine_paths_in_tracked_files() -> None:
    files = _tracked_files()
    assert len(files) > 50, files  # the listing itself worked
    hits = machine_paths(files)
    assert not hits, "machine paths in the repository:\n" + "\n".join(hits)


@pytest.mark.parametrize(
    "text",
    # written in two pieces, so that this file does not hold what it looks for
    [b"# /wo" b"rk/main/config/gains.yaml", b"see /ro" b"ot/.cache/x", b"/ho" b"me/alice/ros2_ws/src",
     b"/tmp/pyt" b"est-of-root/pytest-3/test_x0/bag"],
)
def test_the_grep_finds_a_machine_path(tmp_path: Path, text: bytes) -> None:
    """The check can fail: each kind of path planted in a file is found."""
    planted = ROOT / "test" / f".planted_{tmp_path.name}.txt"  # under ROOT for relative_to()
    try:
        planted.write_bytes(b"ok line\n" + text + b"\n")
        (hit,) = machine_paths([planted])
        assert hit.startswith(f"test/{planted.name}:2: /")
    finally:
        planted.unlink(missing_ok=True)


@pytest.mark.parametrize("text", [b"~/ros2_ws/src", b"/tmp/run", b"/opt/ros/jazzy", b"https://x.org/work/a"])
def test_ordinary_paths_are_not_flagged(tmp_path: Path, text: bytes) -> None:
    planted = ROOT / "test" / f".planted_{tmp_path.name}.txt"
    try:
        planted.write_bytes(text + b"\n")
        assert machine_paths([planted]) == []
    finally:
        planted.unlink(missing_ok=True)


def private_imports(package: Path) -> list[str]:
    """``file:line: module.name`` for every private name imported from another cartpole_ros module.

    ros/nodes/ is exempt (its modules share the node framework's internals, issue 12).
    """
    import ast

    hits = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package.parent)
        if rel.parts[1:3] == ("ros", "nodes"):
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cartpole_ros"):
                for alias in node.names:
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        hits.append(f"{rel}:{node.lineno}: {node.module}.{alias.name}")
    return hits


def test_no_module_imports_a_private_name_of_another() -> None:
    hits = private_imports(ROOT / "cartpole_ros")
    assert not hits, "private names imported across modules (make them public or move them):\n" + "\n".join(hits)


def test_the_private_import_check_can_fail(tmp_path: Path) -> None:
    pkg = tmp_path / "cartpole_ros"
    (pkg / "ros" / "nodes").mkdir(parents=True)
    (pkg / "a.py").write_text("from cartpole_ros.b import _hidden, public\n")
    (pkg / "ros" / "nodes" / "n.py").write_text("from cartpole_ros.ros.nodes.common import _ok_here\n")
    assert private_imports(pkg) == ["cartpole_ros/a.py:1: cartpole_ros.b._hidden"]


def test_the_node_framework_is_split_by_concern() -> None:
    """nodes/common.py is only the node modules' one import line (issue 12: it had grown to a
    framework of 1144 lines); the framework lives in params/base/spin/lifetime/usage/main."""
    common = ROOT / "cartpole_ros" / "ros" / "nodes" / "common.py"
    lines = len(common.read_text().splitlines()) if common.exists() else 0
    assert lines < 250, f"{common.relative_to(ROOT)} has {lines} lines (keep it under 250: add a module instead)"
    tree = __import__("ast").parse(common.read_text()) if common.exists() else None
    defined = [n.name for n in (tree.body if tree else []) if hasattr(n, "name")]
    assert not defined, f"nodes/common.py defines {defined}: it only re-exports"
