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
"""

from __future__ import annotations

import time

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


def run_lockstep(tmp_path, duration: float = DURATION_S, container: bool = False, executor: str = "events") -> dict:
    n = int(round(duration * 500)) + 1
    ex = ("-p", f"executor:={executor}")
    deep = n + 100
    with graph(tmp_path) as g, probe(g.domain, record=RECORDED, depth=deep, raw=True) as p:
        if container:  # the three nodes in one process (cartpole_ros.ros.nodes.container)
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
        wait_until(lambda: p.matched(*RECORDED), 20, what="probe subscriptions matched")
        # ...and the writers matched the probe (matching is per side; volatile writers send a
        # late-matched reader nothing): the nodes report their publishers' match counts.
        wait_until(lambda: p.subscribers_matched({
            ("plant_node", topics.JOINT_STATES): 2, ("plant_node", topics.TRUE_STATE): 1,
            ("observer_node", topics.STATE_ESTIMATE): 2, ("controller_node", topics.VOLTAGE_CMD): 3}),
            20, what="node publishers matched to the probe")
        t0 = time.monotonic()
        res = p.set_parameters("plant_node", paused=False)
        assert res[0].successful, res[0].reason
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
        wall = time.monotonic() - t0
        # The plant's own word that it stopped: every sample it published came before that line.
        plant = "container" if container else "plant_node"
        wait_until(lambda: "lockstep: duration_s reached" in g.log(plant), 20, what="the plant stopping at duration_s")
        raw = {t: list(p.records[t]) for t in RECORDED}
        records = {t: _dedupe(p.decoded(t)) for t in RECORDED}
        for proc in g.started:
            assert proc.poll() is None, f"a node died: {proc.args}"
    plant_log = g.log("container" if container else "plant_node")
    # Each node process says which executor class spins it (rclpy's EventsExecutor is its C++ class).
    cls = {"events": "rclpy._rclpy_pybind11.EventsExecutor", "single": "rclpy.executors.SingleThreadedExecutor"}[executor]
    for name in g.logs:
        assert f"spinning on {cls}\n" in g.log(name), (name, executor, g.log(name)[-1500:])
    assert "lockstep timeouts: 0" in summary(plant_log, "plant_node"), plant_log[-3000:]
    for t in RECORDED:
        assert len(records[t]) == n, (t, len(records[t]))
    print(f"\nlockstep{' (one container)' if container else ''}: {n} samples ({duration:g} simulated s) in {wall:.2f} s wall = "
          f"{duration / wall:.2f}x real time")
    return {"records": records, "raw": raw, "wall": wall, "log": plant_log}


def shipped_design():
    """config/gains.yaml's own gains (rosgraph.shipped_design) and the file's document."""
    from cartpole_ros.core.rig import load_rig

    doc = yaml.safe_load(open(PARAMS))
    return rosgraph.shipped_design(load_rig(REPO / "config" / "rigs" / "paper_table1.yaml")), doc


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    return run_lockstep(tmp_path_factory.mktemp("lockstep1"))


def test_lockstep_equals_ideal_simulation(first_run):
    from cartpole_ros.core.simulate import simulate, step_reference

    d, doc = shipped_design()
    plant = doc["plant_node"]["ros__parameters"]
    ideal = simulate(d, DURATION_S, step_reference(STEP_M, STEP_AT_S), initial_state=tuple(plant["initial_state"]),
                     # no initial_estimate in the shipped file: node and simulate() start from the first measurement
                     initial_estimate=doc["observer_node"]["ros__parameters"].get("initial_estimate"),
                     physics_rate_hz=plant["physics_rate_hz"], seed=plant["noise_seed"])
    rec = first_run["records"]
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
    assert abs(true[-1, 0] - STEP_M) < 0.02 and np.max(np.abs(true[:, 1])) < 0.05


def test_two_lockstep_runs_identical(first_run, tmp_path):
    """Run to run, and whatever the executor (docs/interfaces.md `executor`): the second run spins every
    node on rclpy's SingleThreadedExecutor (`executor:=single`), the first on the EventsExecutor."""
    second = run_lockstep(tmp_path, executor="single")
    for t in RECORDED:
        a, b = first_run["records"][t], second["records"][t]
        assert a == b, f"{t}: the two lockstep runs differ"
        # Byte for byte, the serialized messages (header, names, every field) are the same.
        dedup = lambda msgs: list(dict.fromkeys(bytes(m) for m in msgs))  # noqa: E731 - a re-send repeats
        assert dedup(first_run["raw"][t]) == dedup(second["raw"][t]), f"{t}: serialized messages differ"


