"""Where the processes' output goes: a console that may be slow, and a per-run log directory.

Nothing a node prints can wait for the console.  One reader thread per process
drains its pipe as fast as the process writes (a blocking ``os.read`` in the
launcher, never in the node), writes every line to the process's file in the
run's log directory, and offers it to the console through a bounded queue.  One
console thread writes the queue out; when the console does not keep up (``| less``
paused, a terminal on Ctrl-S, a harness that never reads its pipe) the queue
fills and further lines are dropped from the console only, counted per process,
and said: a ``[launch] (N lines not shown ...)`` line when the console moves
again, and a total at the end.  The files hold every line.

The log directory is ``$ROS_LOG_DIR/<run>`` (else ``$ROS_HOME/log/<run>``, else
``~/.ros/log/<run>``), ``<run>`` = ``YYYY-MM-DD-HH-MM-SS-uuuuuu-<host>-<pid>`` as
ros2 launch names it; the nodes get it as their ``ROS_LOG_DIR``, so rcl's own log
files land there too.  ``<name>.log`` holds a process's lines, ``launch.log`` the
launcher's.
"""

from __future__ import annotations

import datetime
import os
import queue
import select
import socket
import threading
import time
from pathlib import Path
from typing import Mapping, TextIO

CONSOLE_QUEUE_LINES = 2000  # ~4 s of a chatty node at once; beyond it the console loses lines
CHUNK = 65536
PIPE_BUF = 4096  # a write this small into a writable pipe does not block (Linux)
DRAIN_AT_END_S = 10.0  # how long the end waits for a slow console before it gives up on the rest


def log_root(env: Mapping[str, str]) -> Path:
    """ROS's log root: ``$ROS_LOG_DIR``, else ``$ROS_HOME/log``, else ``~/.ros/log``."""
    if env.get("ROS_LOG_DIR"):
        return Path(os.path.expanduser(env["ROS_LOG_DIR"]))
    if env.get("ROS_HOME"):
        return Path(os.path.expanduser(env["ROS_HOME"])) / "log"
    return Path(os.path.expanduser("~")) / ".ros" / "log"


def run_log_dir(env: Mapping[str, str]) -> Path:
    """A new directory for this run's logs (created)."""
    stamp = datetime.datetime.now().strftime("%Y-%m-%d-%H-%M-%S-%f")
    base = log_root(env) / f"{stamp}-{socket.gethostname()}-{os.getpid()}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    path.mkdir(parents=True)
    return path


class Console:
    """The launcher's stdout (or any stream), written by one thread from a bounded queue."""

    def __init__(self, stream: TextIO, capacity: int = CONSOLE_QUEUE_LINES):
        self.stream = stream
        self._queue: queue.Queue[str | None] = queue.Queue(capacity)
        self.dropped: dict[str, int] = {}
        self._unsaid = 0  # dropped since the last "not shown" line
        self._lock = threading.Lock()
        self._fd = _real_fd(stream)
        self._closing = False
        try:
            stream.flush()  # what was printed before us comes first
        except (ValueError, OSError):
            pass
        self._thread = threading.Thread(target=self._write_loop, name="console", daemon=True)
        self._thread.start()

    def put(self, name: str, line: str) -> None:
        """Offer one line; never blocks (a full queue drops it, counted)."""
        try:
            self._queue.put_nowait(line)
        except queue.Full:
            with self._lock:
                self.dropped[name] = self.dropped.get(name, 0) + 1
                self._unsaid += 1

    @property
    def total_dropped(self) -> int:
        return sum(self.dropped.values())

    def close(self, timeout: float = DRAIN_AT_END_S) -> None:
        """Write out what is queued (waiting at most ``timeout`` s for a slow console)."""
        deadline = time.monotonic() + timeout
        while not self._queue.empty() and time.monotonic() < deadline and self._thread.is_alive():
            time.sleep(0.02)
        self._closing = True
        while True:  # whatever the console could not take in time is lost to it (the files have it)
            try:
                line = self._queue.get_nowait()
            except queue.Empty:
                break
            if line is not None:
                with self._lock:
                    self.dropped["console"] = self.dropped.get("console", 0) + 1
        try:
            self._queue.put_nowait(None)
        except queue.Full:
            pass
        self._thread.join(timeout=1.0)

    def write_now(self, line: str) -> None:
        """Write directly (end of the run, after close): may wait for the console."""
        self._write(line + "\n", blocking=True)

    def _write_loop(self) -> None:
        while True:
            line = self._queue.get()
            if line is None:
                return
            with self._lock:
                unsaid, self._unsaid = self._unsaid, 0
            if unsaid:
                self._write(f"[launch] ({unsaid} lines not shown: the console did not keep up; "
                            "the run's log files hold every line)\n")
            if not self._write(line + "\n"):
                return

    def _write(self, text: str, blocking: bool = False) -> bool:
        if self._fd is None:
            try:
                self.stream.write(text)
                self.stream.flush()
            except (ValueError, OSError):  # closed (e.g. a broken pipe): keep running
                return False
            return True
        data = memoryview(text.encode("utf-8", "replace"))
        while data:
            try:
                if not blocking:  # wait until it can take a PIPE_BUF write; give up once closing
                    _, ready, _ = select.select([], [self._fd], [], 0.2)
                    if not ready:
                        if self._closing:
                            return False
                        continue
                n = os.write(self._fd, data[:PIPE_BUF])
            except InterruptedError:
                continue
            except OSError:  # EPIPE, EBADF: nobody will read it
                return False
            data = data[n:]
        return True


