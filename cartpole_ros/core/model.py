"""Rig model: nonlinear dynamics (Eqs. 22-23 with the motor force of Eq. 35) and
their linearisation ``A, B, C`` (Section 2.3).

State ``s = (x, theta, xdot, thetadot)`` in m, rad, m/s, rad/s; ``theta = 0`` is
upright and positive ``theta`` leans towards +x (Eq. 5: x_theta = x + l sin theta).
Input ``v_a`` is the armature voltage in volts.

The nonlinear functions work on plain tuples of floats: the plant integrates
them at several kHz and, for 4-element vectors, plain Python is several times
faster than numpy (see BENCHMARKS.md).
"""

from __future__ import annotations

import math

import numpy as np

from cartpole_ros.core.rig import RigParams

# Width of the smoothed sign used for Coulomb friction, m/s: a true sign()
# makes a fixed-step integrator chatter around xdot = 0.
COULOMB_SMOOTHING = 1e-3


def motor_force(p: RigParams, xdot: float, v_a: float) -> float:
    """Eq. (35): belt force on the cart, N. ``f = K_r/r_1 (v_a - K_b xdot / r_1)``."""
    return p.c2 * v_a - p.c1 * xdot


def dynamics(p: RigParams, s, v_a: float, f_ext: float = 0.0):
    """Time derivative of the state under the nonlinear model.

    Solves Eqs. (22)-(23) for (xddot, thetaddot) with ``f`` from Eq. (35),
    plus the rig's viscous/Coulomb friction and an external force ``f_ext`` (N)
    on the cart.

    Parameters
    ----------
    p : RigParams
    s : sequence of 4 floats, (x, theta, xdot, thetadot)
    v_a : armature voltage, V
    f_ext : extra horizontal force on the cart, N

    Returns
    -------
    tuple of 4 floats, (xdot, thetadot, xddot, thetaddot)
    """
    _, th, xd, thd = s
    sin_t = math.sin(th)
    cos_t = math.cos(th)
    f = p.c2 * v_a - (p.c1 + p.cart_viscous_friction) * xd + f_ext
    if p.cart_coulomb_friction:
        f -= p.cart_coulomb_friction * math.tanh(xd / COULOMB_SMOOTHING)
    ml = p.m * p.l
    # Mass matrix [[M+m, ml cos], [ml cos, m l^2]] and right-hand sides of (22), (23).
    rhs_x = f + ml * thd * thd * sin_t
    rhs_t = ml * p.g * sin_t - p.pendulum_viscous_friction * thd
    det = ml * p.l * (p.M + p.m * sin_t * sin_t)
    xdd = (ml * p.l * rhs_x - ml * cos_t * rhs_t) / det
    thdd = ((p.M + p.m) * rhs_t - ml * cos_t * rhs_x) / det
    return (xd, thd, xdd, thdd)


def pinned_cart_dynamics(p: RigParams, s):
    """Derivative while the cart is held at a rail end stop (xdot = xddot = 0)."""
    _, th, _, thd = s
    thdd = (p.g * math.sin(th) - p.pendulum_viscous_friction * thd / (p.m * p.l)) / p.l
    return (0.0, thd, 0.0, thdd)


def rk4_step(p: RigParams, s, v_a: float, dt: float, f_ext: float = 0.0):
    """One classical Runge-Kutta step of :func:`dynamics` with ``v_a`` held (ZOH)."""
    x0, t0, xd0, td0 = s
    k1 = dynamics(p, s, v_a, f_ext)
    h = 0.5 * dt
    k2 = dynamics(p, (x0 + h * k1[0], t0 + h * k1[1], xd0 + h * k1[2], td0 + h * k1[3]), v_a, f_ext)
    k3 = dynamics(p, (x0 + h * k2[0], t0 + h * k2[1], xd0 + h * k2[2], td0 + h * k2[3]), v_a, f_ext)
    k4 = dynamics(p, (x0 + dt * k3[0], t0 + dt * k3[1], xd0 + dt * k3[2], td0 + dt * k3[3]), v_a, f_ext)
    w = dt / 6.0
    return (
        x0 + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
        t0 + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
        xd0 + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        td0 + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
    )


def linearise(p: RigParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear model about the upright equilibrium (Section 2.3).

    With zero friction this is exactly the paper's matrices::

        A = [[0, 0,            1,          0],
             [0, 0,            0,          1],
             [0, -m g/M,      -c1/M,       0],
             [0, (M+m)g/(M l), c1/(M l),   0]]
        B = [0, 0, c2/M, -c2/(M l)]^T,   C = [[1,0,0,0],[0,1,0,0]]

    Viscous friction, when configured, adds to the velocity columns; Coulomb
    friction has no linearisation and is left out.

    Returns
    -------
    A : (4, 4) ndarray, B : (4, 1) ndarray, C : (2, 4) ndarray
    """
    M, m, l, g = p.M, p.m, p.l, p.g
    c1 = p.c1 + p.cart_viscous_friction
    bp = p.pendulum_viscous_friction
    A = np.array(
        [
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, -m * g / M, -c1 / M, bp / (M * l)],
            [0.0, (M + m) * g / (M * l), c1 / (M * l), -(M + m) * bp / (m * l * l * M)],
        ]
    )
    B = np.array([[0.0], [0.0], [p.c2 / M], [-p.c2 / (M * l)]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    return A, B, C
