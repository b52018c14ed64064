"""Control design of the paper, continuous and discrete (no rclpy).

Functions take matrices and return matrices, like python-control.  Shapes:
``A`` (4, 4), ``B`` (4, 1), ``C`` (2, 4), ``K`` (1, 4), ``L`` (4, 2).

Continuous design (Section 3):
  * controllability / observability matrices, Eqs. (48)-(49);
  * LQR gain ``K = R^-1 B^T P`` from the Riccati equation (53)-(54), solved by
    python-control (``control.lqr``);
  * pre-gain ``Nbar = 1 / N`` with ``N = C_x (-(A - B K))^-1 B`` the DC gain from
    ``r`` to the cart position, Eqs. (55)-(58);
  * Luenberger gain ``L`` placing eig(A - L C) at the requested poles by the
    Tits-Yang algorithm (``scipy.signal.place_poles(method="YT")`` on the dual
    pair (A^T, C^T)).  With two outputs many L place the same poles: YT picks
    the one whose closed-loop eigenvectors are best conditioned (most robust);
    the paper's Ackermann-style Eq. (70) only applies to one output;
  * optionally a steady-state Kalman gain (``control.lqe``).

Discrete design for a loop rate ``1/Ts`` (what the nodes run):
  * ``Ad, Bd`` by zero-order-hold discretisation (the voltage is held between samples);
  * ``Kd`` by discrete LQR on (Ad, Bd) with weights ``Q Ts, R Ts`` — the sampled
    version of the continuous cost (50); for Ts -> 0 ``Kd -> K``;
  * ``Nbar_d`` from the discrete DC gain ``C_x (I - (Ad - Bd Kd))^-1 Bd``;
  * observer in *current-estimator* form (the estimate used at sample k already
    includes y_k)::

        xhat_k|k   = xpred_k + M (y_k - C xpred_k)
        u_k        = Nbar_d r - Kd xhat_k|k
        xpred_k+1  = Ad xhat_k|k + Bd u_k

    with ``Lp = Ad M`` placing eig(Ad - Lp C) at ``exp(p Ts)`` for the continuous
    poles p (both error recursions, predicted and filtered, have these eigenvalues).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg
import scipy.signal

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.numbers import parse_floats  # noqa: F401 - its home is numbers.py (no control import)
from cartpole_ros.core.model import linearise
from cartpole_ros.core.rig import RigParams

from cartpole_ros.core.defaults import DEFAULT_OBSERVER_POLES, DEFAULT_Q, DEFAULT_R, DEFAULT_RATE_HZ  # noqa: F401

# Kalman (LQE) noise model, documented in docs/design.md:
#   process noise: an unmodelled voltage disturbance entering like u (G = B),
#   standard deviation KALMAN_VOLTAGE_NOISE_STD volts;
#   measurement noise: encoder quantisation (resolution^2 / 12) plus configured noise.
KALMAN_VOLTAGE_NOISE_STD = 0.5


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Eq. (48): ``[B, AB, A^2 B, A^3 B]``, shape (n, n k)."""
    return np.asarray(control.ctrb(A, B))


