"""The player: republish a bag's serialized messages with their original timing.

* Timing: message ``i`` is published at ``wall0 + (t_i - t_first) / rate``
  where ``t`` is the bag's log time (``start`` skips the first seconds).  A
  message that is late goes out at once; lateness does not accumulate.
* QoS: each topic is published with the reliability/durability its recorded
  publishers offered (:func:`cartpole_ros.orchestration.bag.qos.publisher_qos`).
* Discovery: a player publishes whether or not anyone listens, but before the
  first message it waits (at most ``wait`` seconds, default 3) until every
  topic it plays (and ``/clock``) has a matched subscriber and every subscriber
  seen in the graph is matched, so the first messages are not lost when someone
  is listening.  "Some topic matched" is not enough: a listener's readers are
  discovered one by one, and playback that started on the first match lost the
  first 2-7 messages of a topic whose reader came tens of ms later (1 in ~4 runs
  of test_bag_play).  Then MATCH_GRACE_S more: discovery is also asymmetric,
  the writer sees a reader matched before that reader has matched the writer,
  and a volatile reader never gets what was sent in between (with every topic
  matched and no grace, the first 1-4 of 300 messages were still lost in 2 of
  10 runs).  When some topic has no subscriber it starts after ``wait``.  At the
  end it waits (at most 2 s) for reliable subscribers to acknowledge the last
  messages.
* ``clock_hz``: also publish ``/clock`` (rosgraph_msgs/Clock) at that rate with
  the bag time of the playback cursor; a recorded ``/clock`` is then not replayed.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from cartpole_ros.orchestration.bag.reader import BagReader, open_bag
from cartpole_ros.orchestration.bag.common import (SignalSafeEvent, StopFlag, message_class, normalize_topic, print_counts,
                                     ros_environment, tool_node)
from cartpole_ros.core.errors import CartpoleError

CLOCK_TOPIC = "/clock"
_NS = 1_000_000_000


@dataclass(frozen=True)
class PlayOptions:
    bagdir: Path
    rate: float = 1.0
    loop: bool = False
    start: float = 0.0  # seconds into the bag
    topics: tuple[str, ...] = ()  # empty: every topic
    remaps: tuple[str, ...] = ()  # "FROM:=TO"
    clock_hz: float | None = None
    wait: float = 3.0
    # Publisher history: a reader that matches late is repaired from it (docs/bags.md "Playing"): with 100,
    # a reader matched ~0.9 s after the start lost the first 72 of 300 messages; 2000 is ~4 s at 500 Hz,
    # as the launcher's loop publishers (qos_overrides ... depth 2000).
    depth: int = 2000
    progress: bool | None = None  # None: only when stdout is a terminal


def parse_remaps(items: tuple[str, ...]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        src, sep, dst = item.partition(":=")
        if not sep or not src or not dst:
            raise CartpoleError(f"--remap {item!r}: expected FROM:=TO")
        out[normalize_topic(src, "--remap")] = normalize_topic(dst, "--remap")
    return out


@dataclass
class _Out:
    topic: str  # name in the bag
    name: str  # name published (after remapping)
    publisher: Any
    count: int = 0


class _Progress:
    """Bag seconds played, percentage and time left (cartpole_ros.orchestration.progress) on a terminal."""

    def __init__(self, stream: TextIO, enabled: bool, span_ns: int) -> None:
        from cartpole_ros.orchestration.progress import Progress

        self.bar = Progress("playing", total=span_ns / _NS, unit="s", stream=stream, enabled=enabled, fmt=".1f")

    def show(self, bag_s: float, published: int, force: bool = False) -> None:
        self.bar.update(bag_s, force=force)

    def end(self) -> None:
        self.bar.close()


def _validate(options: PlayOptions) -> tuple[BagReader, dict[str, str]]:
    if not options.rate > 0:
        raise CartpoleError(f"--rate must be positive, not {options.rate}")
    if options.start < 0:
        raise CartpoleError(f"--start must be >= 0, not {options.start}")
    if options.wait < 0:
        raise CartpoleError(f"--wait must be >= 0, not {options.wait}")
    if options.clock_hz is not None and not options.clock_hz > 0:
        raise CartpoleError(f"--clock rate must be positive, not {options.clock_hz}")
    remaps = parse_remaps(options.remaps)
    topics = tuple(normalize_topic(t) for t in options.topics) or None
    bag = open_bag(options.bagdir, topics)
    try:
        if options.clock_hz is not None and CLOCK_TOPIC in bag.topics:
            bag.topics = tuple(t for t in bag.topics if t != CLOCK_TOPIC)
        unknown = [src for src in remaps if src not in bag.topics]
        if unknown:
            raise CartpoleError(
                f"--remap {', '.join(unknown)}: not a topic being played from {options.bagdir}"
            )
        span = bag.info.duration_ns / _NS
        if options.start > 0 and options.start >= span:
            raise CartpoleError(
                f"--start {options.start} s is past the end of {options.bagdir} ({span:.3f} s long)"
            )
        for topic in bag.topics:
            msgtype = bag.info.topics[topic].msgtype
            if message_class(msgtype) is None:
                raise CartpoleError(
                    f"{options.bagdir}: topic {topic} has type {msgtype}, which is not installed"
                )
        bag.verify()  # a damaged bag fails here, before anything is published
    except BaseException:
        bag.close()
        raise
    return bag, remaps


MATCH_GRACE_S = 0.5  # s after the writers' match, for the readers' side of it (module doc)


def _wait_for_subscribers(node: Any, outs: list[_Out], wait: float, stop: SignalSafeEvent) -> bool:
    """True when every topic has a matched subscriber and every one in the graph is matched (bounded)."""
    deadline = time.monotonic() + wait
    while not stop.is_set():
        matched = [o.publisher.get_subscription_count() for o in outs]
        in_graph = [node.count_subscribers(o.name) for o in outs]
        if all(matched) and all(m >= g for m, g in zip(matched, in_graph)):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.02)
    return False


def _sleep_until(target: float, stop: SignalSafeEvent) -> None:
    while not stop.is_set():
        left = target - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, 0.05))


def run_player(options: PlayOptions, out: TextIO = sys.stdout, err: TextIO = sys.stderr) -> dict[str, int]:
    """Play the bag (until the end, or until SIGINT/SIGTERM with ``loop``); per-topic counts."""
    from rclpy.duration import Duration

    from cartpole_ros.orchestration.bag import qos as qosmod

    bag, remaps = _validate(options)
    where = ros_environment()  # before rclpy.init: the same discovery default as `cartpole launch`
    with bag, StopFlag() as stop, tool_node("cartpole_player") as node:
        outs: dict[str, _Out] = {}
        for topic in bag.topics:
            info = bag.info.topics[topic]
            cls = message_class(info.msgtype)
            assert cls is not None
            name = remaps.get(topic, topic)
            profile = qosmod.publisher_qos(info.offered_qos, options.depth)
            outs[topic] = _Out(topic, name, node.create_publisher(cls, name, profile))
        clock_pub = None
        if options.clock_hz is not None:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, qosmod.publisher_qos([], 10))
        all_outs = list(outs.values())
        # /clock too: its first messages carry the bag's start time, its last the end.
        waited = all_outs + ([_Out(CLOCK_TOPIC, CLOCK_TOPIC, clock_pub)] if clock_pub is not None else [])
        if all_outs:
            matched = _wait_for_subscribers(node, waited, options.wait, stop.event)
            if matched:
                _sleep_until(time.monotonic() + MATCH_GRACE_S, stop.event)
            alone = [o.name for o in waited if o.publisher.get_subscription_count() == 0]
            if matched:
                state = "subscribers matched"
            elif alone:
                state = f"no subscriber matched in {options.wait:g} s on {', '.join(alone)}"
            else:
                state = f"not every subscriber in the graph matched in {options.wait:g} s"
            print(
                "cartpole play: "
                + state
                + f"; playing on {where}",
                file=err,
                flush=True,
            )
        started = time.monotonic()
        from cartpole_ros.orchestration.progress import progress_enabled

        progress = _Progress(
            out, progress_enabled(out) if options.progress is None else options.progress, bag.info.duration_ns
        )
        _play(bag, options, outs, clock_pub, progress, stop.event)
        progress.end()
        elapsed = time.monotonic() - started
        for o in waited:
            o.publisher.wait_for_all_acked(Duration(seconds=2.0))
    counts = {o.topic: o.count for o in outs.values()}
    total = sum(counts.values())
    print_counts(out, f"played {total} messages in {elapsed:.3f} s (rate {options.rate:g}) from {options.bagdir}",
                 [(o.name, o.count, f" (from {o.topic})" if o.name != o.topic else "") for o in outs.values()])
    return counts


def _play(
    bag: BagReader,
    options: PlayOptions,
    outs: dict[str, _Out],
    clock_pub: Any,
    progress: _Progress,
    stop: SignalSafeEvent,
) -> None:
    clock_cls = None
    if clock_pub is not None:
        from rosgraph_msgs.msg import Clock

        clock_cls = Clock
    start_ns = bag.info.start_ns + int(round(options.start * _NS))
    period = 1.0 / options.clock_hz if options.clock_hz else None
    published = 0
    while not stop.is_set():
        wall0 = time.monotonic()
        next_clock = wall0
        t_first: int | None = None
        for raw in bag.raw_messages(start_ns=start_ns):
            if stop.is_set():
                return
            if t_first is None:  # --start S: S is the origin; else the first message
                t_first = start_ns if options.start > 0 else raw.log_time_ns
            target = wall0 + (raw.log_time_ns - t_first) / _NS / options.rate
            if clock_cls is not None and period is not None:
                while next_clock <= target and not stop.is_set():
                    _sleep_until(next_clock, stop)
                    bag_ns = t_first + int((next_clock - wall0) * options.rate * _NS)
                    msg = clock_cls()
                    msg.clock.sec, msg.clock.nanosec = divmod(bag_ns, _NS)
                    clock_pub.publish(msg)
                    next_clock += period
            _sleep_until(target, stop)
            if stop.is_set():
                return
            o = outs[raw.topic]
            o.publisher.publish(raw.data)
            o.count += 1
            published += 1
            progress.show((raw.log_time_ns - bag.info.start_ns) / _NS, published)
        progress.show(bag.info.duration_ns / _NS, published, force=True)
        if not options.loop or t_first is None:
            return
