"""The launcher as a supervisor (issue 9), with real processes, judged from outside.

* kill -9 of the launcher: every node gone 0.5 s later (by PID), the plant's last words 0 V;
* a stdout pipe nobody reads for a whole run (5 s; the soak 30 s): the pendulum stays up (read
  from the bag with rosbags) and the run's log files hold every line (checked against rcl's own
  log files of the nodes);
* kill -9 of the recorder, and a recorder on a 2 MiB tmpfs: the loop runs to --duration, one
  line says what stopped, exit status 1, the bag is recoverable;
* --respawn controller,observer: kill -9 of each, the pendulum held again (from the bag), the
  run ends normally; the time from the death to "held again" is printed (docs/reliability.md);
* SIGINT stops of launched graphs at random moments (start-up included): no traceback (make
  test: one stop; the soak: CARTPOLE_SIGINT_RUNS, default 5; 50 for the issue's figure);
* each node's --help: exit 0, usage printed, no node made; an unknown argument: exit 2.

Tiers (issue 24): ``make test`` runs one short real-time run of each property; ``make soak`` the
30 s unread pipe and the repeated SIGINT stops.  Each real-time test says what load beside it it
was sized for.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from rosgraph import HELD_UP_RAD, PYTHON, REPO, ros_env, stop, unique_domain_id, wait_until
from test_graph_common import pids_gone

pytestmark = pytest.mark.slow

CARTPOLE = [PYTHON, "-m", "cartpole_ros.cli.main"]
STARTED = re.compile(r"\[launch\] (?:started|standby) (\S+) \(pid (\d+)\)")
LOOP_CLOSED = "first valid command: state released"
BAD_OUTPUT = ("Traceback", "FATAL", "context is invalid", "Exception in")


class Output:
    """Every line of a process's stdout, read in a thread (or not read at all, see start_reading)."""

    def __init__(self, proc: subprocess.Popen, read: bool = True):
        self.proc = proc
        self.lines: list[str] = []
        self._thread: threading.Thread | None = None
        if read:
            self.start_reading()

    def start_reading(self) -> None:
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def has(self, text: str) -> bool:
        return any(text in line for line in list(self.lines))

    def text(self) -> str:
        return "\n".join(self.lines)

    def join(self, timeout: float = 30.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def pids(self) -> dict[str, list[int]]:
        return pids_in(self.lines)


def pids_in(lines) -> dict[str, list[int]]:
    """{process name: [pids]} from the launcher's "started"/"standby" lines."""
    out: dict[str, list[int]] = {}
    for m in (STARTED.search(line) for line in list(lines)):
        if m:
            out.setdefault(m[1], []).append(int(m[2]))
    return out


def launch(args, env, **kw) -> subprocess.Popen:
    return subprocess.Popen([*CARTPOLE, "launch", *args], env=env, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True, **kw)


def theta_series(bag: Path, topic: str = "/cartpole/true_state") -> list[tuple[float, float, tuple]]:
    """(stamp s, θ rad, full state) of /cartpole/true_state, read with rosbags (not our reader)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:  # (messages(connections=[]) would be every message)
            return out
        for conn, _t, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            out.append((stamp, float(msg.position[1]), (*msg.position, *msg.velocity)))
    return out


def header_stamps(bag: Path, topic: str) -> list[float]:
    """The header stamps (s, as theta_series makes them) of ``topic``'s messages, read with rosbags."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        stamps = [store.deserialize_cdr(raw, conn.msgtype).header.stamp
                  for conn, _t, raw in (reader.messages(connections=conns) if conns else ())]
    return [st.sec + 1e-9 * st.nanosec for st in stamps]


def log_dir_of(out: Output) -> Path:
    line = next(line for line in out.lines if line.startswith("[launch] logs: "))
    return Path(line.removeprefix("[launch] logs: ").strip())


# --------------------------------------------------------------------------- --help


NODES = ("plant_node", "observer_node", "controller_node")


