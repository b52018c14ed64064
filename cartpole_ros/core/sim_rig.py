"""The simulator as a rig (no rclpy): :class:`SimulatedRig` wraps :class:`cartpole_ros.core.plant.PlantSimulator`
behind :class:`cartpole_ros.core.rig_interface.Rig`.

Time: the rig keeps the node-clock instant of plant time 0 (``origin_ns``); ``read`` and
``write`` integrate the model up to ``now_ns - origin_ns`` on the physics grid.  Until
:meth:`start_clock` is called the state is *held* at the initial state (a hand holding
the pendulum: the node's ``hold_until_first_command``); :meth:`reset` holds it again.

Extras a real rig lacks (``capabilities``): the exact state (``true_state``), stepping on
simulated time (``lockstep``: :meth:`step_period`, the same RK4 steps as
:func:`cartpole_ros.core.simulate.simulate`), and disturbances (``push_cart``,
``kick_pendulum``).
"""

from __future__ import annotations

from cartpole_ros.core.plant import PlantSimulator
from cartpole_ros.core.rig import RigParams
from cartpole_ros.core.rig_interface import Capabilities, EncoderReading, Rig, RigLimits, RigStatus

HARDWARE_ID = "cartpole_sim"


class SimulatedRig(Rig):
    capabilities = Capabilities(true_state=True, lockstep=True, disturbances=True, hardware_id=HARDWARE_ID)

    def __init__(self, rig: RigParams, sample_rate_hz: float, physics_rate_hz: float, initial_state, seed: int = 0):
        self.sim = PlantSimulator(rig, physics_rate_hz, initial_state, seed=seed)
        self.limits = RigLimits(voltage_limit_v=rig.voltage_limit, rail_half_length_m=rig.rail_half_length,
                                x_resolution_m=rig.x_resolution, theta_resolution_rad=rig.theta_resolution,
                                sample_rate_hz=sample_rate_hz)
        self.origin_ns: int | None = None  # node-clock ns of plant time 0; None: state held

    # -- time ------------------------------------------------------------------
    @property
    def held(self) -> bool:
        return self.origin_ns is None

    def start_clock(self, now_ns: int) -> None:
        """Plant time 0 is ``now_ns`` (releases the held initial state)."""
        if self.origin_ns is None:
            self.origin_ns = int(now_ns)

    def _advance(self, now_ns: int) -> None:
        if self.origin_ns is not None:
            self.sim.advance_to((now_ns - self.origin_ns) * 1e-9)

    def step_period(self, substeps: int) -> None:
        """Lockstep: integrate exactly ``substeps`` physics steps with the held voltage."""
        self.sim.step(substeps)

    # -- the contract ------------------------------------------------------------
    def read(self, now_ns: int) -> EncoderReading:
        self._advance(now_ns)
        x, th = self.sim.measure()
        return EncoderReading(latched_ns=now_ns, x_m=x, theta_rad=th, at_end_stop=self.sim.at_end_stop)

    def write(self, volts: float, now_ns: int) -> float:
        self._advance(now_ns)
        return self.sim.set_voltage(volts)

    def applied_voltage(self) -> float:
        return self.sim.voltage

    @property
    def saturated(self) -> bool:
        return self.sim.saturated

    def reset(self, initial_state=None) -> None:
        self.sim.reset(initial_state)
        self.origin_ns = None

    def true_state(self):
        return self.sim.state

    @property
    def plant_time_s(self) -> float:
        return self.sim.t

    @property
    def end_stop_hits(self) -> int:
        return self.sim.end_stop_hits

    def status(self) -> RigStatus:
        return RigStatus(values={"plant_time_s": f"{self.sim.t:.6g}", "end_stop_impacts": str(self.sim.end_stop_hits)})

    # -- disturbances --------------------------------------------------------------
    def push_cart(self, impulse_ns: float, now_ns: int) -> None:
        self._advance(now_ns)
        self.sim.apply_cart_impulse(impulse_ns)

    def kick_pendulum(self, delta_rad_s: float, now_ns: int) -> None:
        self._advance(now_ns)
        self.sim.kick_pendulum(delta_rad_s)

    def set_initial_state(self, state) -> None:
        self.sim.initial_state = tuple(float(v) for v in state)
