"""Packaging: colcon (ament_python) install, the venv's ament layout, and `ros2 run` resolution.

The ros2 CLI is not installable here, so ``ros2_run_resolve`` below re-implements the part of
``ros2 run PKG EXE`` that matters: the first AMENT_PREFIX_PATH entry holding the ament index
marker of PKG wins, and the executable must be PREFIX/lib/PKG/EXE.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import shutil
import stat
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from cartpole_ros.cli import main as cli_main

REPO = Path(__file__).resolve().parent.parent
PKG = "cartpole_ros"
NODES = ("plant_node", "observer_node", "controller_node")
EXECUTABLES = NODES + ("cartpole",)
MARKER = Path("share", "ament_index", "resource_index", "packages", PKG)
# What colcon's AmentPythonBuildTask and PythonBuildTask need from the source tree.
PACKAGE_SOURCES = ("package.xml", "setup.py", "setup.cfg", "resource", PKG, "config")

ROS_WHEEL = re.compile(r"^(ros[-_]|rclpy$|rcl$|rcl[-_]|rmw|rosidl|ament[-_])", re.IGNORECASE)
ROS_MESSAGE_PACKAGES = {
    "std_msgs", "sensor_msgs", "geometry_msgs", "std_srvs", "diagnostic_msgs",
    "rosgraph_msgs", "builtin_interfaces", "rcl_interfaces", "rcutils",
}


# ----------------------------------------------------------------------------- helpers


def ros2_run_resolve(pkg: str, exe: str, ament_prefix_path: str) -> Path | None:
    """Where ``ros2 run PKG EXE`` would find EXE, or None (what ros2 reports as an error)."""
    for prefix in ament_prefix_path.split(os.pathsep):
        if not prefix:
            continue
        if (Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file():
            candidate = Path(prefix) / "lib" / pkg / exe
            if candidate.is_file() and os.access(candidate, os.X_OK):
                return candidate
            return None  # the package's prefix is the first one found; ros2 looks no further
    return None


def _child_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.update(extra)
    return env


def _setup_py_call() -> ast.Call:
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "setup":
            return node
    raise AssertionError("setup.py has no setup(...) call")


def _setup_kwarg(name: str):
    for keyword in _setup_py_call().keywords:
        if keyword.arg == name:
            return ast.literal_eval(keyword.value)
    raise AssertionError(f"setup.py's setup() has no literal {name}=")


def _source_files(root: Path) -> list[Path]:
    """Files of the package sources under ROOT: tracked + untracked-but-not-ignored (git), else a walk."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", "--", *PACKAGE_SOURCES],
            cwd=root, capture_output=True, check=True, timeout=60,
        ).stdout
        files = [Path(p) for p in out.decode().split("\0") if p]
    except (OSError, subprocess.SubprocessError):
        files = []
        for name in PACKAGE_SOURCES:
            path = root / name
            if path.is_file():
                files.append(Path(name))
            elif path.is_dir():
                files.extend(p.relative_to(root) for p in path.rglob("*") if p.is_file())
    return [f for f in files if (root / f).is_file() and "__pycache__" not in f.parts]


def _assert_layout(prefix: Path, expected_configs: set[str], source: Path = REPO) -> None:
    marker = prefix / MARKER
    assert marker.is_file(), f"ament index marker missing: {marker}"
    manifest = prefix / "share" / PKG / "package.xml"
    assert manifest.is_file(), f"{manifest} missing"
    assert ET.parse(manifest).getroot().findtext("name") == PKG
    config_dir = prefix / "share" / PKG / "config"
    installed = {p.name for p in config_dir.glob("*.yaml")}
    assert installed == expected_configs, f"{config_dir}: {sorted(installed)} != {sorted(expected_configs)}"
    for name in expected_configs:
        assert (config_dir / name).read_bytes() == (source / "config" / name).read_bytes()
    # the rig profiles (`cartpole design --rig quanser_ip02` finds them in the share directory)
    rigs = {p.name for p in (source / "config" / "rigs").glob("*.yaml")}
    assert {"paper_table1.yaml", "quanser_ip02.yaml"} <= rigs or source != REPO
    installed_rigs = {p.name for p in (config_dir / "rigs").glob("*.yaml")}
    assert installed_rigs == rigs, f"{config_dir / 'rigs'}: {sorted(installed_rigs)} != {sorted(rigs)}"
    for name in rigs:
        assert (config_dir / "rigs" / name).read_bytes() == (source / "config" / "rigs" / name).read_bytes()
    for exe in NODES:
        path = prefix / "lib" / PKG / exe
        assert path.is_file(), f"{path} missing"
        assert os.access(path, os.X_OK), f"{path} is not executable"
        assert path.read_bytes().startswith(b"#!"), f"{path} has no shebang"


