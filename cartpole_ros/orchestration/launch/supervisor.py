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
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence, TextIO

from cartpole_ros.ros import topics
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.orchestration.launch import recording
from cartpole_ros.orchestration.launch.options import (
    NODES,
    LaunchError,
    ReferenceStep,
    cpus_text,
    format_param,
    node_name,
    parse_cpu_affinity,
    PlantSpec,
    parse_namespace,
    parse_nodes,
    parse_plant,
    parse_reference_step,
    parse_respawn,
    short_name,
)
from cartpole_ros.orchestration.launch.output import Console, RunLogs, run_log_dir
from cartpole_ros.orchestration.launch.params import check_params_file, default_params_path, node_parameter, write_run_params
from cartpole_ros.orchestration.launch.processes import (CLEAN_EXIT, Child, killpg, pin_threads, raise_to_fifo, spawn, status_text,
                                          stop_children)
from cartpole_ros.ros.nodes.realtime import default_priority
from cartpole_ros.orchestration.launch.recording import RecordSpec
from cartpole_ros.orchestration.launch.recovery import RESET_ORDER, Respawn



def _in_namespace(topic: str, namespace: str = "/") -> str:
    """Until topics.in_namespace exists (the graph side of issue 8): the same rule."""
    if topic in (topics.CLOCK, topics.DIAGNOSTICS):
        return topic
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return ns + "/" + topic.lstrip("/")


in_namespace = getattr(topics, "in_namespace", _in_namespace)
NODE_MODULE = "cartpole_ros.ros.nodes.{}_node"
DEFAULT_GRACE_S = 5.0
# The recorder holds the run's data: after the nodes have stopped it gets at least this long to
# take what is queued and close the bag (a second Ctrl-C cuts it short).  In one full test run
# beside two CPU-bound processes it was still closing 7 s after SIGINT and was killed.
RECORDER_GRACE_S = 30.0
# Lockstep: the plant's last sample (t = duration) is out; the launcher waits this long (wall s)
# for the loop's answer to it before it stops the nodes, so the bag holds an estimate and a
# command for every sample of the run.  Seen without the wait: beside two CPU-bound processes
# the observer was stopped before it had answered the last sample (1250 of 1251 estimates).
LAST_ANSWER_WAIT_S = 10.0
STANDBY_ENV = "CARTPOLE_STANDBY"  # nodes/common.py: stand by until "go" on stdin
STOP_AT_ENV = "CARTPOLE_STOP_AT"  # wall-clock deadline (s since the epoch) the nodes hold by themselves
STOP_AT_SLACK_S = 10.0
# How long the check for a graph already running waits for discovery when it finds nothing.
# Discovery on localhost took 0.1-0.5 s here unloaded; on the shared machine (load 10-15) a
# fresh participant saw a running plant's publishers after 0.2-3.1 s (often ~3 s: Fast DDS's
# participant announcement period), and with 1.5 s a second launch was not refused; a graph
# found later than this is still reported, by the nodes themselves (duplicate publisher = ERROR).
GRAPH_CHECK_WAIT_S = 3.5
# The topics only one node of a rig publishes, by the node that publishes them: the check for a
# graph already running looks at the topics of the nodes started here only, so that
# `--nodes observer,controller` beside a plant started elsewhere (the rig's computer) is allowed.
OWNED_TOPICS_BY_NODE = {
    "plant": (topics.JOINT_STATES, topics.TRUE_STATE),
    "observer": (topics.STATE_ESTIMATE,),
    "controller": (topics.VOLTAGE_CMD,),
}


def owned_topics(nodes: Iterable[str]) -> tuple[str, ...]:
    """The rig topics (default names) the nodes ``nodes`` publish and nobody else may."""
    return tuple(t for n in NODES if n in set(nodes) for t in OWNED_TOPICS_BY_NODE[n])
RESET_CALL_TIMEOUT_S = 3.0
STANDBY_START_PRIORITY = 1  # SCHED_FIFO of a standby making its node (processes.raise_to_fifo)
# Default CPU pinning of the node processes: "auto" = all three on one CPU, the
# lowest this process may use that no other graph's nodes are pinned to (options.auto_cpu;
# "none" = no pinning), and above 500 Hz every allowed CPU (options.auto_cpus says why:
# at 1 kHz the nodes need 92 % of one CPU).  At 500 Hz, measured on the 2-core
# machine, real time, 10 s runs of the three nodes with other developers' load
# (load average 1.2-2.7), 10 runs each, medians (range):
#   not pinned:    sample->command p50 0.81 ms (0.72-1.09), p99 2.9 ms (2.0-12.7),
#                  answered after the next sample 2.0 % (0.9-11.3), CPU 6.4 s (5.7-8.5)
#   one CPU (0):   p50 0.76 ms (0.61-0.88), p99 1.9 ms (1.4-3.8),
#                  0.8 % (0.3-3.8), CPU 5.6 s (5.0-6.2)
# Lockstep (5 s simulated, 2 runs each): 0.95-1.24 ms vs 0.87-0.90 ms per sample.
# Under heavy load (load average 3.2-4.4) neither kept the loop from a stall fault
# (1 of 3 demo runs each).  Much less than the floor ring's ~3x: the nodes' own
# callbacks (~0.1-0.2 ms each) dominate the cross-core wake-ups pinning saves.
DEFAULT_CPU_AFFINITY: str | None = "auto"


class _StopRequested(Exception):
    """A stop (signal) arrived while the launcher was still starting processes."""


@dataclass
class ExtraProcess:
    """A process started before the nodes (not essential unless said).

    ``ready_file``: the nodes start only when this file exists, or after
    ``ready_timeout`` s with an error.
    """

    name: str
    argv: list[str]
    ready_file: str | None = None
    ready_timeout: float = 30.0
    essential: bool = True


