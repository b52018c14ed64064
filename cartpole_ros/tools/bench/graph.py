"""The real node graph in real time, measured at the plant (issue 5, item 3b).

Three processes, as ``cartpole launch`` starts them: the real ``observer_node``
and ``controller_node`` (``python -m cartpole_ros.ros.nodes.<name>_node --ros-args
--params-file ...``, unchanged) and the real :class:`PlantNode` run by this
module's thin wrapper (``python -m cartpole_ros.tools.bench.graph --role plant``).
The wrapper is a subclass that changes nothing on the hot path: after the
plant's own ``_publish_sample`` it notes the sample's stamp; after the plant's
own ``_on_command`` it reads the latency the plant itself just measured (sample
stamp -> command arrival, ``PlantNode.latency``) and pairs it with the sample.
No subscriber is added to any loop topic.

From those records, over a window that starts ``warmup_s`` after the first
command came back (same definition as :mod:`cartpole_ros.tools.bench.floor`, so the
two are directly comparable):

* latency p50 / p99 / max (ms) of the window's samples;
* missed periods (%): samples whose command arrived after the next sample was
  taken (an overrun), never arrived / was refused (lost), plus timer periods
  the plant skipped altogether, over all periods of the window;
* CPU % of each process (its user + system CPU time over the window, read with psutil;
  100 % = one core), the plant's own overrun counter, the nodes' exit summaries.

``composed=True`` runs the same three nodes in ONE process on one executor (as
``cartpole_ros.ros.nodes.container`` does), the plant again through the wrapper.

The gains file: the shipped ``config/gains.yaml`` when its ``rate_hz`` is the
benchmark rate, else a design for that rate made with the shipped design record
(:func:`gains_for_rate`), so the loop really runs the design for its rate.

Run alone: ``python -m cartpole_ros.tools.bench.graph --rate 500 --seconds 10 [--json]``.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

from cartpole_ros.core.cpus import format_cpu_list
from cartpole_ros.orchestration.procs import cpu_seconds
from cartpole_ros.tools.bench.common import (
    DRAIN_MIN_S, EXECUTORS, check_cpus, check_run_args, cpu_pct, emit, output_tail, print_json_result, read_events,
    split_ros_args, spread_ms, stop_and_collect, summary_lines, window_figures,
)
from cartpole_ros.tools.bench.machine import LoadSampler

ROOT = Path(__file__).resolve().parents[3]
NODES = ("plant", "observer", "controller")


class GraphError(RuntimeError):
    """The graph could not be measured (a node died, the loop never closed...)."""


# --------------------------------------------------------------------------- shared helpers

def shipped_gains() -> Path:
    from cartpole_ros.core.paths import config_path

    return Path(config_path("gains.yaml"))


def gains_for_rate(rate_hz: float, directory: str | os.PathLike, base: str | os.PathLike | None = None) -> Path:
    """A parameter file whose design rate (and sensor rate) is ``rate_hz``.

    ``base`` (default: the shipped gains file) when its ``rate_hz`` already is
    ``rate_hz``; otherwise the design is made as ``cartpole design`` makes it, with base's design record
    (q, r, observer, poles) at ``rate_hz`` and written into ``directory``.
    """
    import yaml

    base = Path(base) if base is not None else shipped_gains()
    doc = yaml.safe_load(base.read_text())
    common = doc["/**"]["ros__parameters"]
    if abs(float(common["rate_hz"]) - rate_hz) <= 1e-9 * rate_hz:
        return base
    out = Path(directory) / f"gains_{rate_hz:g}hz.yaml"
    if out.is_file():
        return out
    rec = common.get("design", {})
    from cartpole_ros.core.defaults import DEFAULT_OBSERVER_POLES, DEFAULT_Q, DEFAULT_R
    from cartpole_ros.core.design import design
    from cartpole_ros.core.errors import CartpoleError
    from cartpole_ros.core.gains import write_gains
    from cartpole_ros.core.rigs import display_rig_path, resolve_rig

    # What `cartpole design --rate HZ -o FILE` with the file's own Q, R and poles writes, called directly
    # (a tool does not go through the CLI above it).
    try:
        ref = resolve_rig(None)
        d = design(ref.rig, tuple(float(v) for v in rec.get("q", DEFAULT_Q)), float(rec.get("r", DEFAULT_R)),
                   tuple(float(v) for v in rec.get("observer_poles", DEFAULT_OBSERVER_POLES)), float(rate_hz),
                   rec["observer"] if rec.get("observer") in ("place", "kalman") else "place")
        write_gains(d, out, rig_file=display_rig_path(ref), rig_sha256=ref.sha256, rig_name=ref.name)
    except (CartpoleError, OSError) as exc:
        raise GraphError(f"cartpole design at {rate_hz:g} Hz failed: {exc}") from None
    return out


def child_env(domain_id: int, executor: str) -> dict:
    env = os.environ.copy()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    env["CARTPOLE_EXECUTOR"] = executor
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def spawn(argv: list[str], env: dict, cpus: set[int] | None, stdout, stderr) -> subprocess.Popen:
    """Start ``argv`` in its own session / process group, pinned to ``cpus`` before exec
    (so the interpreter and every DDS thread it creates later inherit the mask)."""
    pre = (lambda: os.sched_setaffinity(0, cpus)) if cpus else None
    return subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=stdout, stderr=stderr,
                            start_new_session=True, preexec_fn=pre, cwd=str(ROOT))


def node_argv(short: str, params: Path, overrides: dict) -> list[str]:
    argv = [sys.executable, "-m", f"cartpole_ros.ros.nodes.{short}_node", "--ros-args", "--params-file", str(params)]
    for k, v in overrides.items():
        argv += ["-p", f"{k}:={_fmt_param(v)}"]
    return argv


def _fmt_param(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


# --------------------------------------------------------------------------- child: the plant wrapper

def bench_plant_class(seconds: float, warmup_s: float):
    """PlantNode subclass that records what the plant measures (real-time mode)."""
    from cartpole_ros.ros.nodes.plant_node import PlantNode

    class BenchPlant(PlantNode):
        def __init__(self):
            super().__init__()
            if self.lockstep:
                raise SystemExit("bench.graph: the plant wrapper measures real-time mode only")
            self._b_stamp: list[int] = []  # wall ns == header.stamp of sample k
            self._b_mono: list[int] = []  # monotonic ns when sample k was published
            self._b_lat_us: list[float | None] = []  # the plant's own latency for sample k
            self._b_k: dict[int, int] = {}
            self._b_first_cmd: int | None = None
            self._b_k0 = self._b_k1 = None
            self._b_t0 = None
            self._b_warm = int(warmup_s * 1e9)
            self._b_win = int(seconds * 1e9)
            self._b_drain = int(max(DRAIN_MIN_S, 20.0 / self.rate) * 1e9)
            self._b_done = False
            self._b_counters0 = None
            self._b_theta_max = 0.0  # max |theta| over the window (rad)

        # the plant's public measurement hooks (PlantNode.on_*)
        def on_sample_taken(self, stamp_ns: int) -> None:
            self._b_k[stamp_ns] = len(self._b_stamp)
            self._b_stamp.append(stamp_ns)
            self._b_mono.append(time.monotonic_ns())
            self._b_lat_us.append(None)
            if self._b_k0 is not None and self._b_k1 is None and self._ts_pub is not None:
                theta = abs(self.rig.true_state()[1])  # is the pendulum held? (the simulator's exact state)
                if theta > self._b_theta_max:
                    self._b_theta_max = theta
            if not self._b_done:
                self._b_phase(len(self._b_stamp) - 1, stamp_ns)

        def on_command_accepted(self, stamp_ns: int, latency_us: float) -> None:
            k = self._b_k.pop(stamp_ns, None)  # the plant matched this command to its sample and timed it
            if k is not None:
                self._b_lat_us[k] = latency_us
                if self._b_first_cmd is None:
                    self._b_first_cmd = self._b_stamp[k]

        def _b_counters(self) -> dict:
            return {"overruns": self.overruns, "samples": self.samples, "refused_stale": self.refused_stale,
                    "ignored_old": self.ignored_old, "watchdog_trips": self.watchdog_trips}

        def _b_phase(self, k: int, now: int) -> None:
            if self._b_k0 is None:
                if self._b_first_cmd is not None and now - self._b_first_cmd >= self._b_warm:
                    self._b_k0, self._b_t0 = k, now
                    self._b_counters0 = self._b_counters()
                    emit({"event": "window_start", "k": k})
            elif self._b_k1 is None:
                if now - self._b_t0 >= self._b_win:
                    self._b_k1 = k
                    self._b_counters1 = self._b_counters()
                    emit({"event": "window_end", "k": k})
            elif now - self._b_stamp[self._b_k1] >= self._b_drain:
                self._b_done = True
                emit(self._b_result())

        def _b_result(self) -> dict:
            k0, k1 = self._b_k0, self._b_k1
            stamps, lat_us = self._b_stamp, self._b_lat_us
            lat_ms = []
            lost = overruns = 0
            for k in range(k0, k1):
                v = lat_us[k]
                if v is None:
                    lost += 1
                    continue
                lat_ms.append(v / 1e3)
                if stamps[k] + v * 1e3 > stamps[k + 1]:
                    overruns += 1
            n_window = k1 - k0
            period_ns = self.period_ns
            expected = int(round((self._b_mono[k1] - self._b_mono[k0]) / period_ns))
            skipped = max(0, expected - n_window)
            # Sampling regularity: the spacing of the latch instants (each sample's stamp is the clock read
            # when the rig was latched), not of this hook, which runs after the catch-up integration.
            jitter = [abs(stamps[k + 1] - stamps[k] - period_ns) / 1e6 for k in range(k0, k1)]
            c0, c1 = self._b_counters0, self._b_counters1
            return {
                **window_figures(self.rate, (stamps[k1] - stamps[k0]) / 1e9, n_window, lat_ms,
                                 lost, overruns, skipped),
                **spread_ms("period_jitter", jitter),
                "plant_counters": {key: c1[key] - c0[key] for key in c0},
                "max_abs_theta_rad": self._b_theta_max if self._ts_pub is not None else math.nan,
            }

    return BenchPlant


def run_child(role: str, seconds: float, warmup_s: float, ros_argv: list[str]) -> int:
    """``--role plant``: the plant wrapper alone; ``--role container``: wrapper + observer +
    controller in one process on one executor.  Runs until SIGINT (prints the summaries)."""
    from cartpole_ros.ros.nodes.common import run

    plant = bench_plant_class(seconds, warmup_s)
    if role == "plant":
        return run(plant, "plant_node", ros_argv)
    from cartpole_ros.ros.nodes.controller_node import ControllerNode
    from cartpole_ros.ros.nodes.observer_node import ObserverNode

    return run([plant, ObserverNode, ControllerNode], "container", ros_argv)


# --------------------------------------------------------------------------- driver

def raise_if_exited(procs: dict, logs: dict, label: str = "") -> None:
    """GraphError naming the first child that has exited, with the tail of its log."""
    for name, p in procs.items():
        rc = p.poll()
        if rc is not None:
            raise GraphError(f"{label}{name} (pid {p.pid}) exited early with code {rc}: "
                             f"{output_tail(logs[name], 1500)}")


def cpu_mark(procs: dict, sampler: "LoadSampler") -> tuple[float, dict]:
    """One end of the measurement window: (monotonic time, each child's CPU seconds); samples the load too."""
    t = time.monotonic()
    cpu = {n: cpu_seconds(p.pid) for n, p in procs.items()}
    sampler.sample()
    return t, cpu


def start_main_child(procs: dict, logs: dict, main: str, argv: list[str], env: dict, cpus, tmp: str,
                     sampler: "LoadSampler", on_started: Callable[[dict], None] | None) -> dict:
    """Start the child that reports (plant or container; its JSON events on stdout) after the others,
    watch every child's CPU and return their pids (also handed to ``on_started``)."""
    logs[main] = tempfile.TemporaryFile(dir=tmp)
    procs[main] = spawn(argv, env, cpus, subprocess.PIPE, logs[main])
    pids = {name: p.pid for name, p in procs.items()}
    sampler.watch(pids.values())
    if on_started:
        on_started(dict(pids))
    return pids


def run_graph(rate_hz: float, seconds: float, executor: str = "events", cpu_affinity=None,
              domain_id: int | None = None, warmup_s: float = 2.0, *, params: str | os.PathLike | None = None,
              composed: bool = False, discovery_timeout_s: float = 30.0, grace_s: float = 5.0,
              workdir: str | os.PathLike | None = None,
              on_started: Callable[[dict], None] | None = None) -> dict:
    """Run the real graph in real time at ``rate_hz`` and measure a ``seconds`` window.

    Returns graph_p50_ms, graph_p99_ms, graph_max_ms, missed_period_pct, cpu_pct
    (node -> % of one core; with ``composed`` one entry ``container``), the
    detail (lost / overruns / skipped, period jitter, the plant's counters,
    the nodes' exit summaries) and ``pids``.  Every process runs in its own
    process group and is stopped (SIGINT, SIGKILL after ``grace_s``) however
    this ends.  Raises GraphError when a node dies or the loop never closes.
    """
    check_run_args(executor, rate_hz, seconds)
    cpus = check_cpus(cpu_affinity)
    if domain_id is None:
        domain_id = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    env = child_env(domain_id, executor)
    with tempfile.TemporaryDirectory(prefix="cartpole_bench_graph_") as tmp:
        gains = Path(params) if params is not None else gains_for_rate(rate_hz, workdir or tmp)
        overrides = {"sensor_rate_hz": float(rate_hz)}
        wrapper = [sys.executable, "-m", "cartpole_ros.tools.bench.graph", "--role",
                   "container" if composed else "plant", "--seconds", repr(float(seconds)),
                   "--warmup", repr(float(warmup_s)), "--ros-args", "--params-file", str(gains)]
        for k, v in overrides.items():
            wrapper += ["-p", f"{k}:={_fmt_param(v)}"]
        procs: dict[str, subprocess.Popen] = {}
        logs: dict[str, object] = {}
        result = None
        cpu0 = cpu1 = t0 = t1 = None
        outs: dict[str, str] = {}
        sampler = LoadSampler().__enter__()
        try:
            if not composed:
                for short in ("observer", "controller"):
                    logs[short] = tempfile.TemporaryFile(dir=tmp)
                    procs[short] = spawn(node_argv(short, gains, {}), env, cpus, logs[short], subprocess.STDOUT)
            main = "container" if composed else "plant"
            pids = start_main_child(procs, logs, main, wrapper, env, cpus, tmp, sampler, on_started)
            buf = bytearray()
            deadline = time.monotonic() + discovery_timeout_s + warmup_s + seconds + 20.0
            closed_by = time.monotonic() + discovery_timeout_s
            window_started = False
            while result is None:
                raise_if_exited(procs, logs)
                now = time.monotonic()
                if now > deadline or (not window_started and now > closed_by + warmup_s + 5.0):
                    raise GraphError("timed out: the loop did not close / no result from the plant "
                                     f"(plant log: {output_tail(logs[main], 1500)})")
                for ev in read_events(procs[main], buf, 0.1):
                    kind = ev["event"]
                    if kind == "window_start":
                        window_started = True
                        t0, cpu0 = cpu_mark(procs, sampler)
                    elif kind == "window_end":
                        t1, cpu1 = cpu_mark(procs, sampler)
                    elif kind == "result":
                        result = ev
        finally:
            sampler.__exit__(None, None, None)
            texts = stop_and_collect(procs, logs, grace_s)
    summaries = []
    for name in procs:
        summaries += summary_lines(texts.get(name, ""))
    cpu = cpu_pct(cpu0, cpu1, t0, t1, procs)
    return {
        "graph_p50_ms": result["p50_ms"],
        "graph_p99_ms": result["p99_ms"],
        "graph_max_ms": result["max_ms"],
        "graph_mean_ms": result["mean_ms"],
        "graph_min_ms": result["min_ms"],
        "missed_period_pct": result["missed_period_pct"],
        "graph_samples": result["n"],
        "graph_sent": result["sent"],
        "graph_lost": result["lost"],
        "graph_overruns": result["overruns"],
        "graph_skipped": result["skipped"],
        "graph_window_s": result["window_s"],
        "graph_max_abs_theta_rad": result.get("max_abs_theta_rad", math.nan),
        "graph_period_jitter_p50_ms": result["period_jitter_p50_ms"],
        "graph_period_jitter_p99_ms": result["period_jitter_p99_ms"],
        "graph_period_jitter_max_ms": result["period_jitter_max_ms"],
        "graph_plant_counters": result["plant_counters"],
        "cpu_pct": cpu,
        "background_cpu_pct": sampler.background_pct(t0, t1),
        "graph_summaries": summaries,
        "graph_composed": bool(composed),
        "graph_params": str(gains),
        "rate_hz": float(rate_hz),
        "seconds": float(seconds),
        "executor": executor,
        "cpu_affinity": format_cpu_list(cpus) or None,
        "domain_id": int(domain_id),
        "pids": pids,
    }


# --------------------------------------------------------------------------- CLI

def main(argv: list[str] | None = None) -> int:
    argv, ros = split_ros_args(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m cartpole_ros.tools.bench.graph",
                                description="The real node graph in real time, timed at the plant.")
    p.add_argument("--role", choices=("plant", "container"), help="child process (used by the driver)")
    p.add_argument("--rate", type=float, default=500.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--warmup", type=float, default=2.0)
    p.add_argument("--executor", choices=EXECUTORS, default="events")
    p.add_argument("--cpu-affinity", default=None, metavar="LIST")
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument("--composed", action="store_true", help="the three nodes in one process")
    args = p.parse_args(argv)
    if args.role:
        return run_child(args.role, args.seconds, args.warmup, [sys.argv[0]] + ros)
    return print_json_result("bench graph", lambda: run_graph(
        args.rate, args.seconds, executor=args.executor, cpu_affinity=args.cpu_affinity,
        domain_id=args.domain_id, warmup_s=args.warmup, composed=args.composed), (GraphError, ValueError))

if __name__ == "__main__":
    sys.exit(main())
