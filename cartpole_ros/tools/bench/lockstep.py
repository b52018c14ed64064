"""Lockstep speed: simulated seconds per wall second (issue 5, item 3d).

The real nodes in lockstep mode (``lockstep:=true``, ``use_sim_time:=true`` on
observer and controller, ``duration_s`` on the plant), either as three processes
(as ``cartpole launch --lockstep`` starts them) or composed in ONE process on one
executor (as :mod:`cartpole_ros.ros.nodes.container` does).  The plant runs through a
thin wrapper (``python -m cartpole_ros.tools.bench.lockstep --role plant|container``):
a :class:`PlantNode` subclass that notes the wall time (perf_counter) each time
the plant publishes a sample and when ``duration_s`` is reached.  Nothing else
changes; no subscriber is added.

Real-time factor (``rtf``) = simulated time / wall time over the steady part of
the run: from the first sample published ``warmup_s`` wall seconds after the
first sample (start-up: the last links matching, a possible 0.25 s re-send of
the first sample) to the end.  ``rtf_total`` counts from the very first sample.
Also: the wall time per loop cycle (p50 / p99 / max, µs), the plant's lockstep
timeouts and re-sends, and the CPU % of each process over the run.

Run alone: ``python -m cartpole_ros.tools.bench.lockstep --rate 200 --sim-seconds 10 [--composed]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

from cartpole_ros.core.cpus import format_cpu_list
from cartpole_ros.tools.bench.common import (
    EXECUTORS, check_cpus, check_run_args, cpu_pct, output_tail, print_json_result, read_events, split_ros_args,
    stop_and_collect, summary_lines,
)
from cartpole_ros.tools.bench.graph import (
    GraphError, child_env, cpu_mark, gains_for_rate, node_argv, raise_if_exited, spawn, start_main_child,
)
from cartpole_ros.tools.bench.machine import LoadSampler
from cartpole_ros.tools.bench.profile import PROFILE_DIR_ENV
from cartpole_ros.core.statistics import percentile


def bench_lockstep_plant_class():
    from cartpole_ros.ros.nodes.plant_node import PlantNode

    class BenchLockstepPlant(PlantNode):
        def __init__(self):
            super().__init__()
            if not self.lockstep:
                raise SystemExit("bench.lockstep: the plant wrapper needs lockstep:=true")
            self._b_wall: list[int] = []
            self._b_reported = False

        # the plant's public measurement hooks (PlantNode.on_*)
        def on_sample_taken(self, stamp_ns: int) -> None:
            if not self._b_wall:
                sys.stdout.write(json.dumps({"event": "started"}) + "\n")
                sys.stdout.flush()
            self._b_wall.append(time.perf_counter_ns())

        def on_sampling_done(self) -> None:
            if not self._b_reported:
                self._b_reported = True
                self._b_report(time.perf_counter_ns())

        def _b_report(self, end_ns: int) -> None:
            w = self._b_wall
            cycles = [(b - a) / 1e3 for a, b in zip(w, w[1:] + [end_ns])]
            out = {
                "event": "result",
                "rate_hz": self.rate,
                "samples": len(w),
                "period_s": self.period_ns / 1e9,
                "wall_ns": [w[0], end_ns],
                "cycle_us_p50": percentile(cycles, 50) if cycles else math.nan,
                "cycle_us_p99": percentile(cycles, 99) if cycles else math.nan,
                "cycle_us_max": max(cycles) if cycles else math.nan,
                "lockstep_timeouts": self.lockstep_timeouts,
                "lockstep_resends": self.lockstep_resends,
                "walls_ns": w,
            }
            sys.stdout.write(json.dumps(out) + "\n")
            sys.stdout.flush()

    return BenchLockstepPlant


def run_child(role: str, ros_argv: list[str]) -> int:
    from cartpole_ros.tools.bench import profile
    from cartpole_ros.ros.nodes.common import run

    classes = dict(profile.node_classes(), plant=bench_lockstep_plant_class())
    if os.environ.get(profile.PROFILE_DIR_ENV):  # a profiled run (bench.profile): the same classes, noted
        classes = {r: profile.profiled(c, r) for r, c in classes.items()}
    if role == "container":
        return run([classes["plant"], classes["observer"], classes["controller"]], "container", ros_argv)
    return run(classes[role], f"{role}_node", ros_argv)


def rtf_from_walls(walls_ns: list[int], end_ns: int, period_s: float, warmup_s: float) -> tuple[float, float, int]:
    """(steady rtf, total rtf, first steady sample index) from the publish times of the samples."""
    if not walls_ns or end_ns <= walls_ns[0]:
        return math.nan, math.nan, 0
    n = len(walls_ns)
    total = n * period_s / ((end_ns - walls_ns[0]) / 1e9)
    start = walls_ns[0] + int(warmup_s * 1e9)
    k = next((i for i, w in enumerate(walls_ns) if w >= start), None)
    if k is None or n - k < 10:  # run too short for a warm-up: use everything
        return total, total, 0
    return (n - k) * period_s / ((end_ns - walls_ns[k]) / 1e9), total, k


def run_lockstep(rate_hz: float, sim_seconds: float, composed: bool = False, executor: str = "events",
                 cpu_affinity=None, domain_id: int | None = None, warmup_s: float = 0.5, *,
                 params: str | os.PathLike | None = None, workdir: str | os.PathLike | None = None,
                 start_timeout_s: float = 30.0, grace_s: float = 5.0,
                 on_started: Callable[[dict], None] | None = None, profile: bool = False,
                 plant_params: dict | None = None) -> dict:
    """A lockstep run of ``sim_seconds`` simulated seconds at ``rate_hz``; returns its speed.

    Keys: rtf, rtf_total, wall_s, samples, cycle_us_p50/p99/max, lockstep_timeouts,
    lockstep_resends, cpu_pct (process -> % of one core over the run), summaries, pids;
    with ``profile`` also ``profile``: µs per stage per sample (:mod:`cartpole_ros.tools.bench.profile`;
    every node then runs through the profiling subclass, so keep such a run apart from speed runs).
    Every process in its own process group, stopped (SIGINT, SIGKILL after grace_s)
    however this ends.
    """
    check_run_args(executor, rate_hz, sim_seconds, "sim_seconds")
    cpus = check_cpus(cpu_affinity)
    if domain_id is None:
        domain_id = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    env = child_env(domain_id, executor)
    env.pop(PROFILE_DIR_ENV, None)
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, object] = {}
    result = None
    cpu0 = cpu1 = t0 = t1 = None
    with tempfile.TemporaryDirectory(prefix="cartpole_bench_lockstep_") as tmp:
        gains = Path(params) if params is not None else gains_for_rate(rate_hz, workdir or tmp)
        if profile:
            env[PROFILE_DIR_ENV] = tmp
        common = {"lockstep": True, "sensor_rate_hz": float(rate_hz)}
        plant_over = dict(common, duration_s=float(sim_seconds), start_timeout_s=float(start_timeout_s),
                          **(plant_params or {}))
        main = "container" if composed else "plant"
        wrapper = [sys.executable, "-m", "cartpole_ros.tools.bench.lockstep", "--role", main,
                   "--ros-args", "--params-file", str(gains)]
        for k, v in plant_over.items():  # (in one process -p reaches every node; lockstep implies use_sim_time)
            wrapper += ["-p", f"{k}:={_fmt(v)}"]
        sampler = LoadSampler(0.25).__enter__()
        try:
            if not composed:
                for short in ("observer", "controller"):
                    logs[short] = tempfile.TemporaryFile(dir=tmp)
                    argv = node_argv(short, gains, dict(common, use_sim_time=True))
                    if profile:  # the same node through the profiling wrapper
                        argv = [sys.executable, "-m", "cartpole_ros.tools.bench.lockstep", "--role", short,
                                *argv[argv.index("--ros-args"):]]
                    procs[short] = spawn(argv, env, cpus, logs[short], subprocess.STDOUT)
            pids = start_main_child(procs, logs, main, wrapper, env, cpus, tmp, sampler, on_started)
            buf = bytearray()
            deadline = time.monotonic() + start_timeout_s + 15.0 + 2.0 * sim_seconds
            while result is None:
                raise_if_exited(procs, logs, "lockstep ")
                if time.monotonic() > deadline:
                    raise GraphError(f"lockstep run timed out (plant log: {output_tail(logs[main], 1500)})")
                for ev in read_events(procs[main], buf, 0.1):
                    if ev["event"] == "started":
                        t0, cpu0 = cpu_mark(procs, sampler)
                    elif ev["event"] == "result":
                        t1, cpu1 = cpu_mark(procs, sampler)
                        result = ev
        finally:
            sampler.__exit__(None, None, None)
            texts = stop_and_collect(procs, logs, grace_s)
            stage_profile = None
            if profile and result is not None:
                from cartpole_ros.tools.bench.profile import load_points, stages

                stage_profile = stages(load_points(tmp), int(round(result["period_s"] * 1e9)))
    walls = result.pop("walls_ns")
    end_ns = result["wall_ns"][1]
    rtf, rtf_total, k = rtf_from_walls(walls, end_ns, result["period_s"], warmup_s)
    summaries = []
    for name in procs:
        summaries += summary_lines(texts.get(name, ""))
    return {
        "rtf": rtf,
        "rtf_total": rtf_total,
        "wall_s": (end_ns - walls[0]) / 1e9,
        "sim_s": len(walls) * result["period_s"],
        "samples": result["samples"],
        "steady_from_sample": k,
        "cycle_us_p50": result["cycle_us_p50"],
        "cycle_us_p99": result["cycle_us_p99"],
        "cycle_us_max": result["cycle_us_max"],
        "lockstep_timeouts": result["lockstep_timeouts"],
        "lockstep_resends": result["lockstep_resends"],
        "cpu_pct": cpu_pct(cpu0, cpu1, t0, t1, procs),
        "background_cpu_pct": sampler.background_pct(t0, t1),
        "composed": bool(composed),
        "rate_hz": float(rate_hz),
        "executor": executor,
        "cpu_affinity": format_cpu_list(cpus) or None,
        "summaries": summaries,
        "pids": pids,
        **({"profile": stage_profile} if profile else {}),
    }


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def main(argv: list[str] | None = None) -> int:
    argv, ros = split_ros_args(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m cartpole_ros.tools.bench.lockstep",
                                description="Lockstep speed of the real nodes (simulated s per wall s).")
    p.add_argument("--role", choices=("plant", "observer", "controller", "container"),
                   help="child process (used by the driver)")
    p.add_argument("--rate", type=float, default=200.0)
    p.add_argument("--sim-seconds", type=float, default=10.0)
    p.add_argument("--composed", action="store_true", help="the three nodes in one process")
    p.add_argument("--executor", choices=EXECUTORS, default="events")
    p.add_argument("--cpu-affinity", default=None, metavar="LIST")
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument("--profile", action="store_true", help="also µs per stage per sample (bench.profile)")
    p.add_argument("--clock-after", action="store_true", help="plant lockstep_clock_first:=false (the old order)")
    args = p.parse_args(argv)
    if args.role:
        return run_child(args.role, [sys.argv[0]] + ros)
    return print_json_result("bench lockstep", lambda: run_lockstep(
        args.rate, args.sim_seconds, composed=args.composed, executor=args.executor,
        cpu_affinity=args.cpu_affinity, domain_id=args.domain_id, profile=args.profile,
        plant_params={"lockstep_clock_first": False} if args.clock_after else None), (GraphError, ValueError))

if __name__ == "__main__":
    sys.exit(main())
