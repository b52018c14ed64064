"""One node at a time, driven by the test: the plant refuses NaN and stale commands (and
keeps running), applies a valid one, its watchdog zeroes it; the observer steps
exactly like DiscreteObserver, predicts through a missing sample, drops an
out-of-order one; the services answer.
"""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest
import yaml

from rosgraph import wait_until
from test_nodes_support import PARAMS, graph, probe, summary, watchdog_cutoff

from cartpole_ros.ros import topics

SHIPPED = yaml.safe_load(open(PARAMS))
TIMEOUT_NS = int(round(SHIPPED["plant_node"]["ros__parameters"]["command_timeout_s"] * 1e9))


def _integrate_shipped(n_samples: int, act) -> dict:
    """An independent integration of the shipped plant: stamp -> true state at each sample t_k, after which
    ``act(sim, k)`` sets the period's voltage (and any disturbance); it returns False when it replaced the
    period's integration itself (a reset)."""
    from cartpole_ros.core.plant import PlantSimulator
    from cartpole_ros.core.rig import validate_rig_dict

    shared, plant = SHIPPED["/**"]["ros__parameters"], SHIPPED["plant_node"]["ros__parameters"]
    rate, physics = plant["sensor_rate_hz"], plant["physics_rate_hz"]
    ts_ns = int(round(1e9 / rate))
    sim = PlantSimulator(validate_rig_dict(dict(shared["rig"]), "config/gains.yaml rig"), physics,
                         plant["initial_state"], seed=plant["noise_seed"])
    out = {}
    for k in range(n_samples):
        out[k * ts_ns] = tuple(sim.state)
        if act(sim, k) is not False:
            sim.step(int(round(physics / rate)))
    return out


def _diag_int(p, node, key):
    return int(p.diag(node).get(key, -1))


