"""plant_node's parameters: one :class:`~cartpole_ros.ros.nodes.params.Param` (descriptor) each.

Beside ``observer_params.py`` and ``controller_params.py``: the declarations, without the node,
so that :func:`cartpole_ros.ros.nodes.base.all_node_parameter_names` and ``--help`` read them
without importing a node module.
"""

from __future__ import annotations

from cartpole_ros.core import stamps
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.hardware.backends import parse_spec
from cartpole_ros.ros.nodes.params import Param, rig_params

MIN_TIMEOUT_PERIODS = 3  # command_timeout_s >= this many sample periods (else every command is refused)


def plant_params() -> list[Param]:
    def _state(v):
        return None if len(v) == 4 else f"must have 4 entries, got {len(v)}"

    def _backend(v):
        try:
            parse_spec(v)
        except CartpoleError as exc:
            return str(exc).replace("parameter 'rig_backend': ", "")
        return None

    return rig_params() + [
        Param("rate_hz", "double", "loop rate the gains were designed for, Hz (read-only design record)",
              read_only=True, lo=1e-3, hi=1e6),
        Param("sensor_rate_hz", "double", "encoder sampling rate = loop rate, Hz", read_only=True, lo=1e-3, hi=1e5),
        Param("physics_rate_hz", "double",
              "integration rate of the nonlinear model (fixed-step RK4), Hz; >= sensor_rate_hz "
              "(an integer multiple of it in lockstep)", read_only=True, lo=1e-3, hi=1e7),
        Param("initial_state", "double[]",
              "initial state [x m, theta rad, xdot m/s, thetadot rad/s]; used at start and by ~/reset",
              length=4, check=_state),
        Param("command_timeout_s", "double",
              "watchdog: 0 V after this long without a valid command; commands stamped older are refused, s",
              lo=1e-4, hi=60.0),
        Param("noise_seed", "integer", "seed of the measurement-noise generator (noise std from rig.*)",
              read_only=True, lo=0, hi=2**31 - 1),
        Param("hold_until_first_command", "bool",
              "real-time mode: hold the initial state until the first valid command arrives (after start and "
              "after ~/reset), as a hand holds the real pendulum", default=True),
        Param("push_cart_impulse_ns", "double", "impulse ~/push_cart applies to the cart, N*s",
              lo=-100.0, hi=100.0, default=0.1),
        Param("kick_pendulum_rad_s", "double", "angular-rate step ~/kick_pendulum gives the pendulum, rad/s",
              lo=-100.0, hi=100.0, default=0.2),
        Param("lockstep", "bool", "lockstep mode: own /clock, advance one period per answered sample",
              read_only=True, default=False),
        Param("lockstep_timeout_s", "double",
              "lockstep: wall seconds to wait for the command answering a sample before advancing "
              "without it (counted)", lo=1e-3, hi=3600.0, default=1.0),
        Param("lockstep_clock_first", "bool",
              "lockstep: publish /clock t_k before sample k (the observer's and controller's clock callbacks "
              "then run while they wait, off the loop's path); false = after the sample", read_only=True,
              default=True),
        Param("paused", "bool", "do not take the next sample while true (lockstep: the loop waits; real time: "
              "no sample is taken -- a start gate, e.g. until a recorder listens; plant time runs on once "
              "started)", default=False),
        Param("duration_s", "double",
              "stop sampling after this much plant time (s; simulated time in lockstep); 0 = run until stopped",
              read_only=True, lo=0.0, hi=1e9, default=0.0),
        Param("rig_backend", "string",
              "the rig behind the node: 'sim' (the simulator; other backends register in "
              "cartpole_ros/hardware/backends.py, e.g. serial:PORT)", read_only=True, default="sim",
              check=_backend),
        Param("future_tolerance_s", "double",
              "a command stamped more than this (+2 sample periods) ahead of the plant's clock is refused, s",
              lo=0.0, hi=10.0, default=stamps.DEFAULT_FUTURE_TOLERANCE_S),
        Param("start_timeout_s", "double",
              "lockstep: wall seconds to wait for a voltage_cmd publisher and a joint_states subscriber "
              "before the first sample (then start anyway, with a warning)", lo=0.0, hi=3600.0, default=10.0),
    ]
