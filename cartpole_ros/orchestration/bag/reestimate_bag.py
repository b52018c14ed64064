"""Offline re-estimation of a bag (no rclpy): ``cartpole reestimate``.

Runs :func:`cartpole_ros.core.offline.reestimate` (the observer of a gains file, tested
to equal the in-loop observer) over a bag's measured x, theta
(``/cartpole/joint_states``) and the voltage that answered each sample
(``/cartpole/voltage_cmd``, matched by stamp, clamped to the rig's limit), with
no ROS timing.  The new estimates go to a CSV file or a new bag; the RMS error
against the recorded estimates and, where recorded, the true state is returned.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cartpole_ros.orchestration.bag.analysis import PARAMS_NAME, STATE_KEYS, node_parameter, rms_by_stamp
from cartpole_ros.orchestration.bag.format import STORAGE_SUFFIXES
from cartpole_ros.orchestration.bag.reader import open_bag
from cartpole_ros.orchestration.bag.series import (
    TOPIC_JOINT_STATES,
    TOPIC_STATE_ESTIMATE,
    TOPIC_TRUE_STATE,
    TOPIC_VOLTAGE_CMD,
    BagSeries,
    load_series,
)
from cartpole_ros.core.errors import CartpoleError

TOPIC_REESTIMATED = "/cartpole/state_estimate_reestimated"
REQUIRED = (TOPIC_JOINT_STATES, TOPIC_VOLTAGE_CMD)


@dataclass
class ReestimateResult:
    bag: Path
    params: Path
    stamp_ns: np.ndarray  # (n,) sample stamps, sorted
    log_ns: np.ndarray  # (n,) log time of each sample's joint_states message
    measured: np.ndarray  # (n, 2)
    voltage: np.ndarray  # (n,) volts applied after each sample (clamped)
    estimate: np.ndarray  # (n, 4) re-estimated x, theta, xdot, thetadot
    predicted_through: int
    answered: int  # samples a recorded command answered
    rms_vs_recorded: np.ndarray | None = None
    matched_recorded: int = 0
    rms_vs_true: np.ndarray | None = None
    matched_true: int = 0
    rms_recorded_vs_true: np.ndarray | None = None
    warnings: list[str] = field(default_factory=list)
    series: BagSeries | None = None


def _initial_estimate(params: Path) -> tuple[float, ...] | None:
    """The observer's ``initial_estimate``; None when unset (it started from the first measurement)."""
    value = node_parameter(params, "observer_node", "initial_estimate", None)
    if value is None:
        return None
    ok = isinstance(value, list) and len(value) == 4 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )
    if not ok:
        raise CartpoleError(f"{params}: parameter 'initial_estimate' must be a list of 4 finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def reestimate_bag(bagdir: Path | str, params: Path | str) -> ReestimateResult:
    """Re-run the observer of ``params`` over the bag (see module doc)."""
    from cartpole_ros.core.gains import load_gains
    from cartpole_ros.core.offline import reestimate

    bagdir, params = Path(bagdir), Path(params)
    gains = load_gains(params)  # validated: CartpoleError naming file and parameter
    x0 = _initial_estimate(params)
    with open_bag(bagdir) as bag:
        missing = [t for t in REQUIRED if t not in bag.info.topics]
        if missing:
            have = ", ".join(sorted(bag.info.topics)) or "none"
            raise CartpoleError(
                f"{bagdir}: no topic {', '.join(missing)} in this bag (it has: {have}); reestimate needs the "
                f"measurements ({TOPIC_JOINT_STATES}) and the applied voltage ({TOPIC_VOLTAGE_CMD})"
            )
    s = load_series(bagdir)
    js, vc = s.joint_states, s.voltage_cmd
    if js.t_stamp.size == 0:
        raise CartpoleError(f"{bagdir}: {TOPIC_JOINT_STATES} holds no messages")
    order = np.argsort(js.t_stamp, kind="stable")
    stamp = js.t_stamp[order]
    log = js.t_log[order]
    meas = np.column_stack((js.x[order], js.theta[order]))
    if not np.all(np.isfinite(meas)):
        raise CartpoleError(f"{bagdir}: {TOPIC_JOINT_STATES} holds non-finite positions")
    origin = int(stamp[0])
    rel = lambda ns: (np.asarray(ns, dtype=np.int64) - origin).astype(np.float64) / 1e9  # noqa: E731

    warnings: list[str] = []
    if stamp.size >= 2:
        period = float(np.median(np.diff(stamp))) / 1e9
        if period > 0 and abs(period * gains["rate_hz"] - 1.0) > 0.05:
            warnings.append(
                f"the bag's samples are {1 / period:.1f} Hz but {params} is designed for "
                f"{gains['rate_hz']:g} Hz: the re-estimate is not meaningful"
            )
    out = reestimate(
        rel(stamp), meas, rel(vc.t_stamp), vc.v, gains["Ad"], gains["Bd"], gains["L"],
        gains["voltage_limit"], gains["rate_hz"], initial_estimate=x0,
    )
    answered = int(np.isin(stamp, vc.t_stamp).sum())
    if answered == 0:
        warnings.append(f"no {TOPIC_VOLTAGE_CMD} stamp equals a {TOPIC_JOINT_STATES} stamp: the voltage was taken as 0")
    res = ReestimateResult(
        bag=bagdir, params=params, stamp_ns=stamp, log_ns=log, measured=meas, voltage=out.voltage,
        estimate=out.estimate, predicted_through=out.predicted_through, answered=answered,
        warnings=warnings, series=s,
    )
    est, true = s.state_estimate, s.true_state
    if est.t_stamp.size:
        rms, n = rms_by_stamp(stamp, out.estimate, est.t_stamp, est.states)
        res.rms_vs_recorded, res.matched_recorded = (rms if n else None), n
    if true.t_stamp.size:
        rms, n = rms_by_stamp(stamp, out.estimate, true.t_stamp, true.states)
        res.rms_vs_true, res.matched_true = (rms if n else None), n
        if est.t_stamp.size:
            rms, n = rms_by_stamp(est.t_stamp, est.states, true.t_stamp, true.states)
            res.rms_recorded_vs_true = rms if n else None
    return res


# --------------------------------------------------------------------------- outputs

def check_output(out: Path) -> None:
    """Refuse an existing OUT (file or directory) or a missing parent directory."""
    if out.exists() or out.is_symlink():
        raise CartpoleError(f"{out}: exists already; not overwriting it")
    if not out.parent.is_dir():
        raise CartpoleError(f"{out}: parent directory {out.parent} does not exist")


def _aligned(stamp: np.ndarray, other_stamp: np.ndarray, other: np.ndarray) -> np.ndarray:
    """``other`` rows at ``stamp`` (NaN where no equal stamp)."""
    out = np.full((stamp.size, other.shape[1]), np.nan)
    if other_stamp.size:
        _, ia, ib = np.intersect1d(stamp, other_stamp, return_indices=True)
        out[ia] = other[ib]
    return out


CSV_ESTIMATE = ("x_hat_m", "theta_hat_rad", "xdot_hat_m_s", "thetadot_hat_rad_s")


def csv_columns(res: ReestimateResult) -> list[str]:
    cols = ["stamp_ns", "t_s", "x_meas_m", "theta_meas_rad", "voltage_v", *CSV_ESTIMATE]
    s = res.series
    if s is not None and TOPIC_STATE_ESTIMATE in s.present:
        cols += [f"recorded_{c}" for c in CSV_ESTIMATE]
    if s is not None and TOPIC_TRUE_STATE in s.present:
        cols += [f"true_{k}" for k in STATE_KEYS]
    return cols


def write_csv(res: ReestimateResult, out: Path) -> list[str]:
    """One row per sample; empty cells where a recorded topic has no equal stamp."""
    check_output(out)
    cols = csv_columns(res)
    s = res.series
    parts = [
        ((res.stamp_ns - res.stamp_ns[0]).astype(np.float64) / 1e9)[:, None],
        res.measured, res.voltage[:, None], res.estimate,
    ]
    if s is not None and TOPIC_STATE_ESTIMATE in s.present:
        parts.append(_aligned(res.stamp_ns, s.state_estimate.t_stamp, s.state_estimate.states))
    if s is not None and TOPIC_TRUE_STATE in s.present:
        parts.append(_aligned(res.stamp_ns, s.true_state.t_stamp, s.true_state.states))
    try:
        with out.open("x", newline="") as fh:  # "x": never overwrite, even in a race
            w = csv.writer(fh)
            w.writerow(cols)
            for i in range(res.stamp_ns.size):
                row: list[Any] = [int(res.stamp_ns[i])]
                for p in parts:
                    row.extend("" if not math.isfinite(v) else repr(float(v)) for v in p[i])
                w.writerow(row)
    except FileExistsError:
        raise CartpoleError(f"{out}: exists already; not overwriting it") from None
    except OSError as exc:
        raise CartpoleError(f"{out}: cannot write: {exc.strerror or exc}") from None
    return cols


def write_bag(res: ReestimateResult, out: Path) -> dict[str, int]:
    """A new bag: every message of the source bag plus TOPIC_REESTIMATED.

    Each re-estimate is logged at the log time of its joint_states message and
    stamped with the sample time, as the observer's own estimate is.  The storage
    is the source bag's; the source's ``params.yaml`` (the recorded run's
    parameters) is copied beside the new bag.
    """
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    from cartpole_ros.orchestration.bag.format import jazzy_typestore
    from cartpole_ros.orchestration.bag.writer import open_writer

    check_output(out)
    store = jazzy_typestore()
    JointState = store.types["sensor_msgs/msg/JointState"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    jtype = JointState.__msgtype__
    counts: dict[str, int] = {}
    with open_bag(res.bag) as src:
        storage = src.info.storage if src.info.storage in STORAGE_SUFFIXES else "mcap"
        writer = open_writer(out, storage, f"reestimate {res.bag} --params {res.params}")
        try:
            writer.set_custom_data("cartpole.reestimated_from", str(res.bag))
            writer.set_custom_data("cartpole.reestimated_params", str(res.params))
            conns = {}
            for name, t in src.info.topics.items():
                if name in src.topics:
                    conns[name] = writer.add_connection(
                        name, t.msgtype, typestore=store, offered_qos_profiles=list(t.offered_qos))
            qos = list(src.info.topics[TOPIC_STATE_ESTIMATE].offered_qos) if TOPIC_STATE_ESTIMATE in src.info.topics else []
            if not qos:
                inf = QosTime(9223372036, 854775807)
                qos = [Qos(QosHistory.UNKNOWN, 0, QosReliability.RELIABLE, QosDurability.VOLATILE,
                           inf, inf, QosLiveliness.AUTOMATIC, inf, False)]
            new = writer.add_connection(TOPIC_REESTIMATED, jtype, typestore=store, offered_qos_profiles=qos)
            # the re-estimates in log-time order, merged into the source stream
            order = np.argsort(res.log_ns, kind="stable")
            pending = [int(i) for i in order]
            k = 0
            empty = np.array([], dtype=np.float64)

            def emit(i: int) -> None:
                st = int(res.stamp_ns[i])
                e = res.estimate[i]
                msg = JointState(
                    header=Header(stamp=Time(sec=st // 10**9, nanosec=st % 10**9), frame_id=""),
                    name=["cart", "pendulum"], position=np.array([e[0], e[1]]),
                    velocity=np.array([e[2], e[3]]), effort=empty,
                )
                writer.write(new, int(res.log_ns[i]), store.serialize_cdr(msg, jtype))
                counts[TOPIC_REESTIMATED] = counts.get(TOPIC_REESTIMATED, 0) + 1

            for raw in src.raw_messages():
                while k < len(pending) and res.log_ns[pending[k]] < raw.log_time_ns:
                    emit(pending[k])
                    k += 1
                writer.write(conns[raw.topic], raw.log_time_ns, raw.data)
                counts[raw.topic] = counts.get(raw.topic, 0) + 1
            while k < len(pending):
                emit(pending[k])
                k += 1
            writer.close()
            beside = res.bag / PARAMS_NAME
            if beside.is_file():  # the recorded run's parameters travel with its messages
                (out / PARAMS_NAME).write_bytes(beside.read_bytes())
        except BaseException:
            import shutil

            writer.abort()
            shutil.rmtree(out, ignore_errors=True)  # ours: open_writer refuses an existing path
            raise
    return counts


# --------------------------------------------------------------------------- text

def format_rms(res: ReestimateResult) -> str:
    head = f"  {'RMS error':<34} {'x [mm]':>10} {'theta [mrad]':>13} {'xdot [mm/s]':>12} {'thetadot [mrad/s]':>18}"
    lines = [head]

    def row(name: str, v: np.ndarray | None, n: int | None = None) -> None:
        label = name if n is None else f"{name} ({n})"
        if v is None:
            lines.append(f"  {label:<34} {'n/a':>10}")
            return
        lines.append(f"  {label:<34} {v[0] * 1e3:>10.4g} {v[1] * 1e3:>13.4g} {v[2] * 1e3:>12.4g} {v[3] * 1e3:>18.4g}")

    s = res.series
    if s is not None and TOPIC_STATE_ESTIMATE in s.present:
        row("new vs recorded estimate", res.rms_vs_recorded, res.matched_recorded)
    else:
        lines.append(f"  (no {TOPIC_STATE_ESTIMATE} in the bag: nothing to compare with)")
    if s is not None and TOPIC_TRUE_STATE in s.present:
        row("new vs true state", res.rms_vs_true, res.matched_true)
        if TOPIC_STATE_ESTIMATE in s.present:
            row("recorded estimate vs true state", res.rms_recorded_vs_true)
    return "\n".join(lines)


__all__ = ["TOPIC_REESTIMATED", "ReestimateResult", "reestimate_bag", "write_csv", "write_bag",
           "csv_columns", "check_output", "format_rms"]
