"""Ideal closed-loop simulation (no ROS): the yardstick the ROS graph is held against.

One loop period, exactly what the three nodes do in lockstep::

    y_k   = plant.measure()                       # sample at t_k = k Ts
    xhat  = observer.update(y_k)                  # or the true state (no observer)
    u_k   = controller.command(xhat, r(t_k))
    observer.predict(u_k)
    plant holds u_k over [t_k, t_k+1)             # ZOH, nonlinear RK4 substeps

The real-time graph differs only by the transport delay: u_k reaches the
plant at t_k + latency, so u_{k-1} is held for that long.  ``delay_samples = d``
models a transport delay of whole samples: the plant holds u_{k-d} over
[t_k, t_k+1) (0 V before the first command arrives); the observer still predicts
with u_k, as a controller unaware of the delay does.  d = 0 is the loop above,
operation for operation.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from cartpole_ros.core.controller import StateFeedbackController
from cartpole_ros.core.design import Design
from cartpole_ros.core.observer import DiscreteObserver
from cartpole_ros.core.plant import PlantSimulator


@dataclass
class SimResult:
    """Per-sample records, all (n,) or (n, 4) arrays, SI units."""

    t: np.ndarray  # sample times, s
    state: np.ndarray  # true state at t_k, (n, 4)
    measured: np.ndarray  # (n, 2) encoder readings
    estimate: np.ndarray  # (n, 4) xhat_k|k used for u_k
    voltage: np.ndarray  # u_k, V (after clamping)
    reference: np.ndarray  # r(t_k), m


def step_reference(value: float, at: float = 0.0) -> Callable[[float], float]:
    """r(t) = value for t >= at, else 0."""
    return lambda t: value if t >= at - 1e-12 else 0.0


def simulate(
    design: Design,
    duration: float,
    reference: Callable[[float], float] | float = 0.0,
    initial_state=(0.0, 0.02, 0.0, 0.0),
    initial_estimate=None,
    plant: str = "nonlinear",
    use_observer: bool = True,
    use_pregain: bool = True,
    physics_rate_hz: float = 5000.0,
    quantise: bool = True,
    seed: int = 0,
    delay_samples: int = 0,
) -> SimResult:
    """Simulate the sampled loop for ``duration`` seconds.

    Parameters
    ----------
    design : the discrete gains ``Kd, Nbar_d, Ad, Bd, M_d`` are used
    reference : constant (m) or function of time (s -> m)
    initial_estimate : the observer's first prediction; None (default, as observer_node):
        the first measurement with zero velocities (observer.py)
    plant : "nonlinear" (RK4 on the rig model, physics_rate_hz, quantised encoders
        unless ``quantise=False``) or "linear" (exact ZOH recursion Ad, Bd, no
        quantisation, no saturation)
    use_observer : False feeds the true state to the controller (pure state feedback)
    use_pregain : False applies u = r - K x as the paper's Fig. 4 (no Nbar)
    delay_samples : transport delay of the command in whole samples (module doc);
        ``voltage`` records u_k as commanded, not as applied
    """
    ref = reference if callable(reference) else (lambda _t, v=float(reference): v)
    Ts = design.Ts
    n = int(round(duration / Ts)) + 1
    K = design.Kd[0]
    controller = StateFeedbackController(K, design.Nbar_d if use_pregain else 1.0, design.rig.voltage_limit)
    observer = DiscreteObserver(design.Ad, design.Bd, design.M_d, initial_estimate)
    Ad = design.Ad
    Bd = design.Bd[:, 0]
    if isinstance(delay_samples, bool) or int(delay_samples) != delay_samples or delay_samples < 0:
        raise ValueError(f"delay_samples must be a whole number >= 0, got {delay_samples!r}")
    delay_samples = int(delay_samples)
    # Commands on their way to the plant; only built for a delay, so d = 0 runs the same operations as before.
    in_flight = deque([0.0] * delay_samples) if delay_samples else None

    if plant == "nonlinear":
        sim = PlantSimulator(design.rig, physics_rate_hz, initial_state, seed=seed, quantise_measurements=quantise)
        substeps = physics_rate_hz / design.rate_hz
        if abs(substeps - round(substeps)) > 1e-9:
            raise ValueError(f"physics rate {physics_rate_hz} Hz must be a multiple of the loop rate {design.rate_hz} Hz")
        substeps = int(round(substeps))
    elif plant == "linear":
        x_lin = np.array(initial_state, dtype=float)
    else:
        raise ValueError(f"plant must be 'nonlinear' or 'linear', got {plant!r}")

    t_out = np.empty(n)
    s_out = np.empty((n, 4))
    y_out = np.empty((n, 2))
    e_out = np.empty((n, 4))
    u_out = np.empty(n)
    r_out = np.empty(n)
    for k in range(n):
        t = k * Ts
        if plant == "nonlinear":
            s = sim.state
            y = sim.measure()
        else:
            s = tuple(x_lin)
            y = (s[0], s[1])
        xhat = observer.update(*y) if use_observer else s
        r = ref(t)
        u = controller.command(xhat, r) if plant == "nonlinear" else controller.unclamped(xhat, r)
        observer.predict(u)
        t_out[k], s_out[k], y_out[k], e_out[k], u_out[k], r_out[k] = t, s, y, xhat, u, r
        if in_flight is not None:
            in_flight.append(u)
            u = in_flight.popleft()
        if plant == "nonlinear":
            sim.set_voltage(u)
            sim.step(substeps)
        else:
            x_lin = Ad @ x_lin + Bd * u
    if not np.all(np.isfinite(s_out)):
        raise FloatingPointError("simulation diverged (non-finite state)")
    return SimResult(t_out, s_out, y_out, e_out, u_out, r_out)


def final_error(result: SimResult) -> float:
    """|x - r| at the end of the run, m."""
    return abs(result.state[-1, 0] - result.reference[-1])


def max_abs_theta(result: SimResult) -> float:
    return float(np.max(np.abs(result.state[:, 1])))


__all__ = ["SimResult", "simulate", "step_reference", "final_error", "max_abs_theta"]
