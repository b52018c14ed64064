"""Control design: LQR, pre-gain, observer, discretisation; checked independently.

`cartpole design --json` runs through the CLI's own ``main()`` in this process in `make test` and as a
real process in the soak tier (issue 24: ~2 s of CPU a process, for the imports); test_rigs.py runs
``--json`` as a process in `make test` too (nothing on stderr).
"""

import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg

from cartpole_ros.core.design import design, discretise
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import RigParams
from test_analysis_support import main_result


def table1_model():
    """A, B straight from Section 2.3 and Table 1, written out independently of cartpole_ros.core.model."""
    M, m, l, Kt, Ra, r1, Kb, g = 1.04, 0.19, 0.4, 0.01, 1.0, 0.1, 0.407, 9.81
    Kr = Kt / Ra
    c1, c2 = Kr * Kb / r1**2, Kr / r1
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, -m * g / M, -c1 / M, 0], [0, (M + m) * g / (M * l), c1 / (M * l), 0]])
    B = np.array([[0], [0], [c2 / M], [-c2 / (M * l)]])
    return A, B


def independent_lqr(A, B, q, r):
    P = scipy.linalg.solve_continuous_are(A, B, np.diag(q), np.array([[r]]))
    K = (B.T @ P) / r
    Nbar = 1.0 / (np.array([[1, 0, 0, 0]]) @ np.linalg.solve(-(A - B @ K), B)).item()
    return K, Nbar


@pytest.mark.parametrize("q1", [1.0, 5.0, 15.0])
def test_lqr_and_pregain_match_independent_computation(q1):
    d = design(RigParams(), (q1, 1, 0, 0), 1.0)
    A, B = table1_model()
    K, Nbar = independent_lqr(A, B, (q1, 1, 0, 0), 1.0)
    np.testing.assert_allclose(d.A, A, rtol=1e-12)
    np.testing.assert_allclose(d.K, K, rtol=1e-6)
    assert d.Nbar == pytest.approx(Nbar, rel=1e-6)
    # K_x = -sqrt(q1/R) for this plant (an integrator in x): a closed-form check.
    assert d.K[0, 0] == pytest.approx(-np.sqrt(q1), rel=1e-6)
    assert np.all(d.closed_loop_poles.real < 0)
    # The DC gain from r to x with the pre-gain is 1 (Eqs. 55-58).
    dc = (np.array([[1, 0, 0, 0]]) @ np.linalg.solve(-(A - B @ d.K), B)).item() * d.Nbar
    assert dc == pytest.approx(1.0, rel=1e-9)


def test_controllability_and_observability():
    d = design(RigParams())
    A, B = table1_model()
    np.testing.assert_allclose(d.ctrb, np.hstack([B, A @ B, A @ A @ B, A @ A @ A @ B]), rtol=1e-12, atol=1e-15)
    C = np.eye(4)[:2]
    np.testing.assert_allclose(d.obsv, np.vstack([C, C @ A, C @ A @ A, C @ A @ A @ A]), rtol=1e-12, atol=1e-15)
    assert d.controllability_rank == 4 and d.observability_rank == 4
    assert sorted(np.linalg.eigvals(A).real) == pytest.approx(sorted(d.open_loop_poles.real))


def test_observer_poles_continuous_and_discrete():
    d = design(RigParams(), observer_poles=(-40, -41, -42, -43), rate_hz=500)
    assert d.L.shape == (4, 2)
    np.testing.assert_allclose(sorted(np.linalg.eigvals(d.A - d.L @ d.C).real), [-43, -42, -41, -40], rtol=1e-8)
    expected = np.exp(np.array([-43, -42, -41, -40]) / 500.0)
    np.testing.assert_allclose(sorted(np.linalg.eigvals(d.Ad - d.Lp @ d.C).real), expected, rtol=1e-7)
    # Current-estimator form: (I - M C) Ad has the same eigenvalues.
    filt = (np.eye(4) - d.M_d @ d.C) @ d.Ad
    np.testing.assert_allclose(sorted(np.linalg.eigvals(filt).real), expected, rtol=1e-7)