def test_plant_refuses_nan_and_stale_commands_and_keeps_running(tmp_path):
    from sensor_msgs.msg import JointState

    recorded = (topics.JOINT_STATES, topics.TRUE_STATE, topics.APPLIED_VOLTAGE)
    # The events executor: the cheaper dispatch keeps the probe near the plant on a loaded host.
    with graph(tmp_path) as g, probe(g.domain, record=recorded, executor="events") as p:
        g.start("plant_node")
        pub = p.publisher(JointState, topics.VOLTAGE_CMD)
        wait_until(lambda: p.matched(topics.JOINT_STATES) and pub.get_subscription_count() >= 1, 20,
                   what="plant matched")
        wait_until(lambda: p.diag("plant_node"), 5, what="plant diagnostics")

        def send(volts, stamp_ns):
            pub.publish(topics.write_voltage(topics.make_voltage_cmd(), stamp_ns, volts))

        send(math.nan, time.time_ns())  # NaN, fresh stamp
        send(math.inf, time.time_ns())  # Inf
        send(12.0, time.time_ns() - 1_000_000_000)  # a full-scale command stamped 1 s ago: stale
        malformed = JointState(name=["wheel"], effort=[1.0])
        malformed.header.stamp = topics.time_msg(time.time_ns())
        pub.publish(malformed)
        wait_until(lambda: _diag_int(p, "plant_node", "refused_stale") >= 1
                   and _diag_int(p, "plant_node", "refused_nonfinite") >= 2
                   and _diag_int(p, "plant_node", "refused_malformed") >= 1, 5, what="refusals counted")
        d = p.diag("plant_node")
        assert d["commands_applied"] == "0" and float(d["applied_voltage_v"]) == 0.0
        assert d["state_held"] == "true"  # never released: no valid command came
        assert p.diag_messages["plant_node"].startswith(("OK", "waiting", "4 command"))
        # Still sampling, the state finite and held at initial_state.
        n = len(p.records[topics.JOINT_STATES])
        wait_until(lambda: len(p.records[topics.JOINT_STATES]) > n + 200, 5, what="samples after the refusals")
        last = p.records[topics.TRUE_STATE][-1][1]
        assert all(math.isfinite(v) for v in last) and last == (0.0, 0.02, 0.0, 0.0)

        # Stale by the stamp: full-scale commands answering samples this plant DID publish, stamped
        # 1.2 and 3 command_timeout_s before they are sent (delivery only makes them older):
        # refused and counted, never on the readback, the state still held.
        t_refused = time.time_ns()
        for age_ns in (int(1.2 * TIMEOUT_NS), 3 * TIMEOUT_NS):

            def old_sample():
                """A sample at least age_ns old yet among the plant's last 256 (500 Hz): not "unmatched"."""
                now = time.time_ns()
                ok = [s for s, _ in list(p.records[topics.JOINT_STATES]) if now - 0.4e9 < s <= now - age_ns]
                return ok[-1] if ok else None

            wait_until(old_sample, 10, what="a recent sample on the probe (it lags on a loaded host)")
            send(12.0, old_sample())
        wait_until(lambda: _diag_int(p, "plant_node", "refused_stale") >= 3, 5, what="3 stale refusals")
        t_counted = time.time_ns()
        wait_until(lambda: sum(s > t_counted for s, _ in list(p.records[topics.APPLIED_VOLTAGE])) > 50, 5,
                   what="readback after the stale ones were counted")
        after = [v[0] for s, v in list(p.records[topics.APPLIED_VOLTAGE]) if s >= t_refused]
        assert set(after) == {0.0}, sorted(set(after))
        assert _diag_int(p, "plant_node", "commands_applied") == 0
        assert p.records[topics.TRUE_STATE][-1][1] == (0.0, 0.02, 0.0, 0.0)

        # A command stamped "now" answers no sample the plant published: refused, the state stays held.
        send(1.0, time.time_ns())
        wait_until(lambda: _diag_int(p, "plant_node", "refused_unmatched") >= 1, 5, what="unmatched refused")
        assert p.diag("plant_node")["state_held"] == "true"
        # A valid command answers a published sample: applied (the pendulum released); 50 ms later the
        # watchdog zeroes it.
        for _ in range(20):  # the newest sample's stamp; again if it was already stale on arrival (a loaded host)
            t_sent = time.time_ns()
            send(1.0, p.records[topics.JOINT_STATES][-1][0])
            try:
                wait_until(lambda: _diag_int(p, "plant_node", "commands_applied") >= 1, 1.5, what="applied")
                break
            except AssertionError:
                continue
        wait_until(lambda: _diag_int(p, "plant_node", "watchdog_trips") >= 1, 5, what="watchdog trip")
        d = p.diag("plant_node")
        assert d["commands_applied"] == "1" and float(d["applied_voltage_v"]) == 0.0
        assert d["state_held"] == "false"
        # The cut-off measured on the readback: 0 V when the command is command_timeout_s old.
        lo, hi, at = watchdog_cutoff(list(p.records[topics.APPLIED_VOLTAGE]), 1.0, t_sent)
        print(f"\nwatchdog from the readback: 0 V {lo / 1e6:.1f}..{hi / 1e6:.1f} ms after the command arrived "
              f"(command_timeout_s {TIMEOUT_NS / 1e6:g} ms); {at}")
        assert lo <= TIMEOUT_NS < hi, (lo, hi, at)

        # The readback: one applied_voltage per sample, same stamp; 0 V before, 1 V after the command,
        # 0 V again after the watchdog.
        volts = dict(p.records[topics.APPLIED_VOLTAGE])
        js = [s for s, _ in p.records[topics.JOINT_STATES]]
        common = [s for s in js if s in volts]
        assert len(common) >= 0.9 * len(js), (len(common), len(js))
        seq = [volts[s][0] for s in common]
        assert seq[0] == 0.0 and 1.0 in seq and seq[-1] == 0.0
        # 1e9 V answering a sample is applied clamped: the readback says 12 V (rig.voltage_limit).
        vlim = SHIPPED["/**"]["ros__parameters"]["rig"]["voltage_limit"]
        n_applied = _diag_int(p, "plant_node", "commands_applied")
        for _ in range(20):
            send(1e9, p.records[topics.JOINT_STATES][-1][0])
            try:
                wait_until(lambda: _diag_int(p, "plant_node", "commands_applied") > n_applied, 1.5, what="1e9 V")
                break
            except AssertionError:
                continue
        wait_until(lambda: any(v[0] == vlim for _, v in list(p.records[topics.APPLIED_VOLTAGE])), 5,
                   what=f"{vlim} V on the readback")
        assert max(v[0] for _, v in list(p.records[topics.APPLIED_VOLTAGE])) == vlim

        # Services: a kick changes the state, reset brings back the (held) initial state.
        res = p.trigger("/plant_node/kick_pendulum")
        assert res.success and "0.2 rad/s" in res.message
        res = p.trigger("/plant_node/reset")
        assert res.success
        t_reset = time.time_ns()
        wait_until(lambda: p.records[topics.TRUE_STATE][-1][0] > t_reset + 20_000_000, 5, what="samples after reset")
        assert p.records[topics.TRUE_STATE][-1][1] == (0.0, 0.02, 0.0, 0.0)
        # After the reset, commands that answer samples but hold 0 V (a faulted controller) are taken
        # and do not release the hold.
        for _ in range(10):
            send(0.0, p.records[topics.JOINT_STATES][-1][0])
            time.sleep(0.02)
        n = len(p.records[topics.TRUE_STATE])
        wait_until(lambda: len(p.records[topics.TRUE_STATE]) > n + 100, 5, what="samples after the 0 V commands")
        t_sent = time.time_ns()
        wait_until(lambda: p.diag_after("plant_node", t_sent).get("state_held"), 5, what="diagnostics after")
        assert p.diag_after("plant_node", t_sent)["state_held"] == "true"
        assert p.records[topics.TRUE_STATE][-1][1] == (0.0, 0.02, 0.0, 0.0)
        res = p.trigger("/plant_node/push_cart")
        assert res.success and "N*s" in res.message
    log = g.log("plant_node")
    assert "refused command: non-finite voltage nan" in log
    assert re.search(r"refused command: stamp 10\d\d\.\d ms old \(> command_timeout_s 0.05\)", log), log
    text = summary(log, "plant_node")
    # >= 1 stale: the 1 s old command; a retried send above may also have been stale on arrival (loaded host)
    assert re.search(r"refused commands: 2 non-finite, 1 malformed, [1-9]\d* stale", text), text


