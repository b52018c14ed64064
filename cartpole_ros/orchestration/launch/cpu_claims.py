"""CPU claims of running launchers: two graphs started at the same instant choose apart.

``--cpu-affinity auto`` picks the CPU with the fewest loop nodes of other graphs.  Read from /proc
alone, two launchers that look at the same moment both see none (the other's nodes are not
started yet) and both take CPU 0 -- seen with ``cartpole launch`` and ``cartpole launch
--namespace rig2`` started together (issue 25).  So each launcher that pins its nodes writes a
claim -- its pid, the process's start time, the CPUs, the number of nodes -- under an exclusive
``flock`` held from the moment it reads the others' claims to the moment its own is written, and
removes it when it ends.  A claim whose launcher is gone (killed with SIGKILL: the file stays) is
ignored: its pid is not running, or runs a process started at another time.

The claims live in ``$XDG_RUNTIME_DIR/cartpole_ros/cpu-claims`` (else the system's temporary
directory, per user); ``CARTPOLE_RUN_DIR`` names another directory.  Where none can be written,
the choice falls back to /proc alone, said in one line.
"""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import psutil

RUN_DIR_ENV = "CARTPOLE_RUN_DIR"


def claims_dir(environ=os.environ) -> Path:
    """The directory of the claims (not created here)."""
    if environ.get(RUN_DIR_ENV):
        return Path(environ[RUN_DIR_ENV]) / "cpu-claims"
    runtime = environ.get("XDG_RUNTIME_DIR")
    base = Path(runtime) if runtime else Path(tempfile.gettempdir()) / f"cartpole_ros-{os.getuid()}"
    if runtime:
        base = base / "cartpole_ros"
    return base / "cpu-claims"


@dataclass(frozen=True)
class OtherGraph:
    """A running launcher's claim."""

    pid: int
    cpus: frozenset[int]
    nodes: int
    label: str  # its namespace and domain, for the log line


class Claim:
    """This launcher's claim; :meth:`release` removes it (idempotent)."""

    def __init__(self, path: Path | None):
        self.path = path

    def release(self) -> None:
        if self.path is not None:
            try:
                self.path.unlink()
            except OSError:
                pass
            self.path = None


def _start_time(pid: int) -> float | None:
    try:
        return psutil.Process(pid).create_time()
    except psutil.Error:
        return None


def live_claims(directory: Path) -> list[OtherGraph]:
    """The claims of launchers still running (a stale or unreadable file is skipped)."""
    out = []
    for path in sorted(directory.glob("*.json")):
        try:
            data = json.loads(path.read_text())
            pid, started = int(data["pid"]), float(data["start_time"])
            cpus, nodes, label = frozenset(int(c) for c in data["cpus"]), int(data["nodes"]), str(data["label"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        now_started = _start_time(pid)
        if now_started is None or abs(now_started - started) > 1.0:
            continue  # that launcher is gone (its pid may run something else now)
        out.append(OtherGraph(pid, cpus, nodes, label))
    return out


def occupancy(others: Iterable[OtherGraph], unclaimed: dict[int, int]) -> dict[int, int]:
    """{CPU: loop nodes pinned there}: the claims' nodes on each CPU a claim names (a graph
    on one CPU counts fully there), plus the pinned nodes of launchers without a claim."""
    counts = dict(unclaimed)
    for g in others:
        for cpu in g.cpus:
            counts[cpu] = counts.get(cpu, 0) + g.nodes
    return counts


def claim_cpus(choose: Callable[[dict[int, int]], set[int]], nodes: int, label: str,
               unclaimed: Callable[[set[int]], dict[int, int]],
               directory: Path | None = None) -> tuple[set[int], Claim, list[OtherGraph], str | None]:
    """Choose CPUs with ``choose(occupancy)`` and claim them, atomically against other launchers.

    ``unclaimed(claimed_pids)``: {CPU: pinned nodes} of launchers other than those (from /proc).
    Returns (CPUs, this claim, the other graphs that share one of those CPUs, a problem line or
    None).  Without a writable claims directory: the choice from /proc alone and the problem."""
    directory = claims_dir() if directory is None else directory
    try:
        directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        lock = open(directory / "lock", "a")
    except OSError as exc:
        cpus = choose(unclaimed(set()))
        return cpus, Claim(None), [], (f"--cpu-affinity auto: cannot write CPU claims in {directory} "
                                       f"({exc.strerror or exc}): chosen from /proc alone")
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            others = live_claims(directory)
            cpus = choose(occupancy(others, unclaimed({g.pid for g in others})))
            path = directory / f"{os.getpid()}-{uuid.uuid4().hex[:12]}.json"  # several launchers a process
            record = {"pid": os.getpid(), "start_time": _start_time(os.getpid()), "cpus": sorted(cpus),
                      "nodes": int(nodes), "label": label}
            tmp = path.with_suffix(".tmp")
            try:
                tmp.write_text(json.dumps(record))
                tmp.replace(path)
            except OSError as exc:
                return cpus, Claim(None), [g for g in others if g.cpus & cpus], (
                    f"--cpu-affinity: cannot write the CPU claim {path} ({exc.strerror or exc}): "
                    f"other launchers choosing now will not see it")
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    sharing = [g for g in others if g.cpus & cpus]
    return cpus, Claim(path), sharing, None