def _repo_configs() -> set[str]:
    return {p.name for p in (REPO / "config").glob("*.yaml")}


# ----------------------------------------------------------------------------- static checks


def test_package_xml():
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.tag == "package"
    assert root.get("format") == "3"
    assert root.findtext("name") == PKG
    assert root.findtext("version") == "0.1.0"
    assert root.findtext("license") == "Apache-2.0"
    assert (root.findtext("description") or "").strip()
    assert root.find("maintainer") is not None and root.find("maintainer").get("email")
    assert root.findtext("export/build_type") == "ament_python"
    exec_depends = {e.text for e in root.findall("exec_depend")}
    for dep in ("rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "std_srvs", "diagnostic_msgs",
                "rosgraph_msgs", "builtin_interfaces", "python3-numpy", "python3-scipy",
                "python3-yaml", "python3-matplotlib"):
        assert dep in exec_depends, f"package.xml lacks <exec_depend>{dep}</exec_depend>"
    assert "python3-pytest" in {e.text for e in root.findall("test_depend")}


def test_setup_py_declares_no_ros_wheel():
    requires = _setup_kwarg("install_requires")
    names = {re.split(r"[<>=!~;\[ ]", r, maxsplit=1)[0].strip().lower() for r in requires}
    assert {"numpy", "scipy", "control", "rosbags", "pyyaml", "matplotlib"} <= names
    ros = sorted(n for n in names if ROS_WHEEL.match(n) or n.replace("-", "_") in ROS_MESSAGE_PACKAGES)
    assert not ros, f"setup.py install_requires names ROS wheels {ros}: colcon users get them from the distro"


def test_console_scripts_match_ament_env():
    from cartpole_ros.core import ament_env

    scripts = _setup_kwarg("entry_points")["console_scripts"]
    declared = {}
    for line in scripts:
        name, _, target = line.partition("=")
        declared[name.strip()] = target.strip()
    assert declared == ament_env.ENTRY_POINTS
    assert set(declared) == set(EXECUTABLES)


def test_setup_cfg_puts_scripts_under_lib_pkg():
    import configparser

    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    assert cfg.get("develop", "script_dir") == f"$base/lib/{PKG}"
    assert cfg.get("install", "install_scripts") == f"$base/lib/{PKG}"