def test_observer_steps_like_the_core_observer(tmp_path):
    """Measurements and commands from the test; the estimates equal DiscreteObserver's,
    including a missing sample (predicted through) and an out-of-order one (dropped)."""
    from cartpole_ros.core.controller import clamp
    from cartpole_ros.core.observer import DiscreteObserver
    from sensor_msgs.msg import JointState

    common = SHIPPED["/**"]["ros__parameters"]
    Ad = np.array(common["Ad"]).reshape(4, 4)
    Bd = np.array(common["Bd"]).reshape(4, 1)
    M = np.linalg.solve(Ad, np.array(SHIPPED["observer_node"]["ros__parameters"]["L"]).reshape(4, 2))
    ref = DiscreteObserver(Ad, Bd, M)
    vlim = common["rig"]["voltage_limit"]
    Ts = 2_000_000
    with graph(tmp_path) as g, probe(g.domain, record=(topics.STATE_ESTIMATE,)) as p:
        g.start("observer_node")
        meas = p.publisher(JointState, topics.JOINT_STATES)
        cmd = p.publisher(JointState, topics.VOLTAGE_CMD)
        wait_until(lambda: p.matched(topics.STATE_ESTIMATE) and meas.get_subscription_count() >= 1
                   and cmd.get_subscription_count() >= 1, 20, what="observer matched")
        t0 = time.time_ns()
        expected = []
        ks = [0, 1, 2, 3, 5, 6, 7]  # sample 4 missing
        volts = {0: 1.0, 1: -2.0, 2: 30.0, 3: 0.5, 5: -1.0, 6: 0.25, 7: 0.0}  # 30 V is clamped to 12 V
        rng = np.random.default_rng(1)
        for k in ks:
            # Noise of a few mm / mrad: a plausible rig (cartpole_ros.core.stamps refuses a measurement that
            # moved farther in one period than the rig can: 18 mm / 77 mrad at 500 Hz).
            y = (float(rng.normal(0, 0.002)), float(rng.normal(0.02, 0.005)))
            stamp = t0 + k * Ts
            if expected:
                gap = k - ks[ks.index(k) - 1]
                for _ in range(gap - 1):
                    ref.skip(clamp(volts[ks[ks.index(k) - 1]], vlim))
            xhat = ref.update(*y)
            expected.append((stamp, tuple(xhat)))
            meas.publish(topics.write_measurement(topics.make_joint_states(), stamp, *y))
            wait_until(lambda: len(p.records[topics.STATE_ESTIMATE]) == len(expected), 5, what=f"estimate {k}")
            u = volts[k]
            ref.predict(clamp(u, vlim))
            t_sent = time.time_ns()
            cmd.publish(topics.write_voltage(topics.make_voltage_cmd(), stamp, u))
            # The command is taken before the next measurement: the observer's held voltage on
            # /diagnostics (consecutive voltages differ), not a fixed wait.
            wait_until(lambda: float(p.diag_after("observer_node", t_sent).get("held_voltage_v", "nan"))
                       == clamp(u, vlim), 10, what=f"command {k} taken by the observer")
            if k == 3:  # an out-of-order sample: dropped, no estimate
                meas.publish(topics.write_measurement(topics.make_joint_states(), t0 + 2 * Ts, 9.0, 9.0))
        got = list(p.records[topics.STATE_ESTIMATE])
        assert [s for s, _ in got] == [s for s, _ in expected]
        dev = max(max(abs(a - b) for a, b in zip(v, e)) for (_, v), (_, e) in zip(got, expected))
        assert dev == 0.0, dev
        wait_until(lambda: p.diag("observer_node").get("samples") == str(len(ks)), 5, what="observer diagnostics")
        d = p.diag("observer_node")
        assert d["skipped_samples"] == "1" and d["out_of_order_dropped"] == "1"
        res = p.trigger("/observer_node/reset")
        assert res.success and "re-initialised" in res.message


