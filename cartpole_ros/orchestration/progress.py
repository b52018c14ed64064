"""Progress and time left for long commands, on a terminal only.

One line, rewritten in place (``\\r``) at most every ``min_interval`` s on stderr::

    paper: 44% (4/9 runs) 1:32 elapsed, ~1:57 left

Shown only when stderr is a terminal and ``CI`` is not set (quiet in pipes, logs and CI);
``CARTPOLE_PROGRESS=1`` forces it on, ``CARTPOLE_PROGRESS=0`` off.  The line is erased when the
work ends, so the command's own output stays as it was.  Time left is the elapsed time scaled by
the remaining fraction (the work is assumed to go on at its average pace so far).

:func:`format_progress` is the pure part (tested without a terminal).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from typing import TextIO

ENV = "CARTPOLE_PROGRESS"


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def format_progress(label: str, done: float, total: float | None, elapsed: float, unit: str = "",
                    fmt: str = "g", left: float | None = None) -> str:
    """``label: 44% (4/9 runs) 1:32 elapsed, ~1:57 left`` (no percentage without a total).

    ``left``: seconds left if the caller knows better; else elapsed scaled by the remaining fraction.
    """
    u = f" {unit}" if unit else ""
    if not total or total <= 0:
        return f"{label}: {format(done, fmt)}{u} {_clock(elapsed)} elapsed"
    frac = min(max(done / total, 0.0), 1.0)
    text = f"{label}: {frac * 100:3.0f}% ({format(done, fmt)}/{format(total, fmt)}{u}) {_clock(elapsed)} elapsed"
    if 0 < frac < 1 and elapsed > 0:
        text += f", ~{_clock(elapsed * (1 - frac) / frac if left is None else left)} left"
    return text


def progress_enabled(stream: TextIO | None = None, env: dict | None = None) -> bool:
    env = os.environ if env is None else env
    forced = env.get(ENV)
    if forced is not None and forced.strip() != "":
        return forced.strip().lower() not in ("0", "no", "false", "off")
    if env.get("CI"):
        return False
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty()) and env.get("TERM", "") != "dumb"
    except (AttributeError, ValueError):
        return False


class Progress:
    """``with Progress("paper", total=9, unit="runs") as p: ... p.update(k)``."""

    def __init__(self, label: str, total: float | None = None, unit: str = "", stream: TextIO | None = None,
                 enabled: bool | None = None, min_interval: float = 0.25, fmt: str = "g",
                 tick: float | None = None) -> None:
        self.label, self.total, self.unit, self.fmt = label, total, unit, fmt
        self.stream = sys.stderr if stream is None else stream
        self.enabled = progress_enabled(self.stream) if enabled is None else bool(enabled)
        self.min_interval = min_interval
        self.start = time.monotonic()
        self.done = 0.0
        self._changed = self.start  # when ``done`` last grew
        self._last = -math.inf
        self._width = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ticker = None
        if tick and self.enabled:
            # Coarse units (one per run of a minute): redraw meanwhile so elapsed and the
            # time left keep moving.
            self._ticker = threading.Thread(target=self._tick, args=(tick,), name="progress", daemon=True)
            self._ticker.start()

    def _tick(self, every: float) -> None:
        while not self._stop.wait(every):
            self.update(self.done, force=True)

    def _left(self, now: float) -> float | None:
        """Per-unit time so far x units left, minus the time already spent on the current one."""
        if not self.total or self.done <= 0:
            return None
        per_unit = (self._changed - self.start) / self.done
        return max(per_unit * (self.total - self.done) - (now - self._changed), 0.0)

    def update(self, done: float, total: float | None = None, force: bool = False) -> None:
        if total is not None:
            self.total = total
        now = time.monotonic()
        if done > self.done:
            self._changed = now
        self.done = done
        if not self.enabled:
            return
        if not force and now - self._last < self.min_interval and not (self.total and done >= self.total):
            return
        self._last = now
        line = format_progress(self.label, done, self.total, now - self.start, self.unit, self.fmt,
                               left=self._left(now))
        with self._lock:
            pad = max(self._width - len(line), 0)
            self._width = len(line)
            try:
                self.stream.write("\r" + line + " " * pad)
                self.stream.flush()
            except (OSError, ValueError):
                self.enabled = False

    def clear(self) -> None:
        """Erase the line (before other output); the next update draws it again."""
        with self._lock:
            if self.enabled and self._width:
                try:
                    self.stream.write("\r" + " " * self._width + "\r")
                    self.stream.flush()
                except (OSError, ValueError):
                    pass
            self._width = 0

    def print(self, text: str, file: TextIO | None = None) -> None:
        """Print a line of the command's own output without mangling the progress line."""
        self.clear()
        print(text, file=file if file is not None else sys.stdout, flush=True)
        if self.enabled:
            self.update(self.done, force=True)

    def close(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=1.0)
        self.clear()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