def test_lockstep_in_one_container_gives_the_same_messages(first_run, tmp_path):
    """The three nodes composed in one process (faster transport) produce the same run."""
    composed = run_lockstep(tmp_path, container=True)
    for t in RECORDED:
        assert composed["records"][t] == first_run["records"][t], f"{t}: the container run differs"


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
                               after_s: float = 0.0, resume_after_stop_s: float = 1.0):
    """`cartpole launch --lockstep --duration D --record`; ``victim`` (recorder, observer_node...) is
    SIGSTOPped ``after_s`` after the plant's release for ``stall_s`` (``until_stop``: until
    ``resume_after_stop_s`` after the nodes were told to stop).  Returns (bag, launcher output)."""
    import os
    import re
    import signal

    from rosgraph import BIN, ros_env, start, stop, unique_domain_id

    bag = tmp_path / "bag"
    proc = start([str(BIN / "cartpole"), "launch", "--lockstep", "--duration", str(duration), "--record", str(bag),
                  "--cpu-affinity", "none"], ros_env(unique_domain_id()))
    lines, pid, stalled = [], None, False
    try:
        for line in proc.stdout:
            lines.append(line)
            m = re.search(rf"started {victim} \(pid (\d+)\)", line)
            if m:
                pid = int(m.group(1))
            if "plant released" in line and pid is not None and not stalled:
                time.sleep(after_s)
                os.kill(pid, signal.SIGSTOP)
                stalled = True
                if not until_stop:
                    time.sleep(stall_s)
                    os.kill(pid, signal.SIGCONT)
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
    return bag, out


LOOP_BAG_TOPICS = (topics.JOINT_STATES, topics.TRUE_STATE, topics.STATE_ESTIMATE, topics.VOLTAGE_CMD,
                   topics.APPLIED_VOLTAGE, topics.CLOCK)


def test_recorded_lockstep_loses_nothing_when_the_recorder_stalls(tmp_path):
    """The recorder is stopped (SIGSTOP) from just after the plant's release until after the nodes were
    told to stop, so every message after the first ~0.2 s reaches it only through reliable repair (its
    socket overflows) and the last ones only because the nodes wait for its acknowledgements before they
    go (the CI failure: a bag with 1444 of 1501 estimates)."""
    from pathlib import Path

    bag, out = _recorded_run_with_a_stall(tmp_path, "recorder", 0.0, until_stop=True)
    n = 501
    for topic in LOOP_BAG_TOPICS:
        got = set(_bag_sample_indices(Path(bag), topic))
        assert got == set(range(n)), (topic, f"{len(got)} of {n} samples", sorted(set(range(n)) - got)[:10],
                                      out[-3000:])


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


def test_a_stalled_observer_costs_a_lockstep_bag_no_duplicate(tmp_path):
    """The observer stopped for 0.7 s mid-run (a loaded machine, shorter than lockstep_timeout_s): the plant waits
    for the answer on its reliable links and re-sends nothing -- every loop topic of the bag has each
    sample exactly once (re-sends used to put a copy of the waiting sample into the bag every 0.25 s)."""
    from pathlib import Path

    bag, out = _recorded_run_with_a_stall(tmp_path, "observer_node", 0.7, until_stop=False, duration=6.0,
                                          after_s=0.4)  # the loop runs: the first answers are in
    assert "lockstep timeouts: 0, resends: 0" in out, out[-3000:]
    for topic in LOOP_BAG_TOPICS:
        got = _bag_sample_indices(Path(bag), topic)
        assert sorted(got) == list(range(3001)), (topic, len(got), out[-2000:])