def test_controller_fault_latch_and_reset(tmp_path):
    """|theta_hat| beyond theta_trip_rad latches a fault: no command (real time) until ~/reset and
    REARM_SAMPLES in-limit estimates; a stale estimate is ridden through (not answered, no fault)
    unless no fresh estimate came for longer than ride_through_s.

    estimate_timeout_s is 5 s at first so that a loaded machine cannot trip it by accident."""
    from sensor_msgs.msg import JointState

    from cartpole_ros.ros.nodes.controller_node import REARM_SAMPLES

    with graph(tmp_path) as g, probe(g.domain, record=(topics.VOLTAGE_CMD,)) as p:
        g.start("controller_node", "-p", "estimate_timeout_s:=5.0", "-p", "ride_through_s:=5.0")
        est = p.publisher(JointState, topics.STATE_ESTIMATE)
        wait_until(lambda: p.matched(topics.VOLTAGE_CMD) and est.get_subscription_count() >= 1, 20,
                   what="controller matched")

        def publish(theta, stamp=None):
            stamp = time.time_ns() if stamp is None else stamp
            est.publish(topics.write_state(topics.make_state_estimate(), stamp, (0.0, theta, 0.0, 0.0)))
            return stamp

        def send(theta, tries=25):
            """Publish fresh estimates until one is answered (a loaded machine may delay the first
            ones past estimate_timeout_s: start-up backlog, dropped unanswered); None if none is."""
            for _ in range(tries):
                stamp = publish(theta)
                try:
                    wait_until(lambda: any(s == stamp for s, _ in p.records[topics.VOLTAGE_CMD]), 0.2)
                except AssertionError:
                    continue
                return next(v for s, v in p.records[topics.VOLTAGE_CMD] if s == stamp)[0]
            return None

        K = SHIPPED["controller_node"]["ros__parameters"]["K"]
        assert send(0.01) == pytest.approx(-K[1] * 0.01, abs=1e-12)
        # Walk theta_hat out in plausible steps (a single big jump is refused as implausible).
        n = len(p.records[topics.VOLTAGE_CMD])
        walk = {}  # stamp -> theta_hat
        for k in range(1, 20):
            walk[publish(0.01 + k * 0.025)] = 0.01 + k * 0.025
            time.sleep(0.01)
        trip = SHIPPED["controller_node"]["ros__parameters"]["theta_trip_rad"]
        inside = [s for s, theta in walk.items() if theta <= trip]  # 0.035 .. 0.335 rad: 13 estimates
        wait_until(lambda: p.diag_messages.get("controller_node", "").startswith("fault latched"), 5,
                   what="fault on /diagnostics")
        wait_until(lambda: {s for s, _ in list(p.records[topics.VOLTAGE_CMD])[n:]} >= set(inside), 5,
                   what="the answers to the estimates inside the trip")
        answered = {s: v[0] for s, v in list(p.records[topics.VOLTAGE_CMD])[n:]}
        # each estimate inside the trip answered (-K xhat, clamped to the rig's voltage limit), the trip and
        # everything after it unanswered
        vlim = SHIPPED["/**"]["ros__parameters"]["rig"]["voltage_limit"]
        assert len(inside) == 13 and answered == {
            s: pytest.approx(max(-vlim, min(vlim, -K[1] * walk[s])), abs=1e-12) for s in inside}, (answered, walk)
        assert send(0.34, tries=5) is None  # latched: no command at all
        res = p.trigger("/controller_node/reset")
        assert res.success and "fault cleared" in res.message and "theta_trip_rad" in res.message
        # Re-arming: the first REARM_SAMPLES - 1 in-limit estimates after the reset are not answered.
        n = len(p.records[topics.VOLTAGE_CMD])
        stamps_sent = []
        for _ in range(REARM_SAMPLES - 1):
            stamps_sent.append(publish(0.01))
            time.sleep(0.01)
        assert send(0.01) == pytest.approx(-K[1] * 0.01, abs=1e-12)
        assert not any(s in stamps_sent for s, _ in list(p.records[topics.VOLTAGE_CMD])[n:])
        # A stale estimate once running (estimate_timeout_s 0.1 s, one stamped 0.3 s ago but newer than
        # the last answered one): not answered, no fault (riding through a stall's backlog).
        assert p.set_parameters("controller_node", estimate_timeout_s=0.1, ride_through_s=0.6)[0].successful
        last = send(0.01) is not None and p.records[topics.VOLTAGE_CMD][-1][0]
        wait_until(lambda: time.time_ns() - 300_000_000 > last, 5, what="time to pass")
        stale = publish(0.01, time.time_ns() - 300_000_000)
        assert send(0.01) == pytest.approx(-K[1] * 0.01, abs=1e-12)  # fresh ones still answered
        assert not any(s == stale for s, _ in p.records[topics.VOLTAGE_CMD])
        wait_until(lambda: int(p.diag("controller_node").get("stale_dropped", 0)) >= 1, 5, what="stale counted")
        assert p.diag("controller_node")["faults"] == "1"
        # A gap longer than ride_through_s (0.6 s) latches a fault.
        time.sleep(0.8)
        assert send(0.01, tries=3) is None
        wait_until(lambda: "no fresh estimate" in p.diag_messages.get("controller_node", ""), 5,
                   what="gap fault on /diagnostics")
        res = p.trigger("/controller_node/reset")
        assert "ride_through_s 0.6" in res.message
        # Re-arming after that reset, the controller commands nothing, so neither a gap longer than
        # ride_through_s nor a jump of the estimates (the observer restarting on the plant's reset
        # state) latches a fault: the in-limit count starts again from the jumped estimate (before,
        # a reset of the controller ahead of the plant's latched "no fresh estimate" and the
        # recovery needed another reset).
        for _ in range(3):
            publish(3.0)  # the pendulum still down
            time.sleep(0.01)
        time.sleep(0.8)
        n = len(p.records[topics.VOLTAGE_CMD])
        stamps_sent = []
        for _ in range(REARM_SAMPLES - 1):
            stamps_sent.append(publish(0.02))  # the first: a jump from 3.0 rad
            time.sleep(0.01)
        assert send(0.02) == pytest.approx(-K[1] * 0.02, abs=1e-12)
        assert not any(s in stamps_sent for s, _ in list(p.records[topics.VOLTAGE_CMD])[n:])
        assert p.diag("controller_node")["faults"] == "2" and p.diag("controller_node")["fault"] == ""
    log = g.log("controller_node")
    assert re.search(r"FAULT latched: \|theta_hat\| = 0\.\d+ rad > theta_trip_rad 0.35", log), log
    assert re.search(r"FAULT latched: no fresh estimate for \d+\.\d ms \(> ride_through_s 0.6\)", log), log


