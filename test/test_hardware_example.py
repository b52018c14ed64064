"""The tutorial's example backend (cartpole_ros/hardware/example_backend.py): short enough to read, and a
correct Rig -- counts on the resolution grid, the clamp, the amplifier step, the sign, NaN never applied.
(It passes the conformance suite in test/test_conformance.py.)"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cartpole_ros.hardware.example_backend import ExampleRig
from cartpole_ros.core.rig import RigParams
from cartpole_ros.core.rig_interface import Rig, RigLimits

RIG = RigParams()
LIMITS = RigLimits(RIG.voltage_limit, RIG.rail_half_length, RIG.x_resolution, RIG.theta_resolution, 500.0)
S = 1_000_000_000


def test_under_100_lines_and_a_rig():
    src = Path(__file__).resolve().parent.parent / "cartpole_ros" / "hardware" / "example_backend.py"
    assert len(src.read_text().splitlines()) < 100
    assert issubclass(ExampleRig, Rig)


def test_readings_on_the_grid_and_latched_now():
    rig = ExampleRig(LIMITS)
    r = rig.read(5 * S)
    assert r.latched_ns == 5 * S and r.fault is None
    assert r.theta_rad / RIG.theta_resolution == pytest.approx(round(0.02 / RIG.theta_resolution), abs=1e-9)
    rig.write(6.0, 5 * S)
    for k in range(1, 100):
        r = rig.read(5 * S + k * 2_000_000)
        for v, res in ((r.x_m, RIG.x_resolution), (r.theta_rad, RIG.theta_resolution)):
            assert abs(v / res - round(v / res)) < 1e-9


@pytest.mark.parametrize("asked,applied", [(24.0, 12.0), (-30.0, -12.0), (1.234, 1.23), (-0.006, -0.01),
                                           (math.nan, 0.0), (math.inf, 0.0)])
def test_clamp_step_and_nonfinite(asked, applied):
    rig = ExampleRig(LIMITS)
    assert rig.write(asked, 0) == pytest.approx(applied)
    assert rig.applied_voltage() == pytest.approx(applied)


def test_positive_volts_accelerate_plus_x_as_the_paper_model():
    """Against the paper's force law (f = c2 v - c1 xdot, c2 = K_t/(R_a r_1)) from the rig file's values."""
    rig = ExampleRig(LIMITS)
    rig.dev.s = [0.0, 0.0, 0.0, 0.0]  # upright and still: no pendulum reaction
    rig.write(6.0, 0)
    r = rig.read(S // 10)  # 0.1 s
    a = RIG.c2 * 6.0 / RIG.M  # initial acceleration, m/s^2 (pendulum at 0: f / M)
    assert r.x_m > 0
    assert r.x_m == pytest.approx(0.5 * a * 0.1 ** 2, rel=0.1, abs=2 * RIG.x_resolution)


def test_stop_and_reset():
    rig = ExampleRig(LIMITS)
    rig.write(3.0, 0)
    rig.read(S)
    rig.stop(S)
    assert rig.applied_voltage() == 0.0
    rig.reset()
    assert rig.applied_voltage() == 0.0 and rig.read(2 * S).x_m == 0.0
