"""controller_node's parameters: one :class:`~cartpole_ros.ros.nodes.params.Param` (descriptor) each.

Beside ``plant_params.py`` and ``observer_params.py``: the declarations, without the node.
"""

from __future__ import annotations

import math

from cartpole_ros.ros.nodes.params import Param, loop_input_params, rig_params

MIN_TIMEOUT_PERIODS = 3


def _schedule_check(v):
    if len(v) % 2:
        return f"must hold pairs [t0, r0, t1, r1, ...], got {len(v)} numbers"
    times = v[0::2]
    if any(t < 0 for t in times) or any(b < a for a, b in zip(times, times[1:])):
        return "times must be >= 0 and non-decreasing"
    return None


def controller_params() -> list[Param]:
    return rig_params() + [
        Param("rate_hz", "double", "loop rate the gains were designed for, Hz", read_only=True, lo=1e-3, hi=1e6),
        Param("Ad", "double[]", "discrete state matrix, 4x4 row-major (for the stability check of K)",
              read_only=True, length=16),
        Param("Bd", "double[]", "discrete input matrix, 4x1 (for the stability check of K)", read_only=True,
              length=4),
        Param("K", "double[]",
              "discrete state-feedback gain [V/m, V/rad, V*s/m, V*s/rad]; Ad - Bd K must be stable", length=4),
        Param("Nbar", "double", "reference pre-gain, V/m", lo=-1e9, hi=1e9),
        Param("reference", "double",
              "cart position reference, m: used from start and whenever set; a message on cartpole/reference "
              "replaces the reference in use without changing this parameter (the one in use: reference_m on "
              "/diagnostics); |r| <= rig.rail_half_length - reference_margin_m", lo=-1e3, hi=1e3),
        Param("reference_margin_m", "double",
              "references beyond rig.rail_half_length less this are refused (topic and parameter), m",
              lo=0.0, hi=1e3, default=0.2),
        Param("reference_schedule", "double[]",
              "reference steps [t0 s, r0 m, t1 s, r1 m, ...], t relative to the first estimate's stamp; "
              "entries already past when set are ignored; [] = none", default=[], check=_schedule_check),
        Param("theta_trip_rad", "double", "fault when |theta_hat| exceeds this, rad", lo=1e-6, hi=math.pi),
        Param("estimate_timeout_s", "double",
              "an estimate whose stamp is older than this by the node clock is not answered (counted); no "
              f"estimate for this long is an ERROR on /diagnostics; at least {MIN_TIMEOUT_PERIODS} sample periods, s",
              lo=1e-4, hi=60.0),
        Param("ride_through_s", "double",
              "longest gap without a fresh estimate the loop rides through; a longer one latches a fault, s",
              lo=1e-3, hi=60.0, default=0.5),
    ] + loop_input_params("an estimate", "estimate")
