"""What the kernel tells about processes and the machine, read through psutil (no rclpy).

psutil covers process iteration, environments, CPU affinity, CPU times and thread ids.  Read by
hand from /proc, because psutil has no call for them: a process's signal masks (``SigBlk``/``SigCgt``
of ``/proc/PID/status``) and, per thread, its name, state, kernel wait channel (``wchan``) and
kernel stack (psutil's ``threads()`` gives only ids and CPU times).
"""

from __future__ import annotations

import errno
import os

import psutil


def _os_error(exc: psutil.Error) -> OSError:
    """A psutil error as the OSError the same read of /proc would have raised."""
    if isinstance(exc, psutil.AccessDenied):
        return PermissionError(errno.EACCES, os.strerror(errno.EACCES))
    return ProcessLookupError(errno.ESRCH, os.strerror(errno.ESRCH))


def thread_ids(pid: int | None = None) -> list[int]:
    """The thread ids of process ``pid`` (None: this process), sorted; OSError when it cannot be read
    (gone, or another user's)."""
    try:
        return sorted(t.id for t in psutil.Process(pid).threads())
    except psutil.Error as exc:
        raise _os_error(exc) from None


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process (all its threads) in seconds; None when it cannot be read."""
    try:
        t = psutil.Process(pid).cpu_times()
    except (psutil.Error, OSError):
        return None
    return t.user + t.system


def machine_busy_s() -> float | None:
    """CPU seconds the whole machine has been busy (all cores; iowait counts as idle)."""
    try:
        t = psutil.cpu_times()
    except OSError:
        return None
    return t.user + t.nice + t.system + t.irq + t.softirq + getattr(t, "steal", 0.0)


# -- by hand: psutil has no signal masks -------------------------------------------------------------

def signal_mask_has(pid: int, field: str, sig: int) -> bool:
    """Signal ``sig`` is in mask ``field`` (``SigBlk:``, ``SigCgt:``) of /proc/PID/status."""
    try:
        for line in open(f"/proc/{pid}/status", encoding="ascii"):
            if line.startswith(field):
                return bool(int(line.split()[1], 16) & (1 << (sig - 1)))
    except (OSError, ValueError, IndexError):
        pass
    return False


# -- by hand: psutil has no per-thread name, state, wait channel or kernel stack ----------------------

def threads_report(pid: int, frames: int = 4) -> list[str]:
    """One line per thread of ``pid`` -- name, state, kernel wait channel and the top of its kernel
    stack, all read from /proc -- for a process that will not stop: where it waits is seen from
    outside, whatever state its own interpreter is in.  (The kernel stack needs root; without it
    the line has name, state and wait channel.)"""
    lines = []
    try:
        tids = thread_ids(pid)
    except OSError as exc:
        return [f"pid {pid}: {exc.strerror or exc}"]
    for tid in tids:
        base = f"/proc/{pid}/task/{tid}"
        fields = {}
        for key in ("comm", "wchan", "stat", "stack"):
            try:
                with open(f"{base}/{key}", encoding="ascii", errors="replace") as f:
                    fields[key] = f.read()
            except OSError:
                fields[key] = ""
        state = fields["stat"].rsplit(")", 1)[-1].split()[:1]
        stack = [ln.split("] ", 1)[-1].split("+", 1)[0] for ln in fields["stack"].splitlines()[:frames]]
        lines.append(f"thread {tid} {fields['comm'].strip()!r} state {''.join(state) or '?'} "
                     f"wchan {fields['wchan'].strip() or '-'}" + (f" kernel stack {' < '.join(stack)}" if stack else ""))
    return lines