def test_requirements_exact_pins_without_self():
    lines = [l.strip() for l in (REPO / "requirements.txt").read_text().splitlines()]
    reqs = [l for l in lines if l and not l.startswith("#")]
    assert reqs, "requirements.txt is empty"
    bad = [l for l in reqs if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*==[A-Za-z0-9.+!_-]+", l)]
    assert not bad, f"requirements.txt lines that are not exact name==version pins: {bad}"
    names = {l.split("==")[0].lower().replace("-", "_") for l in reqs}
    assert PKG not in names, "requirements.txt must not pin cartpole_ros itself"
    assert {"colcon_core", "colcon_ros", "pytest"} <= names


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


def test_requirements_are_installable_and_match_the_venv():
    """Each pin is what this interpreter has, and none ships inside another wheel (pip can't fetch those)."""
    import importlib.metadata as md

    pins = {}
    for line in (REPO / "requirements.txt").read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            pins[_norm(name)] = version
    installed = {}
    embedded = {}
    for dist in md.distributions():
        installed.setdefault(_norm(dist.metadata["Name"]), dist.version)
        own = Path(getattr(dist, "_path", "")).name
        for f in dist.files or []:
            top = f.parts[0] if f.parts else ""
            if top.endswith((".egg-info", ".dist-info")) and top != own:
                embedded[_norm(top.split("-")[0])] = dist.metadata["Name"]
    inside = {n: embedded[n] for n in pins if n in embedded}
    assert not inside, f"requirements.txt pins distributions that ship inside another wheel: {inside}"
    wrong = {n: (v, installed.get(n)) for n, v in pins.items() if installed.get(n) != v}
    assert not wrong, f"requirements.txt pin != installed version (pin, installed): {wrong}"


def test_readme_opens_with_make_demo_and_make_test():
    text = (REPO / "README.md").read_text()
    lines = [l for l in text.splitlines() if l.strip()]
    assert lines[0].startswith("# "), "README.md must start with a title"
    first_commands = [l for l in lines[1:] if "make " in l][:2]
    assert "make demo" in first_commands[0] and "make test" in first_commands[1], first_commands


# ----------------------------------------------------------------------------- the resolver itself


def test_resolver_semantics(tmp_path):
    empty, first, second = (tmp_path / n for n in ("empty", "first", "second"))
    for prefix in (first, second):
        (prefix / MARKER).parent.mkdir(parents=True)
        (prefix / MARKER).write_text("")
        (prefix / "lib" / PKG).mkdir(parents=True)
    empty.mkdir()
    exe = second / "lib" / PKG / "plant_node"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    path = os.pathsep.join(map(str, (empty, second, first)))
    assert ros2_run_resolve(PKG, "plant_node", path) == exe
    # the first prefix with the marker wins even when it lacks the executable
    path = os.pathsep.join(map(str, (empty, first, second)))
    assert ros2_run_resolve(PKG, "plant_node", path) is None
    exe.chmod(0o644)
    assert ros2_run_resolve(PKG, "plant_node", str(second)) is None
    assert ros2_run_resolve(PKG, "plant_node", str(empty)) is None


# ----------------------------------------------------------------------------- colcon build


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        found = shutil.which("colcon")
        assert found, f"colcon not found next to {sys.executable} nor on PATH (make setup installs it)"
        colcon = Path(found)
    tmp = tmp_path_factory.mktemp("colcon")
    src = tmp / "src" / PKG
    for rel in _source_files(REPO):
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, src / rel)
    cmd = [
        str(colcon), "--log-base", str(tmp / "log"), "build",
        "--base-paths", str(tmp / "src"),
        "--build-base", str(tmp / "build"),
        "--install-base", str(tmp / "install"),
        "--merge-install",
        "--event-handlers", "console_direct+",
    ]
    env = _child_env(COLCON_HOME=str(tmp / "colcon_home"))
    env.pop("AMENT_PREFIX_PATH", None)
    env.pop("COLCON_PREFIX_PATH", None)
    proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=600)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"colcon build failed ({proc.returncode}):\n{output[-6000:]}"
    assert "Finished <<< cartpole_ros" in output, output[-3000:]
    # colcon-ros installs the marker / package.xml itself, with this warning, when setup.py forgets
    assert "doesn't explicitly install" not in output, output[-3000:]
    return tmp / "install"


@pytest.mark.slow
def test_colcon_build_installs_ament_layout(colcon_install):
    src = colcon_install.parent / "src" / PKG
    _assert_layout(colcon_install, {p.name for p in (src / "config").glob("*.yaml")}, source=src)


@pytest.mark.slow
def test_colcon_install_has_every_module(colcon_install):
    site = colcon_install / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    installed = {p.relative_to(site).as_posix() for p in (site / PKG).rglob("*.py")}
    src = colcon_install.parent / "src" / PKG  # the snapshot colcon built (others edit REPO meanwhile)
    source = {p.relative_to(src).as_posix() for p in (src / PKG).rglob("*.py")
              if "__pycache__" not in p.parts}
    missing = sorted(source - installed)
    assert not missing, (
        f"colcon install lacks {missing}: every directory of {PKG}/ with modules needs an __init__.py "
        "(setup.py uses find_packages)"
    )


