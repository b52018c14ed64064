"""Lockstep mode (issue 5 item 1): the three-process graph equals the ideal in-process
simulation to 1e-9 and two runs give identical message contents.

The nodes' publishers get a history as deep as the run (the standard
``qos_overrides.<topic>.publisher.depth`` parameters), so the probe - one busy
Python process on a shared 2-core machine - cannot lose a sample when its
receive thread falls behind (with the contract's keep-last 10 a reliable writer
can only re-send the last 10).  The plant is started paused (``paused:=true``) so that the probe's subscriptions
are matched before the first sample; the probe then un-pauses it through the
parameter service.  The reference step comes from the controller's
``reference_schedule`` (0.5 m at t = 1 s), which simulate() reproduces with
step_reference(0.5, 1.0).

Two tiers (issue 24; a lockstep run costs ~2 s of wall time a simulated second here): `make test` runs the
three-process graph and the container, at the same time, for 3 s (1 s, then the step: the comparison with
simulate() and between the two runs at each of the 1501 samples, the cart on its way to the step); the soak
tier runs them for 10 s, long enough for the step to be tracked to 20 mm, which only that run asserts, and the
run on rclpy's SingleThreadedExecutor (the same property, run to run, on another executor).  The stalled
observer costs no duplicate in a 2 s run (`make test`; that the stall lay inside the run is asserted) and in
the 6 s one (soak); the recorder slow to close (9 s stopped at shutdown) is soak only.
"""

from __future__ import annotations

import time
from contextlib import ExitStack
from typing import NamedTuple

import numpy as np
import pytest
import yaml

import rosgraph
from rosgraph import REPO, wait_until, wait_while_progressing
from test_nodes_support import PARAMS, graph, probe, summary

from cartpole_ros.ros import topics

DURATION_S = 10.0
STEP_M, STEP_AT_S = 0.5, 1.0
RECORDED = (topics.JOINT_STATES, topics.TRUE_STATE, topics.STATE_ESTIMATE, topics.VOLTAGE_CMD)


def _dedupe(records):
    """Sorted by stamp, one entry per stamp (a re-sent lockstep sample repeats the same content)."""
    out = {}
    for stamp, values in records:
        if stamp in out:
            assert out[stamp] == values, f"a repeated stamp {stamp} carried different content"
        out[stamp] = values
    return [(s, out[s]) for s in sorted(out)]


def _deep(*topic_names, depth):
    """Publisher history deep enough that a probe falling behind loses nothing (standard qos_overrides)."""
    out = []
    for t in topic_names:
        out += ["-p", f"qos_overrides.{t}.publisher.depth:={depth}"]
    return out


