"""Sweep of encoder resolution vs tracking accuracy in the ideal simulation (docs/design.md).

Run: .venv/bin/python scripts/quantisation_sweep.py   (about 10 s)
"""
import numpy as np
from cartpole_ros.rig import RigParams
from cartpole_ros.design import design
from cartpole_ros.simulate import simulate
print("| pendulum counts/rev | observer | final x - r (mm) | max abs(x - r) over 20-30 s (mm) | std u over last 5 s (V) |")
print("|---|---|---|---|---|")
for n in (4096, 16384, 65536, None):
    for obs in ("place", "kalman"):
        p = RigParams(encoder_counts_pendulum=n or 4096)
        d = design(p, observer=obs)
        r = simulate(d, 30, lambda t: 0.5 if t >= 3 else 0.0, initial_state=(0, 0.02, 0, 0), quantise=n is not None)
        x = r.state[:, 0]
        print(f"| {n or 'exact (no quantisation)'} | {obs} | {1000*(x[-1]-0.5):+.2f} | {1000*np.abs(x[10000:]-0.5).max():.2f} | {np.std(r.voltage[-2500:]):.3f} |")
