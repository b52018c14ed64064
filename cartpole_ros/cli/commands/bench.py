"""``cartpole bench``: the timing benchmark, side by side on this machine (issue 5, item 3).

One invocation measures, for each of ``--runs`` rounds, in this order:

(a) the floor: three bare rclpy processes relaying the graph's message types
    around the same ring, same executor and QoS (:func:`cartpole_ros.tools.bench.floor.run_floor`);
(b) the real graph in real time at the same rate: sample -> command latency as
    the plant measures it at command arrival (median, p99, max), missed periods,
    CPU % of each process (:func:`cartpole_ros.tools.bench.graph.run_graph`);
(c) the ratios graph / floor for the median and the p99;
(d) lockstep speed (simulated s per wall s) at 200 Hz and 500 Hz, three processes
    and, as separate keys, the three nodes in one process (the container);
(e) the in-process core: µs per plant + observer + controller step
    (:func:`cartpole_ros.tools.bench.core.measure`).

With ``--runs N`` every figure is given per run and as min / median / max; the
top-level keys are the medians over the runs (a ratio is the median of the
per-run ratios: each run's floor and graph ran back to back).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time

from cartpole_ros.core.cpus import format_cpu_list, parse_cpu_list

DEFAULT_DOMAIN_ID = 64
LOCKSTEP_RATES = (200.0, 500.0)
# Targets of issue 5 item 4.
TARGET_P99_RATIO = 1.5
TARGET_MISSED_PCT = 0.5
TARGET_LOCKSTEP_RTF_200HZ = 5.0


def register(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="timing benchmark: the bare rclpy floor vs the real graph, lockstep speed, core step",
        description="Measures side by side on this machine: (a) the floor (three bare rclpy processes relaying "
        "the graph's message types around the ring), (b) the real node graph in real time at the same rate "
        "(sample -> command latency measured by the plant at command arrival: median, p99, max; missed periods; "
        "CPU %% of each process), (c) graph/floor ratios, (d) lockstep speed at 200 and 500 Hz (three processes "
        "and one container), (e) the in-process core step. Every process runs in its own process group with "
        "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on its own ROS_DOMAIN_ID. Targets (issue 5): graph p99 <= "
        f"{TARGET_P99_RATIO:g} x floor p99, missed periods < {TARGET_MISSED_PCT:g} %% over 60 s at 500 Hz, "
        f"lockstep >= {TARGET_LOCKSTEP_RTF_200HZ:g}x real time at 200 Hz. See BENCHMARKS.md.",
    )
    p.add_argument("--rate", metavar="HZ", type=float, default=500.0,
                   help="loop rate of the floor and the real-time graph, Hz (default %(default)s)")
    p.add_argument("--seconds", metavar="S", type=float, default=10.0,
                   help="measurement window of the floor and of the graph, s (default %(default)s; "
                   "the targets are stated for 60)")
    p.add_argument("--runs", metavar="N", type=int, default=1,
                   help="repeat everything N times; report min/median/max (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--warmup", metavar="S", type=float, default=2.0,
                   help="seconds after the loop closes before the window starts (default %(default)s)")
    p.add_argument("--lockstep-seconds", metavar="S", type=float, default=10.0,
                   help="simulated seconds of each lockstep run (default %(default)s)")
    p.add_argument("--no-lockstep", action="store_true", help="skip the lockstep runs")
    p.add_argument("--no-container", action="store_true",
                   help="skip the one-process (container) lockstep runs")
    p.add_argument("--composed", action="store_true",
                   help="also run the real-time graph with the three nodes in one process (composed_* keys)")
    p.add_argument("--executor", choices=("events", "single"), default=None,
                   help="executor of every process (default: $CARTPOLE_EXECUTOR, else events)")
    p.add_argument("--cpu-affinity", metavar="LIST", default=None,
                   help="pin every benchmark process (floor, graph, lockstep) to these CPUs: a list (0, 0-1), "
                   "'auto' (the lowest CPU this process may use) or 'none'; default: what cartpole launch does "
                   "by default")
    p.add_argument("--wait-idle", metavar="S", type=float, default=0.0,
                   help="before each measurement wait up to S seconds for the machine to be idle (other "
                   "developers' runs on a shared machine); default 0: do not wait. Every figure comes with "
                   "the CPU the rest of the machine used meanwhile (background_cpu_pct)")
    p.add_argument("--rig", metavar="NAME|FILE",
                   help="rig profile or rig file whose gains the graph runs (default paper_table1; see cartpole "
                   "launch --rig); the core step uses its voltage limit")
    p.add_argument("--params", metavar="FILE",
                   help="gains file of the real-time graph (checked against --rig and --rate as by cartpole launch)")
    p.add_argument("--domain-id", metavar="ID", type=int, default=None,
                   help=f"ROS_DOMAIN_ID of every benchmark process (default {DEFAULT_DOMAIN_ID})")
    p.add_argument("--load", metavar="N", type=int, default=None,
                   help="N CPU-bound processes (busy loops, normal priority) beside the benchmark for the whole "
                   "run, to measure a loaded machine the same way (default 0; with --report: the load of the "
                   "second condition, default 2)")
    p.add_argument("--report", metavar="FILE",
                   help="measure every target of issue 13 (500 Hz and 1 kHz floor + graph over --seconds, lockstep "
                   "200/500 Hz and composed, the per-stage profile), with no added load and then with --load N, and "
                   "write the markdown report (BENCHMARKS.md) to FILE")
    p.set_defaults(func=run)


# --------------------------------------------------------------------------- helpers

def machine_info() -> dict:
    model = None
    try:  # by hand: psutil has no CPU model name
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {
        "cpu_model": model or platform.processor() or "unknown",
        "cpu_count": os.cpu_count(),
        "cpus_allowed": sorted(os.sched_getaffinity(0)),
        "kernel": platform.release(),
        "python": platform.python_version(),
        "ros_distro": os.environ.get("ROS_DISTRO") or None,
    }
    try:
        from importlib.metadata import version

        info["rclpy"] = version("rclpy")
    except Exception:  # noqa: BLE001 - informational only
        info["rclpy"] = None
    try:
        from rclpy.utilities import get_rmw_implementation_identifier

        info["rmw"] = get_rmw_implementation_identifier()
    except Exception:  # noqa: BLE001
        info["rmw"] = os.environ.get("RMW_IMPLEMENTATION")
    return info


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _ratio(a, b):
    return a / b if _finite(a) and _finite(b) and b > 0 else math.nan


def _clean(obj):
    """NaN / inf -> None (strict JSON), recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        elif _finite(v):
            out[f"{prefix}{k}"] = v
    return out


