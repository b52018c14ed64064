"""Every test module ends every process it started (the developers' brief): checked from outside.

At the start of the session a marker goes into the environment; every process a test starts inherits it
(``rosgraph.ros_env`` copies ``os.environ``, as does ``subprocess`` without ``env``).  When a module's
tests and fixtures are done, any live process still carrying this session's marker was left behind: it is
killed (its whole process group) and the module errors, naming the command line.  A leftover process at
SCHED_FIFO beside the next module's graph is a load no test asked for (a full run beside two CPU-bound
processes saw the serial rig's loop at 27 % overruns and 19.0 mm mean error, where the same test alone
beside the same two processes ended 6.9 and 7.6 mm off; this check is how such a cause is shown or ruled
out).
"""

from __future__ import annotations

import os
import signal
import time
import uuid

import psutil
import pytest

MARKER = "CARTPOLE_TEST_SESSION"
_TOKEN = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
os.environ[MARKER] = _TOKEN
# Started by pytest's own process (multiprocessing, used by an in-process Dask cluster): it lives as long
# as pytest does, by design, and is nobody's leftover.
PYTEST_HELPERS = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")


def _leftovers() -> list[tuple[int, str]]:
    """(pid, command line) of live processes (not zombies) carrying this session's marker, pytest excluded."""
    found = []
    me = os.getpid()
    for proc in psutil.process_iter():
        if proc.pid == me:
            continue
        try:
            if proc.environ().get(MARKER) != _TOKEN:
                continue
            if proc.status() in (psutil.STATUS_ZOMBIE, psutil.STATUS_DEAD):
                continue
            cmd = " ".join(proc.cmdline()).strip()
            parent = proc.ppid()
        except psutil.Error:  # gone meanwhile, or not ours to read
            continue
        if parent == me and any(helper in cmd for helper in PYTEST_HELPERS):
            continue
        found.append((proc.pid, cmd))
    return found


def _kill(pids) -> None:
    """SIGKILL each process and, when it leads a group of its own, that group (never pytest's own group)."""
    ours = os.getpgrp()
    for pid in pids:
        try:
            group = os.getpgid(pid)
            if group != ours:
                os.killpg(group, signal.SIGKILL)
            os.kill(pid, signal.SIGKILL)
        except OSError:  # already gone
            pass


@pytest.fixture(scope="module", autouse=True)
def no_process_left_behind(request):
    yield
    # A process being stopped may take a moment to exit after its group was signalled.
    deadline = time.monotonic() + 5.0
    left = _leftovers()
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = _leftovers()
    if left:
        _kill(pid for pid, _ in left)
        lines = "\n".join(f"  pid {pid}: {cmd[:300]}" for pid, cmd in left)
        pytest.fail(f"{request.node.name} left {len(left)} process(es) running (killed now):\n{lines}", pytrace=False)


# CPU time the hypervisor took from this virtual machine while a test ran: the "steal" column of each
# cpuN line of /proc/stat.  A real-time loop cannot keep its period while the host takes its CPU away: in a
# quiet full run (63b1070, run 4) both CPUs lost 150-250 ms of every 500 ms for seconds at a time, and the
# respawn test failed inside that storm.  A failing test's report says how much was taken, so that cause is
# told apart from the code's; the terminal summary lists every test that lost more than STEAL_NOTE_MS.
STEAL_NOTE_MS = 1000.0
_STEAL_AT_START = pytest.StashKey[float]()
_STOLEN: list[tuple[str, float]] = []


def steal_ms(proc_stat: str, ticks_per_s: float) -> float:
    """Milliseconds of steal summed over the per-CPU lines of a /proc/stat text (field 8 after the name)."""
    ticks = sum(int(line.split()[8]) for line in proc_stat.splitlines()
                if line.startswith("cpu") and not line.startswith("cpu "))
    return ticks * 1000.0 / ticks_per_s


def _steal_now() -> float | None:
    try:
        with open("/proc/stat") as f:
            return steal_ms(f.read(), os.sysconf("SC_CLK_TCK"))
    except (OSError, IndexError, ValueError):  # not Linux, or an older layout: no figure rather than a wrong one
        return None


def pytest_runtest_setup(item):
    now = _steal_now()
    if now is not None:
        item.stash[_STEAL_AT_START] = now


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    start, now = item.stash.get(_STEAL_AT_START, None), _steal_now()
    if start is None or now is None:
        return
    stolen = now - start
    if report.failed:
        report.sections.append(("VM steal", f"the hypervisor took {stolen:.0f} ms of CPU (both CPUs summed) "
                                            f"from this machine since {item.nodeid} started"))
    if report.when == "teardown" and stolen > STEAL_NOTE_MS:
        # carried by the report: under pytest-xdist it is made in a worker and summed up in the controller
        report.user_properties.append(("vm_steal_ms", stolen))


# Seconds spent per test file (setup, call and teardown of its tests: module fixtures included), for the
# summary: the suite's time is a figure the project tracks (issue 24; docs/testing.md).  Under pytest-xdist
# (`make test`: two workers) the files' seconds add up to more than the run's wall time.
_FILE_SECONDS: dict[str, float] = {}
FILE_SECONDS_SHOWN = 3.0  # files that took less are summed in one line


def pytest_runtest_logreport(report):
    path = report.nodeid.split("::", 1)[0]
    _FILE_SECONDS[path] = _FILE_SECONDS.get(path, 0.0) + report.duration
    _STOLEN.extend((report.nodeid, value) for key, value in report.user_properties if key == "vm_steal_ms")


def _file_seconds_section(terminalreporter) -> None:
    if not _FILE_SECONDS:
        return
    terminalreporter.section("seconds per test file")
    rest = []
    for path, seconds in sorted(_FILE_SECONDS.items(), key=lambda kv: -kv[1]):
        if seconds >= FILE_SECONDS_SHOWN:
            terminalreporter.write_line(f"{seconds:8.1f} s  {path}")
        else:
            rest.append(seconds)
    if rest:
        terminalreporter.write_line(f"{sum(rest):8.1f} s  {len(rest)} other files, each under {FILE_SECONDS_SHOWN:g} s")
    terminalreporter.write_line(f"{sum(_FILE_SECONDS.values()):8.1f} s  in all")


def pytest_terminal_summary(terminalreporter):
    _file_seconds_section(terminalreporter)
    if _STOLEN:
        terminalreporter.section("VM steal")
        for nodeid, stolen in _STOLEN:
            terminalreporter.write_line(f"{stolen:8.0f} ms of CPU taken by the hypervisor during {nodeid}")