@pytest.mark.parametrize("rate", [200.0, 500.0, 1000.0])
def test_discrete_closed_loop_is_where_the_design_says(rate):
    d = design(RigParams(), rate_hz=rate)
    Ts = 1 / rate
    Ad, Bd = discretise(d.A, d.B, Ts)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(d.A * Ts), rtol=1e-12, atol=1e-15)
    # Discrete LQR on (Ad, Bd, Q Ts, R Ts): check against scipy's discrete Riccati solution.
    Q, R = np.diag(d.q) * Ts, np.array([[d.r]]) * Ts
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    Kd = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    np.testing.assert_allclose(d.Kd, Kd, rtol=1e-6)
    poles = np.linalg.eigvals(Ad - Bd @ d.Kd)
    assert np.all(np.abs(poles) < 1)
    # For small Ts the discrete poles sit near exp(p Ts) of the continuous closed loop.
    cont = np.exp(np.linalg.eigvals(d.A - d.B @ d.K) * Ts)
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(cont), atol=5e-4)
    # Discrete pre-gain gives unit DC gain.
    dc = (np.eye(4)[:1] @ np.linalg.solve(np.eye(4) - (Ad - Bd @ d.Kd), Bd)).item() * d.Nbar_d
    assert dc == pytest.approx(1.0, rel=1e-9)


def test_kalman_option():
    d = design(RigParams(), observer="kalman")
    assert np.all(np.linalg.eigvals(d.A - d.L @ d.C).real < 0)
    assert np.all(np.abs(np.linalg.eigvals(d.Ad - d.Lp @ d.C)) < 1)
    assert d.kalman_noise["voltage_noise_std_v"] > 0


@pytest.mark.parametrize(
    "kwargs,words",
    [
        (dict(q=(1, 1, 0)), "Q diagonal"),
        (dict(q=(1, -1, 0, 0)), "Q diagonal"),
        (dict(r=0.0), "R must"),
        (dict(observer_poles=(-40, -41, -42, 3)), "observer poles"),
        (dict(observer_poles=(-40, -40, -42, -43)), "distinct"),
        (dict(rate_hz=0.0), "loop rate"),
        (dict(observer="ekf"), "observer must"),
    ],
)
def test_bad_design_inputs(kwargs, words):
    with pytest.raises(CartpoleError, match=words):
        design(RigParams(), **kwargs)


def _in_a_process(*args):
    return subprocess.run([sys.executable, "-m", "cartpole_ros.cli.main", *args], capture_output=True, text=True)


@pytest.mark.parametrize("process", [False, pytest.param(True, marks=pytest.mark.soak)], ids=["main", "process"])
@pytest.mark.parametrize("q1", [1, 5, 15])
def test_cli_json_agrees_with_independent_computation(q1, process):
    done = (_in_a_process if process else main_result)("design", "--q", f"{q1},1,0,0", "--r", "1", "--json")
    assert done.returncode == 0, done.stderr
    out = done.stdout
    j = json.loads(out)
    A, B = table1_model()
    K, Nbar = independent_lqr(A, B, (q1, 1, 0, 0), 1.0)
    np.testing.assert_allclose(j["A"], A, rtol=1e-4)
    np.testing.assert_allclose(j["B"], B, rtol=1e-4)
    assert j["C"] == [[1, 0, 0, 0], [0, 1, 0, 0]]
    np.testing.assert_allclose(np.array(j["K"]).ravel(), K.ravel(), rtol=1e-4)
    assert j["Nbar"] == pytest.approx(Nbar, rel=1e-4)
    assert j["controllability_rank"] == 4 and j["observability_rank"] == 4
    ol = sorted(complex(*p).real for p in j["open_loop_poles"])
    np.testing.assert_allclose(ol, sorted(np.linalg.eigvals(A).real), atol=1e-9)
    L = np.array(j["L"])
    assert L.shape == (4, 2)
    C = np.eye(4)[:2]
    np.testing.assert_allclose(sorted(np.linalg.eigvals(A - L @ C).real), [-43, -42, -41, -40], rtol=1e-6)
    assert sorted(p[0] for p in j["observer_poles"]) == pytest.approx([-43, -42, -41, -40])
    assert all(len(p) == 2 for key in ("closed_loop_poles", "open_loop_poles") for p in j[key])