def _median_tree(runs: list[dict], template: dict):
    """The template's structure with every number replaced by its median over ``runs``."""
    out = {}
    for k, v in template.items():
        if isinstance(v, dict):
            out[k] = _median_tree([r.get(k, {}) for r in runs], v)
        elif _finite(v):
            vals = [r[k] for r in runs if _finite(r.get(k))]
            out[k] = statistics.median(vals) if vals else math.nan
        else:
            out[k] = v
    return out


def resolve_cpus(text: str | None, rate_hz: float | None = None) -> set[int] | None:
    """--cpu-affinity: LIST / 'auto' / 'none'; None -> the launcher's default pinning (for ``rate_hz``)."""
    from cartpole_ros.core.errors import CartpoleError

    if text is None:
        from cartpole_ros.orchestration.launch import DEFAULT_CPU_AFFINITY as text
    if text is None or text.strip().lower() in ("", "none", "off"):
        return None
    allowed = os.sched_getaffinity(0)
    if text.strip().lower() == "auto":
        from cartpole_ros.orchestration.launch.options import auto_cpus

        return auto_cpus(rate_hz, allowed)
    try:
        cpus = parse_cpu_list(text)
    except ValueError as exc:
        raise CartpoleError(f"--cpu-affinity: {exc}") from None
    if not cpus <= allowed:
        raise CartpoleError(f"--cpu-affinity: CPUs {sorted(cpus - allowed)} not available "
                            f"(this process may use {sorted(allowed)})")
    return cpus


def _gains(args, rate: float, lockstep: bool = False):
    """The gains file for the rig of --rig/--params at ``rate`` (None: the graph's own default, Table 1)."""
    if getattr(args, "rig", None) is None and getattr(args, "params", None) is None:
        return None
    from cartpole_ros.core.rigs import gains_rate, select_gains

    if args.params is not None and lockstep:
        import yaml

        if gains_rate(yaml.safe_load(open(args.params).read()) or {}) != rate:
            return select_gains(args.rig, None, rate).path  # another lockstep rate: the rig's design
    return select_gains(args.rig, args.params, rate if args.params is None or not lockstep else None).path