def observability_matrix(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Eq. (49): ``[C; CA; CA^2; CA^3]``, shape (n p, n)."""
    return np.asarray(control.obsv(A, C))


def lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray):
    """Continuous LQR, Eqs. (53)-(54).

    Returns
    -------
    K : (1, 4) gain, S : (4, 4) Riccati solution, E : (4,) closed-loop eigenvalues.
    """
    K, S, E = control.lqr(A, B, Q, R)
    return np.asarray(K), np.asarray(S), np.asarray(E)


def dlqr(Ad: np.ndarray, Bd: np.ndarray, Q: np.ndarray, R: np.ndarray):
    """Discrete LQR. Returns ``Kd (1, 4), S (4, 4), E (4,)`` (E inside the unit circle)."""
    K, S, E = control.dlqr(Ad, Bd, Q, R)
    return np.asarray(K), np.asarray(S), np.asarray(E)


def pregain(A: np.ndarray, B: np.ndarray, K: np.ndarray, C_x: np.ndarray) -> float:
    """Eqs. (55)-(58): ``Nbar = 1 / (C_x (-(A - BK))^-1 B)``, continuous time.

    ``C_x`` (1, 4) selects the tracked output (the cart position).
    """
    dc_gain = (C_x @ np.linalg.solve(-(A - B @ K), B)).item()
    if not math.isfinite(dc_gain) or abs(dc_gain) < 1e-12:
        raise CartpoleError(f"the closed loop has zero DC gain to the cart position ({dc_gain}); no pre-gain exists")
    return 1.0 / dc_gain


def pregain_discrete(Ad: np.ndarray, Bd: np.ndarray, Kd: np.ndarray, C_x: np.ndarray) -> float:
    """Discrete pre-gain: ``1 / (C_x (I - (Ad - Bd Kd))^-1 Bd)``."""
    n = Ad.shape[0]
    dc_gain = (C_x @ np.linalg.solve(np.eye(n) - (Ad - Bd @ Kd), Bd)).item()
    if not math.isfinite(dc_gain) or abs(dc_gain) < 1e-12:
        raise CartpoleError(f"the discrete closed loop has zero DC gain ({dc_gain}); no pre-gain exists")
    return 1.0 / dc_gain


def place_observer(A: np.ndarray, C: np.ndarray, poles) -> np.ndarray:
    """Luenberger gain ``L`` (n, p) with eig(A - L C) = poles (Tits-Yang, scipy).

    Works for continuous poles with (A, C) and for discrete ones with (Ad, C).
    """
    poles = np.asarray(poles, dtype=complex)
    if np.allclose(poles.imag, 0):
        poles = poles.real
    try:
        result = scipy.signal.place_poles(A.T, C.T, poles, method="YT")
    except ValueError as exc:
        raise CartpoleError(f"cannot place observer poles {list(poles)}: {exc}") from None
    return np.asarray(result.gain_matrix).T


def lqe(A: np.ndarray, G: np.ndarray, C: np.ndarray, QN: np.ndarray, RN: np.ndarray):
    """Steady-state Kalman gain (continuous). Returns ``L (4, 2), P (4, 4), E (4,)``."""
    L, P, E = control.lqe(A, G, C, QN, RN)
    return np.asarray(L), np.asarray(P), np.asarray(E)


def discretise(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation: ``Ad = e^{A Ts}``, ``Bd = int_0^Ts e^{A t} dt B``."""
    n, k = B.shape
    block = np.zeros((n + k, n + k))
    block[:n, :n] = A
    block[:n, n:] = B
    expm = scipy.linalg.expm(block * Ts)
    return expm[:n, :n], expm[:n, n:]


@dataclass
class Design:
    """Everything the nodes need, and the inputs that produced it."""

    rig: RigParams
    q: tuple[float, ...]
    r: float
    observer_poles: tuple[float, ...]
    rate_hz: float
    observer_kind: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    ctrb: np.ndarray
    obsv: np.ndarray
    K: np.ndarray
    S: np.ndarray
    Nbar: float
    L: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    Kd: np.ndarray
    Nbar_d: float
    Lp: np.ndarray
    M_d: np.ndarray
    kalman_noise: dict = field(default_factory=dict)

    @property
    def Ts(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def open_loop_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    @property
    def closed_loop_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A - self.B @ self.K)

    @property
    def observer_poles_achieved(self) -> np.ndarray:
        return np.linalg.eigvals(self.A - self.L @ self.C)

    @property
    def discrete_closed_loop_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.Ad - self.Bd @ self.Kd)

    @property
    def discrete_observer_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.Ad - self.Lp @ self.C)

    @property
    def controllability_rank(self) -> int:
        return int(np.linalg.matrix_rank(self.ctrb))

    @property
    def observability_rank(self) -> int:
        return int(np.linalg.matrix_rank(self.obsv))