@dataclass
class LaunchOptions:
    """Everything a launch is asked to do, checked (LaunchError naming the option).

    params : parameter file (default: the shipped config/gains.yaml)
    nodes : subset of ("plant", "observer", "controller") to start
    duration : stop after this many seconds (None: until a signal or a node exits);
        see the module docstring for the clock it counts on
    lockstep : ``lockstep:=true`` for deterministic simulated-time runs
    node_params : {"plant": {"initial_state": [0, 0.02, 0, 0]}, ...} extra ``-p`` overrides
    reference_steps : ReferenceSteps published on /cartpole/reference by the graph client
    cpu_affinity : CPU list ("0", {0}) the node processes are pinned to; "auto" = one CPU,
        the allowed one with the fewest nodes of other graphs on this machine, lowest on a tie;
        None / "none" = no pinning (the recorder is never pinned)
    env : environment of the processes (default: os.environ)
    output : stream for the prefixed lines (default sys.stdout)
    grace : seconds a node gets to exit after SIGINT before SIGTERM/SIGKILL
    commands : {"plant": [argv...]} replaces a node's command (stand-ins in tests)
    extra : ExtraProcess list started before the nodes
    monitor : create the graph client even without steps (to collect a summary)
    loop_timeout : with a graph client, fail when the loop has not closed after this long
    record : bag directory (or RecordSpec): record the run (recording module)
    storage : storage of ``record`` when it is a path: "mcap" or "sqlite3"
    remaps : {"controller": {"/cartpole/state_estimate": "/cartpole/true_state"}} per node
    log_dir : the run's log directory (default: a new one under ROS_LOG_DIR / ROS_HOME/log /
        ~/.ros/log); False: none
    plant : "sim" (default), "serial:PORT[,baud]" (plant_node with that rig backend) or
        "exec:PATH" (a driver executable in place of plant_node)
    namespace : run the graph in this namespace (``-r __ns:=/NS`` for every node)
    respawn : loop nodes restarted when they exit on their own (True: all three), after
        ``respawn_delay`` s, at most ``respawn_limit`` times each; the launcher then resets
        the loop (:mod:`cartpole_ros.orchestration.launch.recovery`)
    graph_check : refuse to start when the loop topics are already published in this
        domain and namespace (default: on when real nodes are started)
    ros_args : more ``--ros-args`` per node, e.g. {"plant": ["--log-level", "debug"]}
    """

    params: str | os.PathLike | None = None
    nodes: Sequence[str] | str | None = None
    duration: float | None = None
    lockstep: bool = False
    node_params: Mapping[str, Mapping[str, object]] | None = None
    reference_steps: Sequence[ReferenceStep | str] = ()
    cpu_affinity: str | Iterable[int] | None = DEFAULT_CPU_AFFINITY
    env: Mapping[str, str] | None = None
    output: TextIO | None = None
    grace: float = DEFAULT_GRACE_S
    commands: Mapping[str, Sequence[str]] | None = None
    extra: Sequence[ExtraProcess] = ()
    monitor: bool = False
    python: str = sys.executable
    loop_timeout: float = 60.0
    record: str | os.PathLike | RecordSpec | None = None
    storage: str = "mcap"
    remaps: Mapping[str, Mapping[str, str]] | None = None
    log_dir: str | os.PathLike | bool | None = None
    plant: str | PlantSpec | None = None
    namespace: str | None = None
    respawn: Sequence[str] | str | bool | None = None
    respawn_delay: float = 0.0
    respawn_limit: int = 3
    graph_check: bool | None = None  # None: when real nodes are started (not stand-in commands)
    ros_args: Mapping[str, Sequence[str]] | None = None  # {"plant": ["--log-level", "debug"]}: more --ros-args
    # filled in by check()
    cpus: set[int] | None = field(default=None, init=False)

    def check(self) -> "LaunchOptions":
        self.nodes = parse_nodes(self.nodes)
        self.commands = {short_name(k): list(v) for k, v in (self.commands or {}).items()}
        needs_params = [n for n in self.nodes if n not in self.commands]
        if needs_params or self.params is not None:
            path = self.params if self.params is not None else default_params_path()
            self.params = check_params_file(path, needs_params or self.nodes)
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise LaunchError(f"--duration must be a positive number of seconds, got {self.duration}")
        self.lockstep = bool(self.lockstep)
        self.node_params = {short_name(k): dict(v) for k, v in (self.node_params or {}).items()}
        for key in self.node_params:
            if key not in NODES:
                raise LaunchError(f"node_params: unknown node {key!r}")
        self.remaps = {short_name(k): dict(v) for k, v in (self.remaps or {}).items()}
        for key, rules in self.remaps.items():
            if key not in NODES:
                raise LaunchError(f"--remap: unknown node {key!r}")
            for src, dst in rules.items():
                if not (str(src).startswith("/") and str(dst).startswith("/")):
                    raise LaunchError(f"--remap {key}:{src}:={dst}: give absolute topic names")
        self.reference_steps = tuple(
            s if isinstance(s, ReferenceStep) else parse_reference_step(s) for s in self.reference_steps
        )
        self.cpus = parse_cpu_affinity(self.cpu_affinity, self.loop_rate_hz())
        if self.record is not None and not isinstance(self.record, RecordSpec):
            self.record = RecordSpec(Path(self.record), self.storage)
        if self.record is not None:
            self.record.check()
            if "plant" not in self.nodes or "plant" in self.commands:
                raise LaunchError("--record needs the plant started here (it is held until the recorder listens)")
        self.grace = float(self.grace)
        self.loop_timeout = float(self.loop_timeout)
        self.plant = parse_plant(self.plant)
        self.namespace = parse_namespace(self.namespace)
        self.respawn = parse_respawn(self.respawn)
        if not (math.isfinite(float(self.respawn_delay)) and float(self.respawn_delay) >= 0):
            raise LaunchError(f"--respawn-delay must be >= 0 seconds, got {self.respawn_delay}")
        self.respawn_delay = float(self.respawn_delay)
        if int(self.respawn_limit) < 0:
            raise LaunchError(f"--respawn-limit must be >= 0, got {self.respawn_limit}")
        self.respawn_limit = int(self.respawn_limit)
        self.ros_args = {short_name(k): [str(a) for a in v] for k, v in (self.ros_args or {}).items()}
        if self.graph_check is None:
            self.graph_check = any(n not in self.commands for n in self.nodes)
        return self


    def loop_rate_hz(self) -> float | None:
        """The plant's sampling rate, Hz (a -p override, else the params file), or None if not known."""
        for value in (self.node_params.get("plant", {}).get("sensor_rate_hz"),
                      node_parameter(self.params, "plant", "sensor_rate_hz"),
                      node_parameter(self.params, "plant", "rate_hz")):
            try:
                if value is not None and math.isfinite(float(value)):
                    return float(value)
            except (TypeError, ValueError):
                pass  # a bad value is the plant's to refuse, with its own message
        return None


