"""A report figure of a recorded run (no rclpy; matplotlib with the Agg backend): ``cartpole plot``.

Four panels against the stamp time base of :mod:`cartpole_ros.orchestration.bag.analysis`
(seconds from the first ``/cartpole/joint_states`` sample):

1. cart position: true, measured, estimated, reference (+ the 2 % band and the
   settling time of the step);
2. pendulum angle: true, measured, estimated;
3. the voltage command (held until the next sample) and the rig's limit;
4. the estimation error x_hat - x (mm) and theta_hat - theta (mrad) against the
   true state, or against the measurements when no true state was recorded.

The title holds the bag's name and the step-response metrics.  The figure is
built with ``matplotlib.figure.Figure`` and the Agg canvas directly (no pyplot,
no display, no global state).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from cartpole_ros.orchestration.bag.analysis import (
    TOPIC_CLOCK,
    analyze_bag,
    find_params,
    initial_reference,
    log_to_stamp,
    match_by_stamp,
    reference_schedule,
    voltage_limit,
)
from cartpole_ros.orchestration.bag.series import (
    TOPIC_STATE_ESTIMATE,
    TOPIC_TRUE_STATE,
    TOPIC_VOLTAGE_CMD,
    load_series,
)
from cartpole_ros.core.errors import CartpoleError

COLORS = {"true": "#1f77b4", "measured": "#7f7f7f", "estimated": "#ff7f0e", "reference": "#000000",
          "voltage": "#2ca02c", "limit": "#d62728", "err_x": "#1f77b4", "err_theta": "#9467bd"}


def _num(value: Any, fmt: str, unit: str, scale: float = 1.0) -> str:
    return "n/a" if value is None else f"{value * scale:{fmt}} {unit}"


def title_lines(report: dict[str, Any], name: str) -> tuple[str, str]:
    step = report.get("step")
    if step:
        head = f"{name}: step {step['from_m']:g} \u2192 {step['to_m']:g} m at t = {step['t_s']:.2f} s"
    else:
        head = f"{name}: no reference step (regulation)"
    head += f"  [{report['mode']}, {report['duration_s']:.1f} s]"
    metrics = ", ".join(
        [
            f"rise (10\u201390 %) {_num(report['rise_time_s'], '.3f', 's')}",
            f"settling (2 %) {_num(report['settling_time_s'], '.3f', 's')}",
            f"overshoot {_num(report['overshoot_pct'], '.1f', '%')}",
            f"e_ss {_num(report['steady_state_error_m'], '.2f', 'mm', 1e3)}",
            f"max|\u03b8| {_num(report['max_abs_theta_rad'], '.4f', 'rad')}",
            f"max|u| {_num(report['max_abs_voltage_v'], '.2f', 'V')}",
        ]
    )
    return head, metrics


def _robust_ylim(ax: Any, series: dict[str, tuple[np.ndarray, str]]) -> None:
    """Keep a short initial transient (observer convergence) from flattening the rest."""
    v = np.concatenate([a[np.isfinite(a)] for a, _ in series.values()])
    if v.size < 20:
        return
    lim = 1.5 * max(abs(float(np.percentile(v, 0.5))), abs(float(np.percentile(v, 99.5))), 1e-9)
    peaks = {f"{name} {float(a[np.argmax(np.abs(a))]):.3g} {unit}": float(a[np.argmax(np.abs(a))])
             for name, (a, unit) in series.items() if a.size}
    off = [name for name, p in peaks.items() if abs(p) > 2 * lim]
    if off:
        ax.set_ylim(-lim, lim)
        text = ", ".join(off)
        ax.text(0.99, 0.04, f"off scale (initial transient): peak {text}", transform=ax.transAxes,
                fontsize=8, ha="right", va="bottom", color="#555555")


def plot_bag(bagdir: Path | str, out: Path | str, params: Path | str | None = None, dpi: int = 150) -> Path:
    """Draw the figure of a bag into ``out`` (PNG); returns ``out``."""
    bagdir, out = Path(bagdir), Path(out)
    if out.suffix.lower() != ".png":
        raise CartpoleError(f"{out}: the figure is written as PNG; give a file name ending in .png")
    if not out.parent.is_dir():
        raise CartpoleError(f"{out}: parent directory {out.parent} does not exist")
    if not 20 <= dpi <= 1200:
        raise CartpoleError(f"--dpi {dpi}: choose 20..1200")
    fig = bag_figure(bagdir, params)
    try:
        fig.savefig(out, dpi=dpi, format="png")
    except OSError as exc:
        raise CartpoleError(f"{out}: cannot write: {exc.strerror or exc}") from None
    return out


def bag_figure(bagdir: Path | str, params: Path | str | None = None) -> Any:
    """The figure of a bag (a ``matplotlib.figure.Figure`` on the Agg canvas; see module doc)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    bagdir = Path(bagdir)
    notes: list[str] = []
    series = load_series(bagdir)
    report = analyze_bag(bagdir, params, notify=lambda t: notes.append(t), series=series)
    for t in notes:
        print(f"cartpole plot: {t}", file=sys.stderr)
    params_path, _ = find_params(bagdir, params)
    vlim = voltage_limit(params_path)
    js, vc, est, true, ref = (series.joint_states, series.voltage_cmd, series.state_estimate,
                              series.true_state, series.reference)
    origin = int(js.t_stamp.min())

    def sec(ns: np.ndarray) -> np.ndarray:
        return (np.asarray(ns, dtype=np.int64) - origin).astype(np.float64) / 1e9

    def sort(t_ns: np.ndarray, *cols: np.ndarray) -> tuple[np.ndarray, ...]:
        o = np.argsort(t_ns, kind="stable")
        return (sec(t_ns[o]), *(c[o] for c in cols))

    fig = Figure(figsize=(11, 12.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True, height_ratios=(1.3, 1.1, 0.9, 0.9))
    ax_x, ax_th, ax_u, ax_e = axes
    have_true = TOPIC_TRUE_STATE in series.present and true.t_stamp.size > 0
    have_est = TOPIC_STATE_ESTIMATE in series.present and est.t_stamp.size > 0
    t_js, x_js, th_js = sort(js.t_stamp, js.x, js.theta)
    t_end = float(t_js[-1])

    # --- cart position
    # the reference as the controller saw it: its parameter, then each /cartpole/reference
    r0 = initial_reference(params_path)
    t_ref = sec(log_to_stamp(series, ref.t_log)) if ref.value.size else np.array([])
    t0 = min(0.0, float(t_js[0]))
    schedule = reference_schedule(params_path) if not ref.value.size else []
    if schedule:  # lockstep steps: the controller's reference_schedule, t from the first sample
        t_ref = np.array([float(t_js[0]) + t for t, _ in schedule])
        ref_values = np.array([r for _, r in schedule])
    else:
        ref_values = ref.value
    tr = np.concatenate(([t0], np.maximum(t_ref, t0), [t_end]))
    vr = np.concatenate(([r0], ref_values, [ref_values[-1] if ref_values.size else r0]))
    ax_x.step(tr, vr, where="post", color=COLORS["reference"], ls="--", lw=1.2, label="reference r")
    if have_true:
        t, x = sort(true.t_stamp, true.x)
        ax_x.plot(t, x, color=COLORS["true"], lw=1.6, label="true x")
    ax_x.plot(t_js, x_js, color=COLORS["measured"], lw=0.9, alpha=0.8, label="measured x (encoder)")
    if have_est:
        t, x = sort(est.t_stamp, est.x)
        ax_x.plot(t, x, color=COLORS["estimated"], lw=1.1, ls=(0, (4, 2)), label=r"estimated $\hat{x}$")
    step = report.get("step")
    if step and report.get("final_value_m") is not None:
        yf = report["final_value_m"]
        band = 0.02 * abs(yf - report["initial_value_m"])  # the band of the settling time (bag/metrics.py)
        ax_x.fill_between([step["t_s"], t_end], yf - band, yf + band, color=COLORS["true"], alpha=0.10, lw=0,
                          label="2 % band of the final value")
        if report.get("settling_time_s") is not None:
            ts = step["t_s"] + report["settling_time_s"]
            ax_x.axvline(ts, color="#555555", ls=":", lw=1.0)
            ax_x.annotate(f"settled {report['settling_time_s']:.2f} s after the step", (ts, yf),
                          xytext=(-6, -6), textcoords="offset points", ha="right", va="top", fontsize=8, color="#333333",
                          bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.85})
    ax_x.set_ylabel("cart position x [m]")
    ax_x.legend(loc="lower right", fontsize=8, ncols=3)

    # --- pendulum angle
    if have_true:
        t, th = sort(true.t_stamp, true.theta)
        ax_th.plot(t, th, color=COLORS["true"], lw=1.6, label=r"true $\theta$")
    ax_th.plot(t_js, th_js, color=COLORS["measured"], lw=0.9, alpha=0.8, label=r"measured $\theta$ (encoder)")
    if have_est:
        t, th = sort(est.t_stamp, est.theta)
        ax_th.plot(t, th, color=COLORS["estimated"], lw=1.1, ls=(0, (4, 2)), label=r"estimated $\hat{\theta}$")
    ax_th.axhline(0.0, color="#bbbbbb", lw=0.6)
    ax_th.set_ylabel(r"pendulum angle $\theta$ [rad]")
    ax_th.legend(loc="upper right", fontsize=8, ncols=3)

    # --- voltage
    if vc.v.size:
        t, u = sort(vc.t_stamp, vc.v)
        ax_u.step(np.append(t, t_end), np.append(u, u[-1]), where="post", color=COLORS["voltage"], lw=1.0,
                  label="voltage command u")
    else:
        ax_u.text(0.5, 0.5, f"no {TOPIC_VOLTAGE_CMD} in the bag", transform=ax_u.transAxes, ha="center")
    if vlim is not None:
        for s in (-1, 1):
            ax_u.axhline(s * vlim, color=COLORS["limit"], ls="--", lw=0.9,
                         label=f"limit \u00b1{vlim:g} V" if s > 0 else None)
    ax_u.axhline(0.0, color="#bbbbbb", lw=0.6)
    ax_u.set_ylabel("armature voltage u [V]")
    ax_u.legend(loc="upper right", fontsize=8, ncols=2)

    # --- estimation error
    if have_est:
        if have_true:
            ia, ib = match_by_stamp(est.t_stamp, true.t_stamp)
            ref_states, against = true.states[ib], "true state"
        else:
            ia, ib = match_by_stamp(est.t_stamp, js.t_stamp)
            ref_states = np.column_stack((js.x[ib], js.theta[ib]))
            against = "measurement (no true state recorded)"
        if ia.size:
            t, ex, eth = sort(est.t_stamp[ia], est.x[ia] - ref_states[:, 0], est.theta[ia] - ref_states[:, 1])
            ax_e.plot(t, ex * 1e3, color=COLORS["err_x"], lw=1.0, label=r"$\hat{x} - x$ [mm]")
            ax_e.plot(t, eth * 1e3, color=COLORS["err_theta"], lw=1.0, label=r"$\hat{\theta} - \theta$ [mrad]")
            _robust_ylim(ax_e, {"x error": (ex * 1e3, "mm"), "\u03b8 error": (eth * 1e3, "mrad")})
            rms = report.get("estimation_rms")
            if rms and have_true:
                ax_e.text(0.01, 0.95, f"RMS: x {rms['x_m'] * 1e3:.3g} mm, \u03b8 {rms['theta_rad'] * 1e3:.3g} mrad",
                          transform=ax_e.transAxes, fontsize=8, va="top")
        ax_e.set_title(f"estimation error against the {against}", fontsize=9, loc="left")
        ax_e.legend(loc="upper right", fontsize=8, ncols=2)
    else:
        ax_e.text(0.5, 0.5, f"no {TOPIC_STATE_ESTIMATE} in the bag", transform=ax_e.transAxes, ha="center")
    ax_e.axhline(0.0, color="#bbbbbb", lw=0.6)
    ax_e.set_ylabel("estimation error [mm], [mrad]")
    lockstep = TOPIC_CLOCK in report["topics"] or report["mode"] == "lockstep"
    ax_e.set_xlabel("time t [s] from the first sample" + (" (simulated time)" if lockstep else ""))
    ax_e.set_xlim(min(0.0, float(t_js[0])), t_end)

    for ax in axes:
        ax.grid(True, alpha=0.3)
    head, sub = title_lines(report, bagdir.resolve().name)
    fig.suptitle(f"{head}\n{sub}", fontsize=11)
    return fig


__all__ = ["bag_figure", "plot_bag", "title_lines"]
