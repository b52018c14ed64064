"""The real-time three-process graph: balancing, live re-tuning through the parameter
service, and the plant's watchdog when the controller process is killed.

One graph for the module (start-up is the expensive part); the tests run in file
order and the last one kills the controller.
"""

from __future__ import annotations

import math
import os
import re
import signal
import time

import numpy as np
import pytest
import yaml

from rosgraph import wait_until
from test_nodes_support import PARAMS, graph, probe, summary, watchdog_cutoff

from cartpole_ros.ros import topics
from cartpole_ros.core.controller import clamp

RECORDED = (topics.TRUE_STATE, topics.STATE_ESTIMATE, topics.VOLTAGE_CMD, topics.APPLIED_VOLTAGE)
SHIPPED = yaml.safe_load(open(PARAMS))
K_SHIPPED = SHIPPED["controller_node"]["ros__parameters"]["K"]
NBAR = SHIPPED["controller_node"]["ros__parameters"]["Nbar"]
VLIM = SHIPPED["/**"]["ros__parameters"]["rig"]["voltage_limit"]
TIMEOUT_S = SHIPPED["plant_node"]["ros__parameters"]["command_timeout_s"]
INITIAL = tuple(SHIPPED["plant_node"]["ros__parameters"]["initial_state"])  # (x, theta, xdot, thetadot)


def _pin_this_process(cpus: set[int]) -> dict[int, set[int]]:
    """Pin every thread of this (pytest) process, the probe's included, to ``cpus``; returns the old masks."""
    old = {}
    for tid in (int(t) for t in os.listdir("/proc/self/task")):
        try:
            old[tid] = os.sched_getaffinity(tid)
            os.sched_setaffinity(tid, cpus)
        except OSError:  # a thread that just ended
            pass
    return old


@pytest.fixture(scope="module")
def rt(tmp_path_factory):
    """The three nodes as `cartpole launch` runs them, with the shipped parameters: real-time scheduling
    (SCHED_FIFO 50 where permitted) and all three pinned to one CPU; the probe (normal priority, as any
    outside tool) on the other CPUs, so the real-time nodes cannot starve it."""
    tmp = tmp_path_factory.mktemp("realtime")
    from cartpole_ros.orchestration.launch.options import auto_cpu
    from cartpole_ros.orchestration.launch.processes import pinned_rig_nodes

    cpus = sorted(os.sched_getaffinity(0))
    # The loop's CPU by the launcher's rule: the one with the fewest other graphs' nodes (beside a running
    # `cartpole launch` on CPU 0, CPU 0 for these nodes too made two 500 Hz loops share it: 57 stale
    # commands refused and a loop that did not close in 5 s, issue 25).
    loop = auto_cpu(cpus, pinned_rig_nodes())
    loop_cpu, tools_cpus = {loop}, (set(cpus) - {loop}) or {loop}
    with graph(tmp) as g, probe(g.domain, record=RECORDED, depth=20000) as p:
        old_masks = _pin_this_process(tools_cpus)
        # A best-effort sensor-data subscriber (what rviz / plotting tools use) must match too.
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import JointState

        p.best_effort = []
        p.node.create_subscription(JointState, topics.JOINT_STATES, lambda m: p.best_effort.append(m),
                                   qos_profile_sensor_data)
        try:
            # Pinned before rclpy starts any thread of the node (the launcher pins the same way).
            os.sched_setaffinity(g.start("plant_node").pid, loop_cpu)
            os.sched_setaffinity(g.start("observer_node").pid, loop_cpu)
            # The plant holds the initial state until the first command: see it held, then start the controller.
            wait_until(lambda: len(p.records[topics.TRUE_STATE]) > 10, 20, what="the held initial state")
            os.sched_setaffinity(g.start("controller_node").pid, loop_cpu)
            wait_until(lambda: p.matched(*RECORDED), 20, what="probe subscriptions matched")
            yield g, p
        finally:
            for tid, mask in old_masks.items():
                try:
                    os.sched_setaffinity(tid, mask)
                except OSError:
                    pass


