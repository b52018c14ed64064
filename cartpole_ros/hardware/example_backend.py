"""The tutorial's example backend (docs/hardware.md#writing-a-driver-for-your-own-rig): a complete Rig.

Its "device" is a toy: the paper's cart-pendulum (nonlinear, point mass) integrated by
explicit Euler on the wall clock, read through integer encoder counts, driven
through an amplifier with a limit and 10 mV steps.  Replace ``_Device`` by your
rig's I/O and keep the rest: that is a driver.  ``rig_backend:=example``.
"""

from __future__ import annotations

import math

from cartpole_ros.core.rig_interface import Capabilities, EncoderReading, Rig, RigLimits, RigStatus


class _Device:
    """Stands for the hardware: counts in, volts out.  The paper's cart-pendulum, Table 1 values."""

    M, m, l, g, c1, c2 = 1.04, 0.19, 0.4, 9.81, 0.407, 0.1  # kg, kg, m, m/s^2, N*s/m, N/V

    def __init__(self, x_res: float, th_res: float, rail: float, theta0: float = 0.02):
        self.x_res, self.th_res, self.rail = x_res, th_res, rail
        self.s = [0.0, theta0, 0.0, 0.0]  # x, theta, xdot, thetadot
        self.volts = 0.0
        self.t = None  # physics starts with the first voltage

    def advance(self, now: float) -> None:
        if self.t is None:
            return
        M, m, l, g, rail = self.M, self.m, self.l, self.g, self.rail
        while self.t < now:
            dt = min(2e-4, now - self.t)
            x, th, xd, thd = self.s
            f = self.c2 * self.volts - self.c1 * xd  # force on the cart, N: +V pushes towards +x
            s, c = math.sin(th), math.cos(th)
            xdd = (f + m * l * thd * thd * s - m * g * s * c) / (M + m * s * s)
            thdd = (g * s - xdd * c) / l - 0.01 * thd  # a little pivot friction
            x, xd = x + dt * xd, xd + dt * xdd
            if abs(x) >= rail:  # end stop: the cart stops dead
                x, xd = math.copysign(rail, x), 0.0
            self.s = [x, th + dt * thd, xd, thd + dt * thdd]
            self.t += dt

    def counts(self) -> tuple[int, int]:
        return round(self.s[0] / self.x_res), round(self.s[1] / self.th_res)

    def set_volts(self, volts: float, now: float) -> None:
        self.advance(now)
        if self.t is None:
            self.t = now
        self.volts = volts


class ExampleRig(Rig):
    STEP_V = 0.01  # amplifier resolution, V

    def __init__(self, limits: RigLimits):
        self.limits = limits
        self.capabilities = Capabilities(hardware_id="example")
        self.dev = _Device(limits.x_resolution_m, limits.theta_resolution_rad, limits.rail_half_length_m)
        self._applied = 0.0
        self.reads = 0

    def read(self, now_ns: int) -> EncoderReading:
        self.dev.advance(now_ns / 1e9)
        cx, cth = self.dev.counts()  # latched now: the stamp is the instant we were called
        self.reads += 1
        x = cx * self.limits.x_resolution_m
        stop = 1 if x >= self.limits.rail_half_length_m else -1 if x <= -self.limits.rail_half_length_m else 0
        return EncoderReading(now_ns, x, cth * self.limits.theta_resolution_rad, stop)

    def write(self, volts: float, now_ns: int) -> float:
        lim = self.limits.voltage_limit_v
        v = 0.0 if not math.isfinite(volts) else max(-lim, min(lim, volts))
        v = round(v / self.STEP_V) * self.STEP_V  # what the amplifier can do
        self.dev.set_volts(v, now_ns / 1e9)
        self._applied = v
        return v

    def applied_voltage(self) -> float:
        return self._applied

    def reset(self, initial_state=None) -> None:
        self._applied = 0.0  # a fresh device: 0 V, physics waits for the next command
        self.dev = _Device(self.limits.x_resolution_m, self.limits.theta_resolution_rad,
                           self.limits.rail_half_length_m)

    def status(self) -> RigStatus:
        return RigStatus(0, "OK", {"reads": str(self.reads), "amplifier_step_v": f"{self.STEP_V:g}"})
