"""One case through the ideal loop, and the metrics of a run (no rclpy, no Dask).

The scenario of every case: the rig at rest at ``x0`` with the pendulum at ``theta0``,
the reference at ``step`` metres from t = 0 (the controller's ``reference``
parameter), ``duration`` simulated seconds.  The design's gains act on the case's
rig: the observer and controller keep the nominal model (``Ad``, ``Bd``, ``K``, ``L``),
the plant is the drawn rig.

**The run ends at a fault.**  controller_node latches a fault (0 V from then on) at
the first estimate with |theta_hat| > ``theta_trip_rad`` or |x_hat| > the rail (or a
non-finite one); :func:`run_metrics` applies the same rule to the recorded
estimates, and every metric covers the samples before the fault - what happens after
it (the pendulum falling with the motor off on the graph, or still controlled in
the ideal loop) is not the design's doing, and is where the two paths part.

A case is **held** (the success of the run: the design held the pendulum) when no
fault is latched and the cart never reaches an end stop; **settled** when, held, the
cart position settles within the record (2 % band of the step,
:func:`cartpole_ros.orchestration.bag.metrics.step_metrics`; the 4096-count encoders' limit cycle
of about +-1.5 cm keeps a 0.5 m step of the shipped design just outside it - see
docs/design.md - so "settled" is reported beside "held", not folded into it).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from cartpole_ros.orchestration.bag.metrics import max_abs, step_metrics
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.tools.montecarlo.cases import Case
from cartpole_ros.core.rig import RigParams


class EvaluationError(CartpoleError):
    """A scenario option is impossible (names the option)."""


@dataclass(frozen=True)
class Scenario:
    duration: float = 10.0  # simulated s
    step: float = 0.5  # reference from t = 0, m
    theta0: float = 0.02  # initial pendulum angle, rad (a case's theta0 key overrides it)
    x0: float = 0.0  # initial cart position, m
    theta_trip: float = 0.35  # rad, as controller_node's theta_trip_rad

    def check(self, rig: RigParams) -> None:
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise EvaluationError(f"--duration must be > 0 s, got {self.duration:g}")
        for name, v in (("--step", self.step), ("--x0", self.x0)):
            if not (math.isfinite(v) and abs(v) <= 0.8 * rig.rail_half_length):
                raise EvaluationError(f"{name} {v:g} m must lie within 80 % of the rail "
                                      f"(|x| <= {0.8 * rig.rail_half_length:g} m of rail_half_length "
                                      f"{rig.rail_half_length:g} m)")
        if not (math.isfinite(self.theta0) and abs(self.theta0) < self.theta_trip):
            raise EvaluationError(f"--theta0 {self.theta0:g} rad must be inside the trip angle {self.theta_trip:g} rad")


METRIC_COLUMNS = (
    "held", "settled", "fault", "fault_time_s", "settling_time_s", "overshoot_pct",
    "steady_state_error_m", "final_x_m", "max_abs_theta_rad", "max_abs_x_m", "max_abs_u_v",
    "saturation_time_s", "end_stop_hits", "samples",
)


def fault_index(xhat_x: np.ndarray, xhat_theta: np.ndarray, theta_trip: float, rail: float) -> tuple[int | None, str]:
    """First sample at which controller_node would latch its fault, and why (None, "" if never)."""
    bad = ~(np.isfinite(xhat_x) & np.isfinite(xhat_theta))
    over_theta = np.abs(xhat_theta) > theta_trip
    over_x = np.abs(xhat_x) > rail
    any_fault = bad | over_theta | over_x
    if not any_fault.any():
        return None, ""
    k = int(np.flatnonzero(any_fault)[0])
    return k, "nonfinite" if bad[k] else "theta" if over_theta[k] else "x"


def end_stop_hits(x: np.ndarray, rail: float) -> int:
    """Samples at which the cart arrives at an end stop (plant_node holds it at exactly +-rail)."""
    at = np.abs(x) >= rail
    return int(at[0]) + int(np.count_nonzero(at[1:] & ~at[:-1]))


def run_metrics(t: np.ndarray, x: np.ndarray, theta: np.ndarray, u: np.ndarray, xhat_x: np.ndarray,
                xhat_theta: np.ndarray, rig: RigParams, scenario: Scenario, x0: float) -> dict[str, Any]:
    """Metrics of one run from per-sample arrays (true x, theta; command u; estimates), see module doc."""
    n = t.size
    rail = rig.rail_half_length
    k_fault, why = fault_index(xhat_x, xhat_theta, scenario.theta_trip, rail)
    end = n if k_fault is None else k_fault
    tw, xw, thw, uw = t[:end], x[:end], theta[:end], u[:end]
    hits = end_stop_hits(xw, rail) if end else 0
    held = k_fault is None and hits == 0
    Ts = float(t[1] - t[0]) if n > 1 else 0.0
    row: dict[str, Any] = {
        "held": held,
        "fault": why,
        "fault_time_s": float(t[k_fault]) if k_fault is not None else math.nan,
        "max_abs_theta_rad": max_abs(thw),
        "max_abs_x_m": max_abs(xw),
        "max_abs_u_v": max_abs(uw),
        "saturation_time_s": float(np.count_nonzero(np.abs(uw) >= rig.voltage_limit)) * Ts,
        "end_stop_hits": hits,
        "final_x_m": float(xw[-1]) if end else math.nan,
        "samples": int(end),
    }
    settling = overshoot = sse = math.nan
    if held and scenario.step != x0 and end >= 2:
        m = step_metrics(tw, xw, t_step=float(tw[0]), y0=x0, target=scenario.step)
        settling, overshoot, sse = m.settling_time, m.overshoot_pct, m.steady_state_error
    row.update(settling_time_s=settling, overshoot_pct=overshoot, steady_state_error_m=sse)
    row["settled"] = bool(held and math.isfinite(settling))
    return row


def case_inputs(case: Case, nominal: RigParams, design_rate: float, scenario: Scenario) -> dict[str, Any]:
    """What a case runs with: its rig, loop rate, delay, initial state."""
    rig = case.rig(nominal)
    return {
        "rig": rig,
        "rate_hz": case.get("rate_hz", design_rate),
        "delay_samples": int(case.get("delay_samples", 0)),
        "initial_state": (scenario.x0, case.get("theta0", scenario.theta0), 0.0, 0.0),
    }


def evaluate_fast(case: Case, designs: Mapping[Any, Any], nominal: RigParams, scenario: Scenario,
                  initial_estimate=None) -> dict[str, Any]:
    """The case through :func:`cartpole_ros.core.simulate.simulate`; returns the table row (case values + metrics)."""
    from cartpole_ros.core.simulate import simulate

    t0 = time.perf_counter()
    base_rate = designs["rate_hz"]
    inputs = case_inputs(case, nominal, base_rate, scenario)
    d = designs[design_key(inputs["rate_hz"], case.design_overrides())]
    d = dataclasses.replace(d, rig=inputs["rig"])
    try:
        res = simulate(d, scenario.duration, scenario.step, initial_state=inputs["initial_state"],
                       initial_estimate=initial_estimate, seed=case.noise_seed,
                       delay_samples=inputs["delay_samples"])
    except FloatingPointError:
        metrics = dict.fromkeys(METRIC_COLUMNS, math.nan)
        metrics.update(held=False, settled=False, fault="diverged", end_stop_hits=0, samples=0)
    else:
        metrics = run_metrics(res.t, res.state[:, 0], res.state[:, 1], res.voltage, res.estimate[:, 0],
                              res.estimate[:, 1], inputs["rig"], scenario, scenario.x0)
    return {"case": case.index, "point": case.point, "noise_seed": case.noise_seed, **dict(case.values),
            **metrics, "_wall_s": time.perf_counter() - t0}


def design_key(rate_hz: float, overrides: Mapping[str, float]) -> tuple:
    return (float(rate_hz), tuple(sorted((k, float(v)) for k, v in overrides.items())))


def make_designs(source, cases) -> dict[Any, Any]:
    """Every design the cases need, made once (on the client): {design_key: Design, "rate_hz": base rate}."""
    out: dict[Any, Any] = {"rate_hz": source.rate_hz}
    for case in cases:
        key = design_key(case.get("rate_hz", source.rate_hz), case.design_overrides())
        if key not in out:
            out[key] = source.make(key[0], dict(key[1]))
    return out


__all__ = ["Scenario", "run_metrics", "evaluate_fast", "make_designs", "design_key", "fault_index",
           "end_stop_hits", "METRIC_COLUMNS", "EvaluationError", "case_inputs"]
