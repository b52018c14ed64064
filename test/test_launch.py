"""The launcher's process handling, against stand-in nodes (no ROS, fast).

The same behaviour with the real three-node graph: test/test_graph_launch.py.
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from cartpole_ros.errors import CartpoleError
from cartpole_ros.launcher import (
    Launcher,
    ReferenceStep,
    check_params_file,
    default_params_path,
    format_param,
    parse_cpu_affinity,
    parse_nodes,
    parse_reference_step,
)

REPO = Path(__file__).resolve().parent.parent

STANDIN = textwrap.dedent(
    """
    import os, signal, subprocess, sys, time
    name, mode = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "ok")
    stop = []
    signal.signal(signal.SIGINT, lambda s, f: stop.append(s))
    if mode == "ignore":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if mode == "grandchild":
        g = subprocess.Popen([sys.executable, "-c", "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); time.sleep(60)"])
        print(f"grandchild {g.pid}", flush=True)
    print(f"out {name} pid {os.getpid()}", flush=True)
    print(f"err {name}", file=sys.stderr, flush=True)
    print(f"env {os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')} cpus {sorted(os.sched_getaffinity(0))}", flush=True)
    t = time.time()
    while not stop:
        time.sleep(0.01)
        if mode == "die" and time.time() - t > 0.4:
            print("dying", flush=True)
            sys.exit(3)
    print(f"bye {name}", flush=True)
    """
)


@pytest.fixture
def standin(tmp_path):
    path = tmp_path / "standin.py"
    path.write_text(STANDIN)
    return lambda name, mode="ok": [sys.executable, str(path), name, mode]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is as good as gone (its parent has not reaped it yet).
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (OSError, IndexError):
        return False


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _launcher(standin, modes: dict, **kw) -> tuple[Launcher, io.StringIO]:
    out = io.StringIO()
    kw.setdefault("grace", 1.0)
    launcher = Launcher(
        nodes=list(modes),
        commands={n: standin(n, m) for n, m in modes.items()},
        output=out,
        **kw,
    )
    return launcher, out


def test_prefixes_every_line_and_duration_exits_0(standin):
    launcher, out = _launcher(standin, {"plant": "ok", "observer": "ok", "controller": "ok"}, duration=1.0)
    t = time.monotonic()
    assert launcher.run() == 0
    assert time.monotonic() - t < 4.0
    text = out.getvalue()
    for name in ("plant", "observer", "controller"):
        assert f"[{name}_node] out {name} pid" in text
        assert f"[{name}_node] err {name}" in text  # stderr too
        assert f"[{name}_node] bye {name}" in text  # SIGINT reached it, it exited cleanly
        assert f"[launch] {name}_node stopped (status 0)" in text
    for line in text.splitlines():
        assert line.startswith(("[plant_node] ", "[observer_node] ", "[controller_node] ", "[launch] ")), line
    assert not any(_alive(pid) for pid in launcher.pids.values())


def test_dead_node_stops_the_rest_nonzero(standin):
    launcher, out = _launcher(standin, {"plant": "ok", "observer": "ok", "controller": "die"}, duration=20.0)
    t = time.monotonic()
    assert launcher.run() == 1
    assert time.monotonic() - t < 5.0
    text = out.getvalue()
    assert "[controller_node] dying" in text
    assert "controller_node exited with status 3; stopping the others" in text
    assert "[plant_node] bye plant" in text and "[observer_node] bye observer" in text
    assert launcher.failed == "controller_node exited with status 3"
    for pid in launcher.pids.values():
        assert not _alive(pid) and not _group_alive(pid)


def test_node_ignoring_sigint_is_killed_after_grace(standin):
    launcher, out = _launcher(standin, {"plant": "ok", "controller": "ignore"}, duration=0.5, grace=0.5)
    t = time.monotonic()
    assert launcher.run() == 1  # not a clean exit
    assert time.monotonic() - t < 6.0
    text = out.getvalue()
    assert "controller_node did not exit after SIGINT: sending SIGTERM" in text
    assert "controller_node did not exit after SIGTERM: sending SIGKILL" in text
    assert not any(_alive(pid) for pid in launcher.pids.values())


def test_grandchildren_are_cleaned_up(standin):
    launcher, out = _launcher(standin, {"plant": "grandchild"}, duration=0.8)
    assert launcher.run() == 0
    line = next(l for l in out.getvalue().splitlines() if "grandchild" in l)
    gpid = int(line.split()[-1])
    deadline = time.monotonic() + 3
    while _alive(gpid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(gpid)


def test_sigint_to_launcher_is_forwarded_exit_0(standin, tmp_path):
    """A launcher in its own process (as `cartpole launch` runs), SIGINTed like a Ctrl-C."""
    script = tmp_path / "run_launcher.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        from cartpole_ros.launcher import Launcher
        cmds = {{n: {standin('X')!r}[:-2] + [n, "ok"] for n in ("plant", "observer", "controller")}}
        sys.exit(Launcher(commands=cmds, grace=2.0).run())
    """))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO, start_new_session=True)
    try:
        pids, seen = [], []
        deadline = time.monotonic() + 20
        while len(pids) < 3 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            seen.append(line)
            if "out " in line and " pid " in line:
                pids.append(int(line.split()[-1]))
        assert len(pids) == 3, "".join(seen)
        os.kill(proc.pid, signal.SIGINT)
        rest, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = "".join(seen) + rest
    assert proc.returncode == 0, text
    assert "[launch] got SIGINT: stopping the nodes" in text
    for name in ("plant", "observer", "controller"):
        assert f"[{name}_node] bye {name}" in text
    assert not any(_alive(pid) for pid in pids)


