"""Design report for the rig at hand: its physical figures, the design, and -- for the
paper's rig (Table 1) or when asked -- the paper's printed numbers beside ours."""

from __future__ import annotations

import math

import numpy as np

from cartpole_ros.core.design import Design, design

# Numbers printed in the paper (Section 4, Eqs. 73-74).  K, Nbar and L are not printed.
PAPER_OPEN_LOOP_POLES = (0.0, 5.3622, -5.4316, -0.3696)
PAPER_RANKS = (4, 4)
# Eq. (73) "C" as printed; its rows are the components of [B AB A^2B A^3B].
PAPER_CTRB = np.array(
    [
        [0, 0.200, -0.008, 0.785],
        [0, -0.800, 0.032, -34.533],
        [0.200, -0.008, 0.785, -0.063],
        [-0.800, 0.032, -34.533, 1.507],
    ]
)
# Eq. (74) "O" as printed (rows 5-8 are CA and CA^2).
PAPER_OBSV = np.array(
    [
        [1, 0, 0, 0],
        [0, 1, 0, 0],
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [0, -0.981, -0.040, 0],
        [0, 43.164, 0.160, 0],
        [0, 0.039, 0.002, -0.981],
        [0, -0.157, -0.006, 43.164],
    ]
)


def paper_implied_A() -> np.ndarray:
    """The A whose CA rows the paper printed in Eq. (74)."""
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2] = PAPER_OBSV[4]
    A[3] = PAPER_OBSV[5]
    return A


def _sorted_poles(poles) -> np.ndarray:
    poles = np.asarray(poles, dtype=complex)
    return poles[np.lexsort((poles.imag, -poles.real))]


def _rel(a: float, b: float) -> str:
    if b == 0:
        return "   exact" if a == 0 else "     n/a"
    return f"{abs(a - b) / abs(b):8.2%}"


def _fmt_matrix(m: np.ndarray, indent: str = "    ") -> str:
    return "\n".join(indent + "  ".join(f"{v:10.4f}" for v in row) for row in np.atleast_2d(m))


def _fmt_pole(p: complex) -> str:
    return f"{p.real:.4f}" if abs(p.imag) < 1e-9 else f"{p.real:.4f}{p.imag:+.4f}j"


def findings(d: Design) -> list[str]:
    """Every place where the paper's printed numbers do not follow from Table 1."""
    out = []
    ours = _sorted_poles(d.open_loop_poles).real
    paper = _sorted_poles(PAPER_OPEN_LOOP_POLES).real
    worst = max(abs(a - b) / max(abs(b), 1e-12) for a, b in zip(ours, paper) if b != 0)
    out.append(
        f"Open-loop poles: Table 1 gives {', '.join(f'{p:.4f}' for p in ours)}; the paper prints "
        f"{', '.join(f'{p:.4f}' for p in paper)} (worst relative difference {worst:.1%}). The printed poles are close "
        "but not equal to Table 1's."
    )
    implied = paper_implied_A()
    implied_poles = _sorted_poles(np.linalg.eigvals(implied)).real
    out.append(
        "Eq. (74) O: its CA rows imply A[2,1] = -mg/M = -0.981, A[3,1] = (M+m)g/(Ml) = 43.164, A[2,2] = -c1/M = -0.040, "
        f"A[3,2] = c1/(Ml) = 0.160; Table 1 gives {d.A[2, 1]:.3f}, {d.A[3, 1]:.3f}, {d.A[2, 2]:.3f}, {d.A[3, 2]:.3f}. "
        "The printed O implies m/M = 0.1 and l = 0.25 m, not Table 1's m/M = 0.183 and l = 0.4 m; its A has poles "
        f"{', '.join(f'{p:.4f}' for p in implied_poles)}, which are not the paper's printed poles either."
    )
    out.append(
        f"Eq. (73) C: it implies B = [0, 0, 0.200, -0.800]; Table 1 gives B = [0, 0, {d.B[2, 0]:.4f}, {d.B[3, 0]:.4f}] "
        "(c2/M and -c2/(Ml) with c2 = K_t/(R_a r_1) = 0.1 N/V). The ratio -0.8/0.2 again implies l = 0.25 m."
    )
    out.append("The ranks (4, 4) do follow from Table 1. K, Nbar and L are not printed in the paper; ours are below.")
    return out


