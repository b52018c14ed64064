"""Progress and time left for long commands, on a terminal only.

One line, rewritten in place (``\\r``) at most every ``min_interval`` s on stderr::

    paper: 44% (4/9 runs) 1:32 elapsed, ~1:57 left

Shown only when stderr is a terminal and ``CI`` is not set (quiet in pipes, logs and CI);
``CARTPOLE_PROGRESS=1`` forces it on, ``CARTPOLE_PROGRESS=0`` off.  The line is erased when the
work ends, so the command's own output stays as it was.  Time left is the elapsed time scaled by
the remaining fraction (the work is assumed to go on at its average pace so far).

:func:`format_progress` is the pure part (tested without a terminal).

Built on :mod:`rich.progress`: a :class:`rich.progress.Progress` holds the work as its task (done,
total, elapsed on its clock) and :class:`LineColumn`, a rich column, renders the line, cut to the
terminal's width by a :class:`rich.console.Console` so that it never wraps.  Kept by hand, because
rich does not do it as documented here:

* drawing the line.  rich's live display (``rich.progress.Progress.start``) redraws with ``\\r`` and
  ESC[2K, hides the cursor and, when it ends, writes a newline and moves the cursor back up; the
  line here is ``\\r`` + text padded over the previous one, erased with ``\\r`` + spaces + ``\\r``
  (test_view_core.py checks that on a terminal and on a pseudo-terminal), so rich's task is never
  started and draws nothing itself;
* the redraw thread for coarse units (``tick``): rich's refresh thread belongs to its live display;
* the time left: rich's ``TimeRemainingColumn`` divides what is left by the speed over the last 30 s
  of updates (nothing for runs of a minute each); here it is the pace per unit so far, counting down
  during the current unit (docs/view.md).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from typing import TextIO

from rich.console import Console
from rich.progress import Progress as RichProgress
from rich.progress import ProgressColumn, Task
from rich.text import Text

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


class LineColumn(ProgressColumn):
    """A rich column showing a task as the whole :func:`format_progress` line.

    The task's fields: ``unit``, ``fmt`` and ``left`` (seconds left, None: elapsed scaled by the
    remaining fraction)."""

    def render(self, task: Task) -> Text:
        f = task.fields
        return Text(format_progress(task.description, task.completed, task.total, task.elapsed or 0.0,
                                    f.get("unit", ""), f.get("fmt", "g"), left=f.get("left")),
                    no_wrap=True, overflow="crop", end="")


class Progress:
    """``with Progress("paper", total=9, unit="runs") as p: ... p.update(k)``."""

    def __init__(self, label: str, total: float | None = None, unit: str = "", stream: TextIO | None = None,
                 enabled: bool | None = None, min_interval: float = 0.25, fmt: str = "g",
                 tick: float | None = None) -> None:
        self.label, self.total, self.unit, self.fmt = label, total, unit, fmt
        self.stream = sys.stderr if stream is None else stream
        self.enabled = progress_enabled(self.stream) if enabled is None else bool(enabled)
        self.min_interval = min_interval
        # The terminal's width (rich's rules: the standard streams' terminal, else $COLUMNS, else 80);
        # nothing is written through it.
        self._console = Console(file=self.stream, highlight=False, markup=False, emoji=False)
        self._column = LineColumn()
        self._rich = RichProgress(self._column, console=self._console, auto_refresh=False,
                                  get_time=time.monotonic)
        self._task = self._rich.add_task(label, total=total, unit=unit, fmt=fmt, left=None)
        self.start = self._rich.tasks[0].start_time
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

    def line(self, now: float | None = None) -> str:
        """The progress line now: rich's task brought up to date, rendered by :class:`LineColumn` and cut
        to the terminal's width."""
        now = time.monotonic() if now is None else now
        self._rich.update(self._task, description=self.label, completed=self.done, total=self.total,
                          unit=self.unit, fmt=self.fmt, left=self._left(now))
        text = self._column(self._rich.tasks[0])
        text.truncate(max(self._console.width, 1), overflow="crop")
        return text.plain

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
        line = self.line(now)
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
