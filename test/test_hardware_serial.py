"""Device emulator and SerialRig: the firmware state machine, then the driver over a real pty with faults
injected (line dropped, firmware stalled, corrupted bytes) -- judged by the counters, the readings and the
voltage the device really applies, never by timing."""

from __future__ import annotations

import json
import math
import os
import time

import pytest

from cartpole_ros.hardware import protocol as P
from rosgraph import PYTHON, start, stop, wait_until

from cartpole_ros.hardware.emulator import DeviceFirmware, EmulatorError, Fault, parse_fault
from cartpole_ros.hardware.serial_rig import SerialRig, parse_serial_spec
from cartpole_ros.core.rig import RigParams
from cartpole_ros.core.rig_interface import RigError, RigLimits

RIG = RigParams()
LIMITS = RigLimits(RIG.voltage_limit, RIG.rail_half_length, RIG.x_resolution, RIG.theta_resolution, 500.0)


# --------------------------------------------------------------------------- firmware (no I/O)

def answers(fw, data, now):
    return [P.parse(b)[0][0] for _due, b in fw.receive(data, now)]


def test_firmware_info_pwm_and_counts():
    fw = DeviceFirmware(RIG, pwm_max=1000, supply_v=12.0, latency_us=300, initial_state=(0.1, 0.05, 0, 0))
    (info,) = answers(fw, P.encode_frame(P.REQ_INFO, 3), 0.0)
    assert info.seq == 3 and P.decode_info(info) == P.DeviceInfo(1, 1000, 4096, 4096, 12000, 100, 300)
    out = fw.receive(P.encode_frame(P.REQ_SAMPLE, 9), 0.001)
    (due, raw), = out
    assert due == pytest.approx(0.001 + 300e-6)  # its own latency
    s = P.decode_sample(P.parse(raw)[0][0])
    # Integer counts of the held initial state (independent: the state over the resolution).
    assert s.cart_count == round(0.1 / RIG.x_resolution) and s.pendulum_count == round(0.05 / RIG.theta_resolution)
    assert s.duty == 0 and s.supply_mv == 12000
    fw.receive(P.encode_set_pwm(10, 250), 0.002)
    assert fw.sim.voltage == pytest.approx(3.0)  # 250 of 1000 steps on 12 V
    fw.receive(P.encode_set_pwm(11, 5000), 0.003)
    assert fw.duty == 1000 and fw.sim.voltage == pytest.approx(12.0)


def test_firmware_positive_duty_drives_plus_x_and_watchdog_cuts():
    fw = DeviceFirmware(RIG, watchdog_ms=100, initial_state=(0, 0, 0, 0))
    fw.receive(P.encode_set_pwm(1, 500), 0.0)
    fw.advance(0.05)
    assert fw.sim.state[2] > 0  # +V accelerates the cart towards +x
    fw.advance(0.2)  # no PWM command for 200 ms > 100 ms
    assert fw.duty == 0 and fw.sim.voltage == 0.0 and fw.counters.watchdog_trips == 1
    s = P.decode_sample(answers(fw, P.encode_frame(P.REQ_SAMPLE, 2), 0.21)[0])
    assert s.status & P.STATUS_WATCHDOG


def test_firmware_rearm_puts_the_rig_back_and_holds_it():
    """The operator's hand (SIGUSR1 of the emulator): back to the initial state, held until the next non-zero
    PWM, fault clock running on."""
    fw = DeviceFirmware(RIG, initial_state=(0.0, 0.02, 0.0, 0.0))
    fw.receive(P.encode_set_pwm(1, 300), 0.0)
    fw.advance(1.5)  # 3.6 V, no control: the pendulum falls
    assert abs(fw.sim.state[1]) > 0.5
    fw.rearm(1.5)
    assert fw.sim.state == (0.0, 0.02, 0.0, 0.0) and fw.duty == 0 and fw.rearms == 1
    fw.receive(P.encode_set_pwm(2, 0), 1.6)
    fw.advance(2.5)  # 0 V: still held
    assert fw.sim.state == (0.0, 0.02, 0.0, 0.0) and fw.run_time(2.5) == 2.5
    counts = fw.counts()
    assert counts == (0, round(0.02 / RIG.theta_resolution))
    fw.receive(P.encode_set_pwm(3, 100), 2.5)  # the loop's first command lets go
    fw.advance(2.6)
    assert fw.sim.state != (0.0, 0.02, 0.0, 0.0) and fw.sim.t == pytest.approx(0.1, abs=1e-3)


def test_firmware_counts_bad_host_frames():
    fw = DeviceFirmware(RIG)
    good = P.encode_set_pwm(1, 100)
    out = answers(fw, good[:-1] + bytes([good[-1] ^ 0x40]), 0.0)
    assert fw.counters.rx_errors == 1 and fw.duty == 0
    assert out and out[0].type == P.ERROR


@pytest.mark.parametrize("spec,want", [("drop@2:1.5", Fault("drop", 2, 1.5)), ("stall@3:200", Fault("stall", 3, 0.2)),
                                       ("corrupt@1:2:0.01", Fault("corrupt", 1, 2, 0.01))])