def test_discovery_range_default_and_user_value_and_cpu_affinity(standin):
    env = {k: v for k, v in os.environ.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    launcher, out = _launcher(standin, {"plant": "ok"}, duration=0.5, env=env, cpu_affinity="0")
    assert launcher.run() == 0
    assert "[plant_node] env LOCALHOST cpus [0]" in out.getvalue()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    launcher, out = _launcher(standin, {"plant": "ok"}, duration=0.5, env=env, cpu_affinity=None)
    assert launcher.run() == 0
    all_cpus = sorted(os.sched_getaffinity(0))
    assert f"[plant_node] env OFF cpus {all_cpus}" in out.getvalue()
    launcher, out = _launcher(standin, {"plant": "ok"}, duration=0.5)  # default: one CPU, the lowest allowed
    assert launcher.run() == 0
    assert f"cpus [{all_cpus[0]}]" in out.getvalue()


def test_node_command_line(tmp_path):
    launcher = Launcher(lockstep=True, duration=5, node_params={"plant": {"initial_state": [0.0, 0.05, 0.0, 0.0], "noise_seed": 3}})
    params = str(default_params_path().resolve())
    plant = launcher.node_argv("plant")
    assert plant[:6] == [sys.executable, "-m", "cartpole_ros.nodes.plant_node", "--ros-args", "--params-file", params]
    assert plant[6:] == ["-p", "lockstep:=true", "-p", "duration_s:=5.0",
                         "-p", "initial_state:=[0.0,0.05,0.0,0.0]", "-p", "noise_seed:=3"]
    ctl = launcher.node_argv("controller")
    assert ctl[2] == "cartpole_ros.nodes.controller_node"
    assert ctl[6:] == ["-p", "lockstep:=true"]
    assert Launcher().node_argv("observer")[6:] == []


def test_parsers():
    assert parse_nodes(None) == ("plant", "observer", "controller")
    assert parse_nodes("controller,plant") == ("plant", "controller")
    assert parse_nodes("observer_node") == ("observer",)
    with pytest.raises(CartpoleError, match="unknown node 'driver'"):
        parse_nodes("plant,driver")
    assert parse_reference_step("0.5@3") == ReferenceStep(0.5, 3.0)
    assert parse_reference_step("-0.25@0") == ReferenceStep(-0.25, 0.0)
    for bad in ("0.5", "a@3", "0.5@-1", "nan@1"):
        with pytest.raises(CartpoleError):
            parse_reference_step(bad)
    assert parse_cpu_affinity(None) is None and parse_cpu_affinity("none") is None
    assert parse_cpu_affinity("0") == {0}
    assert parse_cpu_affinity("auto") == {min(os.sched_getaffinity(0))}
    with pytest.raises(CartpoleError):
        parse_cpu_affinity("999")
    with pytest.raises(CartpoleError):
        parse_cpu_affinity("1-0")
    assert format_param(True) == "true"
    assert format_param([0, 0.5]) == "[0,0.5]"
    assert format_param(float("nan")) == ".nan"


def test_bad_params_refused_before_anything_starts(tmp_path):
    with pytest.raises(CartpoleError, match="not found"):
        Launcher(params=tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant_node: [unclosed\n")
    with pytest.raises(CartpoleError, match="malformed YAML"):
        check_params_file(bad)
    bad.write_text("plant_node:\n  ros__parameters:\n    sensor_rate_hz: 500.0\n")
    with pytest.raises(CartpoleError, match="no parameters for observer_node"):
        check_params_file(bad)
    assert check_params_file(bad, ["plant"]) == bad.resolve()  # a subset needs only its sections
    # Gains the nodes would refuse are refused here too: an unstable K.
    text = default_params_path().read_text().replace("K: [-3.8", "K: [3.8")
    bad.write_text(text)
    with pytest.raises(CartpoleError, match="unstable"):
        check_params_file(bad)


def test_cli_bad_params_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("- just\n- a list\n")
    proc = subprocess.run([sys.executable, "-m", "cartpole_ros.cli", "launch", "--params", str(bad), "--duration", "1"],
                          capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "bad.yaml" in proc.stderr and "launch: error" in proc.stderr