@pytest.mark.slow
def test_ros2_run_resolves_in_colcon_install(colcon_install):
    path = os.pathsep.join([str(colcon_install), sys.prefix])
    for exe in NODES:
        assert ros2_run_resolve(PKG, exe, path) == colcon_install / "lib" / PKG / exe


@pytest.mark.slow
def test_colcon_installed_cartpole_runs(colcon_install):
    site = colcon_install / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    env = _child_env(PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(colcon_install))
    proc = subprocess.run([str(colcon_install / "lib" / PKG / "cartpole"), "--help"], env=env,
                          capture_output=True, text=True, timeout=120, cwd=colcon_install)
    assert proc.returncode == 0, proc.stderr
    assert "usage: cartpole" in proc.stdout
    # it ran the installed copy, and share_dir() finds the installed share directory
    code = "from cartpole_ros.core import ament_env as a; print(a.__file__); print(a.share_dir())"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=120, cwd=colcon_install)
    assert proc.returncode == 0, proc.stderr
    module_file, share = proc.stdout.split()
    assert Path(module_file).is_relative_to(site)
    assert Path(share) == colcon_install / "share" / PKG
    # a rig profile by name is found in the installed share directory, not in the checkout
    code = "from cartpole_ros.core.rigs import resolve_rig; print(resolve_rig('quanser_ip02').path)"
    proc = subprocess.run([sys.executable, "-c", code], env={**env, "CARTPOLE_RIGS": str(colcon_install / "none")},
                          capture_output=True, text=True, timeout=120, cwd=colcon_install)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()) == colcon_install / "share" / PKG / "config" / "rigs" / "quanser_ip02.yaml"


# ----------------------------------------------------------------------------- ament_env (venv prefix)


def _run_ament_env(prefix: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cartpole_ros.core.ament_env", "--prefix", str(prefix), *args],
        env=_child_env(PYTHONPATH=str(REPO)), capture_output=True, text=True, timeout=120, cwd=REPO,
    )