def test_parse_fault(spec, want):
    assert parse_fault(spec) == want


@pytest.mark.parametrize("spec", ["drop@2", "stall@x:1", "corrupt@1:2:3", "melt@1:1", "drop@-1:1"])
def test_parse_fault_errors_name_the_spec(spec):
    with pytest.raises(EmulatorError, match="--fault"):
        parse_fault(spec)


@pytest.mark.parametrize("spec,want", [("serial:/dev/ttyACM0", ("/dev/ttyACM0", 921600)),
                                       ("serial:/dev/ttyUSB1,115200", ("/dev/ttyUSB1", 115200))])
def test_parse_serial_spec(spec, want):
    assert parse_serial_spec(spec) == want


@pytest.mark.parametrize("spec", ["serial:", "serial:/dev/x,fast", "serial:/dev/x,10", "tcp:1"])
def test_parse_serial_spec_errors(spec):
    with pytest.raises(RigError, match="rig_backend"):
        parse_serial_spec(spec)


# --------------------------------------------------------------------------- driver over a pty

class Emulated:
    """`cartpole device-emulator` as its own process (as a user runs it: its own scheduling, never sharing this
    test's interpreter), seen from outside through its --state-file (the PWM it applies, its counters)."""

    def __init__(self, tmp_path, *, initial_state=None, watchdog_ms=None, faults=(), corrupt_fraction=0.0, seed=0):
        n = len(list(tmp_path.glob("rig*")))
        self.link, self.state_file = str(tmp_path / f"rig{n}"), tmp_path / f"device{n}.json"
        args = ["--link", self.link, "--state-file", str(self.state_file), "--seed", str(seed),
                "--corrupt", str(corrupt_fraction)]
        if initial_state is not None:
            args += ["--initial-state", ",".join(str(v) for v in initial_state)]
        if watchdog_ms is not None:
            args += ["--watchdog-ms", str(watchdog_ms)]
        for f in faults:
            args += ["--fault", f"stall@{f.at_s}:{f.duration_s * 1e3:g}" if f.kind == "stall" else
                     f"{f.kind}@{f.at_s}:{f.duration_s}"]
        self.log = open(tmp_path / f"emulator{n}.log", "w")
        self.proc = start([PYTHON, "-m", "cartpole_ros.cli.commands.device_emulator", *args], os.environ.copy(),
                          stdout=self.log)
        wait_until(lambda: os.path.exists(self.link) and self.state_file.exists(), 30, what="the emulator's pty")

    def state(self) -> dict:
        for _ in range(50):
            try:
                return json.loads(self.state_file.read_text())
            except ValueError:  # never: the file is replaced whole; a reader may still see none for a moment
                time.sleep(0.01)
        raise AssertionError(f"{self.state_file}: no state")

    def wait_state(self, predicate, what, timeout=10.0):
        return wait_until(lambda: predicate(self.state()), timeout, what=what)

    def close(self):
        stop(self.proc)
        self.log.close()


@pytest.fixture
def emulated(tmp_path):
    made = []

    def make(**kw):
        e = Emulated(tmp_path, **kw)
        made.append(e)
        return e
    yield make
    for e in made:
        e.close()