class LockstepRun:
    """One lockstep graph watched by its own probe (its own domain): started, released, collected, judged.
    Several run at the same time (:func:`run_lockstep`): lockstep is deterministic, load only slows it."""

    def __init__(self, tmp_path, duration: float, container: bool = False, executor: str = "events"):
        self.tmp, self.duration, self.container, self.executor = tmp_path, duration, container, executor
        self.n = int(round(duration * 500)) + 1

    def start(self, stack: ExitStack) -> None:
        duration, n, ex = self.duration, self.n, ("-p", f"executor:={self.executor}")
        deep = n + 100
        self.g = g = stack.enter_context(graph(self.tmp))
        self.p = stack.enter_context(probe(g.domain, record=RECORDED, depth=deep, raw=True))
        if self.container:  # the three nodes in one process (cartpole_ros.ros.nodes.container)
            g.start("container", *ex, "-p", "lockstep:=true", "-p", f"duration_s:={duration}", "-p", "paused:=true",
                    "-p", f"reference_schedule:=[{STEP_AT_S},{STEP_M}]",
                    *_deep(topics.JOINT_STATES, topics.TRUE_STATE, topics.STATE_ESTIMATE, topics.VOLTAGE_CMD,
                           depth=deep))
        else:
            g.start("plant_node", *ex, "-p", "lockstep:=true", "-p", f"duration_s:={duration}", "-p", "paused:=true",
                    *_deep(topics.JOINT_STATES, topics.TRUE_STATE, depth=deep))
            for name, topic in (("observer_node", topics.STATE_ESTIMATE), ("controller_node", topics.VOLTAGE_CMD)):
                g.start(name, *ex, "-p", "lockstep:=true", "-p", "use_sim_time:=true",
                        "-p", f"reference_schedule:=[{STEP_AT_S},{STEP_M}]", *_deep(topic, depth=deep))

    def release(self) -> None:
        p = self.p
        wait_until(lambda: p.matched(*RECORDED), 20, what="probe subscriptions matched")
        # ...and the writers matched the probe (matching is per side; volatile writers send a
        # late-matched reader nothing): the nodes report their publishers' match counts.
        wait_until(lambda: p.subscribers_matched({
            ("plant_node", topics.JOINT_STATES): 2, ("plant_node", topics.TRUE_STATE): 1,
            ("observer_node", topics.STATE_ESTIMATE): 2, ("controller_node", topics.VOLTAGE_CMD): 3}),
            20, what="node publishers matched to the probe")
        self.t0 = time.monotonic()
        res = p.set_parameters("plant_node", paused=False)
        assert res[0].successful, res[0].reason

    def collect(self) -> None:
        g, p, n = self.g, self.p, self.n
        try:
            # No wall-clock bound on the whole run (beside two CPU-bound processes, SCHED_OTHER, the
            # single executor made 4028 of 5001 samples in 40 s): it fails only when no message came
            # for 15 s, longer than the plant's lockstep_timeout_s, so a stuck loop is still caught.
            wait_while_progressing(lambda: all(len(p.records[t]) >= n for t in RECORDED),
                                   lambda: sum(len(p.records[t]) for t in RECORDED), 15.0,
                                   what=f"{n} samples of each topic")
        except AssertionError as exc:
            counts = {t: len(p.records[t]) for t in RECORDED}
            logs = "\n".join(f"--- {k}\n{g.log(k)[-2500:]}" for k in g.logs)
            raise AssertionError(f"{exc}; got {counts}\n{logs}") from None
        self.wall = time.monotonic() - self.t0
        # The plant's own word that it stopped: every sample it published came before that line.
        plant = "container" if self.container else "plant_node"
        wait_until(lambda: "lockstep: duration_s reached" in g.log(plant), 20, what="the plant stopping at duration_s")
        self.raw = {t: list(p.records[t]) for t in RECORDED}
        self.records = {t: _dedupe(p.decoded(t)) for t in RECORDED}
        for proc in g.started:
            assert proc.poll() is None, f"a node died: {proc.args}"

    def result(self) -> dict:
        """Judged once the graph has stopped (the nodes' summaries are written as they exit)."""
        g, n, executor = self.g, self.n, self.executor
        plant_log = g.log("container" if self.container else "plant_node")
        # Each node process says which executor class spins it (rclpy's EventsExecutor is its C++ class).
        cls = {"events": "rclpy._rclpy_pybind11.EventsExecutor", "single": "rclpy.executors.SingleThreadedExecutor"}[executor]
        for name in g.logs:
            assert f"spinning on {cls}\n" in g.log(name), (name, executor, g.log(name)[-1500:])
        assert "lockstep timeouts: 0" in summary(plant_log, "plant_node"), plant_log[-3000:]
        for t in RECORDED:
            assert len(self.records[t]) == n, (t, len(self.records[t]))
        print(f"\nlockstep{' (one container)' if self.container else ''}, {executor} executor: {n} samples "
              f"({self.duration:g} simulated s) in {self.wall:.2f} s wall = {self.duration / self.wall:.2f}x real time")
        return {"records": self.records, "raw": self.raw, "wall": self.wall, "log": plant_log}


def run_lockstep(runs: list[LockstepRun]) -> list[dict]:
    """Start every run, release them, collect each, stop them all; the results in the same order."""
    with ExitStack() as stack:
        for run in runs:
            run.start(stack)
        for run in runs:
            run.release()
        for run in runs:
            run.collect()
    return [run.result() for run in runs]


