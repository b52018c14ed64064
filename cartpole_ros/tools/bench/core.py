"""In-process core benchmark: microseconds per plant + observer + controller step.

Also measures the numpy version of the same observer/controller step, which is
why the hot path is plain Python (see BENCHMARKS.md).

Run: ``python -m cartpole_ros.tools.bench.core [--steps N]``
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from cartpole_ros.core.controller import StateFeedbackController
from cartpole_ros.core.design import design
from cartpole_ros.core.observer import DiscreteObserver
from cartpole_ros.core.plant import PlantSimulator
from cartpole_ros.core.rig import RigParams


def _best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def measure(steps: int = 2000, repeats: int = 5, physics_rate_hz: float = 5000.0, rate_hz: float = 500.0,
            rig: RigParams | None = None) -> dict:
    """Median-free 'best of' timings (µs) per loop step; best-of removes scheduler noise.
    ``rig``: the rig of the params in use (default Table 1); its voltage limit clips."""
    d = design(rig if rig is not None else RigParams(), rate_hz=rate_hz)
    vlim = d.rig.voltage_limit
    substeps = int(round(physics_rate_hz / rate_hz))
    plant = PlantSimulator(d.rig, physics_rate_hz, (0.0, 0.02, 0.0, 0.0))
    obs = DiscreteObserver(d.Ad, d.Bd, d.M_d)
    ctl = StateFeedbackController(d.Kd[0], d.Nbar_d, d.rig.voltage_limit)

    def plant_steps():
        for _ in range(steps):
            plant.set_voltage(0.1)
            plant.step(substeps)
            plant.measure()

    def observer_controller_steps():
        for _ in range(steps):
            xh = obs.update(0.001, 0.002)
            u = ctl.command(xh, 0.0)
            obs.predict(u)

    Ad, Bd, M, C, K = d.Ad, d.Bd[:, 0], d.M_d, d.C, d.Kd[0]

    def numpy_observer_controller_steps():
        xp = np.zeros(4)
        y = np.array([0.001, 0.002])
        for _ in range(steps):
            xh = xp + M @ (y - C @ xp)
            u = float(np.clip(d.Nbar_d * 0.0 - K @ xh, -vlim, vlim))
            xp = Ad @ xh + Bd * u

    t_plant = _best_of(plant_steps, repeats) / steps * 1e6
    plant.reset()
    t_oc = _best_of(observer_controller_steps, repeats) / steps * 1e6
    t_np = _best_of(numpy_observer_controller_steps, repeats) / steps * 1e6
    return {
        "core_step_us": t_plant + t_oc,
        "core_plant_step_us": t_plant,
        "core_plant_substeps": substeps,
        "core_observer_controller_us": t_oc,
        "core_observer_controller_numpy_us": t_np,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.steps), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
