"""The package's layering (issue 24): one folder a layer, each importing only the layers below it.

``.importlinter`` is the contract (cli > tools > orchestration > ros > hardware > core; the core and
the hardware drivers import no ROS 2 library or message package), checked by ``lint-imports``, which
counts function-local imports too.  Beside it: no import cycle between two modules, and a fresh
interpreter that imports every core and hardware module has no rclpy loaded (the README's claim,
checked at run time as well as statically).  Each check is shown to fail on a planted defect.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def lint_imports(package_parent: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` with the repository's contract over the ``cartpole_ros`` found in ``package_parent``."""
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(package_parent), "HOME": str(package_parent)}
    return subprocess.run([str(LINT_IMPORTS), "--config", str(ROOT / ".importlinter"), "--no-cache"],
                          cwd=package_parent, env=env, capture_output=True, text=True, timeout=300)


def test_the_layer_contracts_are_kept() -> None:
    res = lint_imports(ROOT)
    assert res.returncode == 0 and "2 kept, 0 broken" in res.stdout, res.stdout + res.stderr


def test_lint_imports_sees_an_upward_and_a_ros_import_in_the_core(tmp_path: Path) -> None:
    """The check can fail: a copy of the package whose core imports the ROS shell (inside a function,
    where a reader would not see it) and rclpy breaks both contracts, each naming the module."""
    shutil.copytree(ROOT / "cartpole_ros", tmp_path / "cartpole_ros", ignore=shutil.ignore_patterns("__pycache__"))
    model = tmp_path / "cartpole_ros" / "core" / "model.py"
    model.write_text(model.read_text() + "\n\ndef _planted():\n    from cartpole_ros.ros import topics\n"
                     "    import rclpy\n    return topics, rclpy\n")
    res = lint_imports(tmp_path)
    assert res.returncode != 0 and "0 kept, 2 broken" in res.stdout, res.stdout + res.stderr
    assert "cartpole_ros.core.model -> cartpole_ros.ros.topics" in res.stdout
    assert "cartpole_ros.core is not allowed to import rclpy" in res.stdout


def import_cycles(package: str, path: Path) -> list[list[str]]:
    """Every set of modules of ``package`` (found in ``path``) that import each other in a circle
    (Tarjan's strongly connected components of grimp's import graph, function-local imports included)."""
    code = f"""
import sys
sys.path.insert(0, {str(path)!r})
import grimp
g = grimp.build_graph({package!r}, cache_dir=None)
index, low, stack, on, out = {{}}, {{}}, [], set(), []
def visit(v):
    index[v] = low[v] = len(index); stack.append(v); on.add(v)
    for w in g.find_modules_directly_imported_by(v):
        if w not in index:
            visit(w); low[v] = min(low[v], low[w])
        elif w in on:
            low[v] = min(low[v], index[w])
    if low[v] == index[v]:
        comp = []
        while True:
            w = stack.pop(); on.discard(w); comp.append(w)
            if w == v:
                break
        if len(comp) > 1:
            out.append(sorted(comp))
sys.setrecursionlimit(10000)
for m in sorted(g.modules):
    if m not in index:
        visit(m)
for comp in out:
    print(" ".join(comp))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    return [line.split() for line in res.stdout.splitlines() if line.strip()]


def test_no_import_cycles() -> None:
    cycles = import_cycles("cartpole_ros", ROOT)
    assert cycles == [], "modules that import each other in a circle:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_check_finds_a_cycle(tmp_path: Path) -> None:
    pkg = tmp_path / "planted"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from planted import b\n    return b\n")
    (pkg / "b.py").write_text("from planted import c\n")
    (pkg / "c.py").write_text("import planted.a\n")
    (pkg / "d.py").write_text("import planted.a\n")
    assert import_cycles("planted", tmp_path) == [["planted.a", "planted.b", "planted.c"]]


# README: the functional core imports no rclpy.  Checked in a fresh interpreter, where nothing
# else imported it, over every module of the core and of the hardware drivers.
_NO_ROS = """
import importlib, pkgutil, sys
import cartpole_ros.core, cartpole_ros.hardware
for pkg in (cartpole_ros.core, cartpole_ros.hardware):
    for info in pkgutil.iter_modules(pkg.__path__, pkg.__name__ + "."):
        importlib.import_module(info.name)
for name in EXTRA:
    importlib.import_module(name)
print(",".join(sorted(m for m in sys.modules if m.split(".")[0] in ("rclpy", "rosidl_runtime_py", "rcl_interfaces"))))
"""


def _ros_modules_loaded(extra: tuple[str, ...] = ()) -> str:
    code = _NO_ROS.replace("EXTRA", repr(extra))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120, cwd=ROOT)
    return out.stdout.strip()


def test_core_and_hardware_import_no_rclpy_at_run_time() -> None:
    assert _ros_modules_loaded() == ""
    # and the check can fail: a ROS module imports rclpy
    assert "rclpy" in _ros_modules_loaded(("cartpole_ros.ros.nodes.controller_node",))


MAX_MODULE_LINES = 500  # issue 24: no room too big to understand


def long_modules(package: Path, limit: int = MAX_MODULE_LINES) -> list[str]:
    """``path: N lines`` for every module of ``package`` longer than ``limit`` lines."""
    out = []
    for path in sorted(package.rglob("*.py")):
        n = len(path.read_text().splitlines())
        if n > limit:
            out.append(f"{path.relative_to(package.parent)}: {n} lines")
    return out


def test_no_product_module_over_500_lines(tmp_path: Path) -> None:
    assert long_modules(ROOT / "cartpole_ros") == []
    # the check can fail: a module one line over the limit is named
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "big.py").write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    (tmp_path / "pkg" / "ok.py").write_text("x = 1\n" * MAX_MODULE_LINES)
    assert long_modules(tmp_path / "pkg") == ["pkg/big.py: 501 lines"]