def _real_fd(stream: TextIO) -> int | None:
    try:
        return stream.fileno()
    except (AttributeError, ValueError, OSError):
        return None


class RunLogs:
    """The console plus the per-run log directory; one file per process."""

    def __init__(self, console: Console, directory: Path | None):
        self.console = console
        self.directory = directory
        self._files: dict[str, object] = {}
        self._file_lock = threading.Lock()
        self.file_errors: dict[str, str] = {}
        self.last_line: dict[str, str] = {}  # each process's last non-empty line (why it stopped, often)
        self._readers: list[threading.Thread] = []
        self.watchers: list = []  # callables (name, text) seeing every line (the plant's summary figures)

    def _file(self, name: str):
        if self.directory is None or name in self.file_errors:
            return None
        f = self._files.get(name)
        if f is None:
            try:
                f = open(self.directory / f"{name}.log", "a", encoding="utf-8", buffering=1)
            except OSError as exc:
                self.file_errors[name] = exc.strerror or str(exc)
                return None
            self._files[name] = f
        return f

    def _to_file(self, name: str, line: str) -> None:
        f = self._file(name)
        if f is None:
            return
        try:
            f.write(line + "\n")
        except OSError as exc:  # disk full: the console still gets the lines
            self.file_errors[name] = exc.strerror or str(exc)

    def line(self, name: str, text: str) -> None:
        """One line from ``name`` (a process, or ``launch``): its file and the console, prefixed."""
        with self._file_lock:
            self._to_file(name, text)
        if text.strip():
            self.last_line[name] = text.strip()
        for watch in self.watchers:
            watch(name, text)
        self.console.put(name, f"[{name}] {text}")

    def follow(self, name: str, stream) -> threading.Thread:
        """Drain ``stream`` (a process's merged stdout/stderr pipe) in a thread until EOF."""
        thread = threading.Thread(target=self._drain, args=(name, stream), name=f"read-{name}", daemon=True)
        thread.start()
        self._readers.append(thread)
        return thread

    def _drain(self, name: str, stream) -> None:
        fd = stream.fileno()
        pending = b""
        try:
            while True:
                try:
                    chunk = os.read(fd, CHUNK)
                except InterruptedError:
                    continue
                except OSError:
                    break
                if not chunk:
                    break
                pending += chunk
                *lines, pending = pending.split(b"\n")
                for raw in lines:
                    self.line(name, raw.decode("utf-8", "replace").rstrip("\r"))
            if pending:
                self.line(name, pending.decode("utf-8", "replace").rstrip("\r"))
        finally:
            stream.close()

    def close(self) -> None:
        with self._file_lock:
            for f in self._files.values():
                try:
                    f.close()
                except OSError:
                    pass
            self._files.clear()