def test_lockstep_watchdog_cuts_at_command_timeout_in_simulated_time(tmp_path):
    """Lockstep, the test as the controller: it answers samples 0..N-1 with 1 V and then stops.  The
    plant advances after lockstep_timeout_s (wall) per unanswered sample, holding 1 V, and its watchdog
    applies 0 V by simulated time exactly when the last command is command_timeout_s old
    (docs/interfaces.md, lockstep step 6): the readback steps to 0 V there, and the true state equals
    an independent integration of "1 V over [0, t_c + command_timeout_s), then 0 V", bit for bit."""
    from sensor_msgs.msg import JointState

    shared, plant = SHIPPED["/**"]["ros__parameters"], SHIPPED["plant_node"]["ros__parameters"]
    rate, physics = plant["sensor_rate_hz"], plant["physics_rate_hz"]
    ts_ns = int(round(1e9 / rate))
    n_answered, duration_s = 10, 0.2
    n_samples = int(round(duration_s * rate)) + 1
    recorded = (topics.JOINT_STATES, topics.TRUE_STATE, topics.APPLIED_VOLTAGE)
    with graph(tmp_path) as g, probe(g.domain, record=recorded, depth=2 * n_samples) as p:
        g.start("plant_node", "-p", "lockstep:=true", "-p", "paused:=true", "-p", f"duration_s:={duration_s}",
                "-p", "lockstep_timeout_s:=5.0",
                *[a for t in recorded for a in ("-p", f"qos_overrides.{t}.publisher.depth:={2 * n_samples}")])
        pub = p.publisher(JointState, topics.VOLTAGE_CMD)
        wait_until(lambda: p.matched(*recorded) and pub.get_subscription_count() >= 1, 20, what="plant matched")
        assert p.set_parameters("plant_node", paused=False)[0].successful
        for k in range(n_answered):  # answer each sample as it comes (a re-send repeats the stamp: idempotent)
            wait_until(lambda: any(s == k * ts_ns for s, _ in list(p.records[topics.JOINT_STATES])), 20,
                       what=f"lockstep sample {k}")
            pub.publish(topics.write_voltage(topics.make_voltage_cmd(), k * ts_ns, 1.0))
        wait_until(lambda: any(s == n_answered * ts_ns for s, _ in list(p.records[topics.JOINT_STATES])), 20,
                   what="the sample after the last answer")
        # Unanswered from here: let the plant advance quickly (it waits on sample n_answered for up to 5 s).
        assert p.set_parameters("plant_node", lockstep_timeout_s=0.005)[0].successful
        last = (n_samples - 1) * ts_ns
        wait_until(lambda: all(any(s == last for s, _ in list(p.records[t])) for t in recorded), 60,
                   what=f"the last sample t = {duration_s} s")
        readback = {s: v[0] for s, v in p.records[topics.APPLIED_VOLTAGE]}
        truth = {s: v for s, v in p.records[topics.TRUE_STATE]}
        d = p.diag("plant_node")
    assert sorted(readback) == sorted(truth) == [k * ts_ns for k in range(n_samples)]
    t_c = (n_answered - 1) * ts_ns  # the last accepted command's stamp
    k_cut = n_answered - 1 + TIMEOUT_NS // ts_ns  # 0 V from t_c + command_timeout_s
    assert TIMEOUT_NS % ts_ns == 0
    changes = [(k, readback[k * ts_ns]) for k in range(1, n_samples) if readback[k * ts_ns] != readback[(k - 1) * ts_ns]]
    print(f"\nlockstep watchdog: last command t_c = {t_c / 1e6:g} ms; readback changes (sample, V): {changes}; "
          f"0 V expected from t = {(t_c + TIMEOUT_NS) / 1e6:g} ms; lockstep_timeouts {d.get('lockstep_timeouts')}")
    # The readback at t_k is the voltage held up to t_k (sample k is taken before u_k can answer it).
    assert changes == [(1, 1.0), (k_cut + 1, 0.0)], changes

    def integrate(k_zero: int) -> dict:
        return _integrate_shipped(n_samples, lambda sim, k: sim.set_voltage(1.0 if k < k_zero else 0.0))

    expected = integrate(k_cut)
    dev = max(max(abs(a - b) for a, b in zip(truth[s], expected[s])) for s in truth)
    # ... and a cut-off one period later would be seen (the comparison can tell them apart).
    later = integrate(k_cut + 1)
    dev_later = max(max(abs(a - b) for a, b in zip(truth[s], later[s])) for s in truth)
    print(f"true state vs 0 V from t_c + command_timeout_s: max dev {dev:.3g}; vs one period later: {dev_later:.3g}")
    assert dev == 0.0 and dev_later > 1e-9, (dev, dev_later)