def kalman_noise_model(rig: RigParams) -> tuple[np.ndarray, np.ndarray]:
    """Process (1x1, V^2) and measurement (2x2) covariances for the LQE option."""
    QN = np.array([[KALMAN_VOLTAGE_NOISE_STD**2]])
    RN = np.diag(
        [
            rig.x_resolution**2 / 12.0 + rig.noise_std_x**2,
            rig.theta_resolution**2 / 12.0 + rig.noise_std_theta**2,
        ]
    )
    return QN, RN


def design(
    rig: RigParams,
    q=DEFAULT_Q,
    r: float = DEFAULT_R,
    observer_poles=DEFAULT_OBSERVER_POLES,
    rate_hz: float = DEFAULT_RATE_HZ,
    observer: str = "place",
) -> Design:
    """Full design from the rig and the weights.

    Parameters
    ----------
    rig : RigParams
    q : 4 diagonal entries of Q (weights on x, theta, xdot, thetadot), each >= 0
    r : R > 0, weight on v_a^2
    observer_poles : 4 continuous-time observer poles, rad/s, real part < 0
    rate_hz : loop rate of the discrete design, Hz
    observer : "place" (Luenberger, pole placement) or "kalman" (steady-state LQE)
    """
    q = tuple(float(v) for v in q)
    if len(q) != 4 or any(v < 0 or not math.isfinite(v) for v in q):
        raise CartpoleError(f"Q diagonal must be 4 finite numbers >= 0, got {q}")
    if not (math.isfinite(r) and r > 0):
        raise CartpoleError(f"R must be a finite number > 0, got {r}")
    poles = tuple(float(v) for v in observer_poles)
    if len(poles) != 4 or any(not (v < 0 and math.isfinite(v)) for v in poles):
        raise CartpoleError(f"observer poles must be 4 finite negative numbers, got {poles}")
    if len(set(poles)) != 4:
        raise CartpoleError(f"observer poles must be distinct for a two-output placement, got {poles}")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise CartpoleError(f"loop rate must be a positive number of Hz, got {rate_hz}")
    if observer not in ("place", "kalman"):
        raise CartpoleError(f"observer must be 'place' or 'kalman', got {observer!r}")

    A, B, C = linearise(rig)
    Q = np.diag(q)
    R = np.array([[r]])
    try:
        K, S, _ = lqr(A, B, Q, R)
    except Exception as exc:  # noqa: BLE001 - python-control raises several types for a bad Q
        raise CartpoleError(f"LQR has no stabilising solution for Q=diag{q}, R={r}: {exc}") from None
    C_x = C[:1]
    Nbar = pregain(A, B, K, C_x)

    Ts = 1.0 / rate_hz
    Ad, Bd = discretise(A, B, Ts)
    Kd, _, _ = dlqr(Ad, Bd, Q * Ts, R * Ts)
    Nbar_d = pregain_discrete(Ad, Bd, Kd, C_x)

    noise = {}
    if observer == "place":
        L = place_observer(A, C, poles)
        Lp = place_observer(Ad, C, np.exp(np.asarray(poles) * Ts))
    else:
        QN, RN = kalman_noise_model(rig)
        L, _, _ = lqe(A, B, C, QN, RN)
        # The voltage disturbance is held over a sample, like u: it enters through Bd.
        Lp, _, _ = control.dlqe(Ad, Bd, C, QN, RN)
        Lp = np.asarray(Lp)
        noise = {"voltage_noise_std_v": KALMAN_VOLTAGE_NOISE_STD, "RN_diag": [float(RN[0, 0]), float(RN[1, 1])]}
    M_d = np.linalg.solve(Ad, Lp)
    return Design(
        rig=rig,
        q=q,
        r=float(r),
        observer_poles=poles,
        rate_hz=float(rate_hz),
        observer_kind=observer,
        A=A,
        B=B,
        C=C,
        ctrb=controllability_matrix(A, B),
        obsv=observability_matrix(A, C),
        K=K,
        S=S,
        Nbar=Nbar,
        L=L,
        Ad=Ad,
        Bd=Bd,
        Kd=Kd,
        Nbar_d=Nbar_d,
        Lp=Lp,
        M_d=M_d,
        kalman_noise=noise,
    )