class Launcher:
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

    # -- commands ------------------------------------------------------------
    def resolve(self, topic: str) -> str:
        """A contract topic's full name in this run's namespace (/clock, /diagnostics stay global)."""
        return in_namespace(topic, self.options.namespace)

    def process_name(self, short: str) -> str:
        """The name of a role's process: its output prefix and log file."""
        if short == "plant" and short not in self.options.commands:
            return self.options.plant.process_name
        return node_name(short)

    def node_fqn(self, short: str) -> str:
        """The ROS name of a loop node (an exec driver's is found in the graph)."""
        return f"{self.options.namespace}/{node_name(short)}"

    def node_argv(self, short: str) -> list[str]:
        if short in self.options.commands:
            return list(self.options.commands[short])
        plant = self.options.plant
        if short == "plant" and plant.kind == "exec":
            argv = [plant.path, "--ros-args", "--params-file", str(self.params)]
        else:
            argv = [self.options.python, "-m", NODE_MODULE.format(short), "--ros-args", "--params-file",
                    str(self.params)]
        for key, value in self.overrides(short).items():
            argv += ["-p", f"{key}:={format_param(value)}"]
        if self.options.namespace:
            argv += ["-r", f"__ns:={self.options.namespace}"]
        for src, dst in self.options.remaps.get(short, {}).items():
            argv += ["-r", f"{src}:={dst}"]
        return argv + list(self.options.ros_args.get(short, ()))

    def overrides(self, short: str, plumbing: bool = True) -> dict[str, object]:
        """The ``-p`` overrides of one node (``plumbing=False``: without the recording ones)."""
        overrides: dict[str, object] = {}
        if self.lockstep:
            overrides["lockstep"] = True  # the observer and controller then take /clock (use_sim_time)
            if short == "plant" and self.duration is not None:
                overrides["duration_s"] = float(self.duration)  # sampling stops exactly there
        if short == "plant" and self.options.plant.backend is not None:
            overrides["rig_backend"] = self.options.plant.backend
        if self.record is not None and plumbing:
            if short == "plant" and self._holds_plant():
                overrides["paused"] = True  # released once the recorder listens (start())
            for topic in self._loop_topics(short):
                overrides[f"qos_overrides.{topic}.publisher.depth"] = int(self.record.publisher_depth)
        overrides.update(self.options.node_params.get(short, {}))
        if not plumbing:
            overrides = {k: v for k, v in overrides.items() if not k.startswith(recording.PLUMBING)}
        return overrides

    def _loop_topics(self, short: str) -> tuple[str, ...]:
        return recording.loop_topics(short, self.lockstep, self.resolve,
                                     simulator=self.options.plant.kind == "sim",
                                     plant_node=self.options.plant.kind != "exec")

    def _holds_plant(self) -> bool:
        """Whether the plant can be held (``paused``) until the recorder listens: plant_node can, a
        third-party driver is not assumed to."""
        return self.options.plant.kind != "exec"

    # -- recording -------------------------------------------------------------
    def recorder_argv(self) -> list[str]:
        assert self.record is not None and self._record_ready is not None
        # A driver that cannot be held: the recorder is ready once it has matched the driver's
        # topics, and the observer and controller are started only then (start()).
        ready_roles = self.nodes if self._holds_plant() else ("plant",)
        wait_for = [t for short in ready_roles for t in self._loop_topics(short)]
        also = [*(t for short in self.nodes if short not in ready_roles for t in self._loop_topics(short)),
                self.resolve(topics.REFERENCE), self.resolve(topics.DIAGNOSTICS)]
        only = ([self.resolve(t) for t in (*topics.LOOP_TOPICS, topics.CLOCK, topics.DIAGNOSTICS)]
                if self.options.namespace else [])  # this rig's topics, not another's on the domain
        return recording.recorder_argv(self.options.python, self.record, self._record_ready, wait_for, also, only)

    def params_overrides(self) -> dict[str, dict[str, object]]:
        return {s: self.overrides(s, plumbing=False) for s in self.nodes}

    def write_params(self, path: Path) -> Path:
        return write_run_params(path, self.params, self.params_overrides(), self.options.remaps)

    def _start_recording(self) -> None:
        """Recorder + paused plant started: wait for both sides to match, write params.yaml, release."""
        spec = self.record
        assert spec is not None and self.client is not None and self._record_ready is not None
        deadline = time.monotonic() + spec.ready_timeout
        recording.wait_until_ready(self._record_ready, deadline, self._record_check)
        self.write_params(spec.output / "params.yaml")
        if not self._holds_plant():  # a driver publishes from its start: the bag starts now
            self.log(f"recorder subscribed and matched on the {self.process_name('plant')} driver's topics "
                     "(a driver is not held: its samples before this were not recorded); starting the "
                     f"observer and controller; params written to {spec.output / 'params.yaml'}")
            return
        # /diagnostics names the node: "plant_node", "rig2/plant_node" in a namespace (nodes/common.py)
        prefix = f"{self.options.namespace.strip('/')}/" if self.options.namespace else ""
        want = {prefix + node_name(s): self._loop_topics(s) for s in self.nodes}
        self.client.watch_writers(want)
        while not self.client.writers_matched():
            self._record_check(deadline, "the loop publishers did not report every subscriber matched "
                               f"({self.client.writer_report()})")
            time.sleep(0.02)
        self.client.set_plant_parameter("paused", False)
        while not self.client.parameter_done():
            self._record_check(deadline, "the plant did not answer paused:=false")
            time.sleep(0.02)
        ok, reason = self.client.parameter_result()
        if not ok:
            raise LaunchError(f"--record: could not release the plant: {reason}")
        n = sum(len(t) for t in want.values())
        self.log(f"recorder subscribed and matched on {n} loop topics, every publisher matched it: "
                 f"plant released; params written to {spec.output / 'params.yaml'}")

    def _wait_writers_matched(self, short: str) -> None:
        """Wait until node ``short``'s loop publishers report every subscriber (the recorder's) matched."""
        assert self.client is not None and self.record is not None
        prefix = f"{self.options.namespace.strip('/')}/" if self.options.namespace else ""
        self.client.watch_writers({prefix + node_name(short): self._loop_topics(short)})
        deadline = time.monotonic() + self.record.ready_timeout
        while not self.client.writers_matched():
            self._record_check(deadline, f"the {short}'s publishers did not report the recorder matched "
                               f"({self.client.writer_report()})")
            time.sleep(0.02)

    def _record_check(self, deadline: float, what: str) -> None:
        dead = next((c for c in self.children if not c.stopping and c.exited()), None)
        if dead is not None:
            raise LaunchError(f"--record: {dead.name} exited with status {status_text(dead.returncode)} "
                              "before the plant was released")
        if self._stop_requested is not None:
            raise _StopRequested()
        if self.client is not None and self.client.error:
            raise LaunchError(f"--record: graph client failed: {self.client.error}")
        if time.monotonic() > deadline:
            raise LaunchError(f"--record: after {self.record.ready_timeout:g} s {what}")

    def _finish_recording(self) -> None:
        """After the recorder stopped: check the bag was closed; per-topic counts from metadata.yaml."""
        spec = self.record
        if spec is None or self._record_finished or not any(c.role == "recorder" for c in self.children):
            return
        self._record_finished = True
        if self._record_ready is not None:
            self._record_ready.unlink(missing_ok=True)
        if not spec.output.exists():
            self.log(f"no bag was written ({spec.output} does not exist)")
            return
        try:
            if not (spec.output / "metadata.yaml").exists():
                raise LaunchError("no metadata.yaml: the recorder did not close it")
            counts = recording.bag_counts(spec.output)
        except LaunchError as exc:
            self.log(f"bag {spec.output} was not closed cleanly ({exc}); "
                     f"`cartpole record --recover {spec.output}` makes what was flushed a readable bag")
            if not self.incomplete:
                self.incomplete.append("the bag was not closed cleanly")
            return
        self.bag_counts = counts
        self.log(f"bag {spec.output} closed ({spec.storage}): {sum(counts.values())} messages: "
                 + ", ".join(f"{t} {n}" for t, n in counts.items()))

    # -- output --------------------------------------------------------------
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
        console = Console(self.output)
        where = self.options.log_dir
        directory = None
        problem = None
        if where is not False:
            try:
                if where is None or where is True:
                    directory = run_log_dir(self.env)
                else:
                    directory = Path(where)
                    directory.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                problem = f"no log directory ({exc.strerror or exc}: {getattr(exc, 'filename', '')}); console only"
                directory = None
        self.logs = RunLogs(console, directory)
        self.log_dir = directory
        if directory is not None:
            self.env["ROS_LOG_DIR"] = str(directory)  # rcl's own log files of the nodes land there too
            self.log(f"logs: {directory}")
        elif problem:
            self.log(problem)

    def _close_logs(self) -> None:
        if self.logs is None:
            return
        logs, self.logs = self.logs, None
        logs.console.close()
        dropped = logs.console.total_dropped
        if dropped:
            per = ", ".join(f"{n} {k}" for k, n in sorted(logs.console.dropped.items()))
            where = f"; every line is in {logs.directory}" if logs.directory is not None else ""
            logs.line("launch", f"{dropped} lines were not shown on the console (it did not keep up: {per}){where}")
            logs.console.write_now(f"[launch] {dropped} lines were not shown on the console "
                                   f"(it did not keep up: {per}){where}")
        for name, why in sorted(logs.file_errors.items()):
            logs.console.write_now(f"[launch] log file of {name} incomplete: {why}")
        logs.close()

    # -- start ---------------------------------------------------------------
    def _spawn(self, name: str, role: str, argv: list[str], essential: bool, standby: bool = False) -> Child:
        # A standby is pinned once its node is in the graph (_respawn_tick): making the node on
        # the loop's CPU, behind the loop's real-time threads, took up to 20 s on a loaded machine.
        pinned = self.options.cpus if role in NODES and not standby else None
        env = self.env
        if self._stop_at is not None and role in NODES:
            env = {**env, STOP_AT_ENV: f"{self._stop_at:.3f}"}
        if standby:
            env = {**env, STANDBY_ENV: "1"}
        ours = role in NODES and role not in self.options.commands and not (
            role == "plant" and self.options.plant.kind == "exec")  # our node code unblocks them
        child = spawn(name, role, argv, env, essential=essential, cpus=pinned, stdin_pipe=standby,
                      hold_stop_signals=ours)
        assert self.logs is not None
        child.reader = self.logs.follow(name, child.proc.stdout)
        if standby:
            self._standby[role] = child
            self.log(f"standby {name} (pid {child.pid}) ready to replace it (--respawn)")
        else:
            self.children.append(child)
            self.log(f"started {name} (pid {child.pid})" + (f" on CPU {cpus_text(pinned)}" if pinned else ""))
        return child

    def _spawn_standby(self, role: str) -> None:
        """A warm spare for ``role`` (imported, no node yet): a respawn then skips the cold start."""
        if role in self.options.commands or (role == "plant" and self.options.plant.kind == "exec"):
            return  # only our own nodes know how to stand by
        old = self._standby.get(role)
        if old is not None and not old.exited():
            return
        self._spawn(self.process_name(role), role, self.node_argv(role), True, standby=True)

    def _activate_standby(self, role: str) -> Child | None:
        """Tell the standby of ``role`` to go; it becomes the role's process."""
        child = self._standby.pop(role, None)
        if child is None or child.exited():
            return None
        if self._startup_priority(role):
            problem = raise_to_fifo(child.pid, STANDBY_START_PRIORITY)
            if problem:  # e.g. no CAP_SYS_NICE: the node starts at normal priority
                self.log(f"standby {child.name}: SCHED_FIFO {STANDBY_START_PRIORITY} for its start not "
                         f"permitted ({problem}): it starts at normal priority")
        try:
            child.proc.stdin.write(b"go\n")
            child.proc.stdin.flush()
            child.proc.stdin.close()
        except OSError:
            return None
        child.started_at = time.monotonic()
        self.children.append(child)
        self.log(f"standby {child.name} (pid {child.pid}) takes over")
        return child

    def _startup_priority(self, role: str) -> bool:
        """Whether a standby of ``role`` may start at SCHED_FIFO (raise_to_fifo): only when the node
        will put itself at real-time priority anyway (real time, rt_priority > 0)."""
        if self.lockstep:
            return False
        value = self.overrides(role).get("rt_priority", node_parameter(self.params, role, "rt_priority"))
        try:
            priority = int(value) if value is not None else default_priority(self.env)
        except (TypeError, ValueError, CartpoleError):
            return False
        return priority > STANDBY_START_PRIORITY

    def _spawn_node(self, short: str) -> Child:
        if self._stop_requested is not None and not self._respawning:
            raise _StopRequested()  # asked to stop while starting: start no more
        return self._spawn(self.process_name(short), short, self.node_argv(short), True)

    def start(self) -> "Launcher":
        if self.children:
            raise RuntimeError("already started")
        self._started_at = time.monotonic()
        if self._stop_requested is not None:  # a Ctrl-C before the start: nothing to start
            return self
        if self.duration is not None and not self.lockstep:
            slack = STOP_AT_SLACK_S + (self.options.loop_timeout if self._want_client else 0.0)
            self._stop_at = time.time() + self.duration + slack
        self._refuse_second_graph()  # before anything is made: a refused launch leaves nothing behind
        self._open_logs()
        try:
            for extra in self.options.extra:
                if extra.ready_file:
                    Path(extra.ready_file).unlink(missing_ok=True)
                child = self._spawn(extra.name, extra.name, list(extra.argv), extra.essential)
                if extra.ready_file:
                    self._wait_ready(extra, child)
            if self.record is not None:
                self._record_ready = recording.new_ready_file()
                self._spawn("recorder", "recorder", self.recorder_argv(), False)
            if self._want_client:
                from cartpole_ros.orchestration.launch.client import GraphClient

                self.client = GraphClient(self.env, self.options.reference_steps, log=self.log,
                                          lockstep=self.lockstep, reference=self._initial_reference(),
                                          diagnostics=self.record is not None, resolve=self.resolve,
                                          plant_node=self.node_fqn("plant"))
                self.client.start()
                if self.options.respawn:
                    self.client.prepare_triggers([f"{self.node_fqn(r)}/reset" for r in RESET_ORDER
                                                  if r in self.nodes and not (r == "plant" and
                                                                              self.options.plant.kind == "exec")])
            if self.record is not None and not self._holds_plant():
                # The driver publishes from its start and closes no loop by itself: the loop is
                # what is held -- observer and controller start once the recorder listens.
                self._spawn_node("plant")
                self._start_recording()
                # The controller commands nothing before it has estimates: start it first and the
                # observer only once the controller's voltage_cmd publisher reports the recorder
                # matched, so every command the driver applies is in the bag (CI lost the first
                # ~0.5 s of commands to the recorder's discovery of the controller).
                for short in sorted((s for s in self.nodes if s != "plant"), key=lambda s: s != "controller"):
                    self._spawn_node(short)
                    if short == "controller" and "observer" in self.nodes:
                        self._wait_writers_matched(short)
            elif self.record is not None:
                for short in self.nodes:
                    self._spawn_node(short)
                self._start_recording()
            elif self._gated():
                # plant + controller -> (client receives samples and sees the controller's
                # voltage_cmd publisher) -> observer: the plant holds its initial state
                # until the first command, which needs an estimate, so the client sees
                # the loop close (t = 0) and every command, however slow discovery is.
                self._spawn_node("plant")
                self._spawn_node("controller")
                self._wait_for(lambda c: (c.counts["true_state"] or c.counts["joint_states"]) and c.command_publishers,
                               "sample from the plant or no voltage_cmd publisher")
                self._spawn_node("observer")
            else:
                for short in self.nodes:
                    self._spawn_node(short)
            for role in self.options.respawn:
                if role in self.nodes and self.options.respawn_limit > 0 and self._stop_requested is None:
                    self._spawn_standby(role)
        except _StopRequested:
            pass  # a Ctrl-C while starting: wait() stops what was started, exit status 0
        except BaseException:
            self.stop()
            raise
        self._started_at = time.monotonic()
        return self

    def _refuse_second_graph(self) -> None:
        """LaunchError (one line) when the loop topics are already published in this domain and
        namespace: a second graph would fight the first for the rig (issue 8)."""
        if not self.options.graph_check:
            return
        try:
            from cartpole_ros.ros.graph_check import conflict_line, existing_publishers
        except ImportError:  # the graph side of issue 8 not there: the nodes' own checks remain
            return
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = self.env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
        # The domain the nodes will join (self.env), not this process's.
        domain = self.env.get("ROS_DOMAIN_ID", "").strip()
        domain_id = int(domain) if domain.isdigit() else 0
        found = existing_publishers(self.options.namespace or "/", topic_names=owned_topics(self.nodes),
                                    wait_s=GRAPH_CHECK_WAIT_S, domain_id=domain_id)
        line = conflict_line(found, self.options.namespace or "/", domain_id=domain_id)
        if line:
            raise LaunchError(line)

    def _gated(self) -> bool:
        """Real time with a graph client and the whole graph here: start in a gated order."""
        return (self.client is not None and not self.lockstep and set(self.nodes) == set(NODES)
                and not self.options.commands and self.record is None)

    def _wait_for(self, predicate, what: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not predicate(self.client):
            if self.poll() is not None or self._stop_requested is not None or self.client.error:
                return  # wait() reports it
            if time.monotonic() > deadline:
                self.log(f"no {what} after {timeout:g} s: going on")
                return
            time.sleep(0.02)

    def _initial_reference(self) -> float:
        """The controller's ``reference`` parameter (override, else the params file, else 0)."""
        value = self.options.node_params.get("controller", {}).get("reference")
        if value is None:
            value = node_parameter(self.params, "controller", "reference")
        try:
            return float(value) if value is not None else 0.0
        except (TypeError, ValueError):
            return 0.0

    def _wait_ready(self, extra: ExtraProcess, child: Child) -> None:
        deadline = time.monotonic() + extra.ready_timeout
        while not Path(extra.ready_file).exists():
            if child.exited():
                raise LaunchError(f"{extra.name} exited with status {child.returncode} before it was ready")
            if time.monotonic() > deadline:
                raise LaunchError(f"{extra.name} not ready after {extra.ready_timeout:g} s (no {extra.ready_file})")
            time.sleep(0.05)

    # -- run -----------------------------------------------------------------
    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask :meth:`wait` to stop the graph (thread- and signal-safe)."""
        self._signals += 1
        if self._stop_requested is None:
            self._stop_requested = reason

    def elapsed(self) -> float:
        """How long the run has lasted, s, in the time ``duration`` counts.

        * lockstep: simulated time (from /clock);
        * real time with a graph client (reference steps, summary): graph time t,
          i.e. wall seconds since the loop closed (the same t as the steps);
        * otherwise: wall seconds since the nodes were started.
        """
        if self.client is not None:
            if self.lockstep:
                return self.client.sim_elapsed()
            if self.client.t0 is None:
                return 0.0
            return time.time() - self.client.t0
        return 0.0 if self._started_at is None else time.monotonic() - self._started_at

    def _awaiting_last_answer(self) -> bool:
        """Lockstep, the last sample out: its answer not seen yet, and LAST_ANSWER_WAIT_S not over."""
        if not self.lockstep or self.client is None or self.client.last_sample_answered():
            return False
        if self._last_sample_at is None:
            self._last_sample_at = time.monotonic()
        if time.monotonic() - self._last_sample_at < LAST_ANSWER_WAIT_S:
            return True
        self.log(f"the loop did not answer the last sample within {LAST_ANSWER_WAIT_S:g} s")  # once: the run ends
        return False

    def poll(self) -> Child | None:
        """The first essential child that has exited on its own, if any; a non-essential one
        that exited is reported once (one line) and the run goes on, marked incomplete."""
        for child in self.children:
            if child.stopping or not child.exited():
                continue
            if child.essential:
                return child
            child.stopping = True  # reported: not again
            if child.reader is not None:
                child.reader.join(timeout=1.0)  # its last words before ours
            why = f"{child.name} exited with status {status_text(child.returncode)}"
            last = self.logs.last_line.get(child.name) if self.logs is not None else None
            what = "the recording stops here" if child.role == "recorder" else f"no more {child.role}"
            self.incomplete.append(why)
            self.log(f"{why}{f' ({last})' if last and child.returncode and child.returncode > 0 else ''}: "
                     f"{what}; the loop keeps running (this run will end incomplete)")
        return None

    def wait(self, timeout: float | None = None) -> int:
        """Run until the duration, a stop request/signal, an essential process's exit (or
        ``timeout`` wall seconds); stop everything; return the exit status (0 clean and
        complete, 1 failure or incomplete)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        status = 0
        try:
            while True:
                dead = self.poll()
                if dead is not None:
                    if dead.reader is not None:
                        dead.reader.join(timeout=1.0)  # its last words before ours
                    self.failed = f"{dead.name} exited with status {status_text(dead.returncode)}"
                    if self._may_respawn(dead):
                        self._schedule_respawn(dead)
                        continue
                    limit = (f" (respawned {self._respawns[dead.role]} times: the limit)"
                             if dead.role in self.options.respawn else "")
                    self.log(f"{self.failed}{limit}; stopping the others")
                    status = 1
                    break
                if self._respawning:
                    problem = self._respawn_tick()
                    if problem:
                        self.failed = problem
                        self.log(f"{problem}; stopping the nodes")
                        status = 1
                        break
                if self._stop_requested is not None:
                    self.log(f"{self._stop_requested}: stopping the nodes")
                    break
                if self.duration is not None and self.elapsed() >= self.duration - 1e-6:
                    if self._awaiting_last_answer():
                        time.sleep(0.005)
                        continue
                    self.log(f"duration {self.duration:g} s reached: stopping the nodes")
                    # No pause for messages in flight: the nodes stop before the recorder, and a node
                    # stops only once every reader (the recorder's too) acknowledged what it published
                    # (nodes/main.py shut_down); the recorder then takes all it received before closing.
                    break
                if (self.client is not None and self.client.t0 is None and self._started_at is not None
                        and time.monotonic() - self._started_at > self.options.loop_timeout):
                    self.failed = f"the loop did not close within {self.options.loop_timeout:g} s (no command seen)"
                    self.log(f"{self.failed}: stopping the nodes")
                    status = 1
                    break
                if self.client is not None and self.client.error:
                    self.failed = self.client.error
                    self.log(f"graph client failed: {self.failed}; stopping the nodes")
                    status = 1
                    break
                if deadline is not None and time.monotonic() > deadline:
                    self.log("timeout: stopping the nodes")
                    status = 1
                    self.failed = "timeout"
                    break
                time.sleep(0.02)
        finally:
            clean = self.stop()
        if status == 0 and not clean:
            status = 1
            self.failed = "a node did not exit cleanly when asked to stop"
        if status == 0 and self.incomplete:
            status = 1
            self.failed = "run incomplete: " + "; ".join(self.incomplete)
        if self.incomplete:
            self.log("run incomplete: " + "; ".join(self.incomplete))
        self.exit_status = status
        self._close_logs()
        return status

    # -- respawn (recovery module) ----------------------------------------------
    def _may_respawn(self, dead: Child) -> bool:
        return (dead.role in self.options.respawn and self._stop_requested is None
                and self._respawns.get(dead.role, 0) < self.options.respawn_limit
                and self.client is not None and dead.role not in self._respawning)

    def _schedule_respawn(self, dead: Child) -> None:
        from cartpole_ros.orchestration.launch.recovery import OUTPUT_TOPIC, Respawn

        dead.stopping = True  # handled: poll() does not report it again
        n = self._respawns[dead.role] = self._respawns.get(dead.role, 0) + 1
        delay = self.options.respawn_delay
        old = {gid for _name, gid in self.client.publishers(OUTPUT_TOPIC[dead.role])}
        r = self._respawning[dead.role] = Respawn(dead.role, dead.name, time.time(), time.monotonic() + delay, old)
        self.log(f"{self.failed}; respawning it in {delay:g} s ({n} of {self.options.respawn_limit})")
        self.failed = None
        if delay <= 0:
            self._respawn_tick()  # the standby told to go first: making its node is the long part
        # The others reset now, while the new node is being made: the plant holds its initial
        # state (0 V) instead of letting the pendulum fall, and what the new node receives once it
        # is in the graph describes the held state.
        r.reset_wall = time.time()
        self._reset_loop([role for role in RESET_ORDER if role != dead.role])
        r.reset_done_wall = time.time()

    def _respawn_tick(self) -> str | None:
        """Advance the respawns in progress; a reason when one cannot be completed."""
        from cartpole_ros.orchestration.launch.recovery import (CLOSE_TIMEOUT_S, OUTPUT_TOPIC, SETTLE_GAP_S, SETTLE_RESETS,
                                                  SETTLE_S, UP_TIMEOUT_S)

        now = time.monotonic()
        for role, r in list(self._respawning.items()):
            if r.phase == "waiting" and now >= r.due:
                child = self._activate_standby(role) or self._spawn_node(role)
                child.generation = self._respawns[role]
                r.started, r.phase = now, "starting"
            elif r.phase == "starting":
                if r.new_publisher(self.client.publishers(OUTPUT_TOPIC[role])):
                    r.phase, r.in_graph_wall = "started", time.time()
                    child = next((c for c in reversed(self.children) if c.role == role), None)
                    if child is not None and self.options.cpus:
                        pin_threads(child.pid, self.options.cpus)  # beside the loop, as at the start
                elif now - r.started > UP_TIMEOUT_S:
                    return f"respawned {r.name} not in the graph after {UP_TIMEOUT_S:g} s"
            if r.phase == "started" and r.reset_done_wall is not None:
                r.phase = "up"  # the others were reset at the death: the new node closes the loop by itself
                moving, held = self.client.moving_since, self.client.last_held
                if role == "controller" and not (moving is not None and held is not None and moving > held):
                    # A new controller that received the falling pendulum's estimates (made and
                    # matched faster than the reset) latched a trip fault: cleared, it re-arms.
                    self._reset_loop(["controller"])
        for role, r in list(self._respawning.items()):
            if r.phase != "up":
                continue
            moving, held = self.client.moving_since, self.client.last_held
            commands = self.client.counts["voltage_cmd"]
            if commands != r.commands_seen:
                r.commands_seen, r.command_wall = commands, time.time()
            # held by the plant's reset (after the sequence began), then released by a command
            released = moving is not None and held is not None and held >= r.reset_wall and moving > held
            if released and r.released_wall is None:
                r.released_wall = moving
            if r.released_wall is not None and time.time() - r.command_wall > SETTLE_GAP_S:
                # The loop broke again before it settled (a new node's first estimates late: the
                # controller latched a stale-estimate fault): reset again, the plant holds again.
                r.released_wall, r.resets = None, r.resets + 1
                if r.resets > SETTLE_RESETS:
                    return f"the loop did not stay closed after {r.name} was respawned ({SETTLE_RESETS} resets)"
                self.log(f"no command for {SETTLE_GAP_S:g} s while the loop was settling after {r.name} came "
                         f"back: resetting it again ({r.resets} of {SETTLE_RESETS})")
                r.reset_wall = time.time()
                self._reset_loop(RESET_ORDER)
                r.reset_done_wall = time.time()
                continue
            if r.released_wall is not None and time.time() - r.released_wall >= SETTLE_S:
                took = r.released_wall - r.died_wall
                self.recoveries.append({"node": r.name, "died_wall": r.died_wall, "loop_closed_after_s": took,
                                        "in_graph_after_s": r.in_graph_wall - r.died_wall,
                                        "reset_done_after_s": r.reset_done_wall - r.died_wall})
                again = f", after {r.resets} more reset(s)" if r.resets else ""
                self.log(f"loop closed again {took:.2f} s after {r.name} died (loop reset and held after "
                         f"{r.reset_done_wall - r.died_wall:.2f} s, new {r.name} in the graph after "
                         f"{r.in_graph_wall - r.died_wall:.2f} s; the plant released by its first valid command"
                         f"{again}; commanding since for {SETTLE_S:g} s)")
                del self._respawning[role]
                if self._respawns.get(role, 0) < self.options.respawn_limit:
                    self._spawn_standby(role)  # now, not while the loop was coming back
            elif time.time() - r.reset_wall > CLOSE_TIMEOUT_S:
                return f"the loop did not close again within {CLOSE_TIMEOUT_S:g} s of the reset after {r.name}"
        return None

    def _reset_loop(self, order: Sequence[str]) -> None:
        """The reset sequence (recovery module): each loop node's ~/reset, in order."""
        done = []
        for role in order:
            if role not in self.nodes:
                continue
            fqn = self.node_fqn(role)
            if role == "plant" and self.options.plant.kind == "exec":
                from cartpole_ros.orchestration.launch.recovery import OUTPUT_TOPIC

                names = [n for n, _gid in self.client.publishers(OUTPUT_TOPIC["plant"])]
                fqn = names[-1] if names else fqn
            t = time.monotonic()
            ok, message = self.client.call_trigger(f"{fqn}/reset", timeout=RESET_CALL_TIMEOUT_S)
            if ok:
                done.append(f"{fqn.rsplit('/', 1)[-1]} ({time.monotonic() - t:.2f} s)")
            else:
                self.log(f"reset of {fqn} failed: {message}; going on")
        self.log("loop reset: " + (", ".join(done) if done else "nothing answered"))

    def run(self) -> int:
        """start() + wait() with SIGINT/SIGTERM forwarded (main thread only)."""
        restore = {}
        if threading.current_thread() is threading.main_thread():

            def on_signal(signum, _frame):
                self.request_stop(f"got {signal.Signals(signum).name}")

            for sig in (signal.SIGINT, signal.SIGTERM):
                restore[sig] = signal.signal(sig, on_signal)
        try:
            self.start()
            return self.wait()
        finally:
            self._close_logs()
            for sig, handler in restore.items():
                signal.signal(sig, handler)

    # -- stop ----------------------------------------------------------------
    def stop(self) -> bool:
        """SIGINT every process group, wait ``grace`` s, then SIGTERM, then SIGKILL.

        Nodes are stopped before the other processes (the recorder sees the end).
        Returns True when every essential process still running exited cleanly."""
        nodes = [c for c in self.children if c.role in NODES]
        others = [c for c in self.children if c not in nodes]
        signals_before = self._signals
        hurry = lambda: self._signals > signals_before + 1  # noqa: E731
        clean = stop_children(nodes, self.grace, self.log, hurry)
        spares, self._standby = list(self._standby.values()), {}
        stop_children(spares, self.grace, lambda _text: None, hurry)  # never part of the run
        running = [c for c in others if not c.exited()]
        clean_others = stop_children(others, max(self.grace, RECORDER_GRACE_S) if self.record else self.grace,
                                     self.log, hurry)
        if any(c.essential for c in others):
            clean &= clean_others
        for c in running:
            if not c.essential and c.returncode not in CLEAN_EXIT:
                self.incomplete.append(f"{c.name} exited with status {status_text(c.returncode)} while stopping")
        if self.client is not None:
            self.client.stop()
        for child in [*self.children, *spares]:
            killpg(child.pid, signal.SIGKILL)  # whatever a process left in its group
            if child.reader is not None:
                child.reader.join(timeout=2.0)
        if self.record is not None and not self._record_finished:
            self._finish_recording()
        return clean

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
        return None if self.client is None else self.client.summary()


def launch(**kwargs) -> int:
    """Build a :class:`Launcher` from keyword arguments and :meth:`Launcher.run` it."""
    return Launcher(**kwargs).run()