def test_lockstep_disturbances_and_reset_land_on_the_sample_boundary(tmp_path):
    """docs/interfaces.md: in lockstep a kick or a push called while the plant waits for u_k is applied at
    t_k (after y_k was taken, before [t_k, t_k+1) is integrated), and a reset replaces the integration of
    the current period (time runs on, stamps never go back).  The test is the controller (0 V to every
    sample) and calls each service while the plant waits on a chosen sample; the true state must equal an
    independent integration that applies each one exactly there, bit for bit, and differ from one that
    applies it a period later."""
    from sensor_msgs.msg import JointState

    shared, plant = SHIPPED["/**"]["ros__parameters"], SHIPPED["plant_node"]["ros__parameters"]
    rate, physics = plant["sensor_rate_hz"], plant["physics_rate_hz"]
    ts_ns = int(round(1e9 / rate))
    kick_rad_s, push_ns = 0.3, -0.05
    k_kick, k_push, k_reset, n_samples = 5, 12, 20, 30
    duration_s = (n_samples - 1) / rate
    recorded = (topics.JOINT_STATES, topics.TRUE_STATE)
    answers = {}
    with graph(tmp_path) as g, probe(g.domain, record=recorded, depth=2 * n_samples) as p:
        g.start("plant_node", "-p", "lockstep:=true", "-p", "paused:=true", "-p", f"duration_s:={duration_s}",
                "-p", "lockstep_timeout_s:=30.0", "-p", f"kick_pendulum_rad_s:={kick_rad_s}",
                "-p", f"push_cart_impulse_ns:={push_ns}",
                *[a for t in recorded for a in ("-p", f"qos_overrides.{t}.publisher.depth:={2 * n_samples}")])
        pub = p.publisher(JointState, topics.VOLTAGE_CMD)
        wait_until(lambda: p.matched(*recorded) and pub.get_subscription_count() >= 1, 20, what="plant matched")
        assert p.set_parameters("plant_node", paused=False)[0].successful
        for k in range(n_samples - 1):
            wait_until(lambda: any(s == k * ts_ns for s, _ in list(p.records[topics.JOINT_STATES])), 20,
                       what=f"lockstep sample {k}")
            # The plant now waits for u_k (lockstep_timeout_s 30 s): the call lands inside that wait.
            service = {k_kick: "kick_pendulum", k_push: "push_cart", k_reset: "reset"}.get(k)
            if service:
                res = p.trigger(f"/plant_node/{service}")
                assert res.success, res.message
                answers[k] = res.message
            pub.publish(topics.write_voltage(topics.make_voltage_cmd(), k * ts_ns, 0.0))
        last = (n_samples - 1) * ts_ns
        wait_until(lambda: any(s == last for s, _ in list(p.records[topics.TRUE_STATE])), 20,
                   what=f"the last sample t = {duration_s} s")
        truth = {s: v for s, v in p.records[topics.TRUE_STATE]}
        d = p.diag("plant_node")
    assert sorted(truth) == [k * ts_ns for k in range(n_samples)]  # stamps on the grid, none went back
    for k, text in answers.items():
        assert f"at t = {k * ts_ns / 1e9:.4f} s (lockstep: before the next period)" in text, (k, text)

    def integrate(shift: int) -> dict:
        def act(sim, k):
            sim.set_voltage(0.0)
            if k == k_kick + shift:
                sim.kick_pendulum(kick_rad_s)
            if k == k_push + shift:
                sim.apply_cart_impulse(push_ns)
            if k == k_reset + shift:
                sim.reset(plant["initial_state"])  # replaces this period's integration
                return False
            return True

        return _integrate_shipped(n_samples, act)

    def max_dev(expected: dict) -> float:
        return max(max(abs(a - b) for a, b in zip(truth[s], expected[s])) for s in truth)

    dev, dev_later = max_dev(integrate(0)), max_dev(integrate(1))
    print(f"\nlockstep kick at sample {k_kick}, push at {k_push}, reset at {k_reset}: true state vs applied there: "
          f"max dev {dev:.3g}; vs one period later: {dev_later:.3g}; lockstep_timeouts {d.get('lockstep_timeouts')}")
    assert tuple(truth[(k_reset + 1) * ts_ns]) == tuple(plant["initial_state"])
    assert dev == 0.0 and dev_later > 1e-9, (dev, dev_later)
