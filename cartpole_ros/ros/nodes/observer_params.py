"""observer_node's parameters: one :class:`~cartpole_ros.ros.nodes.params.Param` (descriptor) each.

Beside ``plant_params.py`` and ``controller_params.py``: the declarations, without the node.
"""

from __future__ import annotations

from cartpole_ros.ros.nodes.params import Param, loop_input_params, rig_params

MIN_TIMEOUT_PERIODS = 3  # command_timeout_s below this many periods refuses the loop's own late commands
C_SELECT = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]


def observer_params() -> list[Param]:
    return rig_params() + [
        Param("rate_hz", "double", "loop rate of the discrete model Ad, Bd, Hz", read_only=True, lo=1e-3, hi=1e6),
        Param("Ad", "double[]", "discrete state matrix (ZOH at rate_hz), 4x4 row-major", read_only=True, length=16),
        Param("Bd", "double[]", "discrete input matrix, 4x1, (m, rad, m/s, rad/s) per V", read_only=True,
              length=4),
        Param("C", "double[]", "output matrix 2x4 row-major; must select (x, theta)", read_only=True, length=8,
              check=lambda v: None if v == C_SELECT else f"must be {C_SELECT} (encoders measure x and theta)"),
        Param("L", "double[]",
              "discrete predictor gain, 4x2 row-major (eig(Ad - L C) inside the unit circle); "
              "rows (x, theta, xdot, thetadot), columns per (m, rad) of innovation", length=8),
        Param("initial_estimate", "double[]",
              "initial prediction [x m, theta rad, xdot m/s, thetadot rad/s], used at start and by ~/reset; "
              "unset: the first measurement with zero velocities (observer.py)", length=4, optional=True),
        Param("command_timeout_s", "double",
              "as the plant's watchdog: a command older than this (vs the latest measurement stamp) is no "
              "longer held, 0 V is assumed; should equal plant_node's command_timeout_s; at least "
              f"{MIN_TIMEOUT_PERIODS} sample periods, s", lo=1e-4, hi=60.0),
        Param("max_gap_s", "double",
              "longest gap between measurement stamps that is predicted through; after a longer one the "
              "estimate restarts from the next measurement, s", lo=1e-3, hi=60.0, default=0.5),
        Param("measurement_timeout_s", "double",
              "no measurement for longer than this (wall clock) is an ERROR on /diagnostics, s",
              lo=1e-3, hi=3600.0, default=0.25),
    ] + loop_input_params("a message", "measurement")
