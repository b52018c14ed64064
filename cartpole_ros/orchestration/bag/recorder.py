"""The recorder: an rclpy node that writes serialized messages into a rosbag2 bag.

* Topics: the ones named, or by default every ``/cartpole/*`` topic plus
  ``/clock`` and ``/diagnostics``; the graph is re-checked every
  ``rescan_period`` so topics that appear later are recorded too.
* QoS: a topic is subscribed once a publisher is seen, with a profile that
  matches every offered profile (:mod:`cartpole_ros.orchestration.bag.qos`); a topic in
  ``wait_for`` whose type is known (contract topics, or ``TOPIC:TYPE``) is
  subscribed at once, RELIABLE/VOLATILE, without waiting for the rescan.  The
  offered profiles are stored in the bag metadata.
* Ready file: written once every ``wait_for`` topic is subscribed (and matched
  to the publishers seen so far; see :meth:`Recorder.ready`), so a launcher can
  start the recorder, wait for the file, then start the nodes.
* Data: ``raw=True`` subscriptions (no deserialisation) with a deep queue
  (``depth``).  There is no executor: every ``poll_period`` the recorder takes
  all queued messages of every subscription (``Subscription.handle.take_message``,
  the call rclpy's executor makes, without its ~0.2 ms per-message task and
  wait-set overhead) and writes them sorted by reception time.  The log time
  is the DDS reception timestamp (system clock, ns), so polling does not
  change it.  :func:`cartpole_ros.orchestration.bag.writer.checkpoint` every
  ``flush_period`` bounds both memory and what a SIGKILL can lose.
* Stop: SIGINT/SIGTERM (or ``duration``): a last take of everything received,
  then the bag is closed (MCAP summary + metadata.yaml).
* Discovery: ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to ``LOCALHOST``, as for
  ``cartpole launch``; the start-up line names the domain and the range, and a
  recorder that has found no publisher of any selected topic after
  ``discovery_warning_s`` says so (with the domain), as it does at the end when
  nothing was recorded -- the usual cause is a graph on another ``ROS_DOMAIN_ID``.
"""

from __future__ import annotations

import errno
import faulthandler
import json
import os
import shutil
import signal
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from rclpy.exceptions import InvalidHandle
from rosbags.interfaces import Connection, Qos, QosReliability
from rosbags.rosbag2 import Writer

from cartpole_ros.ros import topics
from cartpole_ros.orchestration.bag import qos as qosmod
from cartpole_ros.orchestration.bag.common import (SignalSafeEvent, StopFlag, message_class, normalize_topic, print_counts,
                                     ros_environment, tool_node)
from cartpole_ros.orchestration.bag.format import jazzy_typestore, one_line
from cartpole_ros.orchestration.bag.writer import checkpoint, open_writer
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.ros.internals import storage_file, subscription_handle, take_serialized

DEFAULT_PREFIX = topics.NAMESPACE + "/"
DEFAULT_EXTRA = (topics.CLOCK, topics.DIAGNOSTICS)
CLOSING_REPORT_S = 10.0  # s after the stop: still closing -> the stacks on stderr (faulthandler)
STACK_DUMP_SIGNAL = signal.SIGUSR1  # the same as cartpole_ros.orchestration.launch.processes.STACK_DUMP_SIGNAL

# Types of the topic contract (docs/interfaces.md), so --wait-for can subscribe
# before the publisher exists.
KNOWN_TYPES: dict[str, str] = {
    topics.JOINT_STATES: "sensor_msgs/msg/JointState",
    topics.VOLTAGE_CMD: "sensor_msgs/msg/JointState",
    topics.STATE_ESTIMATE: "sensor_msgs/msg/JointState",
    topics.TRUE_STATE: "sensor_msgs/msg/JointState",
    topics.REFERENCE: "std_msgs/msg/Float64",
    topics.CLOCK: "rosgraph_msgs/msg/Clock",
    topics.DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}


