"""The nonlinear model and its linearisation."""

import math

import numpy as np
import pytest

from cartpole_ros.core.model import dynamics, linearise, rk4_step
from cartpole_ros.core.plant import PlantSimulator, quantise
from cartpole_ros.core.rig import RigParams


def numerical_jacobian(p, eps=1e-6):
    A = np.zeros((4, 4))
    for j in range(4):
        e = np.zeros(4)
        e[j] = eps
        A[:, j] = (np.array(dynamics(p, e, 0.0)) - np.array(dynamics(p, -e, 0.0))) / (2 * eps)
    B = ((np.array(dynamics(p, np.zeros(4), eps)) - np.array(dynamics(p, np.zeros(4), -eps))) / (2 * eps)).reshape(4, 1)
    return A, B


@pytest.mark.parametrize(
    "rig",
    [RigParams(), RigParams(cart_viscous_friction=0.3, pendulum_viscous_friction=0.002), RigParams(M=2.0, l=0.25)],
)
def test_linearisation_is_the_jacobian_at_upright(rig):
    A, B, C = linearise(rig)
    An, Bn = numerical_jacobian(rig)
    np.testing.assert_allclose(A, An, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(B, Bn, rtol=1e-6, atol=1e-10)
    np.testing.assert_array_equal(C, [[1, 0, 0, 0], [0, 1, 0, 0]])


def test_paper_matrices_from_table_1():
    p = RigParams()
    A, B, _ = linearise(p)
    c1, c2 = 0.407, 0.1  # Eqs. (37), (38) with Table 1
    assert A[2, 1] == pytest.approx(-0.19 * 9.81 / 1.04)
    assert A[3, 1] == pytest.approx((1.04 + 0.19) * 9.81 / (1.04 * 0.4))
    assert A[2, 2] == pytest.approx(-c1 / 1.04) and A[3, 2] == pytest.approx(c1 / (1.04 * 0.4))
    assert B[2, 0] == pytest.approx(c2 / 1.04) and B[3, 0] == pytest.approx(-c2 / (1.04 * 0.4))


def test_energy_is_conserved_without_motor_and_friction():
    # K_b = 0 removes the back-emf damping; with 0 V the system is conservative.
    p = RigParams(K_b=0.0)
    s = (0.0, 0.3, 0.2, 0.0)

    def energy(s):
        x, th, xd, thd = s
        return 0.5 * (p.M + p.m) * xd**2 + p.m * p.l * xd * thd * math.cos(th) + 0.5 * p.m * p.l**2 * thd**2 + p.m * p.g * p.l * math.cos(th)

    e0 = energy(s)
    for _ in range(2000):
        s = rk4_step(p, s, 0.0, 1e-3)
    assert abs(energy(s) - e0) < 1e-7 * abs(e0)


def test_positive_voltage_pushes_cart_forward_and_pendulum_back():
    d = dynamics(RigParams(), (0, 0, 0, 0), 1.0)
    assert d[2] > 0 and d[3] < 0


def test_quantisation_and_voltage_clamp():
    p = RigParams()
    sim = PlantSimulator(p, 5000.0, (0.001, 0.0100, 0, 0))
    x, th = sim.measure()
    assert abs(x - 0.001) <= p.x_resolution / 2 and abs(th - 0.01) <= p.theta_resolution / 2
    assert round(x / p.x_resolution) * p.x_resolution == x
    assert quantise(0.0, 0.1) == 0.0
    assert sim.set_voltage(30.0) == 12.0 and sim.saturated
    assert sim.set_voltage(-30.0) == -12.0
    assert sim.set_voltage(3.0) == 3.0 and not sim.saturated


def test_rail_end_stop_holds_the_cart():
    p = RigParams(rail_half_length=0.2)
    # Pendulum hanging down, so it does not fall over while the cart is driven.
    sim = PlantSimulator(p, 5000.0, (0.0, math.pi, 0.0, 0.0))
    sim.set_voltage(12.0)
    sim.step(10000)  # 2 s at full voltage: the cart reaches the stop
    assert sim.state[0] == pytest.approx(0.2) and sim.state[2] == 0.0
    assert sim.at_end_stop == 1 and sim.end_stop_hits >= 1
    sim.set_voltage(-12.0)
    sim.step(500)
    assert sim.state[0] < 0.2 and sim.at_end_stop == 0


def test_noise_is_seeded_and_repeatable():
    p = RigParams(noise_std_x=1e-3, noise_std_theta=1e-3)
    a = PlantSimulator(p, 5000.0, seed=7)
    b = PlantSimulator(p, 5000.0, seed=7)
    c = PlantSimulator(p, 5000.0, seed=8)
    ra = [a.measure() for _ in range(20)]
    assert ra == [b.measure() for _ in range(20)]
    assert ra != [c.measure() for _ in range(20)]


def test_impulse_and_kick():
    p = RigParams()
    sim = PlantSimulator(p, 5000.0, (0, 0, 0, 0))
    sim.apply_cart_impulse(0.5)
    # At theta = 0 the impulse is shared by cart and pendulum: dxd = J/M, dthd = -J/(M l).
    assert sim.state[2] == pytest.approx(0.5 / p.M) and sim.state[3] == pytest.approx(-0.5 / (p.M * p.l))
    sim.kick_pendulum(0.1)
    assert sim.state[3] == pytest.approx(-0.5 / (p.M * p.l) + 0.1)
