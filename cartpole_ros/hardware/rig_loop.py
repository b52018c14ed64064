"""A plain-Python control loop over any :class:`~cartpole_ros.core.rig_interface.Rig` (no ROS).

The functional core's observer and controller, the rig behind the interface, the
loop timed on the wall clock: what the generic rig node + observer + controller do,
in one process.  Used by the hardware tests (SerialRig over the device emulator) and
handy for bringing up a new rig before any ROS is involved.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from cartpole_ros.core.controller import StateFeedbackController
from cartpole_ros.core.design import Design
from cartpole_ros.core.observer import DiscreteObserver
from cartpole_ros.core.rig_interface import Rig


@dataclass
class LoopRecord:
    t: list = field(default_factory=list)  # latch instant - first latch, s
    x: list = field(default_factory=list)
    theta: list = field(default_factory=list)
    u: list = field(default_factory=list)  # voltage applied after this sample's command, V
    fault: list = field(default_factory=list)
    skipped: int = 0  # reads with no new sample (predicted through)
    faults: int = 0


def run_loop(rig: Rig, design: Design, duration_s: float, reference=lambda t: 0.0,
             initial_estimate=(0.0, 0.0, 0.0, 0.0)) -> LoopRecord:
    """Sample, estimate, command at ``design.rate_hz`` for ``duration_s`` wall seconds."""
    period_ns = int(round(1e9 / design.rate_hz))
    ctl = StateFeedbackController(design.Kd[0], design.Nbar_d, design.rig.voltage_limit)
    obs = DiscreteObserver(design.Ad, design.Bd, design.M_d, initial_estimate)
    rec = LoopRecord()
    last_latched = None
    u = 0.0
    t_first = None
    next_ns = time.time_ns()
    end_ns = next_ns + int(duration_s * 1e9)
    while True:
        now = time.time_ns()
        if now >= end_ns:
            break
        if now < next_ns:
            time.sleep((next_ns - now) / 1e9)
            now = time.time_ns()
        next_ns += period_ns
        if next_ns < now:  # overran: skip ahead instead of bursting
            next_ns = now + period_ns
        reading = rig.read(now)
        if reading.fault is not None:
            rec.faults += 1
            rig.stop(now)
            u = 0.0
            obs.skip(0.0)
            continue
        if last_latched is not None and reading.latched_ns <= last_latched:
            rec.skipped += 1
            obs.skip(u)  # no new sample: predict through with the voltage still held
            continue
        last_latched = reading.latched_ns
        if t_first is None:
            t_first = reading.latched_ns
        t = (reading.latched_ns - t_first) / 1e9
        xhat = obs.update(reading.x_m, reading.theta_rad)
        u = ctl.command(xhat, reference(t))
        applied = rig.write(u, time.time_ns())
        obs.predict(applied)
        rec.t.append(t)
        rec.x.append(reading.x_m)
        rec.theta.append(reading.theta_rad)
        rec.u.append(applied)
    rig.stop(time.time_ns())
    return rec
