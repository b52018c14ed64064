"""``cartpole launch --record DIR``: the recorder beside the loop, and a lossless start.

The recorder (``cartpole record``) is started with the graph, the plant with
``paused:=true`` (no sample is taken, in real time or lockstep) and every loop
publisher with a deeper history (``qos_overrides.<topic>.publisher.depth``).  The
plant is released (``paused:=false``, a parameter call of the graph client) only
once

  1. the recorder is subscribed to every loop topic and *its* subscriptions have
     matched every publisher (``cartpole record --ready-when matched``), and
  2. every loop publisher has matched every subscription visible in the graph
     (the nodes' ``subscribers <topic>`` counts on /diagnostics),

so neither side of the asymmetric DDS discovery can lose the first samples.  The
run's parameter file is written to ``DIR/params.yaml``.  At the end the nodes are
stopped first, then the recorder (SIGINT: the bag is closed, metadata.yaml
written); the per-topic counts are read back from metadata.yaml with rosbags.

The recorder is not essential: when it dies or fails (disk full) the loop keeps
running, the launcher says so in one line and the run ends "incomplete".
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from cartpole_ros.ros import topics
from cartpole_ros.orchestration.launch.options import LaunchError

# Publisher history of the loop topics under --record (samples a reliable writer can still
# re-send to a reader that matched late or fell behind: 4 s at 500 Hz, ~2 s of lockstep).
RECORD_PUBLISHER_DEPTH = 2000
RECORD_SUBSCRIBER_DEPTH = 5000  # the recorder's queue (taken every 10 ms)
# Loop publishers per role (what the recorder waits for; /clock only in lockstep).
LOOP_PUBLISHERS = {
    "plant": (topics.JOINT_STATES, topics.TRUE_STATE, topics.APPLIED_VOLTAGE),
    "observer": (topics.STATE_ESTIMATE,),
    "controller": (topics.VOLTAGE_CMD,),
}
# -p names that are recording plumbing, not part of the experiment (kept out of params.yaml).
PLUMBING = ("paused", "qos_overrides.")


@dataclass
class RecordSpec:
    """``--record DIR``: record the run into the bag directory ``output`` (must not exist)."""

    output: Path
    storage: str = "mcap"
    ready_timeout: float = 30.0  # wall seconds for the recorder + publishers to match
    publisher_depth: int = RECORD_PUBLISHER_DEPTH
    extra_args: list[str] = field(default_factory=list)  # more `cartpole record` arguments

    def __post_init__(self) -> None:
        self.output = Path(self.output)
        if self.storage not in ("mcap", "sqlite3"):
            raise LaunchError(f"--storage: unknown storage {self.storage!r} (choose mcap or sqlite3)")

    def check(self) -> None:
        out = self.output
        if out.exists() or out.is_symlink():
            raise LaunchError(f"--record {out}: already exists; not overwriting it")
        if not out.parent.is_dir():
            raise LaunchError(f"--record {out}: parent directory {out.parent} does not exist")


def loop_topics(role: str, lockstep: bool, resolve: Callable[[str], str] = lambda t: t,
                simulator: bool = True, plant_node: bool = True) -> tuple[str, ...]:
    """The loop topics ``role`` publishes (resolved in the run's namespace); a rig that is not the
    simulator has no true state; a third-party driver (not ``plant_node``) is not assumed to
    publish the applied-voltage readback."""
    names = LOOP_PUBLISHERS.get(role, ())
    if role == "plant" and not simulator:
        names = tuple(t for t in names if t != topics.TRUE_STATE)
    if role == "plant" and not plant_node:
        names = tuple(t for t in names if t != topics.APPLIED_VOLTAGE)
    if role == "plant" and lockstep:
        names = (*names, topics.CLOCK)
    return tuple(resolve(t) for t in names)


def recorder_argv(python: str, spec: RecordSpec, ready_file: Path, wait_for: Sequence[str],
                  also: Sequence[str], only: Sequence[str] = ()) -> list[str]:
    """``only``: record these topics and no others (default: the recorder's selection, every
    /cartpole/* topic + /clock + /diagnostics -- in a namespace that would take in the default
    namespace's rig as well)."""
    return [
        python, "-m", "cartpole_ros.cli.main", "record", *only, "-o", str(spec.output), "--storage", spec.storage,
        "--wait-for", ",".join(wait_for), "--ready-when", "matched", "--ready-file", str(ready_file),
        "--subscribe", ",".join(also), "--depth", str(RECORD_SUBSCRIBER_DEPTH),
        *spec.extra_args,
    ]


def new_ready_file() -> Path:
    """A path the recorder writes once it is ready (not created: its existence is the signal)."""
    fd, ready = tempfile.mkstemp(prefix="cartpole_record_ready_", suffix=".json")
    os.close(fd)
    path = Path(ready)
    path.unlink()
    return path


def bag_counts(bagdir: Path) -> dict[str, int]:
    """Per-topic message counts of a closed bag, from its metadata.yaml (read with rosbags).

    Raises LaunchError saying why the bag is not readable (not closed cleanly...)."""
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    try:
        with Reader(bagdir) as reader:
            counts: dict[str, int] = {}
            for conn in reader.connections:
                counts[conn.topic] = counts.get(conn.topic, 0) + int(conn.msgcount)
    except (ReaderError, OSError, KeyError, TypeError, ValueError) as exc:
        raise LaunchError(f"{type(exc).__name__}: {exc}".replace("\n", " ")) from None
    return dict(sorted(counts.items()))


def wait_until_ready(ready_file: Path, deadline: float, check: Callable[[float, str], None]) -> None:
    """Wait for the recorder's ready file; ``check(deadline, what)`` raises when it is hopeless."""
    while not ready_file.exists():
        check(deadline, "the recorder's subscriptions did not match every loop publisher")
        time.sleep(0.02)
