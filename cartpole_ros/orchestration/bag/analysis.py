"""Step-response and loop analysis of a recorded bag (no rclpy): ``cartpole analyze``.

Built on :func:`cartpole_ros.orchestration.bag.series.load_series` and the pure-numpy
:mod:`cartpole_ros.orchestration.bag.metrics`.  Conventions (docs/bags.md, "Analyse a bag"):

* **Time base**: ``header.stamp`` (sample time) of the messages, seconds from the
  first ``/cartpole/joint_states`` stamp.  In lockstep mode the stamps are simulated
  time, so the metrics are in simulated seconds there too.
* **The step**: the last change of ``/cartpole/reference`` (the value before the first
  message is the controller's ``reference`` parameter); without one, the step from the
  initial cart position to the ``reference`` parameter at t = 0.  ``std_msgs/Float64``
  has no stamp: the reference's log time is mapped to the stamp of the first
  ``/cartpole/joint_states`` sample logged at or after it.  No step (a regulation run):
  the step metrics are ``null``.
* **The response**: cart position from ``/cartpole/true_state`` when recorded (the
  simulator), else the measured ``/cartpole/joint_states``.
* **Estimation error**: ``/cartpole/state_estimate`` minus ``/cartpole/true_state`` at
  equal stamps.
* **Loop latency**: ``/cartpole/voltage_cmd`` log time minus its stamp (the stamp of
  the sample it answers).  Not applicable in lockstep mode (``/clock`` in the bag, or
  stamps that are not wall-clock time): stamps are simulated time, log times wall time.
* **Rates and gaps**: per topic from the log times.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cartpole_ros.orchestration.bag import metrics
from cartpole_ros.orchestration.bag.reader import open_bag
from cartpole_ros.orchestration.bag.series import (
    TOPIC_JOINT_STATES,
    TOPIC_REFERENCE,
    TOPIC_TRUE_STATE,
    TOPIC_VOLTAGE_CMD,
    BagSeries,
    load_series,
)
from cartpole_ros.core.errors import CartpoleError

TOPIC_CLOCK = "/clock"
PARAMS_NAME = "params.yaml"  # the parameter file the launcher/recorder leaves beside a bag
STATE_KEYS = ("x_m", "theta_rad", "xdot_m_s", "thetadot_rad_s")
# Initial-reference steps smaller than this (m) are taken as "no step" (a regulation run).
MIN_STEP_M = 1e-3
# |log time - stamp| above this means the stamps are not wall-clock time (lockstep).
WALL_CLOCK_TOLERANCE_S = 3600.0


# --------------------------------------------------------------------------- params

def find_params(bagdir: Path | str, explicit: Path | str | None) -> tuple[Path, str | None]:
    """The parameter file of a bag and a notice (or None).

    ``--params FILE`` when given; else ``DIR/params.yaml`` (written beside the bag by
    the launcher when it records); else the shipped ``config/gains.yaml``, with a
    notice saying so.
    """
    if explicit is not None:
        path = Path(explicit)
        if not path.is_file():
            raise CartpoleError(f"{path}: parameter file not found")
        return path, None
    beside = Path(bagdir) / PARAMS_NAME
    if beside.is_file():
        return beside, None
    from cartpole_ros.core.paths import config_path

    shipped = config_path("gains.yaml")
    return shipped, (
        f"no {PARAMS_NAME} beside the bag and no --params: using the shipped {shipped} "
        "(the recorded run may have used other gains)"
    )


def _load_yaml_params(path: Path) -> dict[str, Any]:
    from cartpole_ros.core.paths import read_yaml

    doc = read_yaml(path, "parameter file", CartpoleError)
    if not isinstance(doc, dict):
        raise CartpoleError(f"{path}: not a ROS 2 parameter file (expected a mapping of node names)")
    return doc


def node_parameter(path: Path, node: str, key: str, default: Any) -> Any:
    """``node: ros__parameters: key`` of a parameter file (or the ``/**`` section), else default."""
    doc = _load_yaml_params(path)
    for section in (node, f"/{node}", "/**"):
        block = doc.get(section)
        if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
            params = block["ros__parameters"]
            if key in params:
                return params[key]
    return default


def initial_reference(path: Path) -> float:
    value = node_parameter(path, "controller_node", "reference", 0.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CartpoleError(f"{path}: parameter 'reference' must be a finite number, got {value!r}")
    return float(value)


def reference_schedule(path: Path) -> list[tuple[float, float]]:
    """The controller's ``reference_schedule`` [(t s, r m), ...] (t from the first sample), or []."""
    value = node_parameter(path, "controller_node", "reference_schedule", None)
    if value is None:
        return []
    ok = isinstance(value, list) and len(value) % 2 == 0 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    if not ok:
        raise CartpoleError(f"{path}: parameter 'reference_schedule' must be pairs [t0, r0, t1, r1, ...], got {value!r}")
    return [(float(t), float(r)) for t, r in zip(value[0::2], value[1::2])]


def voltage_limit(path: Path) -> float | None:
    rig = node_parameter(path, "/**", "rig", None)
    if isinstance(rig, dict):
        v = rig.get("voltage_limit")
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
            return float(v)
    return None


# --------------------------------------------------------------------------- helpers

def finite_or_none(value: float | None) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def jsonable(obj: Any) -> Any:
    """NaN/inf -> None, numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return finite_or_none(float(obj))
    return obj


def log_to_stamp(series: BagSeries, log_ns: np.ndarray) -> np.ndarray:
    """Map log times to the stamp time base: the stamp of the first joint_states sample
    logged at or after each log time (past the last sample: last stamp + the log-time
    difference)."""
    js = series.joint_states
    log_ns = np.asarray(log_ns, dtype=np.int64)
    if js.t_log.size == 0:
        return log_ns.copy()
    order = np.argsort(js.t_log, kind="stable")
    tl, ts = js.t_log[order], js.t_stamp[order]
    idx = np.searchsorted(tl, log_ns, side="left")
    out = np.empty_like(log_ns)
    inside = idx < tl.size
    out[inside] = ts[idx[inside]]
    out[~inside] = ts[-1] + (log_ns[~inside] - tl[-1])
    return out


def match_by_stamp(a_stamp: np.ndarray, b_stamp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of equal stamps (the first of any duplicates)."""
    _, ia, ib = np.intersect1d(a_stamp, b_stamp, assume_unique=False, return_indices=True)
    return ia, ib


def rms_by_stamp(
    a_stamp: np.ndarray, a: np.ndarray, b_stamp: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, int]:
    """Per-column RMS of a - b over the samples with equal stamps, and their number."""
    ia, ib = match_by_stamp(a_stamp, b_stamp)
    if ia.size == 0:
        return np.full(a.shape[1], np.nan), 0
    d = a[ia] - b[ib]
    return np.sqrt(np.mean(d**2, axis=0)), int(ia.size)


def state_dict(values: np.ndarray) -> dict[str, float | None]:
    return {k: finite_or_none(v) for k, v in zip(STATE_KEYS, values)}


# --------------------------------------------------------------------------- step

@dataclass(frozen=True)
class Step:
    t_ns: int  # stamp time base
    before: float  # m
    after: float  # m
    source: str  # "/cartpole/reference" or "reference parameter"


def detect_step(series: BagSeries, r0: float, response_t_ns: np.ndarray, response_x: np.ndarray,
                schedule=()) -> Step | None:
    """The last reference change (see module doc), or None for a run without a step.
    ``schedule``: the controller's reference_schedule (lockstep steps), used when no
    /cartpole/reference message changed the reference."""
    ref = series.reference
    changed = ref.value.size and np.any(np.diff(np.concatenate(([r0], ref.value))) != 0.0)
    if schedule and not changed and response_t_ns.size:
        values = [r0, *(r for _, r in schedule)]
        last = max((i for i in range(1, len(values)) if values[i] != values[i - 1]), default=None)
        if last is not None:
            t_ns = int(response_t_ns[0]) + int(round(schedule[last - 1][0] * 1e9))
            return Step(t_ns, float(values[last - 1]), float(values[last]), "reference_schedule parameter")
    if ref.value.size:
        values = np.concatenate(([r0], ref.value))
        changes = np.flatnonzero(np.diff(values) != 0.0)
        if changes.size:
            k = int(changes[-1])  # ref message k changed the reference
            t_ns = int(log_to_stamp(series, ref.t_log[k : k + 1])[0])
            return Step(t_ns, float(values[k]), float(values[k + 1]), TOPIC_REFERENCE)
    if response_x.size and abs(r0 - float(response_x[0])) >= MIN_STEP_M:
        return Step(int(response_t_ns[0]), float(response_x[0]), r0, "reference parameter")
    return None


# --------------------------------------------------------------------------- the analysis

def _lockstep(series: BagSeries, topics: dict[str, Any]) -> tuple[bool, str]:
    if TOPIC_CLOCK in topics:
        return True, "lockstep run (/clock recorded): stamps are simulated time, log times wall time"
    vc = series.voltage_cmd
    if vc.t_log.size:
        d = np.abs((vc.t_log - vc.t_stamp).astype(np.float64)) / 1e9
        if float(np.median(d)) > WALL_CLOCK_TOLERANCE_S:
            return True, "stamps are not wall-clock time (simulated time?): log time - stamp is meaningless"
    return False, ""


def _topic_stats(bagdir: Path) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """Per-topic count, rate, gaps from log times (one raw pass, no deserialisation)."""
    with open_bag(bagdir) as bag:
        info = bag.info
        logs: dict[str, list[int]] = {t: [] for t in bag.topics}
        for raw in bag.raw_messages():
            logs[raw.topic].append(raw.log_time_ns)
    out: dict[str, dict[str, Any]] = {}
    for topic in sorted(logs):
        t = np.asarray(logs[topic], dtype=np.int64)
        entry: dict[str, Any] = {"type": info.topics[topic].msgtype, "count": int(t.size)}
        if t.size >= 2:
            st = metrics.rate(metrics.ns(np.sort(t), int(t.min())))
            entry.update(
                rate_hz=st.rate_hz, median_period_s=st.median_period, max_gap_s=st.max_gap, gaps=st.gaps
            )
        else:
            entry.update(rate_hz=None, median_period_s=None, max_gap_s=None, gaps=0)
        out[topic] = entry
    meta = {
        "storage": info.storage,
        "duration_s": info.duration_ns / 1e9,
        "message_count": info.message_count,
    }
    return out, meta


def analyze_bag(
    bagdir: Path | str, params: Path | str | None = None, notify=None, series: BagSeries | None = None
) -> dict[str, Any]:
    """The analysis of a bag as a JSON-ready dict (NaN already turned into None).

    ``notify(text)`` receives notices (the parameter-file fallback); default: stderr.
    ``series``: the bag's :func:`load_series`, when the caller has it already.
    """
    bagdir = Path(bagdir)
    notify = notify or (lambda text: print(f"cartpole analyze: {text}", file=sys.stderr))
    topics, meta = _topic_stats(bagdir)
    if TOPIC_JOINT_STATES not in topics:
        have = ", ".join(sorted(topics)) or "none"
        raise CartpoleError(f"{bagdir}: no topic {TOPIC_JOINT_STATES} in this bag (it has: {have}); "
                            "analyze needs the measurements")
    if series is None:
        series = load_series(bagdir)
    js = series.joint_states
    if js.t_stamp.size < 2:
        raise CartpoleError(f"{bagdir}: {TOPIC_JOINT_STATES} has {js.t_stamp.size} message(s); need at least two")
    params_path, notice = find_params(bagdir, params)
    if notice:
        notify(notice)
    r0 = initial_reference(params_path)
    origin = int(js.t_stamp.min())

    # the response: true cart position (simulator) or the measured one
    if TOPIC_TRUE_STATE in series.present and series.true_state.t_stamp.size >= 2:
        resp_src, t_resp, x_resp, th_resp = (
            TOPIC_TRUE_STATE, series.true_state.t_stamp, series.true_state.x, series.true_state.theta)
    else:
        resp_src, t_resp, x_resp, th_resp = TOPIC_JOINT_STATES, js.t_stamp, js.x, js.theta
    order = np.argsort(t_resp, kind="stable")
    t_resp, x_resp, th_resp = t_resp[order], x_resp[order], th_resp[order]
    keep = np.concatenate(([True], np.diff(t_resp) > 0))  # drop duplicate stamps
    t_resp, x_resp, th_resp = t_resp[keep], x_resp[keep], th_resp[keep]

    report: dict[str, Any] = {
        "bag": str(bagdir),
        "storage": meta["storage"],
        "duration_s": meta["duration_s"],
        "message_count": meta["message_count"],
        "params": str(params_path),
        "response_topic": resp_src,
        "time_base": "header.stamp, s from the first /cartpole/joint_states sample",
    }

    step = detect_step(series, r0, t_resp, x_resp, reference_schedule(params_path))
    step_keys = dict.fromkeys(
        ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_m", "peak_time_s", "final_value_m",
         "initial_value_m")
    )
    if step is None:
        report["step"] = None
        report["step_note"] = f"no reference step in this run (reference {r0:g} m throughout): step metrics not applicable"
    else:
        report["step"] = {
            "t_s": (step.t_ns - origin) / 1e9,
            "from_m": step.before,
            "to_m": step.after,
            "source": step.source,
        }
        try:
            sm = metrics.step_metrics(
                metrics.ns(t_resp, origin), x_resp, t_step=(step.t_ns - origin) / 1e9, target=step.after
            )
        except CartpoleError as exc:
            report["step_note"] = f"step metrics not computed: {exc}"
        else:
            step_keys.update(
                rise_time_s=sm.rise_time,
                settling_time_s=sm.settling_time,
                overshoot_pct=sm.overshoot_pct,
                steady_state_error_m=sm.steady_state_error,
                peak_time_s=sm.peak_time,
                final_value_m=sm.y_final,
                initial_value_m=sm.y0,
            )
            tail = t_resp >= step.t_ns
            y_after = x_resp[tail]
            n_tail = max(2, int(round(0.05 * y_after.size)))
            drift = abs(float(y_after[-1]) - float(y_after[-n_tail]))
            if not math.isfinite(sm.settling_time):
                report["step_note"] = "the response does not settle into the 2 % band before the record ends"
            elif drift > 0.02 * abs(sm.y_final - sm.y0):
                report["step_note"] = (
                    f"the response still moves at the end of the record ({drift * 1e3:.3g} mm over the "
                    "last 5 %): the final value, and the metrics relative to it, are unreliable")
    report.update(step_keys)

    report["max_abs_theta_rad"] = metrics.max_abs(th_resp)
    report["max_abs_voltage_v"] = metrics.max_abs(series.voltage_cmd.v) if series.voltage_cmd.v.size else None

    # estimation error against the true state, matched by stamp
    est, true = series.state_estimate, series.true_state
    if est.t_stamp.size and true.t_stamp.size:
        rms, n = rms_by_stamp(est.t_stamp, est.states, true.t_stamp, true.states)
        report["estimation_rms"] = {**state_dict(rms), "matched": n} if n else None
        if not n:
            report["estimation_note"] = "no state_estimate stamp equals a true_state stamp"
    else:
        report["estimation_rms"] = None
        report["estimation_note"] = (
            "no /cartpole/true_state in the bag (real rig?)" if not true.t_stamp.size
            else "no /cartpole/state_estimate in the bag")

    # loop latency
    lockstep, why = _lockstep(series, topics)
    report["mode"] = "lockstep" if lockstep else "real-time"
    vc = series.voltage_cmd
    lat: dict[str, Any] = {"p50": None, "p99": None, "max": None, "min": None, "mean": None, "count": 0}
    if lockstep:
        lat.update(applicable=False, note=why)
    elif vc.t_log.size == 0:
        lat.update(applicable=False, note=f"no {TOPIC_VOLTAGE_CMD} in the bag")
    else:
        st = metrics.latency(vc.t_stamp, vc.t_log)
        lat.update(p50=st.median * 1e3, p99=st.p99 * 1e3, max=st.max * 1e3, min=st.min * 1e3,
                   mean=st.mean * 1e3, count=st.count, applicable=True,
                   note=f"{TOPIC_VOLTAGE_CMD} log (receive) time - header.stamp of the sample it answers")
    report["latency_ms"] = lat

    # stamp gaps of the measurements (lost samples), besides the log-time rates
    if js.t_stamp.size >= 2:
        st = metrics.rate(metrics.ns(np.unique(js.t_stamp), origin))
        topics[TOPIC_JOINT_STATES].update(
            stamp_rate_hz=st.rate_hz, stamp_max_gap_s=st.max_gap, stamp_gaps=st.gaps)
    report["topics"] = topics
    return jsonable(report)


# --------------------------------------------------------------------------- text

def _fmt(value: Any, scale: float = 1.0, unit: str = "", digits: int = 4) -> str:
    if value is None:
        return "n/a"
    return f"{value * scale:.{digits}g} {unit}".rstrip()


def format_report(r: dict[str, Any]) -> str:
    lines = [
        f"bag        {r['bag']}  ({r['storage']}, {r['duration_s']:.3f} s, {r['message_count']} messages, {r['mode']})",
        f"params     {r['params']}",
    ]
    step = r.get("step")
    if step:
        lines.append(
            f"step       {step['from_m']:g} -> {step['to_m']:g} m at t = {step['t_s']:.4f} s "
            f"(from {step['source']}); response: {r['response_topic']}"
        )
    if r.get("step_note"):
        lines.append(f"note       {r['step_note']}")
    rows = [
        ("rise time (10-90 %)", _fmt(r["rise_time_s"], unit="s")),
        ("settling time (2 %)", _fmt(r["settling_time_s"], unit="s")),
        ("overshoot", _fmt(r["overshoot_pct"], unit="%")),
        ("steady-state error", _fmt(r["steady_state_error_m"], 1e3, "mm")),
        ("final value", _fmt(r["final_value_m"], unit="m")),
        ("max |theta|", _fmt(r["max_abs_theta_rad"], unit="rad")),
        ("max |u|", _fmt(r["max_abs_voltage_v"], unit="V")),
    ]
    lines.append("")
    lines += [f"  {name:<22} {value}" for name, value in rows]
    lines.append("")
    rms = r.get("estimation_rms")
    if rms:
        lines.append(f"estimation RMS vs true state ({rms['matched']} samples matched by stamp):")
        lines.append(
            f"  x {_fmt(rms['x_m'], 1e3, 'mm')}, theta {_fmt(rms['theta_rad'], 1e3, 'mrad')}, "
            f"xdot {_fmt(rms['xdot_m_s'], 1e3, 'mm/s')}, thetadot {_fmt(rms['thetadot_rad_s'], 1e3, 'mrad/s')}"
        )
    else:
        lines.append(f"estimation RMS: n/a ({r.get('estimation_note', '')})")
    lat = r["latency_ms"]
    if lat.get("applicable"):
        lines.append(
            f"loop latency ({lat['count']} commands): p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, "
            f"max {lat['max']:.3f} ms"
        )
    else:
        lines.append(f"loop latency: n/a ({lat.get('note', '')})")
    lines.append("")
    lines.append(f"  {'topic':<40} {'count':>7} {'rate [Hz]':>10} {'max gap [s]':>12} {'gaps':>5}")
    for name, t in r["topics"].items():
        rate = "n/a" if t.get("rate_hz") is None else f"{t['rate_hz']:.2f}"
        gap = "n/a" if t.get("max_gap_s") is None else f"{t['max_gap_s']:.4f}"
        lines.append(f"  {name:<40} {t['count']:>7} {rate:>10} {gap:>12} {t.get('gaps', 0):>5}")
    js = r["topics"].get(TOPIC_JOINT_STATES, {})
    if "stamp_max_gap_s" in js:
        lines.append(
            f"  ({TOPIC_JOINT_STATES} stamps: {js['stamp_rate_hz']:.2f} Hz, largest stamp gap "
            f"{js['stamp_max_gap_s']:.4f} s, {js['stamp_gaps']} gap(s))"
        )
    return "\n".join(lines)


def dumps(report: dict[str, Any]) -> str:
    return json.dumps(report, indent=2, allow_nan=False)


__all__ = [
    "analyze_bag", "format_report", "dumps", "find_params", "detect_step", "log_to_stamp",
    "rms_by_stamp", "match_by_stamp", "initial_reference", "reference_schedule", "voltage_limit", "jsonable", "Step",
]