def shipped_design():
    """config/gains.yaml's own gains (rosgraph.shipped_design) and the file's document."""
    from cartpole_ros.core.rig import load_rig

    doc = yaml.safe_load(open(PARAMS))
    return rosgraph.shipped_design(load_rig(REPO / "config" / "rigs" / "paper_table1.yaml")), doc


class Length(NamedTuple):
    duration_s: float
    settles: bool  # long enough for the step to be tracked to 20 mm (10 s: this run ends 16.2 mm off)


LENGTHS = [pytest.param(Length(3.0, False), id="3s"),
           pytest.param(Length(DURATION_S, True), id="10s", marks=pytest.mark.soak)]


@pytest.fixture(scope="module", params=LENGTHS)
def runs(request, tmp_path_factory):
    """Two runs of one length, at the same time: the three node processes on the EventsExecutor (the
    default) and the three nodes composed in one container."""
    length, tmp = request.param, tmp_path_factory.mktemp
    events, composed = run_lockstep([LockstepRun(tmp("events"), length.duration_s),
                                     LockstepRun(tmp("container"), length.duration_s, container=True)])
    return {"length": length, "events": events, "container": composed}


def test_lockstep_equals_ideal_simulation(runs):
    from cartpole_ros.core.simulate import simulate, step_reference

    d, doc = shipped_design()
    plant = doc["plant_node"]["ros__parameters"]
    length = runs["length"]
    ideal = simulate(d, length.duration_s, step_reference(STEP_M, STEP_AT_S), initial_state=tuple(plant["initial_state"]),
                     # no initial_estimate in the shipped file: node and simulate() start from the first measurement
                     initial_estimate=doc["observer_node"]["ros__parameters"].get("initial_estimate"),
                     physics_rate_hz=plant["physics_rate_hz"], seed=plant["noise_seed"])
    rec = runs["events"]["records"]
    stamps = np.array([s for s, _ in rec[topics.TRUE_STATE]])
    assert np.array_equal(stamps, np.arange(len(stamps)) * 2_000_000)  # t_k = k Ts from 0, every sample once
    for t in RECORDED:
        assert [s for s, _ in rec[t]] == list(stamps), f"{t}: stamps differ from the samples'"
    true = np.array([v for _, v in rec[topics.TRUE_STATE]])
    meas = np.array([v for _, v in rec[topics.JOINT_STATES]])
    est = np.array([v for _, v in rec[topics.STATE_ESTIMATE]])
    u = np.array([v[0] for _, v in rec[topics.VOLTAGE_CMD]])
    dev = {
        "true_state": np.max(np.abs(true - ideal.state)),
        "joint_states": np.max(np.abs(meas - ideal.measured)),
        "state_estimate": np.max(np.abs(est - ideal.estimate)),
        "voltage_cmd": np.max(np.abs(u - ideal.voltage)),
    }
    print("max |graph - simulate()|: " + ", ".join(f"{k} {v:.3g}" for k, v in dev.items()))
    for k, v in dev.items():
        assert v <= 1e-9, f"{k} deviates from simulate() by {v:g}"
    # The run did something: the step was tracked, the pendulum stayed up. 20 mm, not 10: the
    # 4096-count pendulum encoder makes the cart wander up to ~16-19 mm about r (docs/design.md,
    # "Encoder quantisation"); with the observer's gentle start this run ends 16.2 mm off.
    assert np.max(np.abs(true[:, 1])) < 0.05
    if length.settles:
        assert abs(true[-1, 0] - STEP_M) < 0.02
    else:  # 2 s after the step: on its way (simulate(): 0.19 m at t = 3 s)
        assert true[-1, 0] > 0.25 * STEP_M, true[-1, 0]