def rig_figures(d: Design) -> dict:
    """Physical figures of the rig of ``d`` (SI units), from its own parameters only."""
    rig = d.rig
    poles = _sorted_poles(d.open_loop_poles)
    nonzero = [p for p in poles if abs(p) > 1e-9]
    unstable = max((p.real for p in poles), default=0.0)
    force = rig.c2 * rig.voltage_limit
    return {
        "c1_Ns_per_m": rig.c1,
        "c2_N_per_V": rig.c2,
        "m_over_M": rig.m / rig.M,
        "sqrt_g_over_l_rad_s": math.sqrt(rig.g / rig.l),
        "open_loop_poles": poles,
        "time_constants_s": [1.0 / abs(p.real) for p in nonzero if abs(p.real) > 1e-12],
        "unstable_time_constant_s": (1.0 / unstable) if unstable > 1e-12 else None,
        "max_force_N": force,
        "max_accel_m_s2": force / rig.M,
        "top_speed_m_s": force / rig.c1 if rig.c1 > 0 else math.inf,
        "max_held_lean_rad": math.atan(force / ((rig.M + rig.m) * rig.g)),
        "x_resolution_m": rig.x_resolution,
        "theta_resolution_rad": rig.theta_resolution,
    }


def _rig_section(d: Design, rig_label: str) -> list[str]:
    rig = d.rig
    f = rig_figures(d)
    lines = [f"Rig {rig_label}:",
             f"  M = {rig.M:g} kg, m = {rig.m:g} kg (m/M = {f['m_over_M']:.3f}), l = {rig.l:g} m, g = {rig.g:g} m/s^2",
             f"  K_t = {rig.K_t:g} N*m/A, K_b = {rig.K_b:g} V*s/rad, R_a = {rig.R_a:g} ohm, r_1 = {rig.r_1:g} m",
             f"  c1 = K_t K_b / (R_a r_1^2) = {f['c1_Ns_per_m']:.4g} N*s/m (back-emf damping of the cart)",
             f"  c2 = K_t / (R_a r_1) = {f['c2_N_per_V']:.4g} N/V (force per volt at rest)",
             f"  sqrt(g/l) = {f['sqrt_g_over_l_rad_s']:.4f} rad/s (pendulum, cart held)",
             f"  open-loop poles: {', '.join(_fmt_pole(p) for p in f['open_loop_poles'])} 1/s"]
    tcs = ", ".join(f"{t:.4g} s" for t in f["time_constants_s"])
    lines.append(f"  time constants 1/|p|: {tcs}" + (f" (the fall: e-folds in {f['unstable_time_constant_s']:.4g} s)"
                                                   if f["unstable_time_constant_s"] else ""))
    lines += [f"  voltage limit {rig.voltage_limit:g} V: force <= {f['max_force_N']:.4g} N, cart acceleration <= "
              f"{f['max_accel_m_s2']:.4g} m/s^2 (at rest), top speed {f['top_speed_m_s']:.4g} m/s (c2 V / c1), "
              f"a lean of at most {f['max_held_lean_rad']:.4f} rad ({math.degrees(f['max_held_lean_rad']):.2f} deg) "
              "can be held at rest (atan(c2 V / ((M+m) g)))",
              f"  rail: |x| <= {rig.rail_half_length:g} m; encoders: cart {rig.cart_encoder_text} = "
              f"{1e6 * f['x_resolution_m']:.4g} um/count, pendulum {rig.encoder_counts_pendulum} counts/rev = "
              f"{1e3 * f['theta_resolution_rad']:.4g} mrad/count"]
    return lines