def drive(rig, seconds, volts=0.0, period=0.002, until=None):
    """Read + write at ~the loop rate for ``seconds`` (with ``until``: until it holds, at most ``seconds``);
    returns the readings.  Never raises (that is the point)."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        r = rig.read(time.time_ns())
        out.append(r)
        rig.write(volts, time.time_ns())
        if until is not None and until(r):
            break
        time.sleep(period)
    return out


def new_readings(readings):
    seen, out = set(), []
    for r in readings:
        if r.fault is None and r.latched_ns not in seen:
            seen.add(r.latched_ns)
            out.append(r)
    return out


def fresh(rig):
    """The next new reading (on a loaded machine an answer may miss its period)."""
    last = rig._last.latched_ns if rig._last else None
    for _ in range(1000):
        r = rig.read(time.time_ns())
        if r.latched_ns != last and r.fault is None:
            return r
    raise AssertionError("no new reading in 1000 exchanges")


def test_read_write_clamp_and_resolution(emulated):
    em = emulated(initial_state=(0.05, -0.01, 0, 0))
    # Generous timeouts: this test is about the values, not the fault rules.
    rig = SerialRig(em.link, LIMITS, expected_counts=(4096, 4096), reply_timeout_s=0.05, link_timeout_s=5.0)
    rig.open()
    r = fresh(rig)
    assert r.x_m == pytest.approx(round(0.05 / RIG.x_resolution) * RIG.x_resolution, abs=1e-12)
    assert r.theta_rad == pytest.approx(round(-0.01 / RIG.theta_resolution) * RIG.theta_resolution, abs=1e-12)
    assert rig.write(24.0, time.time_ns()) == pytest.approx(12.0)  # clamped to the limit
    fresh(rig)
    em.wait_state(lambda st: st["duty"] == 1000, "duty 1000 applied by the device")
    assert rig.applied_voltage() == pytest.approx(12.0)  # what the device reports applying
    assert rig.write(0.2525, time.time_ns()) == pytest.approx(21 * 12.0 / 1000)  # one PWM step is 12 mV
    fresh(rig)
    em.wait_state(lambda st: st["duty"] == 21, "duty 21 applied by the device")
    rig.stop(time.time_ns())
    fresh(rig)
    em.wait_state(lambda st: st["duty"] == 0, "duty 0 applied by the device")
    assert rig.applied_voltage() == 0.0
    rig.close()


def test_open_errors_name_port_and_parameter(emulated, tmp_path):
    with pytest.raises(RigError, match=r"serial:.*nowhere.*cannot open"):
        SerialRig(str(tmp_path / "nowhere"), LIMITS).open()
    em = emulated()
    with pytest.raises(RigError, match="rig.encoder_counts_cart"):
        SerialRig(em.link, LIMITS, expected_counts=(2048, 4096)).open()


def test_stall_goes_to_zero_volts_reports_error_and_recovers(emulated):
    em = emulated(faults=[Fault("stall", 0.3, 0.2)])
    rig = SerialRig(em.link, LIMITS)
    rig.open()
    readings = drive(rig, 0.3, volts=2.0)  # first PWM command starts the fault clock
    faults = drive(rig, 5.0, volts=2.0, until=lambda r: r.fault is not None)
    status_during = [r.fault for r in faults if r.fault]
    assert status_during and "no answer" in status_during[0]
    assert em.state()["line"]["stalls"] == 1 and rig.faults >= 1
    after = drive(rig, 5.0, volts=2.0, until=lambda r: r.fault is None)
    drive(rig, 0.05, volts=2.0)
    assert after[-1].fault is None and rig.status().level in (0, 1)
    want = P.volts_to_duty(2.0, 12.0, 1000)
    drive(rig, 5.0, volts=2.0, until=lambda r: em.state()["duty"] == want)
    assert em.state()["duty"] == want  # commands apply again after recovery
    assert new_readings(readings + faults + after)


def test_stall_zero_volts_reach_the_device(emulated):
    em = emulated(faults=[Fault("stall", 0.2, 0.3)])
    rig = SerialRig(em.link, LIMITS, recover_samples=10_000)  # stay in fault: see what the device ends up with
    rig.open()
    drive(rig, 0.2, volts=3.0)
    drive(rig, 5.0, volts=3.0, until=lambda r: r.fault is not None)
    drive(rig, 0.5, volts=3.0)  # the stall is over by now: the device reads the backlog
    assert rig.status().level == 2
    em.wait_state(lambda st: st["duty"] == 0, "the driver's 0 V applied by the device")  # sent while in fault


def test_dropped_line_is_lost_then_reconnected(emulated):
    em = emulated(faults=[Fault("drop", 0.3, 0.5)])
    rig = SerialRig(em.link, LIMITS, reconnect_interval_s=0.1)
    rig.open()
    drive(rig, 0.3, volts=1.0)
    during = drive(rig, 5.0, volts=1.0, until=lambda r: r.fault is not None and "lost" in r.fault)
    assert any(r.fault and "lost" in r.fault for r in during)
    assert rig.status().level == 2
    after = drive(rig, 8.0, volts=1.0, until=lambda r: rig.reconnects >= 1 and r.fault is None)
    assert rig.reconnects >= 1 and em.state()["line"]["drops"] == 1
    assert after[-1].fault is None and rig.status().values["link"] == "ok"


def test_one_percent_corruption_rides_through(emulated):
    em = emulated(corrupt_fraction=0.01, seed=3)
    # link_timeout long: on a loaded test machine a 50 ms scheduling gap is not what this test is about; the
    # CRC-burst rule alone must not trip at 1 % (stalls are test_stall_*).
    rig = SerialRig(em.link, LIMITS, link_timeout_s=1.0, reply_timeout_s=0.05)
    rig.open()
    readings = drive(rig, 1.5, volts=0.5)
    assert em.state()["line"]["corrupted_bytes"] > 10
    assert rig.faults == 0, [r.fault for r in readings if r.fault][:1]
    assert all(r.fault is None for r in readings)
    assert int(rig.status().values["crc_errors"]) + int(rig.status().values["framing_errors"]) > 0
    good = new_readings(readings)
    assert len(good) > 0.5 * len(readings)  # 0.99 ** 32 = 72 % of the 6 + 26 byte exchanges come through intact


def test_crc_burst_is_an_error(emulated):
    em = emulated(corrupt_fraction=0.08, seed=1)  # ~80 % of the 26-byte exchanges corrupted
    rig = SerialRig(em.link, LIMITS, link_timeout_s=10.0)  # only the burst rule can trip
    rig.open()
    readings = drive(rig, 1.0, volts=0.5)
    faults = [r.fault for r in readings if r.fault]
    assert faults and "CRC-error burst" in faults[0]
    assert rig.status().level == 2 and em.state()["duty"] in (0, P.volts_to_duty(0.5, 12, 1000))
    assert all(math.isfinite(r.x_m) for r in readings)
