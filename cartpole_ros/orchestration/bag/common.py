"""Small helpers shared by the recorder and the player (no rclpy at import)."""

from __future__ import annotations

import contextlib
import importlib
import os
import select
import signal
from collections.abc import Iterator
from types import FrameType
from typing import Any

from cartpole_ros.core.errors import CartpoleError


def normalize_topic(name: str, what: str = "topic") -> str:
    """'/a/b' from 'a/b'; reject what cannot be a ROS topic name."""
    name = name.strip()
    if not name:
        raise CartpoleError(f"empty {what} name")
    if not name.startswith("/"):
        name = "/" + name
    ok = all(c.isalnum() or c in "/_~{}" for c in name)
    if not ok or "//" in name or (len(name) > 1 and name.endswith("/")):
        raise CartpoleError(f"{what} name {name!r} is not a valid ROS topic name")
    return name


def message_class(msgtype: str) -> type | None:
    """The rclpy message class of 'pkg/msg/Name', or None if not installed."""
    parts = msgtype.split("/")
    if len(parts) != 3:
        return None
    try:
        module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    except ImportError:
        return None
    cls = getattr(module, parts[2], None)
    return cls if isinstance(cls, type) else None


DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DOMAIN_ENV = "ROS_DOMAIN_ID"


def ros_environment(env: "os._Environ[str] | dict[str, str] | None" = None) -> str:
    """Apply the project's discovery default and describe where this process will look.

    ``cartpole launch`` (and every graph tool of the project) runs its nodes with
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the caller sets it; the
    recorder and the player must do the same *before* ``rclpy.init``, or a
    recorder started from a shell without the variable would not use the
    launched graph's discovery settings.  Returns e.g.
    ``"ROS_DOMAIN_ID=53, discovery LOCALHOST"`` for the start-up line, so a
    recorder on another domain than the graph is visible at once.
    """
    env = os.environ if env is None else env
    env.setdefault(DISCOVERY_ENV, "LOCALHOST")
    domain = env.get(DOMAIN_ENV, "").strip() or "0 (unset)"
    discovery = env[DISCOVERY_ENV]
    from cartpole_ros.ros.dds_transport import loopback_applied

    if loopback_applied(env):
        # LOCALHOST as the nodes' loopback profile (ros/dds_transport.py): rmw sees SYSTEM_DEFAULT
        discovery = "LOCALHOST (UDP on loopback, no shared memory)"
    return f"{DOMAIN_ENV}={domain}, discovery {discovery}"


class SignalSafeEvent:
    """A one-shot stop flag that a signal handler may set: ``set``, ``is_set``, ``wait(timeout)``.

    Why not :class:`threading.Event`: a Python signal handler runs in the main thread between two
    bytecodes, possibly inside that thread's own ``Event.wait()`` while it holds the Event's
    (non-reentrant) lock, and ``Event.set()`` from the handler then waits for that lock forever.
    That is the recorder that would not stop (the launcher's SIGUSR1 stack dump:
    ``_loop -> Event.wait -> __enter__ -> [signal] _handler -> Event.set -> __enter__``, and
    again for the SIGTERM).  Here ``set`` takes no lock: a plain attribute plus one byte into a
    pipe, and ``wait`` selects on the pipe (a signal during the select is handled, the select
    is retried and finds the byte)."""

    def __init__(self) -> None:
        self._flag = False
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)

    def set(self) -> None:
        self._flag = True
        try:
            os.write(self._write_fd, b"\0")
        except OSError:  # full (set many times already) or closed: the flag is set either way
            pass

    def is_set(self) -> bool:
        return self._flag

    def wait(self, timeout: float | None = None) -> bool:
        """True once set; else after ``timeout`` s, False."""
        if not self._flag:
            select.select([self._read_fd], [], [], timeout)
        return self._flag

    def close(self) -> None:
        for fd in (self._read_fd, self._write_fd):
            try:
                os.close(fd)
            except OSError:
                pass


@contextlib.contextmanager
def tool_node(prefix: str) -> Iterator[Any]:
    """A node ``{prefix}_{pid}`` in an rclpy context of its own, for a command-line tool (record, play).

    rcl never sees the tool's command line (it is ours, not rcl's) and installs no signal handlers
    (:class:`StopFlag` does).  On the way out -- the body raising included -- the node is destroyed
    and the context shut down, so a caller's error handling runs with rclpy already gone."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node(f"{prefix}_{os.getpid()}", context=context, start_parameter_services=False)
        try:
            yield node
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


class StopFlag:
    """SIGINT/SIGTERM set :attr:`event` (a :class:`SignalSafeEvent`); previous handlers are
    restored on exit."""

    def __init__(self) -> None:
        self.event = SignalSafeEvent()
        self.signal = 0
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.signal = signum
        self.event.set()

    def __enter__(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self.event.close()


def print_counts(out: Any, headline: str, rows: list[tuple[str, int, str]]) -> None:
    """``headline``, then one ``  NAME  COUNT[ NOTE]`` line per row, names aligned (record and play)."""
    print(headline, file=out)
    width = max((len(name) for name, _n, _note in rows), default=0)
    for name, n, note in rows:
        print(f"  {name:<{width}}  {n}{note}", file=out)
    out.flush()
