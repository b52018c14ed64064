"""Helpers for the graph tests (test_graph_*.py): the real three-process graph
started by :class:`cartpole_ros.orchestration.launch.Launcher`, watched by
test/external_check.py (an independent rclpy process) which saves what it saw.

Nothing here is a test; the module is named test_graph_* only to sit with them.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rosgraph import REPO, ros_env, unique_domain_id

from cartpole_ros.orchestration.launch import Launcher

CHECK = REPO / "test" / "external_check.py"
STEP = 0.5  # m
STEP_AT = 3.0  # s


@dataclass
class GraphRun:
    status: int  # the launcher's exit status
    output: str  # the launcher's prefixed output
    check: dict  # external_check's JSON
    check_status: int
    data: dict  # external_check's saved series (see external_check.save)
    pids: dict
    wall_s: float

    def series(self, name: str) -> np.ndarray:
        return self.data[name]


def run_graph(tmp_path: Path, *, duration: float, lockstep: bool, check_args=(), timeout: float = 120.0,
              **launcher_kw) -> GraphRun:
    """Start external_check, then the graph (via the Launcher); wait for both; return what they saw."""
    domain = unique_domain_id()
    env = ros_env(domain)
    npz = tmp_path / f"graph_{domain}.npz"
    ready = tmp_path / f"check_ready_{domain}"
    cmd = [sys.executable, str(CHECK), "--save", str(npz), "--ready-file", str(ready),
           "--timeout", str(timeout), *map(str, check_args)]
    checker = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    out = io.StringIO()
    t = time.monotonic()
    launcher = None
    try:
        deadline = time.monotonic() + 30
        while not ready.exists():
            assert checker.poll() is None, f"external_check exited early: {checker.communicate()}"
            assert time.monotonic() < deadline, "external_check did not start"
            time.sleep(0.05)
        launcher = Launcher(duration=duration, lockstep=lockstep, env=env, output=out, **launcher_kw)
        launcher.start()
        status = launcher.wait(timeout=timeout)
        stdout, stderr = checker.communicate(timeout=30)
    finally:
        if launcher is not None:
            launcher.stop()
        if checker.poll() is None:
            os.killpg(checker.pid, signal.SIGINT)
            try:
                checker.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(checker.pid, signal.SIGKILL)
                checker.wait()
    wall = time.monotonic() - t
    lines = [line for line in stdout.splitlines() if line.startswith("{")]
    assert lines, f"no JSON from external_check (status {checker.returncode}): {stderr[-2000:]}"
    data = dict(np.load(npz)) if npz.exists() else {}
    return GraphRun(status, out.getvalue(), json.loads(lines[-1]), checker.returncode, data, launcher.pids, wall)


def effective_step_time(run: GraphRun, K, Nbar, v_max: float, threshold: float = 0.5 * STEP) -> float:
    """Sample time from which the controller used the new reference.

    From the recorded loop itself: r_k = (u_k + K xhat_k) / Nbar for each command
    matched to its estimate by stamp (unsaturated commands only).
    """
    est = run.series("state_estimate")  # t, x, theta, xdot, thetadot
    cmd = run.series("voltage_cmd")  # t, u, latency
    by_t = {round(t, 6): row for t, *row in est}
    for t, u, _ in cmd:
        row = by_t.get(round(t, 6))
        if row is None or abs(u) >= v_max - 1e-9:
            continue
        r = (u + float(np.dot(K, row))) / Nbar
        if r > threshold:
            return float(t)
    raise AssertionError("the reference step never reached the controller")


def pids_gone(pids) -> list[int]:
    """Pids (of the launcher's children) still alive, zombies excluded; [] when all are gone."""
    alive = []
    for pid in pids:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        try:
            state = Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0]
        except (OSError, IndexError):
            continue
        if state != "Z":
            alive.append(pid)
    return alive
