"""The simulated rig (no rclpy): nonlinear model integrated by fixed-step RK4
on a physics grid, plus what a real rig adds — amplifier saturation, encoder
quantisation, seeded sensor noise, friction (in the model) and rail end stops.

Time is kept as an integer count of physics steps so that long runs do not
drift and a run is exactly repeatable.
"""

from __future__ import annotations

import math
import random

from cartpole_ros.core.model import dynamics, pinned_cart_dynamics, rk4_step
from cartpole_ros.core.rig import RigParams


def quantise(value: float, resolution: float) -> float:
    """Encoder reading: nearest whole count times the resolution.

    (A real incremental encoder truncates; rounding is the same encoder with its
    index offset by half a count, and keeps the reading unbiased about zero.)
    """
    return round(value / resolution) * resolution


class PlantSimulator:
    """Parameters
    ----------
    rig : RigParams
    physics_rate_hz : integration rate, Hz (fixed step 1/physics_rate_hz)
    initial_state : (x m, theta rad, xdot m/s, thetadot rad/s)
    seed : seed of the measurement-noise generator (noise std from the rig)
    quantise_measurements : False gives exact x, theta (for comparisons)
    """

    def __init__(
        self,
        rig: RigParams,
        physics_rate_hz: float = 5000.0,
        initial_state=(0.0, 0.02, 0.0, 0.0),
        seed: int = 0,
        quantise_measurements: bool = True,
    ):
        if not (physics_rate_hz > 0 and math.isfinite(physics_rate_hz)):
            raise ValueError(f"physics rate must be > 0 Hz, got {physics_rate_hz}")
        self.rig = rig
        self.dt = 1.0 / physics_rate_hz
        self.quantise_measurements = quantise_measurements
        self.initial_state = tuple(float(v) for v in initial_state)
        if len(self.initial_state) != 4 or not all(math.isfinite(v) for v in self.initial_state):
            raise ValueError(f"initial state must be 4 finite numbers, got {initial_state}")
        self.seed = int(seed)
        self.reset()

    # -- state -------------------------------------------------------------
    def reset(self, initial_state=None) -> None:
        """Back to the initial state, t = 0, 0 V, counters cleared, noise re-seeded."""
        if initial_state is not None:
            self.initial_state = tuple(float(v) for v in initial_state)
        self.state = self.initial_state
        self.steps = 0
        self.voltage = 0.0
        self.saturated = False
        self.at_end_stop = 0  # -1 at the -x stop, +1 at the +x stop, 0 free
        self.end_stop_hits = 0
        self._rng = random.Random(self.seed)
        self._check_rail()

    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self.steps * self.dt

    def set_voltage(self, v_a: float) -> float:
        """Hold ``v_a`` (clamped to the amplifier limit) from now on; returns what is applied."""
        lim = self.rig.voltage_limit
        self.saturated = abs(v_a) > lim
        self.voltage = lim if v_a > lim else -lim if v_a < -lim else float(v_a)
        return self.voltage

    # -- integration ---------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps with the held voltage."""
        p = self.rig
        dt = self.dt
        v = self.voltage
        for _ in range(n):
            if self.at_end_stop:
                s = self.state
                free = dynamics(p, s, v)
                if free[2] * self.at_end_stop > 0:  # still pushed into the stop: cart held
                    self.state = _rk4_pinned(p, s, dt)
                    self.steps += 1
                    continue
                self.at_end_stop = 0
            self.state = rk4_step(p, self.state, v, dt)
            self.steps += 1
            self._check_rail()

    def advance_to(self, t: float) -> None:
        """Integrate up to the last physics grid point at or before ``t`` (s)."""
        target = math.floor(t / self.dt + 1e-9)
        if target > self.steps:
            self.step(target - self.steps)

    def _check_rail(self) -> None:
        x, th, xd, thd = self.state
        limit = self.rig.rail_half_length
        if abs(x) < limit:
            return
        side = 1 if x > 0 else -1
        if xd * side > 0 or not self.at_end_stop:
            # Inelastic impact: the cart stops dead; the constraint impulse acts on
            # the pendulum too (second row of the mass matrix: m l cos dxd + m l^2 dthd = 0).
            thd -= math.cos(th) * (0.0 - xd) / self.rig.l
            self.end_stop_hits += 1
        self.state = (side * limit, th, 0.0, thd)
        self.at_end_stop = side

    # -- disturbances ----------------------------------------------------------
    def apply_cart_impulse(self, impulse: float) -> None:
        """Horizontal impulse on the cart, N*s (velocities jump; positions do not)."""
        p = self.rig
        x, th, xd, thd = self.state
        c = math.cos(th)
        ml = p.m * p.l
        det = ml * p.l * (p.M + p.m * math.sin(th) ** 2)
        dxd = ml * p.l * impulse / det
        dthd = -ml * c * impulse / det
        self.state = (x, th, xd + dxd, thd + dthd)
        if self.at_end_stop and dxd * self.at_end_stop < 0:
            self.at_end_stop = 0

    def kick_pendulum(self, delta_thetadot: float) -> None:
        """Add ``delta_thetadot`` rad/s to the pendulum's angular velocity."""
        x, th, xd, thd = self.state
        self.state = (x, th, xd, thd + delta_thetadot)

    # -- sensing ---------------------------------------------------------------
    def measure(self) -> tuple[float, float]:
        """Encoder readings (x m, theta rad): noise (seeded) then quantisation."""
        x, th = self.state[0], self.state[1]
        p = self.rig
        if p.noise_std_x:
            x += self._rng.gauss(0.0, p.noise_std_x)
        if p.noise_std_theta:
            th += self._rng.gauss(0.0, p.noise_std_theta)
        if self.quantise_measurements:
            x = quantise(x, p.x_resolution)
            th = quantise(th, p.theta_resolution)
        return x, th


def _rk4_pinned(p: RigParams, s, dt: float):
    k1 = pinned_cart_dynamics(p, s)
    h = 0.5 * dt
    k2 = pinned_cart_dynamics(p, (s[0], s[1] + h * k1[1], 0.0, s[3] + h * k1[3]))
    k3 = pinned_cart_dynamics(p, (s[0], s[1] + h * k2[1], 0.0, s[3] + h * k2[3]))
    k4 = pinned_cart_dynamics(p, (s[0], s[1] + dt * k3[1], 0.0, s[3] + dt * k3[3]))
    w = dt / 6.0
    return (
        s[0],
        s[1] + w * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]),
        0.0,
        s[3] + w * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3]),
    )