@pytest.mark.parametrize("copy", [False, True], ids=["symlink", "copy"])
def test_ament_env_creates_layout(tmp_path, copy):
    prefix = tmp_path / "prefix"
    extra = ("--copy",) if copy else ()
    first = _run_ament_env(prefix, *extra)
    assert first.returncode == 0, first.stderr
    assert "updated" in first.stdout
    _assert_layout(prefix, _repo_configs())
    for exe in EXECUTABLES:
        path = prefix / "lib" / PKG / exe
        text = path.read_text()
        assert text.startswith("#!"), path
        assert stat.S_IMODE(path.stat().st_mode) & 0o111 == 0o111, path
        compile(text, str(path), "exec")
        module = ament_target(exe).split(":")[0]
        assert f"from {module} import main" in text
    shebang = (prefix / "lib" / PKG / "cartpole").read_text().splitlines()[0]
    assert shebang == f"#!{os.path.abspath(sys.executable)}" or shebang == "#!/bin/sh"
    if copy:
        assert not (prefix / "share" / PKG / "package.xml").is_symlink()
    else:
        assert (prefix / "share" / PKG / "package.xml").resolve() == (REPO / "package.xml").resolve()

    again = _run_ament_env(prefix, *extra)
    assert again.returncode == 0, again.stderr
    assert "already up to date" in again.stdout, again.stdout

    proc = subprocess.run([str(prefix / "lib" / PKG / "cartpole"), "--help"], env=_child_env(),
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "usage: cartpole" in proc.stdout

    path = os.pathsep.join([str(tmp_path / "nothing"), str(prefix)])
    for exe in NODES:
        assert ros2_run_resolve(PKG, exe, path) == prefix / "lib" / PKG / exe


def ament_target(exe: str) -> str:
    from cartpole_ros.core import ament_env

    return ament_env.ENTRY_POINTS[exe]


def _fake_source(root: Path, with_config: bool = True) -> Path:
    """A minimal cartpole_ros source tree (package.xml, config/, the package's ament_env) at ROOT."""
    (root / PKG / "core").mkdir(parents=True)
    for name in ("__init__.py", "core/__init__.py", "core/ament_env.py", "core/errors.py"):
        shutil.copy2(REPO / PKG / name, root / PKG / name)
    shutil.copy2(REPO / "package.xml", root / "package.xml")
    if with_config:
        (root / "config").mkdir()
        (root / "config" / "one.yaml").write_text("a: 1\n")
        (root / "config" / "two.yaml").write_text("b: 2\n")
    return root


def test_ament_env_switches_between_copy_and_symlink(tmp_path):
    from cartpole_ros.core import ament_env

    src = _fake_source(tmp_path / "src")
    prefix = tmp_path / "p"
    config = prefix / "share" / PKG / "config"
    ament_env.install(prefix, source=src, copy=True)
    assert config.is_dir() and not config.is_symlink()
    assert {p.name for p in config.iterdir()} == {"one.yaml", "two.yaml"}
    (src / "config" / "two.yaml").unlink()  # a copy follows the source on the next run
    (src / "config" / "three.yaml").write_text("c: 3\n")
    assert ament_env.install(prefix, source=src, copy=True)
    assert {p.name for p in config.iterdir()} == {"one.yaml", "three.yaml"}
    assert ament_env.install(prefix, source=src, copy=True) == []
    ament_env.install(prefix, source=src)
    assert config.is_symlink() and config.resolve() == (src / "config").resolve()
    assert {p.name for p in (src / "config").iterdir()} == {"one.yaml", "three.yaml"}  # source untouched
    assert ament_env.install(prefix, source=src) == []
    ament_env.install(prefix, source=src, copy=True)  # and back: replaces the link, not the source
    assert config.is_dir() and not config.is_symlink()
    assert (src / "config" / "one.yaml").is_file()


def test_ament_env_long_interpreter_path_uses_sh_trampoline(tmp_path):
    from cartpole_ros.core import ament_env

    long_dir = tmp_path / ("d" * 60) / ("e" * 60) / "with space"
    long_dir.mkdir(parents=True)
    python = long_dir / "python"  # a stand-in interpreter at a path no shebang line can hold
    python.write_text(f'#!/bin/sh\nexec "{os.path.abspath(sys.executable)}" "$@"\n')
    python.chmod(0o755)
    prefix = tmp_path / "prefix"
    ament_env.install(prefix, python=str(python))
    script = prefix / "lib" / PKG / "cartpole"
    assert script.read_text().startswith("#!/bin/sh\n")
    proc = subprocess.run([str(script), "--help"], env=_child_env(), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "usage: cartpole" in proc.stdout


def test_ament_env_rejects_a_non_source_tree(tmp_path):
    proc = _run_ament_env(tmp_path / "p", "--source", str(tmp_path))
    assert proc.returncode == 2
    assert "package.xml" in proc.stderr


def test_venv_prefix_resolves_every_node():
    """`make setup` ran ament_env on the venv: ros2 run works with AMENT_PREFIX_PATH=$PWD/.venv."""
    prefix = Path(sys.prefix)
    assert (prefix / MARKER).is_file(), f"{prefix} has no ament layout: run `make setup`"
    for exe in NODES:
        assert ros2_run_resolve(PKG, exe, str(prefix)) == prefix / "lib" / PKG / exe
    _assert_layout(prefix, _repo_configs())


# ----------------------------------------------------------------------------- share_dir()


def _share_dir_in_child(ament_prefix_path: str | None, source: Path = REPO, sys_prefix: Path | None = None,
                        fails: bool = False) -> Path | str:
    """share_dir() in a child importing the package from SOURCE (``sys_prefix``: what sys.prefix says there)."""
    env = _child_env(PYTHONPATH=str(source))  # import the package from SOURCE
    env.pop("AMENT_PREFIX_PATH", None)
    if ament_prefix_path is not None:
        env["AMENT_PREFIX_PATH"] = ament_prefix_path
    code = ("import sys\n" + (f"sys.prefix = {str(sys_prefix)!r}\n" if sys_prefix is not None else "")
            + "from cartpole_ros.core.ament_env import share_dir\nprint(share_dir())")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=120, cwd="/")
    if fails:
        assert proc.returncode != 0
        return proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 0, proc.stderr
    return Path(proc.stdout.strip())


def test_share_dir_prefers_the_ament_index(tmp_path):
    prefix = tmp_path / "prefix"
    assert _run_ament_env(prefix).returncode == 0
    share = _share_dir_in_child(os.pathsep.join([str(tmp_path / "none"), str(prefix)]))
    assert share == prefix / "share" / PKG
    assert (share / "package.xml").is_file()


def test_share_dir_falls_back_to_the_source_tree(tmp_path):
    src = _fake_source(tmp_path / "src")
    assert _share_dir_in_child(None, src) == src
    assert _share_dir_in_child(str(tmp_path / "not_a_prefix"), src) == src
    # without config/ in the checkout: the interpreter's own prefix (sys.prefix), when it has the layout
    bare = _fake_source(tmp_path / "bare", with_config=False)
    prefix = tmp_path / "venv"
    (prefix / "share" / PKG).mkdir(parents=True)
    assert _share_dir_in_child(None, bare, sys_prefix=prefix) == prefix / "share" / PKG
    # and neither: one error line naming where it looked
    line = _share_dir_in_child(None, bare, sys_prefix=tmp_path / "empty", fails=True)
    assert "cannot find the share directory" in line and str(bare) in line and str(tmp_path / "empty") in line


# ----------------------------------------------------------------------------- the cartpole command's imports

_COMMANDS_LOADED = """
import json, sys
from cartpole_ros.cli import main as cli
{call}
print("LOADED " + json.dumps(sorted(m for m in sys.modules if m.startswith("cartpole_ros.cli.commands."))),
      file=sys.stderr)
"""


def _commands_loaded(call: str) -> tuple[subprocess.CompletedProcess, list[str]]:
    """Run ``call`` in a fresh interpreter; its result and the cartpole_ros.cli.commands modules loaded at the end."""
    proc = subprocess.run([sys.executable, "-c", _COMMANDS_LOADED.format(call=call)], cwd=REPO, env=_child_env(),
                          capture_output=True, text=True, timeout=300)
    lines = [line for line in proc.stderr.splitlines() if line.startswith("LOADED ")]
    assert lines, proc.stderr
    return proc, json.loads(lines[-1][len("LOADED "):])


def test_a_command_imports_its_own_module_only():
    """`cartpole design --json` imports cartpole_ros.cli.commands.design and no other command's module."""
    proc, loaded = _commands_loaded("code = cli.main(['design', '--json'])\nassert code == 0, code")
    assert proc.returncode == 0, proc.stderr
    assert "K" in json.loads(proc.stdout)
    assert loaded == ["cartpole_ros.cli.commands.design"], loaded
    # The check can fail: the parser of every command (what `cartpole` built before) loads all 16.
    proc, every = _commands_loaded("cli.build_parser()")
    assert proc.returncode == 0, proc.stderr
    assert every == sorted(cli_main.module_name(name) for name in cli_main.SUBCOMMANDS) and len(every) == 16, every


def _subparsers(parser: argparse.ArgumentParser) -> argparse._SubParsersAction:
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def test_the_help_table_is_each_commands_own_help():
    """main.COMMANDS (what `cartpole --help` lists without importing the commands) is, in order, the help
    line each command's module registers."""
    registered = [(a.dest, a.help) for a in _subparsers(cli_main.build_parser())._choices_actions]
    assert registered == list(cli_main.COMMANDS.items())


def test_the_one_command_parser_prints_what_the_full_parser_prints():
    """`cartpole --help` and `cartpole X --help` for every X: the same text from the parser that imports X only
    as from the parser of every command."""
    full = cli_main.build_parser()
    assert cli_main.command_parser(["design"]).format_help() == full.format_help()
    for name in cli_main.SUBCOMMANDS:
        one = _subparsers(cli_main.command_parser([name, "--help"])).choices[name]
        assert one.format_help() == _subparsers(full).choices[name].format_help(), name
