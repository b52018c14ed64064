"""The launcher: start the graph's processes, watch them, stop them all.

Each node runs as its own OS process, in its own process group::

    python -m cartpole_ros.ros.nodes.<name>_node --ros-args --params-file FILE [-p key:=value ...]

Every line a process prints (stdout and stderr, merged) goes to its file in the
run's log directory and, prefixed with its name (``[plant_node] ...``), to the
launcher's output (:mod:`cartpole_ros.orchestration.launch.output`: a slow console loses lines,
never stalls a node).  The launcher's own lines are prefixed ``[launch]``.

Lifetime
  * ``--duration S`` elapsed -> the processes are stopped, exit status 0.  S counts
    wall seconds from the start; simulated seconds (``/clock``) in lockstep; and,
    when the launcher watches the graph (reference steps, summary), seconds since
    the loop closed -- the same clock as the steps.  The nodes also get a wall-clock
    deadline (``CARTPOLE_STOP_AT``, real time only) a little after it, so the
    duration holds even if the launcher is frozen;
  * SIGINT / SIGTERM to the launcher -> SIGINT to every node's process group; the
    launcher waits ``grace`` seconds for a clean exit, then SIGTERM, then SIGKILL;
    exit status 0 when every node exited cleanly;
  * an essential process (plant or driver, observer, controller) exits on its own
    -> the others are stopped the same way, exit status 1;
  * a process that is not essential (the recorder, a viewer) exits -> one line
    says which and why, the loop keeps running, the exit status is 1 at the end
    ("run incomplete");
  * the launcher dies (even ``kill -9``) -> every process gets SIGTERM from the
    kernel (:mod:`cartpole_ros.orchestration.launch.processes`).
  Nothing is left behind: after its leader exits, each process group gets a SIGKILL.

``ROS_AUTOMATIC_DISCOVERY_RANGE`` is set to ``LOCALHOST`` unless the caller's
environment already sets it.

Reference steps and the run summary are the job of the graph client
(:mod:`cartpole_ros.orchestration.launch.client`); with it, in real time, the nodes start in a
gated order (plant and controller; once the client receives samples and sees the
command publisher, the observer) so that the client sees the loop close and every
command.  Recording: :mod:`cartpole_ros.orchestration.launch.recording`.

Python API: :class:`Launcher` (start / wait / stop, context manager) and
:func:`launch` (start, run to the end, return the exit status).  Processes are
started from the thread that calls start() / wait() (the kernel's parent-death
signal follows the thread that forked).

One module per concern, put together here: :mod:`~cartpole_ros.orchestration.launch.config`
(LaunchOptions), :mod:`~cartpole_ros.orchestration.launch.argv` (command lines),
:mod:`~cartpole_ros.orchestration.launch.logdir` (log directory and console),
:mod:`~cartpole_ros.orchestration.launch.graph_guard` (a second graph refused),
:mod:`~cartpole_ros.orchestration.launch.startup` (the start order),
:mod:`~cartpole_ros.orchestration.launch.record_run` (``--record``),
:mod:`~cartpole_ros.orchestration.launch.supervise` (the loop, signals, stop) and
:mod:`~cartpole_ros.orchestration.launch.respawn` (``--respawn``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from cartpole_ros.orchestration.launch import argv, graph_guard, logdir
from cartpole_ros.orchestration.launch.config import LaunchOptions
from cartpole_ros.orchestration.launch.output import RunLogs
from cartpole_ros.orchestration.launch.processes import Child
from cartpole_ros.orchestration.launch.record_run import RecordRun
from cartpole_ros.orchestration.launch.recording import RecordSpec
from cartpole_ros.orchestration.launch.recovery import Respawn
from cartpole_ros.orchestration.launch.respawn import Respawning
from cartpole_ros.orchestration.launch.startup import Startup
from cartpole_ros.orchestration.launch.supervise import Supervision


class Launcher(Startup, RecordRun, Supervision, Respawning):
    """Start the nodes, route their output, supervise them, stop them all.

    ``Launcher(**kwargs)`` takes the fields of :class:`LaunchOptions` (or
    ``Launcher(options)``)."""

    def __init__(self, options: LaunchOptions | None = None, **kwargs):
        if options is None:
            options = LaunchOptions(**kwargs)
        elif kwargs:
            raise TypeError("Launcher(options) takes no keyword arguments besides it")
        self.options = opts = options.check()
        self.nodes: tuple[str, ...] = opts.nodes
        self.params = opts.params
        self.duration = opts.duration
        self.lockstep = opts.lockstep
        self.record: RecordSpec | None = opts.record
        self.grace = opts.grace
        self.env = dict(os.environ if opts.env is None else opts.env)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.output = opts.output if opts.output is not None else sys.stdout
        self.children: list[Child] = []
        self.client = None  # GraphClient, when steps / monitor / lockstep duration / recording need one
        self._want_client = (bool(opts.reference_steps) or opts.monitor or (self.lockstep and self.duration is not None)
                             or self.record is not None or bool(opts.respawn))
        self._respawns: dict[str, int] = {}  # role -> respawns so far
        self._respawning: dict[str, Respawn] = {}  # role -> respawn in progress
        self._standby: dict[str, Child] = {}  # role -> warm spare (--respawn)
        self.recoveries: list[dict] = []  # one per completed respawn: role, seconds to the loop closed again
        self._record_ready: Path | None = None
        self._record_finished = False
        self.bag_counts: dict[str, int] | None = None  # per-topic counts of the closed bag (--record)
        self._stop_requested: str | None = None
        self._last_sample_at: float | None = None  # lockstep: when the last sample (t = duration) was seen
        self._signals = 0
        self._started_at: float | None = None
        self._stop_at: float | None = None
        self.failed: str | None = None  # why the launch failed, once it has
        self.incomplete: list[str] = []  # what stopped early without ending the loop (recorder, viewer)
        self.exit_status: int | None = None
        self.logs: RunLogs | None = None
        self.log_dir: Path | None = None
        self._cpu_claim = None  # cpu_claims.Claim of the node CPUs, from start() to stop()
        self.plant_figures: dict = {}  # from the plant's exit summary (summary.plant_figures_from_line)

    # -- command lines (argv module) -----------------------------------------
    def resolve(self, topic: str) -> str:
        """A contract topic's full name in this run's namespace (/clock, /diagnostics stay global)."""
        return argv.resolve(self.options, topic)

    def process_name(self, short: str) -> str:
        """The name of a role's process: its output prefix and log file."""
        return argv.process_name(self.options, short)

    def node_fqn(self, short: str) -> str:
        """The ROS name of a loop node (an exec driver's is found in the graph)."""
        return argv.node_fqn(self.options, short)

    def node_argv(self, short: str) -> list[str]:
        return argv.node_argv(self.options, short)

    def overrides(self, short: str, plumbing: bool = True) -> dict[str, object]:
        """The ``-p`` overrides of one node (``plumbing=False``: without the recording ones)."""
        return argv.overrides(self.options, short, plumbing)

    def _loop_topics(self, short: str) -> tuple[str, ...]:
        return argv.loop_topics(self.options, short)

    def _holds_plant(self) -> bool:
        return argv.holds_plant(self.options)

    def recorder_argv(self) -> list[str]:
        return argv.recorder_argv(self.options, self._record_ready)

    def params_overrides(self) -> dict[str, dict[str, object]]:
        return argv.params_overrides(self.options)

    def write_params(self, path: Path) -> Path:
        return argv.write_params(self.options, path)

    # -- second graph (graph_guard module) -----------------------------------
    def _refuse_second_graph(self) -> None:
        """LaunchError (one line) when the loop topics are already published in this domain and
        namespace: a second graph would fight the first for the rig (issue 8)."""
        if self.options.graph_check:
            graph_guard.refuse_second_graph(self.nodes, self.options.namespace, self.env)

    # -- output (logdir module) ----------------------------------------------
    def log(self, text: str) -> None:
        if self.logs is None:  # before start() / after the end: straight to the output
            try:
                self.output.write(f"[launch] {text}\n")
                self.output.flush()
            except (ValueError, OSError):
                pass
            return
        self.logs.line("launch", text)

    def _open_logs(self) -> None:
        self.logs, problem = logdir.open_run_logs(self.output, self.options.log_dir, self.env)
        self.log_dir = self.logs.directory
        if self.log_dir is not None:
            self.log(f"logs: {self.log_dir}")
        elif problem:
            self.log(problem)

    def _close_logs(self) -> None:
        if self.logs is None:
            return
        logs, self.logs = self.logs, None
        logdir.close_run_logs(logs)

    # -- context manager -----------------------------------------------------
    def __enter__(self) -> "Launcher":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self._close_logs()

    @property
    def pids(self) -> dict[str, int]:
        return {c.name: c.pid for c in self.children}

    def summary(self) -> dict | None:
        """The client's summary, with the loop's own figures where the plant said them.

        ``latency_ms`` is the plant's (sample stamp -> command applied, its exit summary): the
        watcher's figure (``watcher_latency_ms``) adds the launcher's own receive delay -- a stall
        of the launcher's participant would show as a loop latency.  ``samples.joint_states`` is
        the plant's sample count (one message each): the watcher stops following joint_states
        once true_state shows up."""
        if self.client is None:
            return None
        out = self.client.summary()
        watcher = out.pop("latency_ms", None)
        if watcher is not None:
            out["watcher_latency_ms"] = {**watcher, "source": "the launcher's watcher (its receive time - stamp)"}
        plant = self.plant_figures
        if "latency_ms" in plant:
            out["latency_ms"] = {**plant["latency_ms"], "source": "plant_node (command applied - sample stamp)"}
        elif watcher is not None:
            out["latency_ms"] = out["watcher_latency_ms"]
        if "samples" in plant:
            out.setdefault("samples", {})["joint_states"] = plant["samples"]
        return out


def launch(**kwargs) -> int:
    """Build a :class:`Launcher` from keyword arguments and :meth:`Launcher.run` it."""
    return Launcher(**kwargs).run()
