"""The real-time three-process graph at 1 kHz with the 1 kHz design holds the pendulum (issue 13).

``cartpole launch --rate 1000`` designs the gains for 1 kHz (cached) and runs the three node
processes in real time, recorded.  Judged from the bag, read with rosbags (not our reader), by
the pendulum: |θ| stays small from the first sample to the last, the cart goes most of the way
to the reference step, and the plant sampled at 1 kHz (its parameters, more samples than 500 Hz gives).  No time bound: a loop
that misses periods but keeps the pendulum up passes, one that loses it fails.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from rosgraph import ros_env, start, stop, unique_domain_id

pytestmark = pytest.mark.slow

STEP_M, STEP_AT_S, DURATION_S = 0.2, 1.5, 5.0


def _thread_priorities(pid: int) -> list[tuple[int, int, str]]:
    """(policy, priority, name) of every thread of process ``pid``, from the OS."""
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                name = f.read().strip()
            out.append((os.sched_getscheduler(int(tid)), os.sched_getparam(int(tid)).sched_priority, name))
        except OSError:
            pass  # a thread that ended meanwhile
    return out


def _series(bag: Path, topic: str):
    """(stamps ns, positions) of a JointState topic of the bag."""
    from rosbags.highlevel import AnyReader

    stamps, pos = [], []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            pos.append(list(msg.position) or list(msg.effort))
    order = np.argsort(stamps, kind="stable")
    return np.asarray(stamps, dtype=np.int64)[order], np.asarray(pos, dtype=float)[order]


@pytest.mark.alone
def test_real_time_graph_at_1khz_holds_the_pendulum(tmp_path):
    """Load: passed beside two CPU-bound processes.  Marked ``alone`` (issue 25, open): above 500 Hz the
    launcher gives the graph every allowed CPU (the three nodes need 92 % of one at 1 kHz), so the CPU
    claims cannot keep it apart from another graph; beside the other pytest-xdist worker's real-time graph
    its plant sampled 2578 times in 5.38 s (479 Hz; 2026-12-24): `make test` runs it after the others."""
    bag = tmp_path / "bag"
    env = ros_env(unique_domain_id(), XDG_CACHE_HOME=str(tmp_path / "cache"))
    proc = start([sys.executable, "-m", "cartpole_ros.cli.main", "launch", "--rate", "1000", "--duration", str(DURATION_S),
                  "--reference-step", f"{STEP_M:g}@{STEP_AT_S:g}", "--record", str(bag)], env)
    lines, plant, prios, cpus = [], None, None, None
    try:
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"started plant_node \(pid (\d+)\)", line)
            if m:
                plant = int(m.group(1))
            if "plant released" in line and plant is not None and prios is None:
                prios = _thread_priorities(plant)
                cpus = os.sched_getaffinity(plant)
        proc.wait(timeout=240)
    except BaseException:
        stop(proc)
        raise
    finally:
        stop(proc)
    out = "".join(lines)
    assert proc.returncode == 0, out[-4000:]
    # The sampling thread one SCHED_FIFO priority above every other thread of the plant (read from /proc),
    # when the launcher's real-time scheduling was permitted at all.
    # --cpu-affinity auto above 500 Hz: every allowed CPU (on one, the three nodes at 1 kHz need 92 % of it
    # and the loop fell in 2 of ~10 suite runs; launch/options.auto_cpus), read from /proc
    allowed = os.sched_getaffinity(0)
    assert cpus == (allowed if len(allowed) > 1 else {min(allowed)}), (cpus, allowed)
    fifo = [p for policy, p, _name in prios if policy == os.SCHED_FIFO]
    if fifo:
        # every thread real-time but Fast DDS' re-send thread (dds.asyn...), at normal scheduling (nodes/realtime.py)
        resend = [(policy, name) for policy, _p, name in prios if name.startswith("dds.asyn")]
        assert resend and all(policy == os.SCHED_OTHER for policy, _name in resend), prios
        assert len(fifo) == len(prios) - len(resend), prios
        base = min(fifo)
        assert sorted(fifo).count(base + 1) == 1 and max(fifo) == base + 1, prios
    params = yaml.safe_load((bag / "params.yaml").read_text())
    assert params["/**"]["ros__parameters"]["rate_hz"] == 1000.0, params["/**"]  # the 1 kHz design ran

    assert params["plant_node"]["ros__parameters"]["sensor_rate_hz"] == 1000.0  # and the plant sampled at 1 kHz
    t, true = _series(bag, "/cartpole/true_state")
    # more samples than 500 Hz could give (the stamps are the latch instants: on a loaded machine a
    # period is sometimes missed; the figures for that are `cartpole bench --rate 1000`'s, not a test's)
    assert t.size > 500 * (t[-1] - t[0]) / 1e9, (t.size, out[-3000:])
    theta, x = true[:, 1], true[:, 0]
    ts = (t - t[0]) / 1e9
    print(f"\n1 kHz real time: {t.size} samples, max |theta| {np.max(np.abs(theta)):.4f} rad, "
          f"final x {x[-1]:.4f} m (reference {STEP_M} m from {STEP_AT_S} s), over {ts[-1]:.2f} s")
    # for a failure: the CPUs (this process's and the plant's) and the launcher's start and end; the loop fell
    # behind in 2 of 15 quiet runs of this test alone and in a full run (docs/reliability.md), cause not found
    print(f"CPUs allowed to this process {sorted(allowed)}, plant on {sorted(cpus)}, plant threads {prios}")
    print(out[:3000])
    print(out[-6000:])  # the launcher's and the nodes' summaries
    assert np.max(np.abs(theta)) < 0.1, (np.max(np.abs(theta)), out[-4000:])  # held up all the way
    assert np.max(np.abs(x)) < 0.4  # never near the rail's end
    late = x[ts > ts[-1] - 0.5]
    assert np.all(late > 0.5 * STEP_M), (late.min(), late.max())  # and the cart is on its way to the step
