"""What a rig is to the loop (no rclpy): the one interface every rig sits behind.

The idea is ros2_control's hardware interface (read -> update -> write) in plain
Python: the generic rig node (``nodes/plant_node.py``) holds everything the topic
contract promises *once* -- sampling, stamps, command acceptance, watchdog,
clamping, end-stop and fault reporting, diagnostics, services -- and talks to the
rig only through this class.  The simulator is one implementation
(:class:`cartpole_ros.core.sim_rig.SimulatedRig`); a hardware driver is another (the
serial driver in :mod:`cartpole_ros.hardware`).

Units are SI throughout: metres, radians, volts, seconds; instants are integer
nanoseconds on the clock the node gives (``time.time_ns()`` in real time, the
simulated time in lockstep).

Call order, once per sample period (the node does this; a rig never calls back)::

    reading = rig.read(now_ns)        # latch the encoders
    ...publish, observer, controller...
    applied = rig.write(volts, now_ns)  # when an accepted command arrives
    rig.stop(now_ns)                  # watchdog, fault, shutdown: 0 V
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

from cartpole_ros.core.errors import CartpoleError


class RigError(CartpoleError):
    """A rig cannot do what was asked (lost device, protocol error, bad limits); the message says which rig and why."""


@dataclass(frozen=True)
class RigLimits:
    """What the loop may ask of a rig, and how finely it sees.

    voltage_limit_v : largest |voltage| the amplifier applies, V (commands beyond are clamped)
    rail_half_length_m : end stops at +-this cart position, m
    x_resolution_m : one cart-encoder count, m
    theta_resolution_rad : one pendulum-encoder count, rad
    sample_rate_hz : the rate the rig is sampled at (the loop rate), Hz
    """

    voltage_limit_v: float
    rail_half_length_m: float
    x_resolution_m: float
    theta_resolution_rad: float
    sample_rate_hz: float


@dataclass(frozen=True)
class Capabilities:
    """What a rig can do beyond the contract's minimum.

    true_state : gives the exact state (a simulator); a real rig does not
    lockstep : can be stepped on simulated time (a simulator); a real rig runs in real time only
    disturbances : accepts push_cart / kick_pendulum (a simulator)
    hardware_id : name reported on /diagnostics (e.g. ``cartpole_sim``, ``serial:/dev/ttyACM0``)
    """

    true_state: bool = False
    lockstep: bool = False
    disturbances: bool = False
    hardware_id: str = "unknown"


@dataclass(frozen=True)
class EncoderReading:
    """One latched sample.

    latched_ns : the instant the encoders were latched, ns (on the node's clock)
    x_m : cart position, m (a whole number of x_resolution_m)
    theta_rad : pendulum angle from upright, rad (a whole number of theta_resolution_rad)
    at_end_stop : -1 / +1 when the cart sits at the -x / +x stop, else 0
    fault : None, or a one-line reason the rig cannot be trusted (device lost, CRC burst...)
    """

    latched_ns: int
    x_m: float
    theta_rad: float
    at_end_stop: int = 0
    fault: str | None = None


@dataclass
class RigStatus:
    """For /diagnostics: ``level`` 0 OK, 1 WARN, 2 ERROR; ``message`` one line; ``values`` key -> text."""

    level: int = 0
    message: str = "OK"
    values: dict[str, str] = field(default_factory=dict)


class Rig(abc.ABC):
    """A rig behind the loop: read the encoders, apply a voltage, stop.

    Implementations never raise from :meth:`read`, :meth:`write` or :meth:`stop` for a
    device problem: they go to 0 V where they can and report it in
    ``EncoderReading.fault`` and :meth:`status` (the node turns that into ERROR on
    /diagnostics).  :class:`RigError` is for set-up errors (``open``: no such port...).
    """

    limits: RigLimits
    capabilities: Capabilities

    def open(self) -> None:  # noqa: B027 - optional hook
        """Connect to the device (a simulator: nothing)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Apply 0 V and release the device."""

    @abc.abstractmethod
    def read(self, now_ns: int) -> EncoderReading:
        """Latch the encoders at ``now_ns`` (a simulator integrates up to it first)."""

    @abc.abstractmethod
    def write(self, volts: float, now_ns: int) -> float:
        """Hold ``volts`` from ``now_ns`` on, clamped to the limit; return the voltage actually applied, V."""

    @abc.abstractmethod
    def applied_voltage(self) -> float:
        """The voltage being applied now, V (after clamping, 0 after :meth:`stop`)."""

    def stop(self, now_ns: int) -> None:
        """0 V from ``now_ns`` on (watchdog, fault, shutdown)."""
        self.write(0.0, now_ns)

    def reset(self, initial_state=None) -> None:  # noqa: B027 - optional hook
        """Back to the start (a simulator: the initial state; hardware: clear latched device errors)."""

    def true_state(self):
        """(x, theta, xdot, thetadot) when ``capabilities.true_state``, else None."""
        return None

    def status(self) -> RigStatus:
        """Key/values for /diagnostics (device link, error counters...)."""
        return RigStatus()
