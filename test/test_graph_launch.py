"""The launcher with the real three nodes, in real time: `cartpole launch` as a user
runs it (prefixed output, Ctrl-C = SIGINT forwarded, exit 0), a node that dies
(the launcher stops the rest and exits non-zero, nothing left running), and the
demo's `--summary` (what `make demo` prints).

Two tiers (issue 24): `make test` runs the demo's summary and the nodes split over two launches; the soak tier
re-runs with the real graph in real time what test_launch.py checks against stand-in processes in `make test`
(every line prefixed, SIGINT forwarded, exit 0; a dead node stops the rest, exit 1).
"""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from rosgraph import REPO, ros_env, unique_domain_id, wait_until
from test_graph_common import pids_gone

from cartpole_ros.orchestration.launch import Launcher

pytestmark = pytest.mark.slow

CLI = [sys.executable, "-m", "cartpole_ros.cli.main", "launch"]
PREFIXES = ("[plant_node] ", "[observer_node] ", "[controller_node] ", "[launch] ")
STARTED = re.compile(r"^\[launch\] started (\w+) \(pid (\d+)\)")
LOOP_CLOSED = "first valid command: state released"


class Lines:
    """Collect a process's stdout lines in a thread."""

    def __init__(self, proc):
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, args=(proc.stdout,), daemon=True)
        self._t.start()

    def _read(self, stream):
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def has(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    def join(self):
        self._t.join(timeout=10)

    def pids(self) -> dict[str, int]:
        return {m[1]: int(m[2]) for m in (STARTED.match(l) for l in self.lines) if m}


# An outside participant (its own process, plain rclpy) that exits 0 once ``topic`` has a
# publisher with the node name discovered: the graph as any other ROS 2 program sees it.
_WAIT_FOR_PUBLISHER = """
import sys, time, rclpy
rclpy.init()
node = rclpy.create_node("test_publisher_watch", start_parameter_services=False, enable_rosout=False)
deadline = time.monotonic() + float(sys.argv[2])
while time.monotonic() < deadline:
    infos = node.get_publishers_info_by_topic(sys.argv[1])
    if any(i.node_name != "_NODE_NAME_UNKNOWN_" for i in infos):
        print(",".join(i.node_name for i in infos)); sys.exit(0)
    time.sleep(0.05)
sys.exit(1)
"""


def wait_for_publisher(env, topic: str, timeout: float = 30.0) -> str:
    """Block until an outside process sees a named publisher of ``topic``; its node names."""
    out = subprocess.run([sys.executable, "-c", _WAIT_FOR_PUBLISHER, topic, str(timeout)], env=env,
                         capture_output=True, text=True, timeout=timeout + 30)
    assert out.returncode == 0, f"no publisher of {topic} seen from outside in {timeout:g} s: {out.stderr[-2000:]}"
    return out.stdout.strip()


def _start_cli(args, env):
    return subprocess.Popen(CLI + list(args), env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)


def _end(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@pytest.mark.soak
def test_cli_prefixes_and_sigint_exit_0():
    env = ros_env(unique_domain_id())
    proc = _start_cli([], env)
    out = Lines(proc)
    pids = {}
    try:
        wait_until(lambda: out.has(LOOP_CLOSED), 40, what="the loop to close (plant's first valid command)")
        pids = out.pids()
        assert set(pids) == {"plant_node", "observer_node", "controller_node"}
        time.sleep(1.0)  # run the closed loop for a moment (not a discovery wait)
        t = time.monotonic()
        os.kill(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does (the nodes are in their own groups)
        status = proc.wait(timeout=20)
        stop_s = time.monotonic() - t
        out.join()
    finally:
        _end(proc)
        for pid in pids.values():
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    text = "\n".join(out.lines)
    print(f"stopped {stop_s:.2f} s after SIGINT, status {status}")
    assert status == 0, text[-4000:]
    assert "[launch] got SIGINT: stopping the nodes" in text
    for name in pids:
        assert f"[launch] {name} stopped (status 0)" in text
        assert f"[{name}] {name} summary:" in text  # each node's own last words, prefixed
    bad = [line for line in out.lines if not line.startswith(PREFIXES)]
    assert not bad, bad[:5]
    assert pids_gone(pids.values()) == []


@pytest.mark.soak
def test_dead_node_stops_the_rest_exit_nonzero():
    env = ros_env(unique_domain_id())
    buf = io.StringIO()
    launcher = Launcher(env=env, output=buf, grace=5.0)
    launcher.start()
    try:
        wait_until(lambda: LOOP_CLOSED in buf.getvalue(), 40, what="the loop to close")
        pids = dict(launcher.pids)
        os.kill(pids["controller_node"], signal.SIGKILL)
        t = time.monotonic()
        status = launcher.wait(timeout=30)
        stop_s = time.monotonic() - t
    finally:
        launcher.stop()
    text = buf.getvalue()
    print(f"launcher returned {status} {stop_s:.2f} s after the controller was killed: {launcher.failed}")
    assert status == 1
    assert launcher.failed == "controller_node exited with status -9 (SIGKILL)"
    assert "[launch] controller_node exited with status -9 (SIGKILL); stopping the others" in text
    for name in ("plant_node", "observer_node"):
        assert f"[launch] {name} stopped" in text
    assert stop_s < 10
    assert pids_gone(pids.values()) == []


def test_demo_summary(tmp_path):
    """What `make demo` runs (shorter): the graph, a 0.5 m step at 3 s, a summary, exit 0.  5 s (issue 24: the
    run the figures need): the step published and 2 s of the loop after it, 2500 samples and commands."""
    env = ros_env(unique_domain_id())
    proc = subprocess.run(CLI + ["--duration", "5", "--reference-step", "0.5@3", "--summary", "--json"], env=env,
                          cwd=REPO, capture_output=True, text=True, timeout=90)
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    summary = json.loads(lines[-1])
    print(json.dumps(summary))
    assert all(line.startswith(PREFIXES) for line in lines[:-1])
    assert summary["exit_status"] == 0
    assert [r["value_m"] for r in summary["reference_published"]] == [0.5]
    assert 2.99 < summary["reference_published"][0]["t_s"] < 3.2
    assert summary["reference_m"] == 0.5
    assert summary["max_abs_theta_rad"] < 0.05
    assert 0 < summary["max_abs_u_v"] <= 12.0
    # Each figure's definition is checked exactly against numpy in test_launch_summary.py; here, that
    # the real graph's run gives them: a latency for the commands, ordered, and none of them absurd.
    lat = summary["latency_ms"]
    assert lat["n"] > 1000 and 0 < lat["median"] <= lat["p99"] <= lat["max"] < 1000
    assert summary["samples"]["true_state"] > 1000


def test_nodes_subset_with_plant_elsewhere():
    """`--nodes observer,controller` with the plant started on its own (as on the rig's computer)."""
    from rosgraph import start, stop

    from cartpole_ros.orchestration.launch import default_params_path

    env = ros_env(unique_domain_id())
    plant = start([sys.executable, "-m", "cartpole_ros.ros.nodes.plant_node", "--ros-args", "--params-file",
                   str(default_params_path())], env)
    plant_out = Lines(plant)
    try:
        # The plant is in the graph before the launch starts (the rig computer's plant runs
        # already): the launcher's check for a second graph sees it and must not refuse.
        assert "plant_node" in wait_for_publisher(env, "/cartpole/joint_states")
        buf = io.StringIO()
        launcher = Launcher(nodes="observer,controller", env=env, output=buf)
        launcher.start()
        try:
            wait_until(lambda: plant_out.has(LOOP_CLOSED), 40, what="the loop to close across the two launches")
            assert set(launcher.pids) == {"observer_node", "controller_node"}
            launcher.request_stop("test done")
            status = launcher.wait(timeout=30)
        finally:
            launcher.stop()
        assert status == 0, buf.getvalue()[-3000:]
        assert pids_gone(launcher.pids.values()) == []
        assert plant.poll() is None, "the launcher must not touch a plant it did not start"
        # Its controller gone, the plant falls back to 0 V (watchdog, command_timeout_s).
        wait_until(lambda: plant_out.has("watchdog: no valid command"), 10, what="the plant's watchdog")
    finally:
        stop(plant)
