"""Helpers for tests that start real ROS 2 processes.

Every graph test:
  * runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (nothing leaves loopback);
  * takes its own ``ROS_DOMAIN_ID`` (:func:`unique_domain_id`), so parallel runs
    and other developers' graphs do not cross-talk;
  * starts each process in its own process group and ends it (SIGINT, then
    SIGTERM, then SIGKILL after a grace period) even when the test fails.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
PYTHON = sys.executable
BIN = Path(sys.executable).parent
# "The pendulum was held up": max |theta| (rad) below this. The balanced loop stays within a few mrad of
# its start angle (0.02 rad; the unloaded demo below 0.05); the controller's trip, 0.35 rad, is a fall.
HELD_UP_RAD = 0.1

# Domain ids 0-101 are valid on Linux with Fast DDS defaults. Each pytest process
# takes a block from its pid, then counts up, so two concurrent runs rarely meet.
_DOMAIN_BLOCKS = [(1, 39), (70, 101)]
DOMAIN_IDS = [d for lo, hi in _DOMAIN_BLOCKS for d in range(lo, hi + 1)]
_next_domain = None


def worker_domain_ids() -> list[int]:
    """The domain ids this pytest process may use: all of them, or under ``pytest -n N`` (pytest-xdist,
    ``make test``) worker k's own share of them, so that two workers never meet on one domain."""
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    if count <= 1:
        return DOMAIN_IDS
    share = len(DOMAIN_IDS) // count
    return DOMAIN_IDS[index * share:(index + 1) * share]


def unique_domain_id() -> int:
    """A domain id for one graph; override the base with CARTPOLE_TEST_DOMAIN."""
    global _next_domain
    ids = worker_domain_ids()
    if _next_domain is None:
        base = os.environ.get("CARTPOLE_TEST_DOMAIN")
        _next_domain = ids.index(int(base)) if base and int(base) in ids else os.getpid() % len(ids)
    domain = ids[_next_domain % len(ids)]
    _next_domain += 1
    return domain


def consecutive_domain_ids(count: int) -> list[int]:
    """``count`` ids ``base, base + 1, ...`` for a command that takes a ``--domain-base`` (all valid).

    :func:`unique_domain_id` twice is not enough: at the end of a block (39, 101) the next id
    is not ``base + 1``, and ``cartpole montecarlo --domain-base 101 --graph 2`` is refused
    (a run beside two CPU hogs drew 101 from its pid)."""
    while True:
        ids = [unique_domain_id() for _ in range(count)]
        if ids == list(range(ids[0], ids[0] + count)):
            return ids


def ros_env(domain_id: int, **extra: str) -> dict:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    # Every graph of the suite has a fresh domain: the launcher's look for a graph already running
    # there (3.5 s of discovery when there is none) is cut to 0.5 s.  The refusal itself is tested
    # with the default wait (test_supervision.py::test_second_graph_refused_and_a_namespace_beside_it).
    env["CARTPOLE_GRAPH_CHECK_WAIT_S"] = "0.5"
    env.update(extra)
    return env


def start(cmd: list[str], env: dict, **kw) -> subprocess.Popen:
    """Start ``cmd`` in its own process group (so the whole tree can be ended)."""
    return subprocess.Popen(
        cmd,
        env=env,
        cwd=kw.pop("cwd", REPO),
        stdout=kw.pop("stdout", subprocess.PIPE),
        stderr=kw.pop("stderr", subprocess.STDOUT),
        text=True,
        start_new_session=True,
        **kw,
    )


def stop(proc: subprocess.Popen, grace: float = 5.0) -> int | None:
    """SIGINT the group, then SIGTERM, then SIGKILL; returns the exit code."""
    from cartpole_ros.orchestration.process_group import end_group

    return end_group(proc, ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)))


@contextmanager
def processes():
    """Context manager collecting Popen objects; all are stopped on exit."""
    started: list[subprocess.Popen] = []
    try:
        yield started
    finally:
        for proc in reversed(started):
            stop(proc)


def wait_while_progressing(predicate, progress, stall_s: float, interval: float = 0.1, what: str = "condition"):
    """Poll ``predicate`` until truthy, for as long as ``progress()`` keeps changing: fail only when it
    has stood still for ``stall_s`` (a loaded machine is slow, not stuck; a stuck loop is caught)."""
    last, since = progress(), time.monotonic()
    while True:
        value = predicate()
        if value:
            return value
        now_progress = progress()
        if now_progress != last:
            last, since = now_progress, time.monotonic()
        elif time.monotonic() - since > stall_s:
            raise AssertionError(f"no progress for {stall_s:.1f} s (at {last!r}) waiting for {what}")
        time.sleep(interval)


def wait_until(predicate, timeout: float, interval: float = 0.05, what: str = "condition"):
    """Poll ``predicate`` until truthy; raise AssertionError naming ``what`` on timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.1f} s waiting for {what}")


def shipped_design(rig=None):
    """What the nodes run by default: config/gains.yaml's discrete gains, on ``rig`` (default: the shipped rig).

    A simulation that must equal the graph simulates this, not ``design()`` made anew: on
    another CPU a new design differs from the committed file in the last digits
    (cartpole_ros.core.gains.with_file_gains), and the quantised limit cycle amplifies that.
    """
    from cartpole_ros.core.design import design
    from cartpole_ros.core.gains import load_gains, with_file_gains
    from cartpole_ros.orchestration.launch import default_params_path
    from cartpole_ros.core.rig import default_rig_path, load_rig

    gains = load_gains(default_params_path())
    made = design(load_rig(default_rig_path()) if rig is None else rig)
    assert np.allclose(made.Kd[0], gains["K"], rtol=1e-6) and np.allclose(made.Lp, gains["L"], rtol=1e-4), \
        "config/gains.yaml is not the default design (test_cli_design says how far)"
    return with_file_gains(made, gains)