def _release_time(p):
    """Stamp (ns) of the last sample of the held initial state: the first command released it."""
    wait_until(lambda: p.records[topics.VOLTAGE_CMD], 20, what="first voltage command")
    states = list(p.records[topics.TRUE_STATE])
    assert states[0][1] == INITIAL, states[0]
    return max(s for s, v in states if v == INITIAL)


def test_realtime_pendulum_stays_up(rt):
    g, p = rt
    t_first = _release_time(p)
    wait_until(lambda: p.records[topics.TRUE_STATE] and p.records[topics.TRUE_STATE][-1][0] - t_first > 3e9,
               15, what="3 s of true_state after the first command")
    states = [v for s, v in list(p.records[topics.TRUE_STATE]) if s >= t_first]
    theta = np.array([v[1] for v in states])
    x = np.array([v[0] for v in states])
    print(f"\nreal time: {len(states)} true_state samples over 3 s, max |theta| {np.max(np.abs(theta)):.4f} rad, "
          f"max |x| {np.max(np.abs(x)):.4f} m")
    assert len(states) > 1000  # ~500 Hz
    assert np.max(np.abs(theta)) < 0.05
    assert theta[0] == 0.02  # it started at theta0 = 0.02 (held until the first command)
    wait_until(lambda: p.diag("plant_node").get("latency_ms_p50"), 5, what="plant diagnostics")
    d = p.diag("plant_node")
    print(f"plant diagnostics: latency p50 {d['latency_ms_p50']} ms, p99 {d['latency_ms_p99']} ms, "
          f"max {d['latency_ms_max']} ms, overruns {d['overruns']}, samples {d['samples']}")
    print(f"plant refused {d['refused_stale']} stale commands, watchdog trips {d['watchdog_trips']}")
    # With the shipped parameters and the launcher's scheduling no command comes late enough to be
    # refused, and the watchdog never cuts in (issue 12: restored from "< 2 % stale" with a 10x
    # estimate_timeout_s, which the loop needed before it ran at real-time priority).
    assert d["mode"] == "realtime"
    assert int(d["refused_stale"]) == 0 and int(d["watchdog_trips"]) == 0, d
    assert len(p.best_effort) > 1000  # the QoS serves a best-effort subscriber as well


def _commands_after(p, t_ns):
    """[(stamp, xhat, u)] for the samples stamped after t_ns (estimate and command matched by stamp)."""
    est = dict(list(p.records[topics.STATE_ESTIMATE]))
    return [(s, est[s], v[0]) for s, v in list(p.records[topics.VOLTAGE_CMD]) if s > t_ns and s in est]


def _u(K, xhat, r=0.0):
    return clamp(NBAR * r - sum(k * x for k, x in zip(K, xhat)), VLIM)


