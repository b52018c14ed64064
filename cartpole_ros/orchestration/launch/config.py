"""What a launch is asked to do: :class:`LaunchOptions` (checked, no processes) and :class:`ExtraProcess`.

The parsers of the single options are :mod:`cartpole_ros.orchestration.launch.options`';
:meth:`LaunchOptions.check` puts them together and checks what depends on several options.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence, TextIO

from cartpole_ros.orchestration.launch.options import (
    NODES,
    LaunchError,
    PlantSpec,
    ReferenceStep,
    parse_cpu_affinity,
    parse_namespace,
    parse_nodes,
    parse_plant,
    parse_reference_step,
    parse_respawn,
    short_name,
)
from cartpole_ros.orchestration.launch.params import check_params_file, default_params_path, node_parameter
from cartpole_ros.orchestration.launch.recording import RecordSpec

DEFAULT_GRACE_S = 5.0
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
        see :mod:`~cartpole_ros.orchestration.launch.supervisor` for the clock it
        counts on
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
