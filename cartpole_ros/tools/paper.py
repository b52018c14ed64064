"""The paper's experiments through the node graph: ``cartpole paper`` (Figures 8-11, metrics table).

Runs (each one ``cartpole launch --lockstep --record``: deterministic, simulated time,
as fast as the three node processes relay), for q1 in {1, 5, 15} (Q = diag(q1, 1, 0, 0),
R = 1, the design of ``cartpole design --q q1,1,0,0``):

* ``sf-nonbar``: state feedback **without** N-bar, ``u = r - K x`` (the controller's
  ``Nbar`` parameter set to 1.0; the controller computes ``u = Nbar r - K x``);
* ``sf-nbar``: state feedback with the design's N-bar, ``u = N r - K x``;
* ``obs-nbar``: the same with the full-state observer (poles -40...-43) in the loop.

"State feedback" = the controller is fed the simulator's exact state: its input
``/cartpole/state_estimate`` is remapped to ``/cartpole/true_state`` (the observer
still runs beside the loop, its estimates are recorded, but nothing uses them).  In
the ``obs-nbar`` runs the controller acts on the observer's estimate from the
quantised encoder readings, as in every normal run of the graph.

Scenario: the rig at rest upright (``initial_state = 0``), a unit step of the
reference (``reference = 1 m`` from t = 0), ``duration`` simulated seconds
(default 30; q1 = 1 settles in ~17 s).  Each run is recorded to ``DIR/bags/<run>``
(with its ``params.yaml``), its launcher output to ``DIR/logs/<run>.log``.

Outputs: ``fig8_cart_position_no_nbar.png`` (x for q1 = 1, 5, 15 without N-bar),
``fig9_pendulum_angle_no_nbar.png`` (theta, same runs), ``fig10_cart_position_nbar.png``
and ``fig11_pendulum_angle_nbar.png`` (with N-bar; the observer runs overlaid,
dashed), ``metrics.md`` / ``metrics.csv`` (:func:`cartpole_ros.orchestration.bag.analysis.analyze_bag`
of each bag: settling time, overshoot, steady-state error, max |theta|, max |u|)
and ``runs.json``.  Each run is also checked against the ideal loop
:func:`cartpole_ros.core.simulate.simulate` (same design, same scenario): the largest
difference of x, theta and u over the run is in the table (lockstep makes it 0).
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from cartpole_ros.core.errors import CartpoleError

PAPER_Q1 = (1.0, 5.0, 15.0)
DEFAULT_DURATION_S = 30.0
DEFAULT_STEP_M = 1.0
TRUE_STATE_REMAP = {"controller": {"/cartpole/state_estimate": "/cartpole/true_state"}}
FIGURES = {
    "fig8": "fig8_cart_position_no_nbar.png",
    "fig9": "fig9_pendulum_angle_no_nbar.png",
    "fig10": "fig10_cart_position_nbar.png",
    "fig11": "fig11_pendulum_angle_nbar.png",
}
COLORS = {1.0: "#1f77b4", 5.0: "#2ca02c", 15.0: "#d62728"}
TABLE_COLUMNS = (
    ("run", "run"),
    ("q1", "q1"),
    ("nbar", "N̄"),
    ("feedback", "controller input"),
    ("settling_time_s", "settling time 2 % [s]"),
    ("overshoot_pct", "overshoot [%]"),
    ("steady_state_error_m", "steady-state error [m]"),
    ("final_value_m", "final x [m]"),
    ("max_abs_theta_rad", "max |θ| [rad]"),
    ("max_abs_voltage_v", "max |u| [V]"),
    ("max_dev_vs_simulate", "max |graph − simulate()| (x m, θ rad, u V)"),
)


@dataclass(frozen=True)
class Run:
    q1: float
    observer: bool  # the controller acts on the observer's estimate (else on the true state)
    nbar: bool  # the design's N-bar (else Nbar = 1: u = r - K x)

    @property
    def name(self) -> str:
        return f"q1-{self.q1:g}_{'obs' if self.observer else 'sf'}-{'nbar' if self.nbar else 'nonbar'}"

    @property
    def feedback(self) -> str:
        return "observer estimate (−40…−43)" if self.observer else "true state (no observer)"

    @property
    def label(self) -> str:
        return (f"q1 = {self.q1:g}" + (", observer" if self.observer else ", state feedback")
                + ("" if self.nbar else ", no N̄"))


def paper_runs(q1s: Sequence[float] = PAPER_Q1) -> list[Run]:
    """Fig. 8-9 runs, then Fig. 10-11 runs, then the observer runs (overlaid on 10-11)."""
    runs = [Run(q, observer=False, nbar=False) for q in q1s]
    runs += [Run(q, observer=False, nbar=True) for q in q1s]
    runs += [Run(q, observer=True, nbar=True) for q in q1s]
    return runs


@dataclass
class RunResult:
    run: Run
    bag: Path
    report: dict[str, Any]  # analyze_bag
    t: np.ndarray  # s, true_state stamps
    x: np.ndarray  # m (true)
    theta: np.ndarray  # rad (true)
    t_u: np.ndarray
    u: np.ndarray  # V
    kx: float  # K[0] of the discrete design (without N-bar the cart settles at r / K[0])
    deviation: dict[str, float]  # max |graph - simulate()| per signal
    wall_s: float | None  # how long the run took (None: reused)


def _design(q1: float):
    from cartpole_ros.core.design import design
    from cartpole_ros.core.rig import default_rig_path, load_rig

    return design(load_rig(default_rig_path()), (q1, 1.0, 0.0, 0.0))


def write_design(q1: float, path: Path):
    """The gains file of ``cartpole design --q q1,1,0,0`` at ``path``; returns the Design."""
    from cartpole_ros.core.gains import write_gains
    from cartpole_ros.core.rig import default_rig_path, rig_file_hash

    d = _design(q1)
    write_gains(d, path, rig_file="config/rig.yaml", rig_sha256=rig_file_hash(default_rig_path()))
    return d


def run_graph(run: Run, gains: Path, bag: Path, log: Path, duration: float, step: float) -> float:
    """One recorded lockstep run of the graph; returns its wall time."""
    from cartpole_ros.orchestration.launch import Launcher

    node_params: dict[str, dict[str, object]] = {
        "plant": {"initial_state": [0.0, 0.0, 0.0, 0.0]},
        "controller": {"reference": float(step)},
    }
    if not run.nbar:
        node_params["controller"]["Nbar"] = 1.0  # u = 1 * r - K x
    t0 = time.monotonic()
    with log.open("w") as out:
        launcher = Launcher(params=gains, lockstep=True, duration=duration, node_params=node_params,
                            remaps=None if run.observer else TRUE_STATE_REMAP, record=bag, output=out)
        status = launcher.run()
    if status != 0 or launcher.bag_counts is None:
        raise CartpoleError(f"run {run.name} failed ({launcher.failed or f'exit status {status}'}); see {log}")
    return time.monotonic() - t0


def _deviation(run: Run, d, duration: float, step: float, t: np.ndarray, x: np.ndarray, theta: np.ndarray,
               t_u: np.ndarray, u: np.ndarray) -> dict[str, float]:
    """Largest |graph - simulate()| of x, theta, u at equal sample times."""
    from cartpole_ros.core.simulate import simulate

    sim = simulate(d, duration, float(step), initial_state=(0.0, 0.0, 0.0, 0.0), use_observer=run.observer,
                   use_pregain=run.nbar)
    ks = np.rint(sim.t * d.rate_hz).astype(np.int64)

    def dev(tt: np.ndarray, vals: np.ndarray, ref: np.ndarray) -> float:
        k = np.rint(tt * d.rate_hz).astype(np.int64)
        idx = np.searchsorted(ks, k)
        ok = (idx < ks.size) & (ks[np.minimum(idx, ks.size - 1)] == k)
        if ok.sum() < 0.99 * ks.size:
            return math.nan  # samples missing from the bag
        return float(np.max(np.abs(vals[ok] - ref[idx[ok]])))

    return {"x_m": dev(t, x, sim.state[:, 0]), "theta_rad": dev(t, theta, sim.state[:, 1]),
            "u_v": dev(t_u, u, sim.voltage)}


def collect(run: Run, bag: Path, d, duration: float, step: float, wall_s: float | None) -> RunResult:
    from cartpole_ros.orchestration.bag.analysis import analyze_bag
    from cartpole_ros.orchestration.bag.series import load_series

    series = load_series(bag)
    report = analyze_bag(bag, notify=lambda _text: None, series=series)
    ts = series.true_state
    o = np.argsort(ts.t_stamp, kind="stable")
    t = ts.t_stamp[o].astype(np.float64) / 1e9  # lockstep stamps: simulated time from 0
    x, theta = ts.x[o], ts.theta[o]
    vc = series.voltage_cmd
    ou = np.argsort(vc.t_stamp, kind="stable")
    t_u, u = vc.t_stamp[ou].astype(np.float64) / 1e9, vc.v[ou]
    keep = np.concatenate(([True], np.diff(t_u) > 0))  # a re-sent sample's repeated answer
    t_u, u = t_u[keep], u[keep]
    dev = _deviation(run, d, duration, step, t, x, theta, t_u, u)
    return RunResult(run, bag, report, t, x, theta, t_u, u, float(d.Kd[0][0]), dev, wall_s)


def run_experiments(out: Path, q1s: Sequence[float] = PAPER_Q1, duration: float = DEFAULT_DURATION_S,
                    step: float = DEFAULT_STEP_M, reuse: bool = False,
                    log: Callable[[str], None] = print,
                    progress: Callable[[int, int], None] | None = None) -> list[RunResult]:
    """Run (or, with ``reuse``, take the existing bags of) every paper run under ``out``."""
    from cartpole_ros.core.rig import default_rig_path, load_rig

    if not (math.isfinite(duration) and duration > 0):
        raise CartpoleError(f"--duration must be a positive number of seconds, got {duration}")
    rail = load_rig(default_rig_path()).rail_half_length
    if not (math.isfinite(step) and 0 < abs(step) < rail):
        raise CartpoleError(f"--step {step:g} m must be non-zero and inside the rail (|r| < {rail:g} m)")
    runs = paper_runs(q1s)
    bags, logs, gains_dir = out / "bags", out / "logs", out / "gains"
    for run in runs:  # refuse before anything is written
        bag = bags / run.name
        if bag.exists() and not reuse:
            raise CartpoleError(f"{bag} exists: use another -o DIR, remove it, or --reuse the recorded bags")
        if bag.exists() and not (bag / "metadata.yaml").is_file():
            raise CartpoleError(f"{bag} is not a complete bag (no metadata.yaml): remove it and run again")
    for p in (out, bags, logs, gains_dir):
        p.mkdir(parents=True, exist_ok=True)
    results = []
    designs = {}
    for i, run in enumerate(runs, 1):
        if progress is not None:
            progress(i - 1, len(runs))  # runs done so far (cartpole_ros.orchestration.progress on a terminal)
        if run.q1 not in designs:
            designs[run.q1] = write_design(run.q1, gains_dir / f"q1-{run.q1:g}.yaml")
        bag = bags / run.name
        wall = None
        if bag.exists():
            log(f"[{i}/{len(runs)}] {run.name}: reusing {bag}")
        else:
            log(f"[{i}/{len(runs)}] {run.name}: {run.label}, {duration:g} s simulated ...")
            wall = run_graph(run, gains_dir / f"q1-{run.q1:g}.yaml", bag, logs / f"{run.name}.log", duration, step)
        res = collect(run, bag, designs[run.q1], duration, step, wall)
        results.append(res)
        r = res.report
        log(f"    {res.t.size} samples" + (f" in {wall:.1f} s wall" if wall is not None else "")
            + f": final x {_num(r.get('final_value_m'), '.4f')} m, settling {_num(r.get('settling_time_s'), '.2f')} s, "
            f"max |theta| {_num(r.get('max_abs_theta_rad'), '.4f')} rad, max |u| {_num(r.get('max_abs_voltage_v'), '.2f')} V, "
            f"max |graph - simulate()| x {_num(res.deviation['x_m'], '.2g')} m")
    return results


def _num(v: Any, fmt: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v, fmt)


# --------------------------------------------------------------------------- table
def table_rows(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    rows = []
    for res in results:
        r = res.report
        dev = res.deviation
        rows.append({
            "run": res.run.name,
            "q1": res.run.q1,
            "nbar": "yes" if res.run.nbar else "no (Nbar = 1)",
            "feedback": res.run.feedback,
            "settling_time_s": r.get("settling_time_s"),
            "overshoot_pct": r.get("overshoot_pct"),
            "steady_state_error_m": r.get("steady_state_error_m"),
            "final_value_m": r.get("final_value_m"),
            "max_abs_theta_rad": r.get("max_abs_theta_rad"),
            "max_abs_voltage_v": r.get("max_abs_voltage_v"),
            "max_dev_vs_simulate": f"{dev['x_m']:.3g} / {dev['theta_rad']:.3g} / {dev['u_v']:.3g}",
        })
    return rows


_FORMATS = {"settling_time_s": ".2f", "overshoot_pct": ".2f", "steady_state_error_m": ".4f",
            "final_value_m": ".4f", "max_abs_theta_rad": ".4f", "max_abs_voltage_v": ".2f", "q1": "g"}


def metrics_markdown(results: Sequence[RunResult]) -> str:
    rows = table_rows(results)
    head = "| " + " | ".join(title.replace("|", "\\|") for _, title in TABLE_COLUMNS) + " |"
    rule = "|" + "|".join("---" for _ in TABLE_COLUMNS) + "|"
    lines = [head, rule]
    for row in rows:
        cells = []
        for key, _ in TABLE_COLUMNS:
            v = row[key]
            cells.append(_num(v, _FORMATS[key]) if key in _FORMATS else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def metrics_csv(results: Sequence[RunResult]) -> str:
    buf = io.StringIO()
    keys = [k for k, _ in TABLE_COLUMNS if k != "max_dev_vs_simulate"]
    keys += ["max_dev_x_m", "max_dev_theta_rad", "max_dev_u_v", "bag"]
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(keys)
    for res, row in zip(results, table_rows(results)):
        row = dict(row, max_dev_x_m=res.deviation["x_m"], max_dev_theta_rad=res.deviation["theta_rad"],
                   max_dev_u_v=res.deviation["u_v"], bag=f"bags/{res.run.name}")
        w.writerow(["" if row[k] is None else (repr(row[k]) if isinstance(row[k], float) else row[k]) for k in keys])
    return buf.getvalue()


# --------------------------------------------------------------------------- figures
def _figure(width: float = 8.0, height: float = 4.6):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def make_figures(out: Path, results: Sequence[RunResult], step: float, dpi: int = 120) -> list[Path]:
    """Figures 8-11 as PNGs in ``out``; returns their paths."""
    by = {(r.run.q1, r.run.observer, r.run.nbar): r for r in results}
    q1s = sorted({r.run.q1 for r in results})
    written = []

    def finish(fig, ax, name: str, title: str, ylabel: str) -> None:
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("t [s] (simulated)")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        ax.set_xlim(0, max(r.t[-1] for r in results))
        path = out / FIGURES[name]
        fig.savefig(path, dpi=dpi)
        written.append(path)

    def color(q1: float) -> str:
        return COLORS.get(q1, "#555555")

    # Fig. 8 / 9: without N-bar (state feedback)
    nonbar = [by[(q, False, False)] for q in q1s if (q, False, False) in by]
    if nonbar:
        fig, ax = _figure()
        ax.axhline(step, color="k", lw=0.8, ls="--", label=f"reference r = {step:g} m")
        for r in nonbar:
            ax.plot(r.t, r.x, color=color(r.run.q1), lw=1.4, label=f"q1 = {r.run.q1:g}")
            ax.axhline(step / r.kx, color=color(r.run.q1), lw=0.7, ls=":")
        ax.plot([], [], color="#555555", lw=0.7, ls=":", label="r / K_x (≈ −r/√q1)")
        finish(fig, ax, "fig8", "Fig. 8: cart position, LQR without N̄ (u = r − Kx), state feedback",
               "cart position x [m]")
        fig, ax = _figure()
        for r in nonbar:
            ax.plot(r.t, r.theta, color=color(r.run.q1), lw=1.2, label=f"q1 = {r.run.q1:g}")
        finish(fig, ax, "fig9", "Fig. 9: pendulum angle, LQR without N̄ (u = r − Kx), state feedback",
               "pendulum angle θ [rad]")

    # Fig. 10 / 11: with N-bar, observer runs overlaid (dashed)
    nbar = [(q, by.get((q, False, True)), by.get((q, True, True))) for q in q1s]
    if any(sf or ob for _, sf, ob in nbar):
        for name, attr, title, ylabel in (
            ("fig10", "x", "Fig. 10: cart position, LQR with N̄ (u = N̄r − Kx)", "cart position x [m]"),
            ("fig11", "theta", "Fig. 11: pendulum angle, LQR with N̄ (u = N̄r − Kx)", "pendulum angle θ [rad]"),
        ):
            fig, ax = _figure()
            if attr == "x":
                ax.axhline(step, color="k", lw=0.8, ls="--", label=f"reference r = {step:g} m")
            for q, sf, ob in nbar:
                if sf is not None:
                    ax.plot(sf.t, getattr(sf, attr), color=color(q), lw=1.4, label=f"q1 = {q:g}, state feedback")
                if ob is not None:
                    ax.plot(ob.t, getattr(ob, attr), color=color(q), lw=1.1, ls="--",
                            label=f"q1 = {q:g}, observer −40…−43")
            finish(fig, ax, name, title + "; dashed: with the full-state observer", ylabel)
    return written


# --------------------------------------------------------------------------- all of it
def paper(out: Path, q1s: Sequence[float] = PAPER_Q1, duration: float = DEFAULT_DURATION_S,
          step: float = DEFAULT_STEP_M, reuse: bool = False, dpi: int = 120,
          log: Callable[[str], None] = print,
          progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    out = Path(out)
    t0 = time.monotonic()
    results = run_experiments(out, q1s, duration, step, reuse, log, progress)
    figures = make_figures(out, results, step, dpi)
    (out / "metrics.md").write_text(metrics_markdown(results))
    (out / "metrics.csv").write_text(metrics_csv(results))
    manifest = {
        "duration_s": duration,
        "step_m": step,
        "q1": list(q1s),
        "runs": [{
            "name": r.run.name, "q1": r.run.q1, "observer": r.run.observer, "nbar": r.run.nbar,
            "bag": f"bags/{r.run.name}", "wall_s": r.wall_s, "samples": int(r.t.size), "K_x": r.kx,
            "max_dev_vs_simulate": r.deviation,
            "metrics": {k: r.report.get(k) for k in ("settling_time_s", "overshoot_pct", "steady_state_error_m",
                                                      "final_value_m", "max_abs_theta_rad", "max_abs_voltage_v",
                                                      "rise_time_s")},
        } for r in results],
        "figures": [p.name for p in figures],
    }
    (out / "runs.json").write_text(json.dumps(manifest, indent=1) + "\n")
    log(f"wrote {len(figures)} figures, metrics.md, metrics.csv, runs.json to {out} "
        f"({time.monotonic() - t0:.0f} s)")
    return manifest


__all__ = ["Run", "RunResult", "paper_runs", "run_experiments", "make_figures", "metrics_markdown",
           "metrics_csv", "paper", "PAPER_Q1", "FIGURES"]


if __name__ == "__main__":  # pragma: no cover
    paper(Path(sys.argv[1] if len(sys.argv) > 1 else "cartpole_paper"))
