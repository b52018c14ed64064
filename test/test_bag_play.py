"""`cartpole play`: timing, delivery, topic selection, remapping, /clock and --loop."""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_bag_support import DOMAINS, Child, ros_node, spin_until, write_synthetic_bag  # noqa: E402

JS = "/cartpole/joint_states"
REF = "/cartpole/reference"


class _Counter:
    """Arrival (DDS reception) times and payloads of one subscription."""

    def __init__(self, node: Any, msgtype: type, topic: str) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.times: list[int] = []
        self.msgs: list[Any] = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.sub = node.create_subscription(msgtype, topic, self._cb, qos)

    def _cb(self, msg: Any, info: Any) -> None:
        self.times.append(int(info["received_timestamp"]))
        self.msgs.append(msg)


def _drain(node: Any) -> None:
    """Run the callbacks of everything already queued on ``node`` (stops at the first idle spin)."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        ran = True
        while ran:
            handler, _entity, _node = (None, None, None)
            try:
                handler, _entity, _node = executor.wait_for_ready_callbacks(timeout_sec=0.0)
            except Exception:  # noqa: BLE001 - ExternalShutdownException/TimeoutException: nothing ready
                ran = False
            else:
                handler()
                handler.result()
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)


def _play_and_count(
    tmp_path: Path, domain: int, args: list[str], topic: str, expected: int, clock: bool = False
) -> tuple[_Counter, _Counter | None, Child]:
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    with ros_node(domain, "bag_test_sub") as node:
        counter = _Counter(node, JointState, topic)
        ref = _Counter(node, Float64, REF)
        clocks = _Counter(node, Clock, "/clock") if clock else None
        player = Child(tmp_path, "play", args, domain)
        try:
            spin_until(
                node,
                lambda: len(counter.times) >= expected or player.proc.poll() is not None,
                60, "messages from the player",
            )
            player.wait(30)
            # The player waits for every reliable message to be acknowledged before it exits,
            # so what it sent is in this subscription's queue now: take until the queue is empty.
            _drain(node)
        finally:
            player.stop()
        counter.ref_count = len(ref.times)  # type: ignore[attr-defined]
        counter.ref_data = [m.data for m in ref.msgs]  # type: ignore[attr-defined]
    return counter, clocks, player


def _indices(counter: _Counter) -> list[int]:
    """The bag index of each message received, in arrival order (message i has x = 0.01 i)."""
    return [round(m.position[0] / 0.01) for m in counter.msgs]


def _timing(counter: _Counter, expected: int, hz: float, rate: float) -> tuple[float, float]:
    """(fraction delivered, relative error of the playback speed).

    The speed is the slope of a least-squares line through (bag time, arrival time) of every
    message (the bag time from the payload: message i has x = 0.01 i): on a loaded machine a
    few late arrivals, or a late first one, barely move it, where first-to-last would.
    """
    import numpy as np

    got = len(counter.times)
    order = _indices(counter)
    bag_s = np.array(order) / hz
    arrival_s = (np.array(counter.times) - counter.times[0]) / 1e9
    slope = np.polyfit(bag_s, arrival_s, 1)[0]  # wall seconds per bag second; 1 / rate ideally
    err = slope * rate - 1.0
    if order[:3] != [0, 1, 2]:
        t = counter.times
        first = [(i, round((ti - t[0]) / 1e6, 2)) for i, ti in zip(order[:6], t[:6])]
        print(f"first arrivals (index, ms after the first): {first}; "
              + (f"index 0 arrived as number {order.index(0)}" if 0 in order else "index 0 never arrived"))
    missing = sorted(set(range(expected)) - set(order))
    print(f"rate {rate}: delivered {got}/{expected}, {slope:.5f} wall s per bag s ({100 * err:+.2f} %)"
          + (f"; missing message indices {missing[:20]}{' ...' if len(missing) > 20 else ''}" if missing else ""))
    return got / expected, err


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_play_timing(tmp_path: Path, rate: float) -> None:
    bag = tmp_path / "bag"
    n, nref = write_synthetic_bag(bag, "mcap", seconds=3.0, hz=100.0)
    span = (n - 1) / 100.0
    domain = DOMAINS["play_rate1" if rate == 1.0 else "play_rate2"]
    # --wait 30: this listener exists before the player, so the player starts once it is matched; the
    # default 3 s was not enough beside two CPU-bound processes ("no subscriber matched in 3 s", and
    # the first 55 of 300 messages went out before the match)
    if rate == 1.0:
        args = ["play", str(bag), "--wait", "30"]
        topic = JS
    else:  # also: topic selection, remapping and /clock
        args = ["play", str(bag), "--rate", "2", "--topics", JS, "--wait", "30",
                "--remap", f"{JS}:=/replay/joint_states", "--clock", "50"]
        topic = "/replay/joint_states"
    counter, clocks, player = _play_and_count(tmp_path, domain, args, topic, n, clock=rate != 1.0)
    assert player.proc.returncode == 0, player.stderr
    assert "Traceback" not in player.stderr
    assert "subscribers matched" in player.stderr, player.stderr
    # the command line is the player's own: rcl does not read it (it took --remap's FROM:=TO for a
    # deprecated remap rule of its own, with a warning)
    assert "[rcl]" not in player.stderr, player.stderr
    delivered, err = _timing(counter, n, 100.0, rate)
    assert abs(err) <= 0.02
    out = player.stdout
    print(out)
    assert "\r" not in out  # no progress line when stdout is not a terminal
    # The payloads come through unchanged, in order, and from the first one received to the last none is
    # lost.  Before it, a few may be: the player's writer sees this reader matched before this reader has
    # matched the writer, DDS tells the writer nothing of the other side, and a volatile reader never gets
    # what was sent in between (docs/bags.md "Playing": with the player waiting for every topic matched and
    # 0.5 s more, the first 5 of 300 were still lost in 1 of 10 quiet runs, 1-7 in 4 of 20 before).  So the
    # share delivered is asked at 95 % (it was 98 %, which such a run missed), and the rest exactly.
    index = _indices(counter)
    assert index == list(range(index[0], n)), f"not every message from the first received ({index[0]}) on, in order"
    assert delivered >= 0.95, f"the first {index[0]} of {n} messages lost"
    if rate == 1.0:
        # the reference (10 Hz, data = the joint_states index): the same rule; a start loss of a few
        # joint_states samples costs at most one of these
        refs = counter.ref_data  # type: ignore[attr-defined]
        assert refs == [10.0 * k for k in range(nref - len(refs), nref)] and len(refs) >= nref - 1, refs[:5]
        assert f"played {n + nref} messages" in out
    else:
        assert counter.ref_count == 0  # type: ignore[attr-defined]  # not selected
        assert clocks is not None and len(clocks.msgs) >= 50
        bag_times = [c.clock.sec + c.clock.nanosec * 1e-9 for c in clocks.msgs]
        assert bag_times == sorted(bag_times)
        t0 = 1_700_000_000.0
        assert abs(bag_times[0] - t0) < 0.05 and abs(bag_times[-1] - (t0 + span)) < 0.1, (
            f"/clock: {len(bag_times)} messages, first {bag_times[0] - t0:+.3f} s, last {bag_times[-1] - t0:+.3f} s "
            f"from the bag's start (span {span:.2f} s)")


def test_play_loop_until_sigint(tmp_path: Path) -> None:
    from sensor_msgs.msg import JointState

    bag = tmp_path / "bag"
    n, _ = write_synthetic_bag(bag, "sqlite3", seconds=0.3, hz=100.0, with_ref=False)
    domain = DOMAINS["play_loop"]
    with ros_node(domain, "bag_test_loop_sub") as node:
        counter = _Counter(node, JointState, JS)
        player = Child(tmp_path, "play", ["play", str(bag), "--loop", "--rate", "3"], domain)
        try:
            spin_until(node, lambda: len(counter.times) >= 3 * n, 30, "three loops")
            player.send(signal.SIGINT)
            rc = player.wait(15)
        finally:
            player.stop()
    assert rc == 0, player.stderr
    assert "played" in player.stdout
    xs = [m.position[0] for m in counter.msgs[: 2 * n]]
    assert xs[n] == xs[0]  # the second pass starts again from the first message


class _Tty:
    """A stream that says it is a terminal (what `cartpole play` draws its progress line on)."""

    def __init__(self) -> None:
        self.text = ""

    def isatty(self) -> bool:
        return True

    def write(self, text: str) -> int:
        self.text += text
        return len(text)

    def flush(self) -> None:
        pass


@pytest.mark.parametrize("columns", [30, 200])
def test_play_progress_line_fits_the_terminal(monkeypatch: pytest.MonkeyPatch, columns: int) -> None:
    """The player's progress line (orchestration/progress.py, rendered by rich) is cut to the terminal's
    width, so that it never wraps and "\\r" rewrites it in place; on a wide terminal it is whole."""
    from cartpole_ros.orchestration.progress import Progress, format_progress

    monkeypatch.setenv("COLUMNS", str(columns))
    tty = _Tty()
    with Progress("playing", total=12.5, unit="s", stream=tty, enabled=True, fmt=".1f", min_interval=0) as bar:
        bar.update(3.0)
    drawn = tty.text.split("\r")[1]
    whole = format_progress("playing", 3.0, 12.5, 0.0, "s", ".1f")  # "playing:  24% (3.0/12.5 s) 0:00 elapsed"
    if columns == 30:
        assert drawn == whole[:30], (drawn, whole)
    else:
        assert drawn.startswith(whole + ", ~") and drawn.endswith(" left"), (drawn, whole)
    assert tty.text.endswith("\r")