def _rig(args):
    """The rig whose limits the core step uses (the params' rig block, else the --rig file)."""
    if getattr(args, "rig", None) is None and getattr(args, "params", None) is None:
        return None
    from cartpole_ros.core.gains import load_gains
    from cartpole_ros.core.rig import validate_rig_dict

    path = _gains(args, args.rate)
    return validate_rig_dict(load_gains(path)["rig"], str(path))


def one_run(args, domain_id: int, executor: str, workdir: str, cpus: set[int] | None) -> dict:
    from cartpole_ros.tools.bench.core import measure
    from cartpole_ros.tools.bench.floor import run_floor
    from cartpole_ros.tools.bench.graph import run_graph
    from cartpole_ros.tools.bench.machine import LoadSampler, wait_idle
    from cartpole_ros.tools.bench.lockstep import run_lockstep

    pin = format_cpu_list(cpus) or None
    r: dict = {"load_average_start": list(os.getloadavg())}
    waits = []

    def settle():
        if args.wait_idle > 0:
            waits.append(wait_idle(args.wait_idle))

    settle()
    window = {}
    with LoadSampler() as sampler:
        def on_window_start(pids):
            window["t0"] = time.monotonic()
            sampler.sample()

        floor = run_floor(args.rate, args.seconds, executor=executor, cpu_affinity=pin,
                          domain_id=domain_id, warmup_s=args.warmup,
                          on_started=lambda pids: sampler.watch(pids.values()), on_window_start=on_window_start)
    t0 = window.get("t0")
    floor_bg = sampler.background_pct(t0, t0 + floor["floor_window_s"]) if t0 else math.nan
    settle()
    graph = run_graph(args.rate, args.seconds, executor=executor, cpu_affinity=pin,
                      domain_id=domain_id, warmup_s=args.warmup, workdir=workdir, params=_gains(args, args.rate))
    r.update({
        "floor_p50_ms": floor["floor_p50_ms"], "floor_p99_ms": floor["floor_p99_ms"],
        "floor_max_ms": floor["floor_max_ms"], "floor_missed_period_pct": floor["floor_missed_period_pct"],
        "floor_cpu_pct": floor["floor_cpu_pct"], "floor_samples": floor["floor_samples"],
        "graph_p50_ms": graph["graph_p50_ms"], "graph_p99_ms": graph["graph_p99_ms"],
        "graph_max_ms": graph["graph_max_ms"], "missed_period_pct": graph["missed_period_pct"],
        "graph_samples": graph["graph_samples"], "graph_lost": graph["graph_lost"],
        "graph_overruns": graph["graph_overruns"], "graph_skipped": graph["graph_skipped"],
        "graph_period_jitter_p99_ms": graph["graph_period_jitter_p99_ms"],
        "cpu_pct": graph["cpu_pct"],
        "floor_background_cpu_pct": floor_bg,
        "graph_background_cpu_pct": graph["background_cpu_pct"],
        "p50_ratio": _ratio(graph["graph_p50_ms"], floor["floor_p50_ms"]),
        "p99_ratio": _ratio(graph["graph_p99_ms"], floor["floor_p99_ms"]),
        "graph_summaries": graph["graph_summaries"],
    })
    pids = [*floor["pids"].values(), *graph["pids"].values()]
    if args.composed:
        settle()
        comp = run_graph(args.rate, args.seconds, executor=executor, cpu_affinity=pin,
                         domain_id=domain_id, warmup_s=args.warmup, workdir=workdir, composed=True,
                         params=_gains(args, args.rate))
        r.update({
            "composed_graph_p50_ms": comp["graph_p50_ms"], "composed_graph_p99_ms": comp["graph_p99_ms"],
            "composed_graph_max_ms": comp["graph_max_ms"],
            "composed_missed_period_pct": comp["missed_period_pct"],
            "composed_cpu_pct": comp["cpu_pct"],
            "composed_background_cpu_pct": comp["background_cpu_pct"],
            "composed_p50_ratio": _ratio(comp["graph_p50_ms"], floor["floor_p50_ms"]),
            "composed_p99_ratio": _ratio(comp["graph_p99_ms"], floor["floor_p99_ms"]),
        })
        pids += comp["pids"].values()
    if not args.no_lockstep:
        kinds = [False] if args.no_container else [False, True]
        for composed in kinds:
            for rate in LOCKSTEP_RATES:
                settle()
                ls = run_lockstep(rate, args.lockstep_seconds, composed=composed, executor=executor,
                                  cpu_affinity=pin, domain_id=domain_id, workdir=workdir,
                                  params=_gains(args, rate, lockstep=True))
                key = f"lockstep{'_container' if composed else ''}_rtf_{rate:g}hz"
                r[key] = ls["rtf"]
                r[f"{key}_total"] = ls["rtf_total"]
                r[f"lockstep{'_container' if composed else ''}_cycle_us_p50_{rate:g}hz"] = ls["cycle_us_p50"]
                r[f"lockstep{'_container' if composed else ''}_timeouts_{rate:g}hz"] = ls["lockstep_timeouts"]
                r[f"lockstep{'_container' if composed else ''}_background_cpu_pct_{rate:g}hz"] = ls["background_cpu_pct"]
                pids += ls["pids"].values()
    core = measure(rig=_rig(args))
    r.update(core)
    r["load_average_end"] = list(os.getloadavg())
    if waits:
        r["idle_waits"] = waits
    r["pids"] = pids  # every process this run started (all stopped by now)
    return r