@pytest.mark.parametrize("runs", LENGTHS[1:], indirect=True)  # soak: the 10 s runs only
def test_two_lockstep_runs_identical(runs, tmp_path):
    """Run to run, and whatever the executor (docs/interfaces.md `executor`): the second run spins every
    node on rclpy's SingleThreadedExecutor (`executor:=single`), the first on the EventsExecutor."""
    first_run = runs["events"]
    second, = run_lockstep([LockstepRun(tmp_path, runs["length"].duration_s, executor="single")])
    for t in RECORDED:
        a, b = first_run["records"][t], second["records"][t]
        assert a == b, f"{t}: the two lockstep runs differ"
        # Byte for byte, the serialized messages (header, names, every field) are the same.
        dedup = lambda msgs: list(dict.fromkeys(bytes(m) for m in msgs))  # noqa: E731 - a re-send repeats
        assert dedup(first_run["raw"][t]) == dedup(second["raw"][t]), f"{t}: serialized messages differ"


def test_lockstep_in_one_container_gives_the_same_messages(runs):
    """The three nodes composed in one process (faster transport) produce the same run."""
    for t in RECORDED:
        assert runs["container"]["records"][t] == runs["events"]["records"][t], f"{t}: the container run differs"


# --------------------------------------------------------------------------- a recorder that stalls
def _bag_sample_indices(bag, topic: str, rate_hz: float = 500.0) -> list[int]:
    """Sample indices k (stamp k / rate) of ``topic`` in the bag, read with rosbags (not our reader)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        out = []
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.clock if topic == topics.CLOCK else msg.header.stamp
            out.append(round((stamp.sec * 1e9 + stamp.nanosec) * rate_hz / 1e9))
    return out


def _recorded_run_with_a_stall(tmp_path, victim: str, stall_s: float, until_stop: bool, duration: float = 1.0,
                               after_s: float = 0.0, resume_after_stop_s: float = 1.0, domain: int | None = None):
    """`cartpole launch --lockstep --duration D --record`; ``victim`` (recorder, observer_node...) is
    SIGSTOPped ``after_s`` after the plant's release for ``stall_s`` (``until_stop``: until
    ``resume_after_stop_s`` after the nodes were told to stop).  Returns (bag, launcher output)."""
    import os
    import re
    import signal

    from rosgraph import BIN, ros_env, start, stop, unique_domain_id

    bag = tmp_path / "bag"
    proc = start([str(BIN / "cartpole"), "launch", "--lockstep", "--duration", str(duration), "--record", str(bag),
                  "--cpu-affinity", "none"], ros_env(unique_domain_id() if domain is None else domain))
    lines, pid, stalled, stopped_at, resumed_at = [], None, False, None, None
    try:
        for line in proc.stdout:
            lines.append(line)
            m = re.search(rf"started {victim} \(pid (\d+)\)", line)
            if m:
                pid = int(m.group(1))
            if "plant released" in line and pid is not None and not stalled:
                time.sleep(after_s)
                os.kill(pid, signal.SIGSTOP)
                stalled, stopped_at = True, time.time()
                if not until_stop:
                    time.sleep(stall_s)
                    os.kill(pid, signal.SIGCONT)
                    resumed_at = time.time()
            if until_stop and "stopping the nodes" in line and stalled:
                time.sleep(resume_after_stop_s)  # the nodes are stopping while the victim cannot read
                os.kill(pid, signal.SIGCONT)
        proc.wait(timeout=60)
    except BaseException:
        if pid is not None:
            os.kill(pid, signal.SIGCONT)
        stop(proc)
        raise
    out = "".join(lines)
    assert stalled and proc.returncode == 0, out[-4000:]
    # The stall lay inside the run: the plant's last sample (its log line's stamp, the system clock as
    # time.time()) came after the victim was stopped, and after it was let go again when it was.
    end = re.search(r"\[(\d+\.\d+)\] \[plant_node\]: lockstep: duration_s reached", out)
    assert end and float(end[1]) > (resumed_at or stopped_at), (stopped_at, resumed_at, out[-3000:])
    return bag, out


LOOP_BAG_TOPICS = (topics.JOINT_STATES, topics.TRUE_STATE, topics.STATE_ESTIMATE, topics.VOLTAGE_CMD,
                   topics.APPLIED_VOLTAGE, topics.CLOCK)
# The `make test` stalls, run at the same time (each its own launch and domain; in lockstep load only slows a run).
STALLS = {"recorder": dict(victim="recorder", stall_s=0.0, until_stop=True),
          "observer": dict(victim="observer_node", stall_s=0.7, until_stop=False, duration=2.0, after_s=0.4)}


@pytest.fixture(scope="module")
def stalled(tmp_path_factory):
    """{name: future of _recorded_run_with_a_stall(**STALLS[name])}: each test takes its own run's result
    (or its own run's failure)."""
    from concurrent.futures import ThreadPoolExecutor

    from rosgraph import unique_domain_id

    jobs = {name: dict(kw, tmp_path=tmp_path_factory.mktemp(name), domain=unique_domain_id())
            for name, kw in STALLS.items()}
    with ThreadPoolExecutor(len(jobs)) as pool:
        return {name: pool.submit(_recorded_run_with_a_stall, **kw) for name, kw in jobs.items()}


def test_recorded_lockstep_loses_nothing_when_the_recorder_stalls(stalled):
    """The recorder is stopped (SIGSTOP) from just after the plant's release until after the nodes were
    told to stop, so every message after the first ~0.2 s reaches it only through reliable repair (its
    socket overflows) and the last ones only because the nodes wait for its acknowledgements before they
    go (the CI failure: a bag with 1444 of 1501 estimates)."""
    from pathlib import Path

    bag, out = stalled["recorder"].result()
    n = 501
    for topic in LOOP_BAG_TOPICS:
        got = set(_bag_sample_indices(Path(bag), topic))
        assert got == set(range(n)), (topic, f"{len(got)} of {n} samples", sorted(set(range(n)) - got)[:10],
                                      out[-3000:])


@pytest.mark.soak
def test_a_recorder_slow_to_close_is_waited_for_not_killed(tmp_path):
    """The recorder cannot run from the plant's release until 9 s after the nodes were told to stop
    (the launcher's --grace is 5 s, SIGTERM 2 s more): the launcher waits for it (RECORDER_GRACE_S)
    instead of killing it, and the bag is closed and readable (rosbags).  (What it holds is what it
    got: the nodes wait 2 s for its acknowledgements, then go -- a reader stalled longer misses the
    end, see test_recorded_lockstep_loses_nothing_when_the_recorder_stalls for 1 s.)"""
    from pathlib import Path

    bag, out = _recorded_run_with_a_stall(tmp_path, "recorder", 0.0, until_stop=True, resume_after_stop_s=9.0)
    assert "recorder did not exit" not in out and (Path(bag) / "metadata.yaml").is_file(), out[-3000:]
    got = _bag_sample_indices(Path(bag), topics.JOINT_STATES)
    assert got and sorted(got) == list(range(len(got))), (len(got), out[-3000:])  # a prefix, in order


@pytest.mark.parametrize("duration", [STALLS["observer"]["duration"], pytest.param(6.0, marks=pytest.mark.soak)])
def test_a_stalled_observer_costs_a_lockstep_bag_no_duplicate(request, tmp_path, duration):
    """The observer stopped for 0.7 s mid-run (a loaded machine, shorter than lockstep_timeout_s): the plant waits
    for the answer on its reliable links and re-sends nothing -- every loop topic of the bag has each
    sample exactly once (re-sends used to put a copy of the waiting sample into the bag every 0.25 s)."""
    from pathlib import Path

    kw = dict(STALLS["observer"], duration=duration)  # after_s 0.4: the loop runs, the first answers are in
    if duration == STALLS["observer"]["duration"]:
        bag, out = request.getfixturevalue("stalled")["observer"].result()
    else:
        bag, out = _recorded_run_with_a_stall(tmp_path, **kw)
    assert "lockstep timeouts: 0, resends: 0" in out, out[-3000:]
    n = int(round(duration * 500)) + 1
    for topic in LOOP_BAG_TOPICS:
        got = _bag_sample_indices(Path(bag), topic)
        assert sorted(got) == list(range(n)), (topic, len(got), out[-2000:])