@dataclass(frozen=True)
class RecordOptions:
    output: Path
    storage: str = "mcap"
    topics: tuple[str, ...] = ()  # empty: the default selection
    wait_for: tuple[str, ...] = ()  # "TOPIC" or "TOPIC:TYPE"
    early: tuple[str, ...] = ()  # subscribed at start like wait_for, but not needed for the ready file
    ready_file: Path | None = None
    ready_when: str = "subscribed"  # or "matched": every --wait-for topic has a matched publisher
    duration: float | None = None  # stop after this many seconds
    rescan_period: float = 0.5
    flush_period: float = 1.0
    poll_period: float = 0.01
    depth: int = 1000
    discovery_warning_s: float = 5.0  # warn when no publisher of a selected topic was found by then


def parse_wait_for(items: Iterable[str]) -> dict[str, str | None]:
    """{'/topic': 'pkg/msg/Type' or None} from 'TOPIC' / 'TOPIC:TYPE' items."""
    out: dict[str, str | None] = {}
    for item in items:
        topic, sep, msgtype = item.partition(":")
        name = normalize_topic(topic, "--wait-for topic")
        if sep:
            if msgtype.count("/") != 2 or not all(msgtype.split("/")):
                raise CartpoleError(f"--wait-for {item!r}: type must look like pkg/msg/Name")
            out[name] = msgtype
        else:
            out[name] = KNOWN_TYPES.get(name)
    return out


@dataclass
class _Topic:
    name: str
    msgtype: str
    subscription: Any
    reliable: bool
    connection: Connection | None = None
    count: int = 0
    matched: int = 0  # publishers matched (reader side), as last logged


@dataclass
class _Log:
    stream: TextIO
    warned: set[str] = field(default_factory=set)

    def info(self, text: str) -> None:
        print(f"cartpole record: {text}", file=self.stream, flush=True)

    def warn_once(self, key: str, text: str) -> None:
        if key not in self.warned:
            self.warned.add(key)
            self.info(f"warning: {text}")


def _never_called(*_args: object) -> None:
    """Subscriptions need a callback; the recorder takes messages itself (no executor)."""


