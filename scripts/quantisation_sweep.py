"""Sweep of encoder resolution vs tracking accuracy in the ideal simulation (docs/design.md).

Run: .venv/bin/python scripts/quantisation_sweep.py   (about 10 s unloaded)
It prints the table of docs/design.md; test/test_core_design_docs.py re-computes rows of it.

The quantised limit cycle turns a change in the last digits of the gains into another
trajectory, and a design made anew differs from one made on another CPU in those digits
(docs/design.md, "Gains made on another machine").  So the rows simulate committed gains
files wherever there is one: config/gains.yaml for every "place" row (the pole-placement
design does not depend on the encoders) and config/gains_kalman.yaml for the 4096-count
"kalman" row.  The other "kalman" rows need a design for their own encoder noise and are
designed here, so they depend on the machine.
"""
from pathlib import Path

import numpy as np

from cartpole_ros.core.design import design
from cartpole_ros.core.gains import load_gains, with_file_gains
from cartpole_ros.core.rig import RigParams
from cartpole_ros.core.simulate import simulate

CONFIG = Path(__file__).resolve().parent.parent / "config"
HEADER = ("| pendulum counts/rev | observer | final x − r (mm) | max abs(x − r) over 20–30 s (mm) | std u over last 5 s (V) |\n"
          "|---|---|---|---|---|")


def committed_gains(counts: int | None, observer: str) -> Path | None:
    """The committed gains file a row simulates, or None (designed on this machine)."""
    if observer == "place":
        return CONFIG / "gains.yaml"
    return CONFIG / "gains_kalman.yaml" if counts in (None, 4096) else None


def sweep_row(counts: int | None, observer: str) -> str:
    """One table row: 0.5 m step at t = 3 s, theta0 = 0.02 rad, 30 s (counts None: exact sensors)."""
    p = RigParams(encoder_counts_pendulum=counts or 4096)
    d = design(p, observer=observer)
    path = committed_gains(counts, observer)
    if path is not None:
        g = load_gains(path)
        # the file is this design up to its last digits (test_cli_design: how close)
        assert np.allclose(d.Kd[0], g["K"], rtol=1e-6) and np.allclose(d.Lp, g["L"], rtol=1e-4), f"{path} is stale"
        d = with_file_gains(d, g)
    r = simulate(d, 30, lambda t: 0.5 if t >= 3 else 0.0, initial_state=(0, 0.02, 0, 0), quantise=counts is not None)
    x = r.state[:, 0]
    return (f"| {counts or 'exact (no quantisation)'} | {observer} | {1000 * (x[-1] - 0.5):+.2f} | "
            f"{1000 * np.abs(x[10000:] - 0.5).max():.2f} | {np.std(r.voltage[-2500:]):.3f} |")


def main() -> None:
    print(HEADER)
    for n in (4096, 16384, 65536, None):
        for obs in ("place", "kalman"):
            print(sweep_row(n, obs))


if __name__ == "__main__":
    main()