def render_report(d: Design, rig_file: str, paper: bool | None = None, rig_name: str | None = None) -> str:
    """The report for the rig of ``d``.  ``paper``: compare with the paper's printed numbers
    (default: only when the rig has the paper's Table 1 values)."""
    from cartpole_ros.core.rigs import is_paper_rig

    paper_rig = is_paper_rig(d.rig)
    paper = paper_rig if paper is None else paper
    label = f"{rig_name} ({rig_file})" if rig_name else rig_file
    lines = [f"cartpole design report (rig: {label}, loop rate {d.rate_hz:g} Hz)", ""]
    lines += _rig_section(d, rig_name or rig_file) + [""]
    lines.append("Linear model (Section 2.3, Eqs. 22-23 linearised at the upright equilibrium):")
    lines += ["  A =", _fmt_matrix(d.A), "  B^T =", _fmt_matrix(d.B.T), "  C =", _fmt_matrix(d.C), ""]
    if paper:
        lines.append("Open-loop poles          computed     paper   rel.diff"
                     + ("" if paper_rig else "   (the paper's rig is Table 1, not this one)"))
        for ours, theirs in zip(_sorted_poles(d.open_loop_poles), _sorted_poles(PAPER_OPEN_LOOP_POLES)):
            lines.append(f"                       {ours.real:10.4f} {theirs.real:9.4f}   {_rel(ours.real, theirs.real)}")
        lines.append("")
        lines.append(f"Ranks: controllability {d.controllability_rank} (paper {PAPER_RANKS[0]}), "
                     f"observability {d.observability_rank} (paper {PAPER_RANKS[1]})")
        lines += ["", "Controllability matrix [B AB A^2B A^3B] (Eq. 48), computed:", _fmt_matrix(d.ctrb),
                  "  paper (Eq. 73):", _fmt_matrix(PAPER_CTRB)]
        lines += ["", "Observability matrix [C; CA; CA^2; CA^3] (Eq. 49), computed:", _fmt_matrix(d.obsv),
                  "  paper (Eq. 74):", _fmt_matrix(PAPER_OBSV)]
        lines += ["", "LQR (Eqs. 53-54), q2 = 1, q3 = q4 = 0, R = 1 (paper prints no K):"]
        for q1 in (1.0, 5.0, 15.0):
            dq = design(d.rig, (q1, 1.0, 0.0, 0.0), 1.0, d.observer_poles, d.rate_hz)
            lines.append(f"  q1 = {q1:4g}: K = [{', '.join(f'{v:9.4f}' for v in dq.K[0])}]  Nbar = {dq.Nbar:.4f}")
            lines.append(f"             closed-loop poles: {', '.join(_fmt_pole(p) for p in _sorted_poles(dq.closed_loop_poles))}")
    else:
        lines.append(f"Ranks: controllability {d.controllability_rank}, observability {d.observability_rank} (of 4)")
        lines += ["", "Controllability matrix [B AB A^2B A^3B] (Eq. 48):", _fmt_matrix(d.ctrb),
                  "", "Observability matrix [C; CA; CA^2; CA^3] (Eq. 49):", _fmt_matrix(d.obsv)]
    lines += ["", f"This design: Q = diag{tuple(d.q)}, R = {d.r:g}", f"  K = {d.K[0].round(4).tolist()}  Nbar = {d.Nbar:.4f}",
              f"  closed-loop poles: {', '.join(_fmt_pole(p) for p in _sorted_poles(d.closed_loop_poles))}"]
    lines += [f"  observer ({d.observer_kind}), requested poles {list(d.observer_poles)}; L (4x2) =", _fmt_matrix(d.L),
              f"  eig(A - LC): {', '.join(_fmt_pole(p) for p in _sorted_poles(d.observer_poles_achieved))}"]
    lines += ["", f"Discrete design at {d.rate_hz:g} Hz (ZOH):",
              f"  Kd = {d.Kd[0].round(4).tolist()}  Nbar_d = {d.Nbar_d:.4f}",
              f"  |eig(Ad - Bd Kd)|: {', '.join(f'{abs(p):.6f}' for p in d.discrete_closed_loop_poles)}",
              f"  eig(Ad - L C) (observer): {', '.join(_fmt_pole(p) for p in _sorted_poles(d.discrete_observer_poles))}",
              f"  exp(p Ts) requested:      {', '.join(f'{np.exp(p / d.rate_hz):.4f}' for p in sorted(d.observer_poles, reverse=True))}"]
    if paper:
        lines += ["", "Where the paper's printed numbers do not follow from its own Table 1:"]
        if paper_rig:
            lines += [f"  - {f}" for f in findings(d)]
        else:
            lines.append("  (see `cartpole design --rig paper_table1`: the findings are about Table 1, not this rig)")
    return "\n".join(lines) + "\n"


def _pole_pairs(poles) -> list[list[float]]:
    return [[float(p.real), float(p.imag)] for p in _sorted_poles(poles)]


def design_json(d: Design) -> dict:
    return {
        "A": d.A.tolist(),
        "B": d.B.tolist(),
        "C": d.C.tolist(),
        "open_loop_poles": _pole_pairs(d.open_loop_poles),
        "controllability_rank": d.controllability_rank,
        "observability_rank": d.observability_rank,
        "controllability_matrix": d.ctrb.tolist(),
        "observability_matrix": d.obsv.tolist(),
        "Q": [float(v) for v in d.q],
        "R": d.r,
        "K": d.K.tolist(),
        "Nbar": d.Nbar,
        "L": d.L.tolist(),
        "closed_loop_poles": _pole_pairs(d.closed_loop_poles),
        "observer_poles": _pole_pairs(d.observer_poles_achieved),
        "rate_hz": d.rate_hz,
        "Kd": d.Kd.tolist(),
        "Nbar_d": d.Nbar_d,
        "Ld": d.Lp.tolist(),
        "discrete_closed_loop_poles": _pole_pairs(d.discrete_closed_loop_poles),
        "discrete_observer_poles": _pole_pairs(d.discrete_observer_poles),
    }