def _format_text(res: dict) -> str:
    def f(v, spec=".3f"):
        return format(v, spec) if _finite(v) else "n/a"

    lines = [
        f"cartpole bench: {res['rate_hz']:g} Hz, {res['seconds']:g} s window, {res['runs']} run(s), "
        f"executor {res['executor']}, CPUs {res['cpu_affinity'] or 'unpinned'}",
        f"machine: {res['machine']['cpu_model']}, {res['machine']['cpu_count']} cores, Python "
        f"{res['machine']['python']}, rclpy {res['machine']['rclpy']}, {res['machine']['rmw']}; "
        f"load average at start {', '.join(f'{v:.2f}' for v in res['load_average'])}",
        "",
        f"{'':28s}{'p50 ms':>9s}{'p99 ms':>9s}{'max ms':>9s}{'missed %':>10s}{'background CPU %':>18s}",
        f"{'(a) floor (bare rclpy)':28s}{f(res['floor_p50_ms']):>9s}{f(res['floor_p99_ms']):>9s}"
        f"{f(res['floor_max_ms']):>9s}{f(res['floor_missed_period_pct'], '.2f'):>10s}"
        f"{f(res.get('floor_background_cpu_pct'), '.1f'):>18s}",
        f"{'(b) graph (real nodes)':28s}{f(res['graph_p50_ms']):>9s}{f(res['graph_p99_ms']):>9s}"
        f"{f(res['graph_max_ms']):>9s}{f(res['missed_period_pct'], '.2f'):>10s}"
        f"{f(res.get('graph_background_cpu_pct'), '.1f'):>18s}",
    ]
    if "composed_graph_p99_ms" in res:
        lines.append(f"{'    graph in one process':28s}{f(res['composed_graph_p50_ms']):>9s}"
                     f"{f(res['composed_graph_p99_ms']):>9s}{f(res['composed_graph_max_ms']):>9s}"
                     f"{f(res['composed_missed_period_pct'], '.2f'):>10s}"
                     f"{f(res.get('composed_background_cpu_pct'), '.1f'):>18s}")
    lines += [
        f"(c) ratio graph/floor: p50 {f(res['p50_ratio'], '.2f')}, p99 {f(res['p99_ratio'], '.2f')} "
        f"(target p99 <= {TARGET_P99_RATIO:g}, missed < {TARGET_MISSED_PCT:g} %)",
        "    CPU % (one core = 100): graph " + ", ".join(f"{k} {f(v, '.1f')}" for k, v in res["cpu_pct"].items())
        + "; floor " + ", ".join(f"{k} {f(v, '.1f')}" for k, v in res["floor_cpu_pct"].items()),
    ]
    if "lockstep_rtf_200hz" in res:
        ls = f"(d) lockstep x real time: 3 processes 200 Hz {f(res['lockstep_rtf_200hz'], '.2f')}, " \
             f"500 Hz {f(res['lockstep_rtf_500hz'], '.2f')}"
        if "lockstep_container_rtf_200hz" in res:
            ls += f"; one container 200 Hz {f(res['lockstep_container_rtf_200hz'], '.2f')}, " \
                  f"500 Hz {f(res['lockstep_container_rtf_500hz'], '.2f')}"
        lines.append(ls + f" (target >= {TARGET_LOCKSTEP_RTF_200HZ:g} at 200 Hz)")
    lines.append(f"(e) core step: {f(res['core_step_us'], '.1f')} us (plant {f(res['core_plant_step_us'], '.1f')} us "
                 f"for {res.get('core_plant_substeps', 0):.0f} RK4 steps, observer+controller "
                 f"{f(res['core_observer_controller_us'], '.2f')} us; numpy version "
                 f"{f(res['core_observer_controller_numpy_us'], '.2f')} us)")
    t = res["targets"]
    lines.append("targets: " + ", ".join(f"{k} {'met' if v else ('NOT met' if v is False else 'n/a')}"
                                         for k, v in t.items()))
    if res["runs"] > 1:
        lines.append("")
        lines.append(f"spread over {res['runs']} runs (min / median / max):")
        for k in ("floor_p50_ms", "floor_p99_ms", "graph_p50_ms", "graph_p99_ms", "graph_max_ms",
                  "missed_period_pct", "p50_ratio", "p99_ratio", "composed_graph_p99_ms", "composed_missed_period_pct",
                  "lockstep_rtf_200hz", "lockstep_rtf_500hz",
                  "lockstep_container_rtf_200hz", "lockstep_container_rtf_500hz", "core_step_us"):
            s = res["spread"].get(k)
            if s:
                lines.append(f"  {k:32s} {f(s['min'])} / {f(s['median'])} / {f(s['max'])}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- command

def run(args: argparse.Namespace) -> int:
    from cartpole_ros.tools.bench.floor import FloorError
    from cartpole_ros.tools.bench.graph import GraphError
    from cartpole_ros.core.errors import CartpoleError

    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise CartpoleError(f"--rate must be a positive number of Hz, got {args.rate}")
    if not (args.seconds > 0 and math.isfinite(args.seconds)):
        raise CartpoleError(f"--seconds must be positive, got {args.seconds}")
    if args.runs < 1:
        raise CartpoleError(f"--runs must be at least 1, got {args.runs}")
    if not (args.warmup >= 0 and math.isfinite(args.warmup)):
        raise CartpoleError(f"--warmup must be >= 0, got {args.warmup}")
    if not (args.lockstep_seconds > 0 and math.isfinite(args.lockstep_seconds)):
        raise CartpoleError(f"--lockstep-seconds must be positive, got {args.lockstep_seconds}")
    cpus = resolve_cpus(args.cpu_affinity, args.rate)
    if args.rig is not None or args.params is not None:  # refused here (exit 2) before anything starts
        print(f"cartpole bench: gains {_gains(args, args.rate)}", file=sys.stderr)
    domain_id = DEFAULT_DOMAIN_ID if args.domain_id is None else args.domain_id
    if not 0 <= domain_id <= 232:
        raise CartpoleError(f"--domain-id must be within [0, 232], got {domain_id}")
    executor = args.executor or (os.environ.get("CARTPOLE_EXECUTOR", "events").strip() or "events")
    if executor not in ("events", "single"):
        raise CartpoleError(f"CARTPOLE_EXECUTOR must be events or single, got {executor!r}")

    if args.load is not None and not 0 <= args.load <= 64:
        raise CartpoleError(f"--load must be within 0..64 CPU-bound processes, got {args.load}")
    if args.report is not None:
        return _report(args, domain_id, executor, cpus)
    from cartpole_ros.tools.bench.load import CpuLoad

    with CpuLoad(args.load or 0):
        return _bench(args, domain_id, executor, cpus)


def _report(args, domain_id: int, executor: str, cpus) -> int:
    import shlex
    from pathlib import Path

    from cartpole_ros.tools.bench.floor import FloorError
    from cartpole_ros.tools.bench.graph import GraphError
    from cartpole_ros.tools.bench.report import ReportOptions, run_report
    from cartpole_ros.core.errors import CartpoleError

    out = Path(args.report)
    if out.is_dir() or not out.parent.is_dir():
        raise CartpoleError(f"--report {out}: not a file in an existing directory")
    argv = sys.argv[sys.argv.index("bench") + 1:] if "bench" in sys.argv else []
    opts = ReportOptions(output=out, seconds=args.seconds, load=2 if args.load is None else args.load,
                         lockstep_seconds=args.lockstep_seconds, executor=executor,
                         cpu_affinity=format_cpu_list(cpus) or None,
                         domain_id=domain_id, warmup_s=args.warmup,
                         command=shlex.join(["cartpole", "bench", *argv]),
                         log=lambda text: print(f"cartpole bench: {text}", file=sys.stderr, flush=True))
    try:
        run_report(opts, machine_info())
    except (FloorError, GraphError, ValueError) as exc:
        raise CartpoleError(str(exc)) from None
    print(f"cartpole bench: report written to {out}")
    return 0


def _bench(args, domain_id: int, executor: str, cpus) -> int:
    from cartpole_ros.tools.bench.floor import FloorError
    from cartpole_ros.tools.bench.graph import GraphError
    from cartpole_ros.core.errors import CartpoleError

    started = time.time()
    load0 = list(os.getloadavg())
    runs = []
    from cartpole_ros.orchestration.progress import Progress

    with tempfile.TemporaryDirectory(prefix="cartpole_bench_") as workdir, \
            Progress("bench", total=args.runs, unit="runs", tick=1.0) as bar:  # terminal only
        for i in range(args.runs):
            if not args.json:
                bar.print(f"run {i + 1}/{args.runs} ...", file=sys.stderr)
            bar.update(i)
            try:
                runs.append(one_run(args, domain_id, executor, workdir, cpus))
            except (FloorError, GraphError, ValueError) as exc:
                raise CartpoleError(str(exc)) from None
    skip = ("graph_summaries", "pids", "load_average_start", "load_average_end", "idle_waits")
    med = _median_tree(runs, {k: v for k, v in runs[0].items() if k not in skip})
    spread = {}
    flat_runs = [_flatten({k: v for k, v in r.items() if k not in skip}) for r in runs]
    for key in flat_runs[0]:
        vals = [fr[key] for fr in flat_runs if key in fr]
        if vals:
            spread[key] = {"min": min(vals), "median": statistics.median(vals), "max": max(vals)}
    res = {"rate_hz": float(args.rate), "seconds": float(args.seconds), "runs": args.runs,
           "executor": executor, "cpu_affinity": format_cpu_list(cpus) or None,
           "domain_id": domain_id, "load": args.load or 0}
    res.update(med)
    res["load_average"] = load0
    res["load_average_end"] = list(os.getloadavg())
    res["machine"] = machine_info()
    res["wall_s"] = time.time() - started
    res["targets"] = {
        "p99_ratio": (res["p99_ratio"] <= TARGET_P99_RATIO) if _finite(res["p99_ratio"]) else None,
        "missed_period_pct": (res["missed_period_pct"] < TARGET_MISSED_PCT)
        if _finite(res["missed_period_pct"]) else None,
        "lockstep_rtf_200hz": (res["lockstep_rtf_200hz"] >= TARGET_LOCKSTEP_RTF_200HZ)
        if _finite(res.get("lockstep_rtf_200hz")) else None,
    }
    if "composed_p99_ratio" in res:  # the same targets for the graph composed in one process
        res["targets"]["composed_p99_ratio"] = (res["composed_p99_ratio"] <= TARGET_P99_RATIO) \
            if _finite(res["composed_p99_ratio"]) else None
        res["targets"]["composed_missed_period_pct"] = (res["composed_missed_period_pct"] < TARGET_MISSED_PCT) \
            if _finite(res["composed_missed_period_pct"]) else None
    if "lockstep_container_rtf_200hz" in res:
        res["targets"]["lockstep_container_rtf_200hz"] = (
            res["lockstep_container_rtf_200hz"] >= TARGET_LOCKSTEP_RTF_200HZ) \
            if _finite(res["lockstep_container_rtf_200hz"]) else None
    res["spread"] = spread
    res["per_run"] = runs
    res["graph_summaries"] = runs[-1]["graph_summaries"]
    res["pids"] = [pid for r in runs for pid in r["pids"]]
    if args.json:
        print(json.dumps(_clean(res), allow_nan=False))
    else:
        print(_format_text(res))
    sys.stdout.flush()
    return 0