def test_parameter_service_refuses_unstable_k_and_applies_a_valid_one(rt):
    g, p = rt
    _release_time(p)
    # Before: the commands are the shipped K's.
    before = _commands_after(p, 0)[-200:]
    assert before and max(abs(u - _u(K_SHIPPED, x)) for _, x, u in before) < 1e-9

    res = p.set_parameters("controller_node", K=[0.0, 0.0, 0.0, 0.0])[0]
    print(f"\nK = 0 refused: {res.reason}")
    assert not res.successful and "unstable" in res.reason and "Ad - Bd K" in res.reason
    res = p.set_parameters("controller_node", K=[1.0, 2.0, 3.0])[0]
    assert not res.successful and "4 entries" in res.reason
    res = p.set_parameters("controller_node", K=[math.nan, 0.0, 0.0, 0.0])[0]
    assert not res.successful
    assert p.get_parameters("controller_node", "K")[0] == K_SHIPPED

    # A valid, different K: the LQR design with heavier weights (computed here, checked stable).
    from cartpole_ros.core.design import design
    from cartpole_ros.core.rig import load_rig
    from rosgraph import REPO

    rec = SHIPPED["/**"]["ros__parameters"]["design"]
    d2 = design(load_rig(REPO / "config" / "rigs" / "paper_table1.yaml"), q=[60.0, 4.0, 0.0, 0.0], r=rec["r"],
                observer_poles=rec["observer_poles"], rate_hz=SHIPPED["/**"]["ros__parameters"]["rate_hz"])
    K_new = [float(v) for v in d2.Kd[0]]
    sent = time.time_ns()
    res = p.set_parameters("controller_node", K=K_new)[0]
    assert res.successful, res.reason
    answered = time.time_ns()
    wait_until(lambda: len(_commands_after(p, answered)) >= 200, 10, what="200 commands after the new K")
    after = _commands_after(p, answered)
    dev_new = max(abs(u - _u(K_new, x)) for _, x, u in after)
    dev_old = max(abs(u - _u(K_SHIPPED, x)) for _, x, u in after)
    print(f"after the new K: max |u - u(K_new)| {dev_new:.3g} V, max |u - u(K_old)| {dev_old:.3g} V")
    assert dev_new < 1e-9 and dev_old > 1e-6
    # "On the next sample": every command stamped after the answer came used the new K; the ones
    # in between (sent .. answered) are either.
    between = [(s, x, u) for s, x, u in _commands_after(p, sent) if s <= answered]
    assert all(min(abs(u - _u(K_new, x)), abs(u - _u(K_SHIPPED, x))) < 1e-9 for _, x, u in between)
    assert p.get_parameters("controller_node", "K")[0] == K_new
    # Still balancing with the new gains.
    recent = [v[1] for s, v in list(p.records[topics.TRUE_STATE]) if s > answered]
    assert max(abs(t) for t in recent) < 0.05


def test_killing_the_controller_plant_applies_zero_volts_within_timeout(rt):
    g, p = rt
    _release_time(p)
    # The loop is closed right before the kill (the plant holds a valid command).
    now = time.time_ns()
    wait_until(lambda: p.diag_after("plant_node", now).get("watchdog_active") == "false", 5,
               what="a closed loop before the kill")
    ctl = g.procs["controller_node"]
    os.killpg(ctl.pid, signal.SIGKILL)
    ctl.wait(timeout=5)
    killed = time.time_ns()
    wait_until(lambda: p.diag_after("plant_node", killed + 100_000_000).get("watchdog_active") == "true", 5,
               what="the plant's watchdog after the kill")
    d = p.diag_after("plant_node", killed)
    assert float(d["applied_voltage_v"]) == 0.0
    # 0 V exactly when the last command is command_timeout_s old, measured on the readback: the
    # last change to 0 V, the command whose voltage it ends (its stamp: it cannot arrive earlier).
    wait_until(lambda: p.records[topics.APPLIED_VOLTAGE][-1][0] > killed + 200_000_000, 30,
               what="the readback of the samples after the kill")  # the probe lags seconds behind on a loaded host
    readback = sorted(list(p.records[topics.APPLIED_VOLTAGE]))
    i = max(i for i in range(1, len(readback)) if readback[i][1][0] == 0.0 and readback[i - 1][1][0] != 0.0)
    volts = readback[i - 1][1][0]
    stamp = max(s for s, v in list(p.records[topics.VOLTAGE_CMD]) if clamp(v[0], VLIM) == volts)
    lo, hi, at = watchdog_cutoff(readback, volts, stamp)
    print(f"\nwatchdog from the readback: 0 V {lo / 1e6:.1f}..{hi / 1e6:.1f} ms after the last command "
          f"({volts:+.4f} V) arrived (command_timeout_s {TIMEOUT_S * 1e3:g} ms); {at}")
    assert lo <= round(TIMEOUT_S * 1e9) < hi, (lo, hi, at)
    # The plant keeps sampling.
    n = len(p.records[topics.TRUE_STATE])
    wait_until(lambda: len(p.records[topics.TRUE_STATE]) > n + 100, 5, what="true_state after the kill")
    os.killpg(g.procs["plant_node"].pid, signal.SIGINT)
    assert g.procs["plant_node"].wait(timeout=10) == 0
    text = summary(g.log("plant_node"), "plant_node")
    print(text)
    assert re.search(r"watchdog trips: [1-9]", text), text
    assert "watchdog: no valid command for 50.0 ms" in g.log("plant_node")