@pytest.mark.parametrize("node", NODES)
def test_node_help_exits_0_without_a_node(node, tmp_path):
    env = ros_env(unique_domain_id())
    t = time.monotonic()
    res = subprocess.run([PYTHON, "-m", f"cartpole_ros.ros.nodes.{node}", "--help"], env=env, cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    took = time.monotonic() - t
    print(f"{node} --help: exit {res.returncode} in {took:.2f} s (machine shared, loaded)")
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f"usage: {node} [-h] [--ros-args")
    assert "--params-file FILE" in res.stdout and "parameters:" in res.stdout
    # every declared parameter is listed with its unit-bearing description
    from importlib import import_module

    from cartpole_ros.ros.nodes.common import parameter_specs

    module = import_module(f"cartpole_ros.ros.nodes.{node}")
    cls = next(v for v in vars(module).values() if isinstance(v, type) and getattr(v, "NODE_NAME", "") == node)
    for spec in parameter_specs(cls):
        assert f"  {spec.name} (" in res.stdout, spec.name
    assert "Traceback" not in res.stderr
    # -h too; and rcl never ran: it would have written its log file into ROS_LOG_DIR
    logs = tmp_path / "ros_log"
    logs.mkdir()
    res = subprocess.run([PYTHON, "-m", f"cartpole_ros.ros.nodes.{node}", "-h"], env={**env, "ROS_LOG_DIR": str(logs)},
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stdout.startswith("usage:"), res.stderr
    assert list(logs.iterdir()) == []


def test_node_help_next_to_a_running_graph_makes_no_node(tmp_path):
    """The original symptom: `plant_node --help` beside a running loop became a second /plant_node.
    An outside graph watcher (its own process) lists the node names while --help runs."""
    env = ros_env(unique_domain_id())
    watcher = subprocess.Popen([PYTHON, "-c", textwrap.dedent("""
        import sys, time, rclpy
        rclpy.init()
        n = rclpy.create_node("help_watcher")
        seen = set()
        print("ready", flush=True)
        t = time.monotonic()
        while time.monotonic() - t < float(sys.argv[1]) and "control_node" not in seen:
            seen.update(name for name, ns in n.get_node_names_and_namespaces())
            time.sleep(0.01)
        print("seen", sorted(seen - {"help_watcher"}), flush=True)
    """), "90"], env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    try:
        assert watcher.stdout.readline().strip() == "ready"
        for node in NODES:
            res = subprocess.run([PYTHON, "-m", f"cartpole_ros.ros.nodes.{node}", "--help"], env=env, cwd=REPO,
                                 capture_output=True, text=True, timeout=60)
            assert res.returncode == 0
        # a control: a node that is made is seen by the same watcher
        ctl = subprocess.Popen([PYTHON, "-c", "import rclpy, time; rclpy.init(); n = rclpy.create_node('control_node'); "
                                "time.sleep(30)"], env=env, cwd=REPO, start_new_session=True)
        try:
            out, _ = watcher.communicate(timeout=120)  # ends once it has seen the control node
        finally:
            stop(ctl)
    finally:
        stop(watcher)
    seen = out.strip().splitlines()[-1]
    print(seen)
    assert "control_node" in seen  # the watcher does see nodes
    for node in NODES:
        assert node not in seen


def test_node_unknown_argument_exit_2():
    res = subprocess.run([PYTHON, "-m", "cartpole_ros.ros.nodes.controller_node", "bogus", "--ros-args", "-p", "x:=1"],
                         env=ros_env(unique_domain_id()), cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "controller_node: error: unrecognized argument(s): bogus (parameters go after --ros-args: "
        "-p NAME:=VALUE, --params-file FILE; see --help)"]


# --------------------------------------------------------------------------- no orphans


# An outside listener of the applied-voltage readback (plain rclpy, its own process): one line
# "<stamp ns> <volts>" per message, until SIGINT.
READBACK_WATCHER = textwrap.dedent(
    """
    import signal, sys, rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_readback_watch", start_parameter_services=False, enable_rosout=False)
    def got(m):
        print(m.header.stamp.sec * 1000000000 + m.header.stamp.nanosec, m.effort[0], flush=True)
    node.create_subscription(JointState, "/cartpole/applied_voltage", got,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    stop = []
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    while not stop:
        rclpy.spin_once(node, timeout_sec=0.05)
    print("end", flush=True)
    """
)


def test_kill9_of_the_launcher_leaves_no_node(tmp_path):
    """Load: passed beside two CPU-bound processes (and other tests: load average ~10), the nodes gone 0.07 s
    after the kill."""
    env = ros_env(unique_domain_id(), ROS_LOG_DIR=str(tmp_path / "logs"))
    proc = launch(["--duration", "60"], env)
    out = Output(proc)
    watcher = subprocess.Popen([PYTHON, "-c", READBACK_WATCHER], env=env, cwd=REPO, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True)
    readback = Output(watcher)

    def voltages() -> list[float]:
        return [float(line.split()[1]) for line in list(readback.lines) if len(line.split()) == 2]

    pids: list[int] = []
    try:
        wait_until(lambda: out.has(LOOP_CLOSED), 60, what="the loop to close")
        # the closed loop running and applying voltage, seen from outside on the readback topic:
        # 1000 non-zero applied voltages (2 s at 500 Hz; the nodes' start-up is over)
        wait_until(lambda: sum(v != 0.0 for v in voltages()) >= 1000, 60, what="1000 non-zero applied voltages")
        pids = [p for ps in out.pids().values() for p in ps]
        assert len(pids) == 3, out.text()
        os.kill(proc.pid, signal.SIGKILL)
        killed = time.monotonic()
        first_gone = None
        while time.monotonic() - killed < 0.5:
            if not pids_gone(pids) and first_gone is None:
                first_gone = time.monotonic() - killed
            time.sleep(0.005)
        left = pids_gone(pids)
    finally:
        proc.wait()
        for pid in pids:  # the test ends what it started, whatever happened
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        stop(watcher)  # after the nodes: it has heard whatever the plant said last
        readback.join()
    print(f"kill -9 of the launcher: all {len(pids)} nodes gone after {first_gone} s; left at 0.5 s: {left}")
    assert left == []
    assert readback.lines[-1:] == ["end"], readback.text()[-2000:]
    heard = voltages()
    print(f"applied-voltage readback heard from outside: {len(heard)} messages, last 3 {heard[-3:]}")
    assert heard[-1] == 0.0, heard[-10:]  # the plant's last applied voltage, from its own readback
    logs = log_dir_of(out)
    plant_pid = out.pids()["plant_node"][0]
    # the plant's last words, written after the launcher (and its pipe) was gone: in rcl's own log
    # file of the plant (and, usually, in plant_node.log, where its redirected console output goes)
    plant_log = "".join(f.read_text() for f in logs.glob(f"python_{plant_pid}_*.log"))
    assert re.search(r"\[plant_node\]: stopping: 0 V applied \(was [-+]\d", plant_log), plant_log[-2000:]
    for name in ("plant_node", "observer_node", "controller_node"):
        text = (logs / f"{name}.log").read_text()
        assert not any(bad in text for bad in BAD_OUTPUT), text[-2000:]


# --------------------------------------------------------------------------- logs that cannot block


@pytest.mark.parametrize("seconds", [pytest.param(5, id="5s"), pytest.param(30, id="30s", marks=pytest.mark.soak)])
def test_unread_stdout_pipe_does_not_stall_the_loop(tmp_path, seconds):
    """A whole run (make test 5 s, the soak 30 s) with nobody reading the launcher's stdout, the plant
    logging ~22 kB/s (debug level: rcl's "Calling timer" per sample): a 64 KiB pipe is full after ~3 s.
    Load: passed beside two CPU-bound processes (load average ~10): 2514 samples over the 5 s, the largest gap
    4 ms, 2658 console lines not shown."""
    bag = tmp_path / "bag"
    logs = tmp_path / "logs"
    script = tmp_path / "run.py"
    # graph_check=False: the domain is this test's own (nothing to find), and the check's discovery wait
    # (3.5 s) is test_second_graph_refused_and_a_namespace_beside_it's matter, not this test's.
    script.write_text(textwrap.dedent(f"""
        import sys
        from cartpole_ros.orchestration.launch import Launcher
        sys.exit(Launcher(duration={seconds}, record={str(bag)!r}, log_dir={str(logs)!r}, graph_check=False,
                          ros_args={{"plant": ["--log-level", "debug"]}}).run())
    """))
    env = ros_env(unique_domain_id())
    proc = subprocess.Popen([PYTHON, str(script)], env=env, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and not (bag / "params.yaml").exists() and time.monotonic() < deadline:
            time.sleep(0.2)  # the plant is released right after params.yaml is written
        time.sleep(seconds + 1.0)  # nobody reads for the whole run (the condition tested, not a wait for anything)
        out = Output(proc)  # now someone reads
        status = proc.wait(timeout=120)
        out.join()
    finally:
        stop(proc)
    text = out.text()
    print(f"status {status}; console lines {len(out.lines)}; " + "; ".join(
        line for line in out.lines if "not shown" in line or "bag " in line))
    assert status == 0, text[-3000:]
    assert re.search(r"\[launch\] \d+ lines were not shown on the console", text)  # it did not keep up
    series = theta_series(bag)
    # not stalled: samples over the whole run, no gap a blocked plant would leave (the old
    # launcher's plant stopped in its logging call once its 64 KiB pipe was full)
    gaps = [b[0] - a[0] for a, b in zip(series, series[1:])]
    print(f"{len(series)} samples over {series[-1][0] - series[0][0]:.1f} s, largest gap {max(gaps):.3f} s "
          "(the loaded machine's plant rate, debug logging on)")
    assert series[-1][0] - series[0][0] > seconds - 1.0 and max(gaps) < 1.0
    max_theta = max(abs(th) for _t, th, _s in series)
    print(f"max |theta| over {len(series)} true_state samples: {max_theta:.4f} rad")
    assert max_theta < HELD_UP_RAD
    # every line rcl wrote to its own log file is in the launcher's per-run file of that node
    launch_log = [f"[launch] {line}" for line in (logs / "launch.log").read_text().splitlines()]
    pids = {name: ps[-1] for name, ps in pids_in(launch_log).items() if name.endswith("_node")}
    for name, pid in pids.items():
        own = [line for f in logs.glob(f"python_{pid}_*.log") for line in f.read_text().splitlines() if line]
        mine = set((logs / f"{name}.log").read_text().splitlines())
        missing = [line for line in own if line not in mine]
        print(f"{name}: {len(own)} lines in rcl's own log file, {len(missing)} missing from {name}.log")
        assert own and not missing, missing[:5]


# --------------------------------------------------------------------------- roles: the recorder


def _recover_and_read(bag: Path, env) -> list:
    res = subprocess.run([*CARTPOLE, "record", "--recover", str(bag)], env=env, cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    print(res.stdout.strip().splitlines()[:1], res.stderr.strip())
    assert res.returncode == 0, res.stderr
    assert not (bag / ".recovering").exists()
    return theta_series(bag)


# Seconds the loop runs on after the recorder's death is reported, before the test ends the run with SIGINT.
LOOP_AFTER_RECORDER_S = 2.0


def test_kill9_of_the_recorder_keeps_the_loop(tmp_path):
    """Load: passed alone, beside two CPU-bound processes and beside the other pytest-xdist worker.

    The run has no --duration: the kill comes once the first checkpoint put loop data into the bag's file
    (64 KiB, ~0.3 s of the loop), and the test ends the run with SIGINT LOOP_AFTER_RECORDER_S after the
    launcher said the recorder is gone, however long the start took under load (a fixed 10 s run once met
    a recorder already being stopped).  That the loop ran on is the plant's own sample count, against what
    the bag holds."""
    env = ros_env(unique_domain_id(), ROS_LOG_DIR=str(tmp_path / "logs"))
    bag = tmp_path / "bag"
    proc = launch(["--record", str(bag), "--summary", "--json"], env)
    out = Output(proc)
    try:
        wait_until(lambda: out.has("plant released"), 90, what="the recording to start")
        wait_until(lambda: sum(f.stat().st_size for f in bag.glob("*.mcap")) > 64 << 10, 60,
                   what="64 KiB flushed into the bag")
        rec = out.pids()["recorder"][0]
        os.kill(rec, signal.SIGKILL)
        wait_until(lambda: out.has("[launch] recorder exited"), 30, what="the launcher to see the recorder gone")
        time.sleep(LOOP_AFTER_RECORDER_S)  # the loop runs on, nobody recording: the condition tested
        os.kill(proc.pid, signal.SIGINT)
        status = proc.wait(timeout=120)
        out.join()
    finally:
        stop(proc)
    text = out.text()
    assert status == 1, text[-3000:]
    said = [line for line in out.lines if line.startswith("[launch] recorder exited")]
    assert said == ["[launch] recorder exited with status -9 (SIGKILL): the recording stops here; "
                    "the loop keeps running (this run will end incomplete)"], (said, text[-3000:])
    assert "run incomplete: recorder exited with status -9 (SIGKILL)" in text
    summary = json.loads([line for line in out.lines if line.startswith("{")][-1])
    assert summary["max_abs_theta_rad"] < HELD_UP_RAD, text[-2000:]  # held for the whole run
    series = _recover_and_read(bag, env)
    assert len(series) > 50, len(series)  # what was flushed before the kill (64 KiB: ~100 true states, 96 seen)
    # the plant sampled on after the kill: at least 90 % of LOOP_AFTER_RECORDER_S at 500 Hz beyond the bag
    assert summary["samples"]["joint_states"] > len(series) + 0.9 * 500 * LOOP_AFTER_RECORDER_S, summary["samples"]


def _mount_tmpfs(path: Path, size: str) -> bool:
    if os.geteuid() != 0:
        return False
    path.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    return res.returncode == 0


def test_recorder_on_a_full_disk_keeps_the_loop(tmp_path):
    """Load: passed beside two CPU-bound processes (load average ~10)."""
    small = tmp_path / "small"
    if not _mount_tmpfs(small, "2m"):
        pytest.skip("mounting a 2 MiB tmpfs needs root (and mount); the disk-full path is not exercised here")
    try:
        # A 10 s run at 500 Hz is ~25000 messages, ~2.7 MiB of MCAP (was 15 s): 1 MiB of other data on
        # the 2 MiB filesystem leaves room for ~8000 (~3 s), so it fills up early in the run and what
        # was flushed before is enough to check (with 1.5 MiB taken, only ~460 true states).
        (small / "other-data").write_bytes(bytes(1 << 20))
        env = ros_env(unique_domain_id(), ROS_LOG_DIR=str(tmp_path / "logs"))
        bag = small / "bag"
        proc = launch(["--duration", "10", "--record", str(bag), "--summary"], env)
        out = Output(proc)
        try:
            status = proc.wait(timeout=180)
            out.join()
        finally:
            stop(proc)
        text = out.text()
        print("\n".join(line for line in out.lines if line.startswith(("[launch]", "[recorder]")))[-3000:])
        assert status == 1, text[-3000:]
        assert not any(bad in text for bad in BAD_OUTPUT), text[-3000:]
        rec_lines = [line for line in out.lines if line.startswith("[recorder]") and "No space left" in line]
        assert len(rec_lines) == 1, rec_lines
        assert str(bag) in rec_lines[0] and "bytes free of" in rec_lines[0] and "--recover" in rec_lines[0]
        said = [line for line in out.lines if line.startswith("[launch] recorder exited with status")]
        assert len(said) == 1 and "No space left on device" in said[0], said
        assert "[launch] duration 10 s reached: stopping the nodes" in text
        m = re.search(r"max \|theta\| ([\d.]+) rad", text)
        assert m and float(m.group(1)) < HELD_UP_RAD, text[-2000:]
        # recover in place on the still-full disk: done, or -- when even metadata.yaml does not fit
        # after the cut -- one line saying so; then, space freed as the line says, done
        res = subprocess.run([*CARTPOLE, "record", "--recover", str(bag)], env=env, cwd=REPO, capture_output=True,
                             text=True, timeout=120)
        print("recover on the full disk:", res.returncode, res.stdout.strip().splitlines()[:1], res.stderr.strip())
        assert not (bag / ".recovering").exists() and "Traceback" not in res.stderr
        if res.returncode != 0:
            assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
            assert "no room" in res.stderr and "free some space" in res.stderr, res.stderr
            (small / "other-data").unlink()
            series = _recover_and_read(bag, env)
        else:
            series = theta_series(bag)
        assert len(series) > 500
        assert sorted(p.name for p in bag.iterdir()) == ["bag.mcap", "metadata.yaml", "params.yaml"]
    finally:
        subprocess.run(["umount", "-l", str(small)], capture_output=True)


# --------------------------------------------------------------------------- respawn


def held_again_after(series, died: float, hold_s: float = 1.0, tol: float = 0.1, min_hold_s: float = 0.0015
                     ) -> float | None:
    """Seconds from ``died`` to the release of the plant's hold (the reset the launcher does holds
    the state: equal consecutive true states for at least ``min_hold_s`` -- a plant catching up
    after a missed deadline publishes two samples a fraction of a physics step apart, with equal
    states, which is no hold) after which the pendulum, moving, stays within ``tol`` rad for
    ``hold_s`` s; None when that never happens."""
    after = [(t, th, st) for t, th, st in series if t > died]
    holds = []  # (index of the first held sample, index of the release)
    i = 1
    while i < len(after):
        if after[i][2] == after[i - 1][2]:
            j = i
            while j < len(after) and after[j][2] == after[j - 1][2]:
                j += 1
            if after[j - 1][0] - after[i - 1][0] >= min_hold_s:
                holds.append((i, j))
            i = j
        i += 1
    for k, (_start, release) in enumerate(holds):
        if release >= len(after):
            return None
        t = after[release][0]
        window = [x for x in after[release:] if x[0] <= t + hold_s]
        held_again = k + 1 < len(holds) and after[holds[k + 1][0]][0] <= t + hold_s
        if window[-1][0] >= t + hold_s - 0.05 and not held_again and all(abs(x[1]) < tol for x in window):
            return t - died
    return None


@pytest.mark.alone
def test_respawn_controller_and_observer(tmp_path):
    """Load: held again 0.4 s after each kill alone; passed beside two CPU-bound processes with other tests
    beside (load average ~12), and in two of four such runs it failed: the controller's standby had not
    closed the loop again after 30 s, and the loop had not commanded 1000 samples in 60 s.

    Marked ``alone`` (issue 25, open): beside another running graph (`cartpole launch` on another domain)
    it failed 2 of 3 runs (the launcher's "loop closed again" not within 30 s); in the third and in three
    runs by hand its "loop closed again" figure was 0.31-3.78 s after a kill, 4 of 9 kills over 2 s
    (2026-12-24): `make test` runs it after the others, never beside the other worker's graph."""
    env = ros_env(unique_domain_id(), ROS_LOG_DIR=str(tmp_path / "logs"))
    bag = tmp_path / "bag"
    # No --duration: the run ends with SIGINT once both respawns are seen and the loop has run 2 s after the
    # second -- a fixed 24 s ran out first in a full run where the VM's host took 6.6 s of CPU (docs/reliability.md).
    proc = launch(["--record", str(bag), "--respawn", "controller,observer"], env)
    out = Output(proc)
    watcher = subprocess.Popen([PYTHON, "-c", READBACK_WATCHER], env=env, cwd=REPO, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True)
    readback = Output(watcher)

    def commanded_since(mark: int) -> int:
        """Non-zero applied voltages heard from outside after line ``mark``: the loop commanding."""
        return sum(1 for line in readback.lines[mark:] if len(line.split()) == 2 and float(line.split()[1]) != 0.0)

    def commanding_for_2_s(what: str) -> None:
        """The loop running (again): 1000 commanded samples (2 s at 500 Hz) seen from outside from now on."""
        mark = len(readback.lines)
        wait_until(lambda: commanded_since(mark) >= 1000, 60, what=what)

    kills: list[tuple[str, float]] = []
    try:
        wait_until(lambda: out.has("plant released"), 90, what="the recording to start")
        wait_until(lambda: out.has("standby observer_node") and out.has("standby controller_node"), 60,
                   what="the standbys")
        for name, wait_for in (("controller_node", None), ("observer_node", "loop closed again")):
            if wait_for:
                wait_until(lambda: out.has(wait_for), 30, what=wait_for)
            commanding_for_2_s("1000 commanded samples")
            pid = _current_pid(out, name)
            os.kill(pid, signal.SIGKILL)
            kills.append((name, time.time()))
        wait_until(lambda: out.text().count("loop closed again") == 2, 30, what="the loop closed again twice")
        commanding_for_2_s("1000 commanded samples after the last respawn")
        os.kill(proc.pid, signal.SIGINT)  # a clean stop, as Ctrl-C: status 0, the bag closed
        status = proc.wait(timeout=120)
        out.join()
    finally:
        stop(proc)
        stop(watcher)
    text = out.text()
    assert status == 0, text[-4000:]
    assert text.count("loop closed again") == 2, text[-4000:]
    series = theta_series(bag)
    figures = []
    for name, died in kills:
        took = held_again_after(series, died)
        figures.append(f"{name}: held again {took if took is None else round(took, 2)} s after kill -9")
        assert took is not None and took < 2.0, (name, took)  # the figure
    print("; ".join(figures) + "; launcher: "
          + "; ".join(line.removeprefix("[launch] ") for line in out.lines if "loop closed again" in line))
    # the end: both pendulum and run normal
    tail = [th for t, th, _s in series if t > series[-1][0] - 2.0]
    assert max(abs(th) for th in tail) < 0.1


def _current_pid(out: Output, name: str) -> int:
    pid = None
    for line in list(out.lines):
        m = re.search(rf"\[launch\] started {name} \(pid (\d+)\)", line) or \
            re.search(rf"\[launch\] standby {name} \(pid (\d+)\) takes over", line)
        if m:
            pid = int(m[1])
    assert pid is not None, out.text()[-2000:]
    return pid


# --------------------------------------------------------------------------- clean shutdown


@pytest.mark.parametrize("runs", [pytest.param(1, id="1"), pytest.param(None, id="repeated", marks=pytest.mark.soak)])
def test_sigint_stops_print_no_traceback(tmp_path, runs):
    """SIGINT at a random moment (0-5 s after the launcher's first line: during the nodes' imports,
    discovery, the closed loop); make test one stop (2.3 s after that line: the nodes starting), the
    soak CARTPOLE_SIGINT_RUNS runs (default 5; the issue's figure is 50).  Load: the one stop passed
    beside two CPU-bound processes (load average ~10)."""
    runs = runs or int(os.environ.get("CARTPOLE_SIGINT_RUNS", "5"))
    rng = random.Random(9)
    bad_runs = []
    statuses = []
    for i in range(runs):
        env = ros_env(unique_domain_id(), ROS_LOG_DIR=str(tmp_path / "logs"))
        proc = launch([], env)
        out = Output(proc)
        try:
            # From the launcher's first line (before it, the launcher's own Python is starting:
            # a SIGINT there is "Fatal Python error: init_import_site", as for any Python program)
            wait_until(lambda: out.has("[launch] logs: ") or proc.poll() is not None, 90,
                       what="the launcher's first line")
            assert proc.poll() is None, out.text()[-3000:]
            time.sleep(rng.uniform(0.0, 5.0))
            os.kill(proc.pid, signal.SIGINT)
            status = proc.wait(timeout=60)
            out.join()
        finally:
            stop(proc)
        pids = [p for ps in out.pids().values() for p in ps]
        assert pids_gone(pids) == []
        statuses.append(status)
        text = out.text()
        if any(bad in text for bad in BAD_OUTPUT) or status != 0:
            bad_runs.append((i, status, [l for l in out.lines if any(b in l for b in BAD_OUTPUT)][:5]))
    print(f"{runs} SIGINT stops: {len(bad_runs)} with a traceback/FATAL or a non-zero status; statuses {statuses}")
    assert bad_runs == []


# --------------------------------------------------------------------------- namespaces, a second graph, drivers


@pytest.mark.alone
def test_second_graph_refused_and_a_namespace_beside_it(tmp_path):
    """Load: passed beside two CPU-bound processes (load average ~10), rig2's max |theta| 0.02 rad.

    Marked ``alone`` (issue 25, open): it runs two graphs, so beside the other pytest-xdist worker's graph
    there are three on two CPUs; in a fresh-clone run rig2 then had to share the first graph's CPU 0 (the
    other worker's graph claimed CPU 1), which two 500 Hz graphs do not reliably survive
    (docs/reliability.md): `make test` runs it after the others."""
    env = ros_env(unique_domain_id(), ROS_LOG_DIR=str(tmp_path / "logs"))
    first = launch([], env)  # runs until stopped: rig2's whole run must fall inside it, however loaded the host
    out = Output(first)
    try:
        wait_until(lambda: out.has(LOOP_CLOSED), 90, what="the first graph's loop")
        # with the launcher's default wait for discovery (3.5 s), not the suite's short one
        default_wait = {k: v for k, v in env.items() if k != "CARTPOLE_GRAPH_CHECK_WAIT_S"}
        second = subprocess.run([*CARTPOLE, "launch", "--duration", "5"], env=default_wait, cwd=REPO,
                                capture_output=True, text=True, timeout=120)
        print(second.stdout.strip().splitlines()[-1:], second.stderr.strip())
        assert second.returncode == 2
        assert second.stderr.strip().splitlines() == [second.stderr.strip()]  # one line
        assert "a rig graph is already running in the default namespace" in second.stderr
        assert "[launch] started" not in second.stdout
        bag = tmp_path / "rig2_bag"
        rig2 = launch(["--namespace", "rig2", "--duration", "3", "--record", str(bag), "--summary", "--json"], env)
        rig2_out = Output(rig2)
        try:
            # The default pinning ('auto') puts rig2's nodes beside the first graph's, not onto its
            # CPU (both on one CPU of a 2-core machine lost rig2's pendulum in CI): read from /proc.
            wait_until(lambda: set(NODES) <= set(rig2_out.pids()), 90, what="rig2's three nodes started")
            first_cpus = {n: os.sched_getaffinity(out.pids()[n][0]) for n in NODES}
            rig2_cpus = {n: os.sched_getaffinity(rig2_out.pids()[n][0]) for n in NODES}
            print("CPUs: first graph", first_cpus, "rig2", rig2_cpus)
            first_cpu, = set(map(frozenset, first_cpus.values()))  # one CPU for the first graph's nodes
            assert len(first_cpu) == 1 and len(set(map(frozenset, rig2_cpus.values()))) == 1
            if len(os.sched_getaffinity(0)) > 1:
                assert not first_cpu & set().union(*rig2_cpus.values())
            status = rig2.wait(timeout=180)
            rig2_out.join()
        finally:
            stop(rig2)
        assert status == 0, rig2_out.text()[-3000:]
        summary = json.loads(rig2_out.lines[-1])
        print("rig2:", {k: summary.get(k) for k in ("max_abs_theta_rad", "samples", "source")})
        assert summary["max_abs_theta_rad"] < HELD_UP_RAD and summary["samples"]["voltage_cmd"] > 500
        # the summary is the bag's (the namespaced topics), checked against rosbags' reading of it
        recorded = theta_series(bag, "/rig2/cartpole/true_state")
        assert summary["samples"]["true_state"] == len(recorded) > 500
        assert not theta_series(bag)  # nothing of the first rig's in rig2's bag
        assert first.poll() is None  # the first graph ran on
        first.send_signal(signal.SIGINT)
        assert first.wait(timeout=60) == 0  # and stops cleanly when asked
    finally:
        stop(first)


def test_plant_exec_driver_in_place_of_plant_node(tmp_path):
    """A third-party driver executable (here a wrapper script around the simulator node) as the
    plant: started and logged by its own name, the summary works, nothing assumes plant_node.
    Load: passed beside two CPU-bound processes (load average ~10)."""
    driver = tmp_path / "acme_driver"
    driver.write_text(f"#!/bin/sh\nexec {PYTHON} -m cartpole_ros.ros.nodes.plant_node \"$@\"\n")
    driver.chmod(0o755)
    env = ros_env(unique_domain_id(), ROS_LOG_DIR=str(tmp_path / "logs"))
    # With --record: a driver is not held, so the loop is -- observer and controller start once the
    # recorder listens to the driver, and the bag holds the loop's start.
    bag = tmp_path / "bag"
    # 5 s, as before the tiers: with 3 s the driver of one loaded run (load average ~13) had applied no
    # command by the end.
    res = subprocess.run([*CARTPOLE, "launch", "--plant", f"exec:{driver}", "--duration", "5", "--summary",
                          "--record", str(bag)], env=env, cwd=REPO, capture_output=True, text=True, timeout=180)
    text = res.stdout + res.stderr
    assert res.returncode == 0, text[-3000:]
    assert "recorder subscribed and matched on the acme_driver driver's topics" in text
    # Every command the driver says it applied is in the bag (rosbags' reading), and samples from
    # before the first command too: the loop's start was recorded.
    applied = int(re.search(r"\[acme_driver\] plant_node summary: real time, \d+ samples, plant time [\d.]+ s, "
                            r"(\d+) commands applied", text).group(1))
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    series = theta_series(bag)
    print(f"exec driver + --record: {applied} commands applied by the driver; bag {counts}")
    assert counts["/cartpole/voltage_cmd"] >= applied > 500
    # The loop's start: the plant holds its initial state until a command releases it, so every sample
    # stamped up to the first command the bag holds (a command carries its sample's stamp) is the first
    # sample's state, there are such samples, and the state first changes after that command.
    first_cmd = min(header_stamps(bag, "/cartpole/voltage_cmd"))
    held = [s for s in series if s[0] <= first_cmd]
    release = next((i for i in range(1, len(series)) if series[i][2] != series[0][2]), None)
    print(f"{len(held)} samples recorded up to the first command; the state first changed at sample {release}")
    assert len(held) >= 2 and all(s[2] == series[0][2] for s in held), held[:3]
    assert release is not None and series[release][0] > first_cmd
    assert re.search(r"\[launch\] started acme_driver \(pid \d+\)", text)
    assert "[acme_driver] " in text and "[launch] acme_driver stopped (status 0)" in text
    assert list((tmp_path / "logs").glob("*/acme_driver.log"))
    m = re.search(r"max \|theta\| ([\d.]+) rad", text)
    assert m and float(m.group(1)) < HELD_UP_RAD
