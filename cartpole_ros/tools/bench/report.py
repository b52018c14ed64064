"""``cartpole bench --report FILE``: every target of issue 13 measured in one command, written as markdown.

For each condition -- no added load (quiet only when nobody else uses the machine: the load average
at its start is in the report), then with ``load`` CPU-bound processes beside it
(:mod:`cartpole_ros.tools.bench.load`) -- one after the other:

* at 500 Hz and at 1 kHz: the floor (three bare rclpy processes, the graph's scheduling), then
  the real three-process graph in real time, each over ``seconds``;
* lockstep, three processes at 200 Hz and 500 Hz, and composed in one process at 200 Hz, beside
  the lockstep floor: the floor's three bare processes with no timer, each sample sent the moment
  the last command is back, over 10 s; its cycles per second / rate is the real-time factor the
  bare rclpy ring reaches at that rate (the floor of the three-process lockstep rows);
* without added load only: the per-stage profile of a three-process lockstep run at 200 Hz with the levers
  off ("before": the plant's /clock after the sample, as before issue 13) and on ("after").

Then one table: target, condition, figure, floor (when there is one), ratio, met or not; the
profile table; the raw figures as JSON in a collapsed block.  Met/not is decided here from
the figures, never edited by hand; a target without a figure (a run that failed) is "no figure".
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

# Targets of issue 13.
T500_MISSED_PCT = 0.1
T500_P99_RATIO = 1.2
T500_NODE_CPU_PCT = 10.0
T1K_MISSED_PCT = 0.5
T1K_P99_MS = 0.5
T1K_THETA_HELD_RAD = 0.2  # "held": |theta| stays below this over the window (the trip angle is larger)
T_LOCKSTEP_200 = 10.0
T_LOCKSTEP_500 = 5.0
T_COMPOSED_200 = 30.0
T_JITTER_P99_US = 50.0
LOCKSTEP_FLOOR_S = 10.0  # wall seconds of the lockstep floor's window
NODES = ("plant", "observer", "controller")


@dataclass
class ReportOptions:
    output: Path
    seconds: float = 60.0
    load: int = 2
    lockstep_seconds: float = 10.0
    rates: tuple[float, ...] = (500.0, 1000.0)
    executor: str = "events"
    cpu_affinity: str | None = None
    domain_id: int = 64
    warmup_s: float = 2.0
    command: str = ""
    log: object = None  # callable(str) for progress lines
    figures: dict = field(default_factory=dict)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def measure_condition(opts: ReportOptions, load: int, with_profile: bool) -> dict:
    from cartpole_ros.tools.bench.floor import run_floor
    from cartpole_ros.tools.bench.graph import run_graph
    from cartpole_ros.tools.bench.load import CpuLoad
    from cartpole_ros.tools.bench.lockstep import run_lockstep

    from cartpole_ros.tools.bench.floor import FloorError
    from cartpole_ros.tools.bench.graph import GraphError

    say = opts.log or (lambda _t: None)
    out: dict = {"load": load, "load_average_start": list(os.getloadavg()), "errors": []}

    def attempt(what: str, fn):
        """One measurement; a failed one is said, kept in ``errors`` and left without figures."""
        try:
            return fn()
        except (FloorError, GraphError, ValueError) as exc:
            say(f"[load {load}] {what} failed: {exc}")
            out["errors"].append(f"{what}: {exc}")
            return None
    with CpuLoad(load), _tmpdir() as work:
        for rate in opts.rates:
            key = f"{rate:g}hz"
            say(f"[load {load}] floor at {rate:g} Hz, {opts.seconds:g} s")
            floor = attempt(f"floor {rate:g} Hz", lambda: run_floor(
                rate, opts.seconds, executor=opts.executor, cpu_affinity=opts.cpu_affinity,
                domain_id=opts.domain_id, warmup_s=opts.warmup_s))
            say(f"[load {load}] graph at {rate:g} Hz, {opts.seconds:g} s")
            graph = attempt(f"graph {rate:g} Hz", lambda: run_graph(
                rate, opts.seconds, executor=opts.executor, cpu_affinity=opts.cpu_affinity,
                domain_id=opts.domain_id, warmup_s=opts.warmup_s, workdir=work))
            floor = floor or _NO_FLOOR
            graph = graph or _NO_GRAPH
            out[key] = {
                "floor_p99_ms": floor["floor_p99_ms"], "floor_p50_ms": floor["floor_p50_ms"],
                "floor_missed_period_pct": floor["floor_missed_period_pct"], "floor_cpu_pct": floor["floor_cpu_pct"],
                "floor_scheduling": floor.get("floor_scheduling"),
                "graph_p99_ms": graph["graph_p99_ms"], "graph_p50_ms": graph["graph_p50_ms"],
                "graph_max_ms": graph["graph_max_ms"], "missed_period_pct": graph["missed_period_pct"],
                "graph_lost": graph["graph_lost"], "graph_overruns": graph["graph_overruns"],
                "graph_skipped": graph["graph_skipped"], "graph_samples": graph["graph_samples"],
                "cpu_pct": graph["cpu_pct"], "max_abs_theta_rad": graph["graph_max_abs_theta_rad"],
                "period_jitter_p99_us": 1e3 * graph["graph_period_jitter_p99_ms"],
                "period_jitter_p50_us": 1e3 * graph["graph_period_jitter_p50_ms"],
                "background_cpu_pct": graph["background_cpu_pct"],
            }
        say(f"[load {load}] lockstep floor, 10 s")
        lsf = attempt("lockstep floor", lambda: run_floor(
            500.0, LOCKSTEP_FLOOR_S, executor=opts.executor, cpu_affinity=opts.cpu_affinity,
            domain_id=opts.domain_id, warmup_s=opts.warmup_s, lockstep=True))
        out["lockstep_floor"] = lsf or {"floor_lockstep_cycles_per_s": math.nan}
        for composed, rate in ((False, 200.0), (False, 500.0), (True, 200.0)):
            name = f"lockstep{'_composed' if composed else ''}_{rate:g}hz"
            say(f"[load {load}] {name}, {opts.lockstep_seconds:g} simulated s")
            ls = attempt(name, lambda: run_lockstep(
                rate, opts.lockstep_seconds, composed=composed, executor=opts.executor,
                cpu_affinity=opts.cpu_affinity, domain_id=opts.domain_id, workdir=work))
            if ls is None:
                out[name] = {"rtf": math.nan}
                continue
            out[name] = {"rtf": ls["rtf"], "cycle_us_p50": ls["cycle_us_p50"], "timeouts": ls["lockstep_timeouts"],
                         "cpu_pct": ls["cpu_pct"], "background_cpu_pct": ls["background_cpu_pct"]}
        if with_profile:
            for label, plant_params in (("before", {"lockstep_clock_first": False}), ("after", None)):
                say(f"[load {load}] profile ({label}), lockstep 200 Hz")
                ls = attempt(f"profile {label}", lambda: run_lockstep(
                    200.0, opts.lockstep_seconds, executor=opts.executor, cpu_affinity=opts.cpu_affinity,
                    domain_id=opts.domain_id, workdir=work, profile=True, plant_params=plant_params))
                out[f"profile_{label}"] = ls.get("profile") if ls else None
                out[f"profile_{label}_rtf"] = ls["rtf"] if ls else math.nan
    out["load_average_end"] = list(os.getloadavg())
    return out


_NAN = math.nan
_NO_FLOOR = {"floor_p99_ms": _NAN, "floor_p50_ms": _NAN, "floor_missed_period_pct": _NAN, "floor_cpu_pct": {}}
_NO_GRAPH = {"graph_p99_ms": _NAN, "graph_p50_ms": _NAN, "graph_max_ms": _NAN, "missed_period_pct": _NAN,
             "graph_lost": None, "graph_overruns": None, "graph_skipped": None, "graph_samples": 0, "cpu_pct": {},
             "graph_max_abs_theta_rad": _NAN, "graph_period_jitter_p99_ms": _NAN, "graph_period_jitter_p50_ms": _NAN,
             "background_cpu_pct": _NAN}


class _tmpdir:
    def __enter__(self) -> str:
        import tempfile

        self._d = tempfile.TemporaryDirectory(prefix="cartpole_bench_report_")
        return self._d.name

    def __exit__(self, *exc) -> None:
        self._d.cleanup()


# --------------------------------------------------------------------------- the table
def _row(target: str, cond: str, figure, floor, ratio, met, unit: str = "", fmt: str = ".3f") -> dict:
    return {"target": target, "condition": cond, "figure": figure, "floor": floor, "ratio": ratio, "met": met,
            "unit": unit, "fmt": fmt}


def target_rows(cond: str, c: dict) -> list[dict]:
    rows = []
    g5, g1 = c.get("500hz", {}), c.get("1000hz", {})

    def lt(v, bound):
        return (v < bound) if _finite(v) else None

    def ratio(a, b):
        return a / b if _finite(a) and _finite(b) and b > 0 else math.nan

    if g5:
        rows.append(_row("500 Hz: missed periods < 0.1 % over the window", cond, g5["missed_period_pct"],
                         g5["floor_missed_period_pct"], ratio(g5["missed_period_pct"], g5["floor_missed_period_pct"]),
                         lt(g5["missed_period_pct"], T500_MISSED_PCT), "%"))
        r = ratio(g5["graph_p99_ms"], g5["floor_p99_ms"])
        rows.append(_row("500 Hz: p99 sample→command ≤ 1.2 × floor p99", cond, g5["graph_p99_ms"], g5["floor_p99_ms"],
                         r, (r <= T500_P99_RATIO) if _finite(r) else None, "ms"))
        for node in NODES:
            v = g5["cpu_pct"].get(node, math.nan)
            rows.append(_row(f"500 Hz: {node} < 10 % of a core", cond, v, g5["floor_cpu_pct"].get(node, math.nan),
                             ratio(v, g5["floor_cpu_pct"].get(node, math.nan)), lt(v, T500_NODE_CPU_PCT), "%", ".1f"))
        rows.append(_row("500 Hz: plant period jitter p99 < 50 µs", cond, g5["period_jitter_p99_us"], None, None,
                         lt(g5["period_jitter_p99_us"], T_JITTER_P99_US), "µs", ".0f"))
    if g1:
        rows.append(_row("1 kHz: missed periods < 0.5 %", cond, g1["missed_period_pct"], g1["floor_missed_period_pct"],
                         ratio(g1["missed_period_pct"], g1["floor_missed_period_pct"]),
                         lt(g1["missed_period_pct"], T1K_MISSED_PCT), "%"))
        rows.append(_row("1 kHz: p99 sample→command < 0.5 ms", cond, g1["graph_p99_ms"], g1["floor_p99_ms"],
                         ratio(g1["graph_p99_ms"], g1["floor_p99_ms"]), lt(g1["graph_p99_ms"], T1K_P99_MS), "ms"))
        rows.append(_row(f"1 kHz: pendulum held (max \\|θ\\| < {T1K_THETA_HELD_RAD:g} rad, 1 kHz design)", cond,
                         g1["max_abs_theta_rad"], None, None, lt(g1["max_abs_theta_rad"], T1K_THETA_HELD_RAD), "rad",
                         ".4f"))
    cycles = c.get("lockstep_floor", {}).get("floor_lockstep_cycles_per_s", math.nan)
    for key, label, bound, rate in (
            ("lockstep_200hz", "lockstep, three processes, 200 Hz ≥ 10× real time", T_LOCKSTEP_200, 200.0),
            ("lockstep_500hz", "lockstep, three processes, 500 Hz ≥ 5× real time", T_LOCKSTEP_500, 500.0),
            ("lockstep_composed_200hz", "lockstep, composed in one process, 200 Hz ≥ 30×", T_COMPOSED_200, None)):
        if key in c:
            v = c[key]["rtf"]
            # the bare ring's real-time factor at this rate (no floor for the one-process container)
            fl = cycles / rate if rate and "lockstep_floor" in c else None
            rows.append(_row(label, cond, v, fl, ratio(v, fl) if fl is not None else None,
                             (v >= bound) if _finite(v) else None, "×", ".2f"))
    return rows


def _cell(v, fmt: str) -> str:
    if v is None:
        return "–"
    return format(v, fmt) if _finite(v) else "no figure"


def format_report(opts: ReportOptions, conditions: dict[str, dict], wall_s: float, machine: dict) -> str:
    from cartpole_ros.tools.bench.profile import format_table

    rows = []
    for cond, c in conditions.items():
        rows += target_rows(cond, c)
    lines = [
        "# Benchmarks",
        "",
        "Generated by one command (this whole file, nothing edited by hand):",
        "",
        f"    {opts.command}",
        "",
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {wall_s / 60:.1f} min wall. Machine: "
        f"{machine.get('cpu_model')}, {machine.get('cpu_count')} cores, Python {platform.python_version()}, "
        f"rclpy {machine.get('rclpy')}, {machine.get('rmw')}, executor {opts.executor}, "
        f"CPUs {opts.cpu_affinity or 'not pinned'}. Real-time figures over {opts.seconds:g} s windows; lockstep "
        f"{opts.lockstep_seconds:g} simulated s per run. Conditions: "
        + "; ".join(f"**{k}** (load average {c['load_average_start'][0]:.2f} at its start)"
                    for k, c in conditions.items()) + ".",
        "",
        "The floor is three bare rclpy processes relaying the graph's message types around the same ring "
        "(`cartpole_ros/tools/bench/floor.py`), at the graph's scheduling (SCHED_FIFO when permitted; its "
        "`floor_scheduling` is in the JSON below). The lockstep floor is the same three processes with no timer: "
        "each sample goes out the moment the last command is back; its cycles per second divided by the rate is "
        "the real-time factor the bare rclpy ring reaches (the floor of the three-process lockstep rows; the "
        "one-process container has none). That lockstep bags stay byte-identical "
        "run to run and equal to `simulate()` is checked by tests (test_rigs_graph.py, test_nodes_lockstep.py, "
        "test_montecarlo_graph.py), not here; that the 1 kHz graph holds the pendulum also by "
        "test_graph_1khz.py (judged from a recorded bag).",
        "",
        "## Targets (issue 13)",
        "",
        "| target | condition | figure | floor | ratio | met |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        met = {True: "**met**", False: "not met", None: "no figure"}[r["met"]]
        unit = f" {r['unit']}" if r["unit"] and _finite(r["figure"]) else ""
        floor = _cell(r["floor"], r["fmt"]) + (f" {r['unit']}" if r["floor"] is not None and _finite(r["floor"])
                                                 and r["unit"] else "")
        lines.append(f"| {r['target']} | {r['condition']} | {_cell(r['figure'], r['fmt'])}{unit} | {floor} | "
                     f"{_cell(r['ratio'], '.2f')} | {met} |")
    met = [f"{r['target']} ({r['condition']})" for r in rows if r["met"] is True]
    not_met = [f"{r['target']} ({r['condition']})" for r in rows if r["met"] is not True]
    lines += ["", f"**Met ({len(met)} of {len(rows)}):** " + ("; ".join(met) or "none") + ".", "",
              f"**Not met ({len(not_met)}):** " + ("; ".join(not_met) or "none") + ".", ""]
    errors = [f"{k}: {e}" for k, c in conditions.items() for e in c.get("errors", [])]
    if errors:
        lines += ["Measurements that failed (no figure): " + "; ".join(errors), ""]
    quiet = next(iter(conditions.values()))
    if quiet.get("profile_after"):
        lines += [
            "## Where a lockstep cycle goes (three processes, 200 Hz, µs per stage per sample)",
            "",
            "Measured inside the real nodes by `cartpole_ros/tools/bench/profile.py` (hand-over points noted with "
            "`perf_counter_ns`, one clock for all processes), first condition only. *Before*: the plant publishes "
            "/clock after the sample (`lockstep_clock_first:=false`, the order before issue 13); *after*: the "
            "defaults. Each stage on the path runs from one process's hand-over to the next one's callback "
            "(`deliver_*`: from the `publish` call to the receiver's callback), so none is negative; the `publish` "
            "calls themselves and `plant_rest` (the plant's other publishes while the observer works) are beside "
            "the path: a receiver may start before the publisher's call has returned. `cycle` is one sample to the "
            "next (its median is not the sum of the medians). "
            f"Real-time factor of these profiled runs: before {_cell(quiet.get('profile_before_rtf'), '.2f')}×, "
            f"after {_cell(quiet.get('profile_after_rtf'), '.2f')}×.",
            "",
            format_table(quiet.get("profile_before"), quiet["profile_after"]),
            "",
        ]
    lines += ["## All figures", "", "<details><summary>JSON of every condition</summary>", "", "```json",
              json.dumps(_clean(conditions), indent=1, sort_keys=True), "```", "", "</details>", ""]
    return "\n".join(lines)


def _clean(obj):
    if isinstance(obj, float):
        return round(obj, 4) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def run_report(opts: ReportOptions, machine: dict) -> str:
    started = time.monotonic()
    conditions = {"no added load": measure_condition(opts, 0, with_profile=True)}
    if opts.load > 0:
        conditions[f"--load {opts.load}"] = measure_condition(opts, opts.load, with_profile=False)
    text = format_report(opts, conditions, time.monotonic() - started, machine)
    Path(opts.output).write_text(text)
    return text


__all__ = ["ReportOptions", "run_report", "target_rows", "format_report", "measure_condition"]
