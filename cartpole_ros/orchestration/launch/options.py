"""What the user asks of ``cartpole launch``, parsed and checked (no processes, no rclpy).

Each parser takes the text of one option and returns a plain value, or raises
:class:`LaunchError` naming the option and what is wrong with it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable

from cartpole_ros.core.cpus import format_cpu_list, parse_cpu_list
from cartpole_ros.orchestration.launch.errors import LaunchError  # noqa: F401 (raised here; its home is errors.py)

NODES = ("plant", "observer", "controller")  # the loop, in graph order
ESSENTIAL = NODES  # their death ends the run (unless respawned); recorder and viewers are not




def node_name(short: str) -> str:
    return short if short.endswith("_node") else f"{short}_node"


def short_name(name: str) -> str:
    return name[: -len("_node")] if name.endswith("_node") else name


def parse_nodes(text: str | Iterable[str] | None, option: str = "--nodes") -> tuple[str, ...]:
    """'plant,observer' -> ('plant', 'observer') in graph order; None -> all three."""
    if text is None:
        return NODES
    items = [t.strip() for t in text.split(",")] if isinstance(text, str) else [str(t).strip() for t in text]
    chosen = []
    for item in items:
        short = short_name(item)
        if short not in NODES:
            raise LaunchError(f"{option}: unknown node {item!r} (choose from {', '.join(NODES)})")
        if short not in chosen:
            chosen.append(short)
    if not chosen:
        raise LaunchError(f"{option}: no node given")
    return tuple(n for n in NODES if n in chosen)


@dataclass(frozen=True)
class ReferenceStep:
    value: float  # m
    at: float  # s after the graph's first sample

    def __str__(self) -> str:
        return f"{self.value:g}@{self.at:g}"


def parse_reference_step(text: str) -> ReferenceStep:
    """'0.5@3' -> ReferenceStep(0.5 m, at 3 s)."""
    value_s, sep, at_s = str(text).partition("@")
    try:
        if not sep:
            raise ValueError
        value, at = float(value_s), float(at_s)
    except ValueError:
        raise LaunchError(f"--reference-step: expected METRES@SECONDS (e.g. 0.5@3), got {text!r}") from None
    if not (math.isfinite(value) and math.isfinite(at) and at >= 0):
        raise LaunchError(f"--reference-step: {text!r} must be finite with a time >= 0")
    return ReferenceStep(value, at)


def auto_cpu(allowed: Iterable[int] | None = None, occupied: dict[int, int] | None = None) -> int:
    """The CPU ``--cpu-affinity auto`` pins a graph's nodes to: of the CPUs this process may use,
    the one with the fewest nodes of other graphs on this machine already pinned to it, the lowest
    on a tie -- so one graph alone takes the lowest CPU, and a second rig's graph (``--namespace``)
    goes beside the first rather than onto its CPU (two 500 Hz graphs on one CPU of a 2-core
    machine lost the pendulum in CI)."""
    allowed = sorted(os.sched_getaffinity(0) if allowed is None else allowed)
    if occupied is None:
        from cartpole_ros.orchestration.launch.processes import pinned_rig_nodes  # (processes imports this module)

        occupied = pinned_rig_nodes()
    return min(allowed, key=lambda cpu: (occupied.get(cpu, 0), cpu))


# Above this loop rate ``auto`` gives the graph every allowed CPU instead of one.  Measured on the
# 2-core machine (AMD EPYC, 2026-12-22), `cartpole launch --duration 8`, real time, SCHED_FIFO 50:
#   1 kHz: the three nodes use 92 % of one CPU (plant 33.5 %, observer 35.5 %, controller 23 %,
#          /proc utime+stime over 2 s), so on one CPU any extra load starves the loop: samples
#          answered after the next one 7.6 % and 42.7 % quiet, 19.0 % beside two CPU-bound processes,
#          and in 2 of ~10 suite runs the controller fell ~50 ms behind and the pendulum fell;
#          on both CPUs (0-1) 0.70 % quiet, 0.65 % and 0.69 % beside the two processes;
#   500 Hz (beside the two processes, 10 s): one CPU 0.36 % / 0.31 %, estimate age max 3.8-4.1 ms;
#          both CPUs 0.34 % / 0.59 %, max 20-21 ms -- one CPU stays the better choice there.
AUTO_ONE_CPU_MAX_HZ = 500.0


def auto_cpus(rate_hz: float | None = None, allowed: Iterable[int] | None = None,
              occupied: dict[int, int] | None = None) -> set[int]:
    """The CPUs ``--cpu-affinity auto`` pins a graph's nodes to, for loop rate ``rate_hz`` (Hz):
    one (:func:`auto_cpu`) up to :data:`AUTO_ONE_CPU_MAX_HZ`, else every CPU this process may use
    (the three nodes need most of one CPU above it; None = the default 500 Hz)."""
    allowed = sorted(os.sched_getaffinity(0) if allowed is None else allowed)
    if rate_hz is not None and rate_hz > AUTO_ONE_CPU_MAX_HZ and len(allowed) > 1:
        return set(allowed)
    return {auto_cpu(allowed, occupied)}


def parse_cpu_affinity(text: str | Iterable[int] | None, rate_hz: float | None = None) -> set[int] | None:
    """'0' / '0,1' / '0-1' -> {0, 1}; 'auto' -> :func:`auto_cpus` for loop rate ``rate_hz`` (Hz):
    one CPU, the least occupied by other graphs' nodes, the lowest on a tie, or above 500 Hz every
    allowed CPU; None, '' or 'none' -> None (no pinning)."""
    if text is None or (isinstance(text, str) and text.strip().lower() in ("", "none", "off")):
        return None
    if isinstance(text, str) and text.strip().lower() == "auto":
        return auto_cpus(rate_hz)
    try:
        cpus = parse_cpu_list(text) if isinstance(text, str) else {int(c) for c in text}
    except ValueError:
        raise LaunchError(f"--cpu-affinity: bad CPU list {text!r} (e.g. 0 or 0,1 or 0-1)") from None
    available = os.sched_getaffinity(0)
    if not cpus or not cpus <= available:
        raise LaunchError(
            f"--cpu-affinity: CPUs {sorted(cpus)} not all available (this process may use {sorted(available)})"
        )
    return cpus


def format_param(value) -> str:
    """A Python value as a ``-p name:=value`` literal (YAML flow style)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(format_param(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else (".nan" if value != value else ("-.inf" if value < 0 else ".inf"))
    return str(value)


cpus_text = format_cpu_list  # {1, 0} -> '0,1' (the launcher's log lines)


@dataclass(frozen=True)
class PlantSpec:
    """``--plant``: what plays the plant role.

    kind : "sim" (plant_node with the simulator), "serial" (plant_node with
        ``-p rig_backend:=serial:PORT[,baud]``: the hardware backend), or "exec" (a
        third-party driver executable started in place of plant_node)
    backend : the ``rig_backend`` value passed to plant_node (None for sim and exec)
    path : the driver executable (exec)
    """

    kind: str = "sim"
    backend: str | None = None
    path: str | None = None

    @property
    def process_name(self) -> str:
        """The name its output lines and log file get."""
        return os.path.basename(self.path) if self.kind == "exec" and self.path else "plant_node"

    def __str__(self) -> str:
        return {"sim": "sim", "serial": self.backend or "serial", "exec": f"exec:{self.path}"}[self.kind]


def parse_plant(text: str | PlantSpec | None) -> PlantSpec:
    """'sim' | 'serial:PORT[,baud]' | 'exec:PATH' -> PlantSpec."""
    if text is None or isinstance(text, PlantSpec):
        return text or PlantSpec()
    kind, sep, rest = str(text).strip().partition(":")
    if kind == "sim" and not sep:
        return PlantSpec()
    if kind == "serial" and rest.strip():
        port, _, baud = rest.partition(",")
        if not port.strip():
            raise LaunchError(f"--plant {text!r}: expected serial:PORT[,BAUD], e.g. serial:/dev/ttyACM0,115200")
        if baud and not (baud.strip().isdigit() and int(baud) > 0):
            raise LaunchError(f"--plant {text!r}: baud rate {baud!r} is not a positive whole number")
        return PlantSpec("serial", backend=f"serial:{rest.strip()}")
    if kind == "exec" and rest.strip():
        path = os.path.expanduser(rest.strip())
        if not os.path.isfile(path):
            raise LaunchError(f"--plant exec:{path}: no such file")
        if not os.access(path, os.X_OK):
            raise LaunchError(f"--plant exec:{path}: not executable")
        return PlantSpec("exec", path=os.path.abspath(path))
    raise LaunchError(f"--plant {text!r}: expected sim, serial:PORT[,BAUD] or exec:PATH")


def parse_respawn(text: str | Iterable[str] | bool | None) -> tuple[str, ...]:
    """--respawn: None/False -> (); True or '' -> every loop node; 'controller,observer' -> those."""
    if text is None or text is False:
        return ()
    if text is True or (isinstance(text, str) and not text.strip()):
        return NODES
    return parse_nodes(text, option="--respawn")


def parse_namespace(text: str | None) -> str:
    """--namespace NS -> '/NS' ('' for the default namespace); ROS name rules, one line if not."""
    if text is None or not str(text).strip("/ "):
        return ""
    ns = "/" + str(text).strip().strip("/")
    for part in ns[1:].split("/"):
        if not part or not (part[0].isalpha() or part[0] == "_") or not all(c.isalnum() or c == "_" for c in part):
            raise LaunchError(f"--namespace {text!r}: not a ROS namespace (letters, digits and _, "
                              "each part starting with a letter or _)")
    return ns
