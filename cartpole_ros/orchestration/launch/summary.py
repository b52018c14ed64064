"""The run summary (final error, max |θ|, max |u|, loop latency) from the series the
graph client collected; plain numpy, no rclpy."""

from __future__ import annotations

import math
import re
from typing import Mapping, Sequence

_PLANT_LATENCY = re.compile(r"sample -> command latency: p50 ([\d.e+-]+) ms, p99 ([\d.e+-]+) ms, "
                            r"max ([\d.e+-]+) ms \(n (\d+)\)")
_PLANT_SAMPLES = re.compile(r"(?:real time|lockstep), (\d+) samples, ")


def plant_figures_from_line(text: str, figures: dict) -> None:
    """Take the plant's exit-summary figures from one of its log lines into ``figures``
    (``latency_ms``: median/p99/max/n; ``samples``), as plant_diagnostics.summary_lines words them."""
    m = _PLANT_LATENCY.search(text)
    if m:
        figures["latency_ms"] = {"median": float(m.group(1)), "p99": float(m.group(2)),
                                 "max": float(m.group(3)), "n": int(m.group(4))}
        return
    m = _PLANT_SAMPLES.search(text)
    if m:
        figures["samples"] = int(m.group(1))


def summarize(true: Sequence[tuple[float, float, float]], meas: Sequence[tuple[float, float, float]],
              cmd: Sequence[tuple[float, float, float]], t0: float | None, t0_source: str | None,
              reference: float, counts: Mapping[str, int], published: Sequence[tuple[float, float]],
              lockstep: bool) -> dict:
    """Final error, max |θ|, max |u|, loop latency median / p99 (ms), over t >= 0.

    true / meas : (stamp s, x m, θ rad); cmd : (stamp s, u V, receive time - stamp s)."""
    import numpy as np

    t0_ = t0 if t0 is not None else math.inf
    src_name = "true_state" if true else "joint_states"
    src = np.array(true or meas, dtype=float).reshape(-1, 3)
    src = src[src[:, 0] >= t0_ - 1e-9]
    cmd_ = np.array(cmd, dtype=float).reshape(-1, 3)
    cmd_ = cmd_[cmd_[:, 0] >= t0_ - 1e-9]
    out: dict = {"samples": dict(counts), "source": src_name, "time_zero": t0_source}
    if src.size:
        x, th = src[:, 1], src[:, 2]
        out["duration_s"] = float(src[-1, 0] - t0_)
        out["final_x_m"] = float(x[-1])
        out["reference_m"] = float(reference)
        out["final_error_m"] = float(abs(x[-1] - reference))
        out["max_abs_theta_rad"] = float(np.max(np.abs(th)))
    if cmd_.size:
        out["max_abs_u_v"] = float(np.max(np.abs(cmd_[:, 1])))
        if not lockstep:
            lat = cmd_[:, 2] * 1e3
            out["latency_ms"] = {
                "median": float(np.median(lat)),
                "p99": float(np.percentile(lat, 99)),
                "max": float(np.max(lat)),
                "n": int(lat.size),
            }
    out["reference_published"] = [{"t_s": round(t, 4), "value_m": v} for t, v in published]
    return out


def format_summary(s: Mapping) -> str:
    """The demo's few lines."""
    lines = []
    if "duration_s" in s:
        steps = ", ".join(f"{r['value_m']:g} m at t = {r['t_s']:.3f} s" for r in s.get("reference_published", []))
        lines.append(f"summary: {s['duration_s']:.1f} s of closed loop (t = 0: {s.get('time_zero')})"
                     + (f"; reference published: {steps}" if steps else ""))
    if "final_error_m" in s:
        lines.append(f"final x {s['final_x_m']:.4f} m, reference {s['reference_m']:g} m, "
                     f"final error {1e3 * s['final_error_m']:.1f} mm")
        lines.append(f"max |theta| {s['max_abs_theta_rad']:.4f} rad ({math.degrees(s['max_abs_theta_rad']):.2f} deg)")
    if "max_abs_u_v" in s:
        lines.append(f"max |u| {s['max_abs_u_v']:.2f} V")
    if "latency_ms" in s:
        lat = s["latency_ms"]
        where = ("at the plant: sample stamp -> command applied" if str(lat.get("source", "")).startswith("plant")
                 else "sample stamp -> command received")
        lines.append(f"loop latency ({where}) median {lat['median']:.3f} ms, "
                     f"p99 {lat['p99']:.3f} ms, max {lat['max']:.3f} ms over {lat['n']} commands")
    watcher = s.get("watcher_latency_ms")
    if watcher is not None and watcher != s.get("latency_ms"):  # the same figure when the plant gave none
        lines.append(f"  at the launcher's watcher (its own receive delay included): median {watcher['median']:.3f} ms, "
                     f"p99 {watcher['p99']:.3f} ms, max {watcher['max']:.3f} ms")
    seen = dict(s.get("samples", {}))
    lines.append("messages seen: " + ", ".join(f"{k} {v}" for k, v in seen.items() if v))
    return "\n".join(lines)