class Recorder:
    """Subscribes, polls and writes; :func:`run_recorder` drives it."""

    def __init__(self, node: Any, writer: Writer, options: RecordOptions, log: _Log) -> None:
        self.node = node
        self.writer = writer
        self.options = options
        self.log = log
        self.explicit = tuple(normalize_topic(t) for t in options.topics)
        self.wait_for = parse_wait_for(options.wait_for)
        self.early = {k: v for k, v in parse_wait_for(options.early).items() if k not in self.wait_for}
        self.typestore = jazzy_typestore()
        self.topics: dict[str, _Topic] = {}
        self.total = 0
        self.publishers_found = False  # any selected topic has had a publisher (discovery works)
        for name, msgtype in {**self.wait_for, **self.early}.items():
            if msgtype is not None:
                self._subscribe(name, msgtype, None)

    # -- selection ---------------------------------------------------------
    def selected(self, name: str) -> bool:
        if name in self.wait_for or name in self.early:
            return True
        if self.explicit:
            return name in self.explicit
        return name.startswith(DEFAULT_PREFIX) or name in DEFAULT_EXTRA

    # -- subscriptions -----------------------------------------------------
    def _offers(self, name: str) -> list[Qos]:
        return [qosmod.qos_to_bag(i.qos_profile) for i in self.node.get_publishers_info_by_topic(name)]

    def _subscribe(self, name: str, msgtype: str, offers: list[Qos] | None) -> None:
        if msgtype not in self.typestore.types:
            self.log.warn_once(
                f"type:{name}", f"{name}: {msgtype} is not a ROS 2 Jazzy standard type; not recorded"
            )
            return
        cls = message_class(msgtype)
        if cls is None:
            self.log.warn_once(f"type:{name}", f"{name}: type {msgtype} is not installed; not recorded")
            return
        depth = self.options.depth
        if offers is None:
            profile = qosmod.default_subscription_qos(depth)
        else:
            profile = qosmod.subscription_qos(offers, depth)
        old = self.topics.get(name)
        if old is not None:
            self._take(old, [])  # keep what the old subscription already received
        sub = self.node.create_subscription(cls, name, _never_called, profile, raw=True)
        rec = _Topic(name, msgtype, sub, qosmod.is_reliable(profile))
        if old is not None:
            rec.connection, rec.count = old.connection, old.count
            self.node.destroy_subscription(old.subscription)
        self.topics[name] = rec
        self.log.info(f"subscribed {name} [{msgtype}] {qosmod.describe(profile)}")

    def rescan(self) -> None:
        """Subscribe to selected topics that have publishers; fix incompatible QoS."""
        for name, types in self.node.get_topic_names_and_types():
            if not self.selected(name):
                continue
            if len(types) != 1:
                self.log.warn_once(f"types:{name}", f"{name} has several types {types}; not recorded")
                continue
            rec = self.topics.get(name)
            if rec is not None:
                if rec.msgtype != types[0]:
                    self.log.warn_once(
                        f"retype:{name}", f"{name} is now {types[0]}, recorded as {rec.msgtype}"
                    )
                elif rec.reliable:
                    offers = self._offers(name)
                    if any(q.reliability == QosReliability.BEST_EFFORT for q in offers):
                        self.log.info(f"{name}: a best-effort publisher appeared; resubscribing")
                        self._subscribe(name, rec.msgtype, offers)
                continue
            offers = self._offers(name)
            if offers:
                self._subscribe(name, types[0], offers)

    def ready(self) -> bool:
        """Every --wait-for topic is subscribed and matched to every publisher seen so far.

        ``ready_when="subscribed"``: zero publishers is fine, so the launcher can
        start the recorder first, wait for the ready file, then start the nodes.
        ``"matched"``: each topic also needs a matched publisher (start the
        publishers first, held back).  See docs/bags.md on why the difference
        matters for the first messages (DDS discovery is asymmetric).
        """
        need = 1 if self.options.ready_when == "matched" else 0
        for name in self.wait_for:
            rec = self.topics.get(name)
            if rec is None:
                return False
            matched = rec.subscription.get_publisher_count()
            if matched < need or matched < self.node.count_publishers(name):
                return False
        return True

    def log_matches(self) -> None:
        """'matched TOPIC: N publisher(s)' on stderr whenever a count changes."""
        for rec in self.topics.values():
            matched = rec.subscription.get_publisher_count()
            if matched:
                self.publishers_found = True
            if matched != rec.matched:
                rec.matched = matched
                self.log.info(f"matched {rec.name}: {matched} publisher(s)")

    # -- data ----------------------------------------------------------------
    def _take(self, rec: _Topic, batch: list[tuple[int, _Topic, bytes]]) -> None:
        sub = rec.subscription
        try:
            with subscription_handle(sub) as handle:
                for _ in range(2 * self.options.depth):  # bounded even under a flood
                    taken = take_serialized(sub, handle)
                    if taken is None:
                        break
                    data, info = taken
                    stamp = int(info.get("received_timestamp") or 0) if isinstance(info, dict) else 0
                    batch.append((stamp if stamp > 0 else time.time_ns(), rec, data))
        except InvalidHandle:
            return

    def poll(self) -> int:
        """Take every queued message of every subscription; write them in time order."""
        batch: list[tuple[int, _Topic, bytes]] = []
        for rec in list(self.topics.values()):
            self._take(rec, batch)
        batch.sort(key=lambda item: item[0])
        for stamp, rec, data in batch:
            if rec.connection is None:
                rec.connection = self._add_connection(rec)
            self.writer.write(rec.connection, stamp, data)
            rec.count += 1
        self.total += len(batch)
        return len(batch)

    def _add_connection(self, rec: _Topic) -> Connection:
        return self.writer.add_connection(
            rec.name,
            rec.msgtype,
            typestore=self.typestore,
            offered_qos_profiles=self._offers(rec.name),
        )

    def finish(self) -> None:
        """Take what is left; list subscribed topics that got no message in the metadata too."""
        while self.poll():
            pass
        for rec in self.topics.values():
            if rec.connection is None:
                rec.connection = self._add_connection(rec)

    def counts(self) -> dict[str, int]:
        return {name: rec.count for name, rec in sorted(self.topics.items())}

    def graph_hint(self, where: str) -> str:
        """What this recorder sees of the graph, for the 'nothing found' warnings."""
        try:
            me = self.node.get_name()
            nodes = sorted(n for n in self.node.get_node_names() if n != me)
        except Exception:  # noqa: BLE001 - only a hint
            nodes = []
        seen = ", ".join(nodes[:8]) + (" ..." if len(nodes) > 8 else "") if nodes else "none"
        return (f"on {where}; other nodes visible: {seen}. Is the graph on the same ROS_DOMAIN_ID "
                "and ROS_AUTOMATIC_DISCOVERY_RANGE? (`cartpole launch --record DIR` records with the "
                "graph's own environment)")


