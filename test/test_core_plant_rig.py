"""Functional core of the generic rig node: the transport choice, the real-time decisions,
SimulatedRig against PlantSimulator, the backend registry (no rclpy, no processes)."""

from __future__ import annotations

import gc

import pytest

from cartpole_ros.ros import dds_transport
from cartpole_ros.ros.nodes import realtime
from cartpole_ros.core.plant import PlantSimulator
from cartpole_ros.core.rig import default_rig_path, load_rig
from cartpole_ros.hardware.backends import BackendError, make_rig, parse_spec
from cartpole_ros.core.sim_rig import SimulatedRig

LOCAL = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


# --------------------------------------------------------------------------- transport

def test_localhost_becomes_the_udp_loopback_profile():
    changes, desc = dds_transport.plan(LOCAL, "/x/fastdds_loopback.xml")
    assert changes["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/x/fastdds_loopback.xml"
    assert changes["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"  # so rmw adds no SHM transport
    assert "no shared memory" in desc


@pytest.mark.parametrize("env", [
    {**LOCAL, "FASTRTPS_DEFAULT_PROFILES_FILE": "mine.xml"},
    {**LOCAL, "FASTDDS_DEFAULT_PROFILES_FILE": "mine.xml"},
    {**LOCAL, "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"},
    {**LOCAL, "CARTPOLE_DDS_TRANSPORT": "rmw"},
    {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"},
    {},
])
def test_a_users_own_choice_is_left_alone(env):
    changes, _ = dds_transport.plan(env, "/x/fastdds_loopback.xml")
    assert changes == {}


def test_bad_switch_is_one_clear_error():
    with pytest.raises(dds_transport.TransportError, match="CARTPOLE_DDS_TRANSPORT='udp'"):
        dds_transport.plan({**LOCAL, "CARTPOLE_DDS_TRANSPORT": "udp"}, None)


def test_shipped_profile_is_udp_on_loopback_without_builtin_transports():
    import xml.etree.ElementTree as ET

    from cartpole_ros.core.paths import config_path

    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(config_path(dds_transport.PROFILE_FILE)).getroot()
    kinds = [e.text for e in root.iterfind(".//f:transport_descriptor/f:type", ns)]
    assert kinds == ["UDPv4"]
    assert root.find(".//f:useBuiltinTransports", ns).text == "false"
    assert [e.text for e in root.iterfind(".//f:interfaceWhiteList/f:address", ns)] == ["127.0.0.1"]
    assert root.find(".//f:metatrafficMulticastLocatorList", ns) is None


# --------------------------------------------------------------------------- real-time decisions

class FakeSystem(realtime.System):
    def __init__(self, tids=(1, 2, 3), deny=None, mlock_error=None, names=None):
        self.tids, self.deny, self.mlock_error = list(tids), deny, mlock_error
        self.names = names or {}
        self.fifo: dict[int, int] = {}
        self.other: list[int] = []

    def thread_ids(self):
        return self.tids

    def thread_name(self, tid):
        return self.names.get(tid, "python")

    def set_fifo(self, tid, priority):
        if self.deny is not None and tid == self.deny:
            raise PermissionError(1, "Operation not permitted")
        self.fifo[tid] = priority

    def set_other(self, tid):
        self.other.append(tid)
        self.fifo.pop(tid, None)

    def mlockall(self):
        return self.mlock_error


def test_every_thread_goes_to_fifo_and_memory_is_locked():
    sys_ = FakeSystem()
    out = realtime.apply_scheduling(50, True, sys_)
    assert sys_.fifo == {1: 50, 2: 50, 3: 50}
    assert out.value == "SCHED_FIFO 50, memory locked" and out.notice is None


def test_fast_dds_resend_thread_stays_at_normal_scheduling():
    # Fast DDS' asynchronous sender re-sends to slow readers; at SCHED_FIFO it starved them (realtime doc)
    sys_ = FakeSystem(tids=(1, 2, 3, 4), names={1: "python", 2: "dds.asyn.0.0", 3: "dds.ev.0", 4: "dds.udp.7412"})
    out = realtime.apply_scheduling(50, True, sys_)
    assert sys_.fifo == {1: 50, 3: 50, 4: 50} and sys_.other == [2]
    assert out.threads == 3 and out.normal_threads == 1
    assert out.line == "scheduling: SCHED_FIFO 50, memory locked (3 threads; 1 Fast DDS re-send thread(s) at SCHED_OTHER)"


def test_refused_fifo_is_all_or_nothing_with_one_notice():
    sys_ = FakeSystem(deny=3)
    out = realtime.apply_scheduling(50, True, sys_)
    assert sys_.fifo == {} and sorted(sys_.other) == [1, 2]
    assert out.policy == "SCHED_OTHER" and "not permitted" in out.line and "\n" not in out.line


def test_priority_zero_is_normal_scheduling():
    sys_ = FakeSystem()
    out = realtime.apply_scheduling(0, True, sys_)
    assert sys_.fifo == {} and out.value == "SCHED_OTHER"


def test_mlock_refusal_is_a_notice_not_a_failure():
    out = realtime.apply_scheduling(10, True, FakeSystem(mlock_error="Cannot allocate memory"))
    assert out.policy == "SCHED_FIFO" and not out.memory_locked and "mlockall refused" in out.notice


@pytest.mark.parametrize("text,ok", [("", 50), ("0", 0), ("99", 99), ("100", None), ("x", None), ("-1", None)])
def test_priority_from_the_environment(text, ok):
    env = {realtime.ENV_PRIORITY: text}
    if ok is None:
        with pytest.raises(realtime.RealtimeError, match=realtime.ENV_PRIORITY):
            realtime.default_priority(env)
    else:
        assert realtime.default_priority(env) == ok


def test_gc_policy_freezes_disables_and_collects_young_on_demand():
    was = gc.isenabled()
    try:
        pol = realtime.GcPolicy()
        pol.start()
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        pol.collect(force=True)
        assert pol.collections == 1 and pol.max_us >= 0.0
        pol.collect()  # within GC_YOUNG_EVERY_S: nothing
        assert pol.collections == 1
    finally:
        gc.unfreeze()
        if was:
            gc.enable()


# --------------------------------------------------------------------------- SimulatedRig

def _rig_and_sim():
    rig = load_rig(default_rig_path())
    return SimulatedRig(rig, 500.0, 5000.0, (0.0, 0.05, 0.0, 0.0), seed=3), \
        PlantSimulator(rig, 5000.0, (0.0, 0.05, 0.0, 0.0), seed=3)


def test_simulated_rig_is_the_simulator_step_for_step():
    srig, sim = _rig_and_sim()
    srig.start_clock(1_000_000_000)
    period = 2_000_000
    for k in range(1, 200):
        now = 1_000_000_000 + k * period
        u = 0.5 * ((k % 7) - 3)
        srig.write(u, now - period // 2)  # a command mid-period
        sim.advance_to((k * period - period // 2) * 1e-9)
        sim.set_voltage(u)
        r = srig.read(now)
        sim.advance_to(k * period * 1e-9)
        assert (r.x_m, r.theta_rad) == sim.measure()
        assert srig.true_state() == sim.state
    assert srig.capabilities.true_state and srig.capabilities.lockstep and srig.capabilities.hardware_id


def test_held_rig_does_not_move_until_its_clock_starts():
    srig, _ = _rig_and_sim()
    srig.read(5_000_000_000)
    assert srig.held and srig.true_state() == (0.0, 0.05, 0.0, 0.0)
    srig.start_clock(5_000_000_000)
    srig.read(5_100_000_000)
    assert not srig.held and srig.true_state()[1] > 0.05  # falls once released
    srig.reset()
    assert srig.held and srig.true_state() == (0.0, 0.05, 0.0, 0.0)


def test_write_clamps_and_reports_what_is_applied():
    srig, _ = _rig_and_sim()
    assert srig.write(1e9, 0) == srig.limits.voltage_limit_v == srig.applied_voltage()
    srig.stop(0)
    assert srig.applied_voltage() == 0.0


def test_backend_registry():
    assert parse_spec("sim") == ("sim", "")
    with pytest.raises(BackendError, match="unknown backend 'serial9:x'"):
        parse_spec("serial9:x")
    with pytest.raises(BackendError, match="takes no argument"):
        make_rig("sim:fast", {})
