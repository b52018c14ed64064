"""A stop signal while a launched node is still importing: the end, at once, quietly, status 0.

Each node module (``plant_node``, ``observer_node``, ``controller_node``, ``container``) calls
:func:`install` as its very first statement, before its heavy imports (rclpy, numpy, the
messages: seconds on a loaded machine).  A SIGINT/SIGTERM that arrives before nodes/main.py's
``run()`` has installed the real handlers (:class:`cartpole_ros.ros.nodes.lifetime.ShutdownGuard`)
then ends the process at once, status 0: nothing exists yet that would need stopping (no context,
no node, no rig) -- instead of a KeyboardInterrupt traceback, or waiting until the imports are done.

The launcher starts its nodes with SIGINT blocked (pending until here, see
cartpole_ros/orchestration/launch/processes.py); it is unblocked once the early handler is in place.
Only a process started as a node by the launcher is touched; importing a node module anywhere
else (a test, ``cartpole bench``) changes no signal disposition.  Only the first call acts: a node
module imported later (the container imports the three) never replaces the real handlers.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

EARLY_SIGNALS: list[int] = []
_installed = False


def _started_as_a_node() -> bool:
    """This process is a node started by the launcher (``python -m cartpole_ros.ros.nodes.X`` or an
    ament ``lib/cartpole_ros/X_node`` script, with the launcher's CARTPOLE_PARENT_PID)."""
    if not os.environ.get("CARTPOLE_PARENT_PID") or threading.current_thread() is not threading.main_thread():
        return False
    argv = list(getattr(sys, "orig_argv", ()))
    if "-m" in argv[:-1] and argv[argv.index("-m") + 1].startswith("cartpole_ros.ros.nodes."):
        return True
    script = os.path.basename(sys.argv[0]) if sys.argv else ""
    return script.endswith("_node") or script == "container"


def install() -> None:
    """The early handlers (a node started by the launcher), then SIGINT/SIGTERM unblocked; once a process."""
    global _installed
    if _installed:
        return
    _installed = True
    if _started_as_a_node():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda _signum, _frame: os._exit(0))
    if os.environ.get("CARTPOLE_PARENT_PID") and threading.current_thread() is threading.main_thread():
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