NO_SPACE = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


def disk_full_line(output: Path, exc: OSError, messages: int | None) -> str:
    """One line: which bag, which path filled up, how much space is left, what to do."""
    where = getattr(exc, "filename", None) or output
    try:
        usage = shutil.disk_usage(output if output.exists() else output.parent)
        space = f"{usage.free} bytes free of {usage.total}"
    except OSError:
        space = "free space unknown"
    got = f" after {messages} messages" if messages is not None else ""
    return (f"{where}: {os.strerror(exc.errno)} ({space}): recording stopped{got}; what was flushed is "
            f"kept -- `cartpole record --recover {output}` makes it a readable bag")


def _abandon(writer: Writer) -> None:
    """Close the storage file without writing anything more (the disk is full or the close failed)."""
    try:
        writer.abort()
    except Exception:  # noqa: BLE001 - its buffered tail cannot be written either; the file is closed
        bio = storage_file(writer)
        try:
            if bio is not None:
                bio.close()
        except Exception:  # noqa: BLE001
            pass


def _write_ready_file(path: Path, recorder: Recorder) -> None:
    tmp = path.with_name(path.name + ".tmp")
    payload = {
        "pid": os.getpid(),
        "output": str(recorder.options.output),
        "topics": sorted(recorder.topics),
    }
    tmp.write_text(json.dumps(payload) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _check(options: RecordOptions) -> None:
    if options.depth < 1:
        raise CartpoleError(f"--depth must be at least 1, not {options.depth}")
    if options.flush_period <= 0:
        raise CartpoleError(f"--flush-period must be positive, not {options.flush_period}")
    if options.rescan_period <= 0 or options.poll_period <= 0:
        raise CartpoleError("rescan and poll periods must be positive")
    if options.duration is not None and options.duration <= 0:
        raise CartpoleError(f"--duration must be positive, not {options.duration}")
    if options.ready_when not in ("subscribed", "matched"):
        raise CartpoleError(f"--ready-when must be subscribed or matched, not {options.ready_when!r}")
    if options.discovery_warning_s <= 0:
        raise CartpoleError("discovery_warning_s must be positive")
    if options.ready_file is not None and not options.wait_for:
        raise CartpoleError("--ready-file needs --wait-for TOPIC,... (what to be ready for)")
    for name in options.topics:
        normalize_topic(name)
    parse_wait_for(options.wait_for)
    parse_wait_for(options.early)


def run_recorder(
    options: RecordOptions, out: TextIO = sys.stdout, err: TextIO = sys.stderr
) -> dict[str, int]:
    """Record until SIGINT/SIGTERM (or ``options.duration``); returns per-topic counts."""
    _check(options)
    where = ros_environment()  # before rclpy.init: the same discovery default as `cartpole launch`
    log = _Log(err)
    if options.ready_file is not None and options.ready_file.exists():
        options.ready_file.unlink()
    writer = open_writer(options.output, options.storage, "record")
    started = time.monotonic()
    # A launcher about to kill this process for not stopping sends STACK_DUMP_SIGNAL first:
    # every thread's Python stack reaches the log, even with the main thread stuck in C.
    faulthandler.register(STACK_DUMP_SIGNAL, file=sys.stderr, all_threads=True)
    recorder = None
    with StopFlag() as stop:
        try:
            # Inside the handler below: if rclpy cannot start or make the node, the writer is still closed.
            with tool_node("cartpole_recorder") as node:
                recorder = Recorder(node, writer, options, log)
                log.info(f"recording to {options.output} ({options.storage}) on {where}")
                _loop(recorder, writer, options, stop.event, log, where)
                # Closing normally takes well under a second: if it has not ended in
                # CLOSING_REPORT_S, say where it is (all threads' stacks on stderr), and go on.
                faulthandler.dump_traceback_later(CLOSING_REPORT_S, exit=False, file=sys.stderr)
                recorder.finish()
                if recorder.total == 0:
                    log.info("warning: no messages recorded"
                             + ("" if recorder.publishers_found else
                                " (no publisher of a recorded topic was ever found) " + recorder.graph_hint(where)))
        except BaseException as exc:
            faulthandler.cancel_dump_traceback_later()
            if isinstance(exc, OSError) and exc.errno in NO_SPACE:
                _abandon(writer)  # nothing more fits: no summary, no metadata.yaml; the file stays readable
                raise CartpoleError(disk_full_line(options.output, exc, getattr(recorder, "total", None))) from None
            try:
                writer.close()  # keep what was recorded: a bag is better than none
            except Exception:
                _abandon(writer)
            if isinstance(exc, OSError):
                raise CartpoleError(f"{options.output}: writing failed: {one_line(exc)}") from None
            raise
        try:
            writer.close()
        except OSError as exc:
            _abandon(writer)
            if exc.errno in NO_SPACE:
                raise CartpoleError(disk_full_line(options.output, exc, recorder.total)) from None
            raise CartpoleError(f"{options.output}: closing the bag failed: {one_line(exc)}") from None
        finally:
            faulthandler.cancel_dump_traceback_later()
    faulthandler.unregister(STACK_DUMP_SIGNAL)
    elapsed = time.monotonic() - started
    counts = recorder.counts()
    print_counts(out, f"recorded {sum(counts.values())} messages in {elapsed:.1f} s to {options.output}",
                 [(topic, n, "") for topic, n in counts.items()])
    return counts


def _loop(
    recorder: Recorder,
    writer: Writer,
    options: RecordOptions,
    stop: SignalSafeEvent,
    log: _Log,
    where: str = "",
) -> None:
    now = time.monotonic()
    warn_at = now + options.discovery_warning_s
    deadline = now + options.duration if options.duration is not None else None
    next_scan = now
    next_flush = now + options.flush_period
    ready_written = options.ready_file is None
    while True:
        now = time.monotonic()
        if now >= next_scan:
            recorder.rescan()
            next_scan = now + options.rescan_period
        if not ready_written and recorder.ready():
            assert options.ready_file is not None
            _write_ready_file(options.ready_file, recorder)
            ready_written = True
            how = "subscribed and matched" if options.ready_when == "matched" else "subscribed"
            log.info(f"ready: {how}: {', '.join(recorder.wait_for)}")
        recorder.poll()
        recorder.log_matches()
        if warn_at is not None and now >= warn_at:
            warn_at = None
            if not recorder.publishers_found:
                log.info(f"warning: no publisher of a recorded topic found after "
                         f"{options.discovery_warning_s:g} s " + recorder.graph_hint(where))
        if now >= next_flush:
            checkpoint(writer)
            next_flush = now + options.flush_period
        if deadline is not None and now >= deadline:
            return
        if stop.wait(options.poll_period):
            return
