"""The three ROS 2 nodes (thin rclpy shells over the core classes).

plant_node.py      PlantSimulator  -> /cartpole/joint_states, /cartpole/true_state (+ /clock in lockstep)
observer_node.py   DiscreteObserver -> /cartpole/state_estimate
controller_node.py StateFeedbackController -> /cartpole/voltage_cmd
common.py          the one import of a node module (re-exports the framework below)
params.py          parameters: descriptors, defaults from config/gains.yaml, checks
base.py            NodeMixin: parameter sets, loop QoS, logging, /diagnostics
spin.py            executor and spin loop
lifetime.py        signals, launcher gone, deadline, bounded teardown
usage.py           --help
main.py            run(): main() of a node process
"""

import os as _os
import signal as _signal
import sys as _sys
import threading as _threading


def _started_as_a_node() -> bool:
    """This process is a node started by the launcher (``python -m cartpole_ros.ros.nodes.X`` or an
    ament ``lib/cartpole_ros/X_node`` script, with the launcher's CARTPOLE_PARENT_PID)."""
    if not _os.environ.get("CARTPOLE_PARENT_PID") or _threading.current_thread() is not _threading.main_thread():
        return False
    argv = list(getattr(_sys, "orig_argv", ()))
    if "-m" in argv[:-1] and argv[argv.index("-m") + 1].startswith("cartpole_ros.ros.nodes."):
        return True
    script = _os.path.basename(_sys.argv[0]) if _sys.argv else ""
    return script.endswith("_node") or script == "container"


# A SIGINT/SIGTERM that arrives while a launched node is still importing (seconds on a loaded
# machine) ends it at once, quietly, status 0: nothing exists yet that would need stopping (no
# context, no node, no rig) -- instead of a KeyboardInterrupt traceback, or waiting until the
# imports are done.  nodes/main.py's run() installs the real handlers before making anything.
# The launcher starts its nodes with SIGINT blocked (pending until here, see
# cartpole_ros/orchestration/launch/processes.py); it is unblocked once the early handler is in place.
EARLY_SIGNALS: list[int] = []
if _started_as_a_node():
    for _sig in (_signal.SIGINT, _signal.SIGTERM):
        _signal.signal(_sig, lambda _signum, _frame: _os._exit(0))
if _os.environ.get("CARTPOLE_PARENT_PID") and _threading.current_thread() is _threading.main_thread():
    _signal.pthread_sigmask(_signal.SIG_UNBLOCK, {_signal.SIGINT, _signal.SIGTERM})
