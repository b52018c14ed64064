"""The viewer as a non-essential process of ``cartpole launch --view`` / ``cartpole play --view``.

The launcher pins the nodes to one CPU by default; the viewer then runs on the others (when
there are any), at nice +10: it competes with the loop neither for the loop's CPU nor for
priority.  Its exit (a port already in use, a crash) does not end the launch.
"""

from __future__ import annotations

import argparse
import os
import sys

from cartpole_ros.tools.view.bridge import DEFAULT_HOST, DEFAULT_PORT, parse_view_port


def add_view_arguments(p: argparse.ArgumentParser) -> None:
    """``--view [PORT]`` and ``--view-host ADDR`` (shared by launch and play)."""
    p.add_argument("--view", metavar="PORT", nargs="?", const=str(DEFAULT_PORT), default=None,
                   help=f"also serve the live view to Foxglove over WebSocket on PORT (default {DEFAULT_PORT}): "
                   "every loop topic, /diagnostics and a 3D scene of the rig (cartpole view; docs/view.md)")
    p.add_argument("--view-host", metavar="ADDR", default=DEFAULT_HOST,
                   help="with --view: address to bind (default %(default)s: this machine only)")


def viewer_cpus(node_cpus: set[int] | None) -> set[int] | None:
    """CPUs for the viewer: those the nodes are not pinned to (None: no pinning)."""
    if not node_cpus:
        return None
    rest = set(os.sched_getaffinity(0)) - set(node_cpus)
    return rest or None


def view_argv(port: int, host: str = DEFAULT_HOST, params: str | None = None, cpus: set[int] | None = None,
              python: str = sys.executable, namespace: str | None = None) -> list[str]:
    argv = [python, "-m", "cartpole_ros.cli.main", "view", "--port", str(int(port)), "--host", host]
    if namespace and namespace.strip("/"):
        argv += ["--namespace", namespace]
    if params:
        argv += ["--params", str(params)]
    if cpus:
        argv += ["--cpu-affinity", ",".join(str(c) for c in sorted(cpus))]
    return argv


def view_extra_process(args: argparse.Namespace, node_cpus: set[int] | None = None):
    """The launcher's ExtraProcess for ``--view`` (None without it)."""
    if getattr(args, "view", None) is None:
        return None
    from cartpole_ros.orchestration.launch import ExtraProcess

    port = parse_view_port(args.view)
    return ExtraProcess(name="view", essential=False,
                        argv=view_argv(port, args.view_host, getattr(args, "params", None), viewer_cpus(node_cpus),
                                       namespace=getattr(args, "namespace", None)))


class Viewer:
    """``cartpole play --view``: the viewer as a child process for the duration of a ``with``.

    Started before the player (so the player's wait for subscribers includes it), stopped
    (SIGINT, then SIGKILL) after; its lines are copied to stderr prefixed ``[view]``.
    """

    def __init__(self, argv: list[str] | None, start_timeout: float = 60.0) -> None:
        self.argv = argv
        self.start_timeout = start_timeout
        self.proc = None
        self._reader = None

    @classmethod
    def from_args(cls, args: argparse.Namespace, params=None) -> "Viewer":
        if getattr(args, "view", None) is None:
            return cls(None)
        from pathlib import Path

        port = parse_view_port(args.view)
        params = str(params) if params is not None and Path(params).is_file() else None
        return cls(view_argv(port, args.view_host, params))

    def __enter__(self) -> "Viewer":
        if self.argv is None:
            return self
        import subprocess
        import threading
        import time

        from cartpole_ros.tools.view.bridge import ViewError

        env = dict(os.environ)
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env.setdefault("PYTHONUNBUFFERED", "1")
        self.proc = subprocess.Popen(self.argv, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, start_new_session=True)
        ready = threading.Event()

        def copy() -> None:
            for line in self.proc.stdout:
                sys.stderr.write(f"[view] {line}")
                sys.stderr.flush()
                if "Foxglove WebSocket server on" in line:
                    ready.set()

        self._reader = threading.Thread(target=copy, name="view-output", daemon=True)
        self._reader.start()
        deadline = time.monotonic() + self.start_timeout
        while not ready.wait(0.1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.__exit__(None, None, None)
                raise ViewError("--view: the viewer did not start (see its [view] lines above)")
        return self

    def __exit__(self, *exc) -> None:
        if self.proc is None:
            return
        import signal

        from cartpole_ros.orchestration.process_group import end_group

        end_group(self.proc, ((signal.SIGINT, 10.0),))  # then SIGKILL to its group
        self.proc.wait()
        if self._reader is not None:
            self._reader.join(timeout=2)
        self.proc = None
