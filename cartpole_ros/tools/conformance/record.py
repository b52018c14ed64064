"""What the probe saw of a driver (no rclpy): the samples, readbacks, phases and graph the checks judge."""

from __future__ import annotations

from dataclasses import dataclass, field

from cartpole_ros.tools.conformance.declared import Declared


@dataclass
class Sample:
    stamp_ns: int
    arrival_ns: int
    x: float
    theta: float
    names: tuple = ()
    n_position: int = 2
    n_velocity: int = 0
    n_effort: int = 0


@dataclass
class Readback:
    stamp_ns: int
    arrival_ns: int
    volts: float
    names: tuple = ("cart_motor",)
    n_effort: int = 1


@dataclass
class Phase:
    name: str
    start_ns: int  # probe clock
    end_ns: int
    info: dict = field(default_factory=dict)


@dataclass
class Record:
    declared: Declared
    samples: list = field(default_factory=list)
    readbacks: list = field(default_factory=list)
    phases: dict = field(default_factory=dict)
    graph: dict = field(default_factory=dict)  # topic -> [(node, type, reliability, durability)], 'sub ...' too
    diagnostics: list = field(default_factory=list)  # (name, hardware_id, level, {key: value})
    driver_node: str = ""
    commands: list = field(default_factory=list)  # (publish_ns, stamp_ns, volts, form) the probe sent
    reset_response: tuple | None = None  # (success, message) or None: no service
    sign_pulse: bool = False
