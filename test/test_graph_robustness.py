"""The real three-process graph (``cartpole launch``) beside what users and machines do to it,
judged by the pendulum (the launcher's summary of /cartpole/true_state) and the nodes' own
counters (their exit summaries):

* participant churn: a new client *process* every 0.5 s doing what ``ros2 param get/dump``,
  ``ros2 node info``, ``ros2 topic echo --once`` and ``ros2 topic hz`` do;
* CPU load: three CPU-bound processes at normal priority beside the graph, with the nodes'
  real-time scheduling (default) -- and, for the figures only, without it;
* foreign commands: /cartpole/voltage_cmd messages from another publisher at 200 Hz for 5 s
  (stamped "now" with 1e9 V, stamped +10 s, NaN): refused and counted, the genuine stream
  never locked out.

Tiers (issue 24): ``make test`` runs one short real-time run of each property -- 4 s of churn, the
three CPU-bound processes beside a real-time run of 6 s, 5 s of foreign commands (see its test), the
churn and foreign runs ending once what runs beside them is done; ``make soak`` runs the 60 s
versions of issue 8 with their controls (the same run without churn; the same load at normal
priority, whose p99 the real-time run must beat) and the alternating churn pairs.  Latency ratios
are printed benchmark figures, not assertions (docs/reliability.md).  Each test says what load
beside it it was sized for.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from rosgraph import HELD_UP_RAD, REPO, processes, ros_env, start, unique_domain_id, wait_until

pytestmark = pytest.mark.slow

CLI = [sys.executable, "-m", "cartpole_ros.cli.main", "launch"]
RELEASED = "state released, plant time starts"


class Run:
    """One ``cartpole launch --summary --json`` run; ``beside(env)`` runs once the loop has closed.

    ``seconds`` None: no ``--duration``; the run ends with SIGINT (as Ctrl-C: the nodes' summaries and
    the JSON line as at the end of a duration) as soon as ``beside`` has returned -- as long as what
    runs beside needs, however slowly the loaded machine starts it (a fixed 14 s ended before a slow
    intruder's last command beside two CPU-bound processes; an 8 s run before late churn clients got
    their answers)."""

    def __init__(self, seconds: float | None, env_extra: dict | None = None):
        self.seconds = seconds
        self.env = ros_env(unique_domain_id(), **(env_extra or {}))
        self.lines: list[str] = []
        self.summary: dict = {}

    def __call__(self, beside=None) -> "Run":
        duration = ["--duration", str(self.seconds)] if self.seconds is not None else []
        proc = subprocess.Popen(CLI + [*duration, "--summary", "--json"], env=self.env,
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        reader = threading.Thread(target=lambda: self.lines.extend(l.rstrip("\n") for l in proc.stdout), daemon=True)
        reader.start()
        try:
            wait_until(lambda: any(RELEASED in l for l in self.lines) or proc.poll() is not None, 60,
                       what="the loop to close")
            self.beside_result = beside(self.env) if beside is not None else None
            if self.seconds is None and proc.poll() is None:
                os.kill(proc.pid, signal.SIGINT)
            proc.wait(timeout=(self.seconds or 0.0) + 60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, 9)
                proc.wait()
            reader.join(timeout=10)
        text = "\n".join(self.lines)
        assert self.lines and self.lines[-1].startswith("{"), text[-4000:]
        self.summary = json.loads(self.lines[-1])
        return self

    def node_line(self, node: str, pattern: str) -> re.Match:
        for line in self.lines:
            if line.startswith(f"[{node}] {node} summary: "):
                m = re.search(pattern, line)
                if m:
                    return m
        raise AssertionError(f"no {node} summary line matching {pattern!r}:\n" + "\n".join(self.lines[-40:]))

    @property
    def faults(self) -> int:
        return int(self.node_line("controller_node", r"faults latched: (\d+)")[1])

    @property
    def watchdog_trips(self) -> int:
        return int(self.node_line("plant_node", r"watchdog trips: (\d+)")[1])

    @property
    def latency_p99_ms(self) -> float:
        return float(self.node_line("plant_node", r"sample -> command latency: p50 \S+ ms, p99 (\S+) ms")[1])

    @property
    def sample_cb_max_us(self) -> float:
        return float(self.node_line("plant_node", r"sample callback: p50 \S+ us, p99 \S+ us, max (\S+) us")[1])

    @property
    def max_theta(self) -> float:
        return self.summary["max_abs_theta_rad"]

    def figures(self) -> str:
        return (f"max|theta| {self.max_theta:.4f} rad, faults {self.faults}, watchdog trips {self.watchdog_trips}, "
                f"plant latency p99 {self.latency_p99_ms:.3g} ms, sample callback max {self.sample_cb_max_us:.3g} us")


def churn(seconds: float):
    def beside(env):
        out = subprocess.run([sys.executable, "-m", "cartpole_ros.tools.bench.churn", "run", "--seconds", str(seconds),
                              "--every", "0.5"], env=env, cwd=REPO, capture_output=True, text=True,
                             timeout=seconds + 60)
        return json.loads(out.stdout.strip().splitlines()[-1])
    return beside


def _churn_case(seconds: float | None, churn_s: float, control: bool = True):
    """``churn_s`` of churn beside a ``seconds`` run (None: until the churn's last client is done); with
    ``control`` first the same run without churn (the soak: the latency ratio's denominator, and the run
    that shows the graph holds by itself)."""
    quiet = Run(seconds)() if control else None
    busy = Run(seconds)(churn(churn_s))
    res = busy.beside_result
    print(f"\nwithout churn: {quiet.figures() if quiet else '(not run: the soak runs it)'}\nwith churn "
          f"({res['clients']} clients, {res['answered']} answered): {busy.figures()}"
          + (f"\nlatency p99 ratio churn/quiet: {busy.latency_p99_ms / quiet.latency_p99_ms:.2f}" if quiet else "")
          + f"\nclients by kind: {json.dumps(res.get('by_kind', {}))}")
    # The clients really met the graph (else the test proves nothing) ...
    # (answered: the client got its reply / message / node listing within the CLI's own timeouts; on this
    # shared, loaded machine some of the slow-starting clients give up first)
    assert res["clients"] >= 2 * churn_s - 2 and res["answered"] >= 0.5 * res["clients"], res
    # ... and the loop never noticed them.
    # Judged as the issue asks: no fault, pendulum up, as in the run without churn beside it (the
    # control: docs/reliability.md's "no churn" rows, 0 faults, max |theta| the start angle).  Watchdog
    # trips (a 50 ms gap in the commands, 0 V for a moment) and the latency ratio are printed, not
    # asserted: other SCHED_FIFO graphs on the same CPUs of a shared machine cause them whatever this
    # graph does, and docs/reliability.md keeps the ratio (target <= 1.5) as a benchmark figure.
    if quiet is not None:
        assert quiet.faults == 0 and quiet.max_theta < HELD_UP_RAD, quiet.figures()
    assert busy.faults == 0, busy.figures()
    assert busy.max_theta < HELD_UP_RAD, busy.figures()


def test_churn_of_cli_processes_short():
    """A new client every 0.5 s for 4 s (8 clients; >= 6 started and half of them answered asked), the
    run ending when the last client is done.  Load: passed beside two CPU-bound processes (and other
    tests: load average ~10), 8 of 8 answered, no fault, max |theta| 0.02 rad; the same beside a fixed
    8 s run had 3 of 8 answered (the graph stopped before the late clients' answers)."""
    _churn_case(None, 4.0, control=False)


@pytest.mark.soak
def test_churn_of_cli_processes_60s():
    _churn_case(64.0, 60.0)


@pytest.mark.soak
def test_churn_alternating_short_pairs():
    """The churn ratio on a machine whose background load drifts: PAIRS pairs of 20 s runs,
    without and with churn (alternating which comes first), judged per pair and by the median
    ratio (one 64 s pair compares two different minutes of the background; the median of
    alternating pairs less so).
    Figures only beyond what _churn_case asserts for each churn run."""
    pairs = []
    for i in range(PAIRS):
        # which run goes first alternates too (in the first runs the run without churn, always first,
        # was the worse one in 3 of 4 pairs: an order effect was not ruled out)
        if i % 2 == 0:
            quiet, busy = Run(20.0)(), Run(20.0)(churn(16.0))
        else:
            busy, quiet = Run(20.0)(churn(16.0)), Run(20.0)()
        assert busy.faults == 0 and busy.max_theta < HELD_UP_RAD, busy.figures()
        pairs.append((quiet.latency_p99_ms, busy.latency_p99_ms, busy.beside_result["clients"],
                      quiet.watchdog_trips, busy.watchdog_trips))
    ratios = sorted(b / q for q, b, *_ in pairs)
    for i, (q, b, n, wq, wb) in enumerate(pairs):
        print(f"\npair {i + 1} ({'without' if i % 2 == 0 else 'with'} churn first): p99 without churn {q:.3g} ms "
              f"({wq} watchdog trips), with churn ({n} clients) {b:.3g} ms ({wb} trips): ratio {b / q:.2f}")
    median = (ratios[(PAIRS - 1) // 2] + ratios[PAIRS // 2]) / 2
    print(f"median ratio churn/quiet over {PAIRS} pairs: {median:.2f} (all: "
          f"{', '.join(f'{r:.2f}' for r in ratios)})")


PAIRS = 4


def burners(seconds: float, n: int = 3):
    def beside(env):
        code = "import time\nt=time.monotonic()+%f\nwhile time.monotonic()<t: pass\n" % seconds
        with processes() as procs:
            for _ in range(n):
                procs.append(start([sys.executable, "-c", code], env, stdout=subprocess.DEVNULL))
            for p in procs:
                p.wait(timeout=seconds + 30)
        return n
    return beside


def _load_case(seconds: float, control: bool = True):
    """Three CPU-bound processes beside a real-time ``seconds`` run; with ``control`` also beside the same
    run at normal priority (the soak), whose plant p99 the real-time run must beat."""
    rt = Run(seconds)(burners(seconds - 2))
    normal = Run(seconds, {"CARTPOLE_RT_PRIORITY": "0"})(burners(seconds - 2)) if control else None
    print(f"\n3 CPU-bound processes, SCHED_FIFO 50: {rt.figures()}\n"
          f"3 CPU-bound processes, normal priority: {normal.figures() if normal else '(not run: the soak runs it)'}")
    assert any("scheduling: SCHED_FIFO 50" in l for l in rt.lines), "\n".join(rt.lines[:30])
    assert rt.faults == 0, rt.figures()  # watchdog trips printed, not asserted (see _churn_case)
    assert rt.max_theta < HELD_UP_RAD, rt.figures()
    if normal is None:
        return
    assert any("real-time scheduling off" in l for l in normal.lines)
    # docs/reliability.md: beside the burners real-time scheduling keeps the plant's p99 at a fifth (quiet
    # machine) to 1/24 of the normal-priority run's (3.2x in the worst documented pair); the
    # normal-priority run's pendulum is not judged (it fell in one 62 s run).
    assert rt.latency_p99_ms < normal.latency_p99_ms, (rt.figures(), normal.figures())


def test_cpu_load_beside_the_graph_short():
    """A 6 s real-time run beside three CPU-bound processes (for 4 s of it).  Load: with two more
    CPU-bound processes beside (load average ~10) no fault, max |theta| 0.02 rad, plant p99 2.3-8.6 ms."""
    _load_case(6.0, control=False)


@pytest.mark.soak
def test_cpu_load_beside_the_graph_60s():
    _load_case(62.0)


def foreign_commands(seconds: float, rate_hz: float = 200.0):
    """A publisher process on /cartpole/voltage_cmd: 1e9 V stamped now, 12 V stamped +10 s, NaN (in turn).

    A new participant's first messages are lost until the plant's reader has matched its writer
    (VOLATILE: nothing is kept for a reader that is not matched yet), and ``get_subscription_count``
    only says that the *writer* has matched the reader.  So the intruder first sends NaN probes
    every 0.1 s until the plant's own /diagnostics show ``refused_nonfinite`` > 0 -- the reader
    has matched, seen from outside -- and only then sends the counted stream.  It prints
    ``sent probes coincident``; probes sent after the match are refused too, so the test subtracts all of them.

    ``coincident``: the 1e9 V commands whose stamp ("now", read from the clock by this process) is,
    to the nanosecond, the stamp of a sample the plant published (the intruder subscribes to
    /cartpole/joint_states and compares).  By the plant's documented rule such a command *answers*
    that sample and is applied, clamped to 12 V; CI saw one (486d67c: 1 saturated, the genuine
    answer then ignored as a duplicate).  Counted here, from outside the plant.
    """
    code = f"""
import math, struct, threading, time, rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from cartpole_ros.ros import topics
rclpy.init(); n = rclpy.create_node("intruder")
pub = n.create_publisher(type(topics.make_voltage_cmd()), topics.VOLTAGE_CMD, topics.qos_profile())
seen, sample_stamps, lock, newest = [], set(), threading.Lock(), [0]
def on_diag(arr):
    for st in arr.status:
        if "plant_node" in st.name:
            seen.extend(int(v.value) for v in st.values if v.key == "refused_nonfinite")
# The samples' stamps read from the serialized message (CDR little-endian: 4 bytes of encapsulation, then
# header.stamp sec int32, nanosec uint32 -- topics.stamp_ns of the message, without making one): the
# 500 samples/s deserialized in Python kept this process's executor thread busy under load, and it held
# the GIL the send loop below waits for (beside two CPU-bound processes 360 of the 1000 were sent).
def on_sample(raw):
    sec, nsec = struct.unpack_from("<iI", raw, 4)
    with lock:
        sample_stamps.add(sec * 1_000_000_000 + nsec)
        newest[0] = max(newest[0], sec * 1_000_000_000 + nsec)
n.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, 10)
deep = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=5000)
n.create_subscription(JointState, topics.JOINT_STATES, on_sample, deep, raw=True)
ex = SingleThreadedExecutor(); ex.add_node(n)
spinner = threading.Thread(target=ex.spin); spinner.start()
msg = topics.make_voltage_cmd(); probes = 0; t = time.monotonic() + 60
while not any(seen) and time.monotonic() < t:
    pub.publish(topics.write_voltage(msg, time.time_ns(), math.nan)); probes += 1
    time.sleep(0.1)
k = 0; end = time.monotonic() + {seconds}; nxt = time.monotonic(); huge = []
while time.monotonic() < end:
    case = k % 3
    volts, stamp = [(1e9, time.time_ns()), (12.0, time.time_ns() + 10_000_000_000), (math.nan, time.time_ns())][case]
    if case == 0:
        huge.append(stamp)
    pub.publish(topics.write_voltage(msg, stamp, volts)); k += 1
    nxt += 1.0 / {rate_hz}; time.sleep(max(0.0, nxt - time.monotonic()))
# every command acknowledged by the plant's reader, and a sample seen stamped after the last 1e9 V
# command's instant (the samples its stamps could equal), each with a deadline; the second one runs
# on while the samples seen still get newer (this process working through its backlog: beside two
# CPU-bound processes it took ~330 of the 500 samples/s and was still behind after 10 s)
from rclpy.duration import Duration
pub.wait_for_all_acked(Duration(seconds=10))
t, last = time.monotonic() + 10, newest[0]
while newest[0] <= huge[-1] and time.monotonic() < t:
    time.sleep(0.01)
    if newest[0] != last:
        t, last = time.monotonic() + 10, newest[0]
with lock:
    coincident = sum(1 for s in huge if s in sample_stamps)
    got = len(sample_stamps)
    covered = int(newest[0] > huge[-1])
ex.shutdown(); spinner.join(10); n.destroy_node(); rclpy.shutdown()
print(k, probes, coincident, got, covered, flush=True)
"""

    def beside(env):
        out = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True,
                             timeout=seconds + 120)
        assert out.returncode == 0, out.stderr[-3000:]
        sent, probes, coincident, samples_seen, covered = (int(v) for v in out.stdout.split()[-5:])
        assert covered, f"the intruder saw no sample after its last 1e9 V command: {out.stdout[-500:]}"
        return sent, probes, coincident, samples_seen
    return beside


def test_foreign_commands_are_refused_and_never_lock_out_the_loop():
    """5 s of foreign commands, the run ending when the intruder is done (was a fixed 14 s).  Still 5 s in
    make test: ``sent >= 500`` of the 1000 due asks the intruder for half its rate, and on the loaded
    machine it sent 314 in 4 s (449 in 3 s) -- a shorter send would ask more of the intruder, not of the
    graph.  Load: passed beside two CPU-bound processes with other tests running (load average ~10):
    895 of 1000 sent, no fault; with more beside (load average 9-16: other tests' CPU-bound processes
    too) the starved intruder sent 63-360 (>= 500 asked), a load it is not sized for."""
    run = Run(None)(foreign_commands(5.0))
    sent, probes, coincident, samples_seen = run.beside_result
    m = run.node_line("plant_node", r"(\d+) non-finite, \d+ malformed, \d+ stale, (\d+) future, (\d+) unmatched")
    nonfinite, future, unmatched = (int(v) for v in m.groups())
    nonfinite -= probes  # at most this many of the refused NaNs were probes (see foreign_commands)
    applied = int(run.node_line("plant_node", r"(\d+) commands applied")[1])
    plant_s = float(run.node_line("plant_node", r"plant time (\S+) s")[1])  # since the loop closed
    samples = int(plant_s * 500)
    print(f"\nsent {sent} foreign commands after {probes} NaN probes: {nonfinite} non-finite, {future} future, {unmatched} unmatched refused; "
          f"{applied} genuine commands applied of {samples} samples since the loop closed; {run.figures()}")
    old = int(run.node_line("plant_node", r"(\d+) old/duplicate ignored")[1])
    print(f"({old} old/duplicate ignored: e.g. a 1e9 V command stamped now arriving after a newer genuine one); "
          f"{coincident} of the 1e9 V stamps were a published sample's to the ns ({samples_seen} samples seen "
          f"by the intruder)")
    assert sent >= 500
    # The three kinds in turn: 1e9 V stamped now, 12 V stamped +10 s, NaN.
    n_huge, n_future, n_nan = (sent + 2) // 3, (sent + 1) // 3, sent // 3
    # Every foreign command refused as its kind, and none of the genuine stream with them: a genuine
    # command is finite and answers a sample the plant published before it came (never future, never
    # unmatched: one older than command_timeout_s is stale first), so each count is at most what the
    # intruder sent of that kind (NaN: + its probes); not one applied is `saturated == coincident` below.
    assert future <= n_future and nonfinite <= n_nan and unmatched <= n_huge, (future, nonfinite, unmatched, sent)
    # And they were delivered (else the above proves nothing): once the plant's reader has matched the
    # intruder (the probe handshake above) every one sent is delivered but for what the plant's
    # keep-last-10 subscription drops while it falls behind: beside two CPU-bound processes 978-1000 of
    # 1000 were counted with all probes subtracted (the subtraction is the slack); docs/reliability.md
    # asks 90 % of those sent (any kind, `old` included) and 80 % of each third.  Before the handshake
    # the test lost the intruder's first ~2 s to discovery under load (600-750 of 1000 counted).
    assert nonfinite + future + unmatched + old >= 0.9 * sent
    assert min(future, unmatched + old, nonfinite) >= 0.8 * sent // 3
    assert applied >= 0.9 * samples  # the genuine stream went on being applied
    assert run.faults == 0 and run.max_theta < HELD_UP_RAD, run.figures()
    saturated = int(run.node_line("plant_node", r"commands applied \((\d+) saturated\)")[1])
    # Not one 1e9 V command reached the rig (it would have been clamped to 12 V and counted), except one
    # whose stamp happened to be a published sample's (it answers that sample: see foreign_commands).
    assert samples_seen >= 0.9 * 5.0 * 500, samples_seen  # the intruder saw the samples its stamps could match
    assert saturated == coincident, (saturated, coincident)
