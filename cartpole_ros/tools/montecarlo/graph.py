"""One case through the real node graph in lockstep, recorded (the graph path of ``cartpole montecarlo``).

Each run is an ordinary ``cartpole launch --params P --lockstep --duration D --record BAG``
in its own process group, on its own ``ROS_DOMAIN_ID`` (``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST``), so runs on the same machine - several on the workers of one Dask cluster -
cannot meet.  ``P`` is the case's parameter file: the design's gains (K, N-bar, L, Ad, Bd
of the nominal model) with the case's rig under ``/** rig`` (what plant_node simulates),
the scenario (plant ``initial_state``, controller ``reference`` from t = 0, ``theta_trip_rad``,
observer ``initial_estimate``) and the case's ``noise_seed``.  The metrics come from the
bag (true state, commands, estimates) through the same :func:`.evaluate.run_metrics` as the
fast path, so the two can be compared metric by metric; the bag stays, with its
``params.yaml``, for ``cartpole analyze`` / ``plot`` / ``play``.

A transport delay (``delay_samples`` > 0) has no counterpart in the nodes: such cases are
not run on the graph.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.tools.montecarlo.cases import Case
from cartpole_ros.tools.montecarlo.evaluate import METRIC_COLUMNS, Scenario, case_inputs, design_key, run_metrics
from cartpole_ros.orchestration.process_group import end_group
from cartpole_ros.core.rig import RigParams

DOMAIN_ID_MAX = 101  # ROS_DOMAIN_IDs 0-101 are safe on every platform (larger ones may collide with ephemeral ports)
DEFAULT_TIMEOUT_S = 600.0
# plant_node advances a lockstep sample without its command after lockstep_timeout_s wall seconds
# (default 1 s). A loaded machine stalls a node that long now and then (seen: 2 timeouts in a 10 s
# run at load average 20 on 2 cores, and the run parted from simulate() there), so a Monte-Carlo
# graph run waits much longer; the plant's own count of timeouts is still read from its summary.
LOCKSTEP_TIMEOUT_S = 120.0


class GraphRunError(CartpoleError):
    """A graph run could not be made or did not produce a complete bag (names the case and its log)."""


def case_params(case: Case, design, scenario: Scenario, initial_estimate, label: str) -> dict:
    """The parameter-file mapping of one case (module doc)."""
    from cartpole_ros.core.gains import gains_document

    rig_text = yaml.safe_dump(design.rig.as_dict(), sort_keys=True)
    doc = gains_document(design, rig_file=f"{label} (montecarlo case {case.index})",
                         rig_sha256="sha256:" + hashlib.sha256(rig_text.encode()).hexdigest())
    theta0 = case.get("theta0", scenario.theta0)
    doc["plant_node"]["ros__parameters"].update(
        initial_state=[float(scenario.x0), float(theta0), 0.0, 0.0], noise_seed=int(case.noise_seed),
        lockstep_timeout_s=LOCKSTEP_TIMEOUT_S)
    if initial_estimate is not None:  # else the node starts from the first measurement, as simulate()
        doc["observer_node"]["ros__parameters"]["initial_estimate"] = [float(v) for v in initial_estimate]
    doc["controller_node"]["ros__parameters"].update(reference=float(scenario.step),
                                                     theta_trip_rad=float(scenario.theta_trip))
    return doc


def _samples(t_stamp: np.ndarray, values: np.ndarray, rate_hz: float, n: int, what: str, where: str) -> np.ndarray:
    """Values at samples k = 0..n-1 (stamp k / rate_hz); a re-sent sample's repeat is dropped."""
    k = np.rint(t_stamp.astype(np.float64) * rate_hz / 1e9).astype(np.int64)
    order = np.argsort(k, kind="stable")
    k, values = k[order], values[order]
    first = np.concatenate(([True], np.diff(k) > 0)) if k.size else np.zeros(0, bool)
    k, values = k[first], values[first]
    inside = (k >= 0) & (k < n)
    k, values = k[inside], values[inside]
    if k.size != n:
        raise GraphRunError(f"{where}: {what} has {k.size} of the {n} samples of the run")
    return values


def bag_arrays(bag: Path, rate_hz: float, n: int) -> dict[str, np.ndarray]:
    """Per-sample arrays of a recorded run: t, true x/theta, commanded u, estimated x/theta."""
    from cartpole_ros.orchestration.bag.series import load_series

    s = load_series(bag)
    true = _samples(s.true_state.t_stamp, s.true_state.states, rate_hz, n, "/cartpole/true_state", str(bag))
    est = _samples(s.state_estimate.t_stamp, s.state_estimate.states, rate_hz, n, "/cartpole/state_estimate",
                   str(bag))
    u = _samples(s.voltage_cmd.t_stamp, s.voltage_cmd.v, rate_hz, n, "/cartpole/voltage_cmd", str(bag))
    # t_k = k * Ts exactly as simulate() computes it (k / rate_hz differs in the last bit: 1.386 vs
    # 693 * 0.002 = 1.3860000000000001, and fault_time_s then "disagrees" with the fast path).
    ts = 1.0 / rate_hz
    return {"t": np.arange(n) * ts, "x": true[:, 0], "theta": true[:, 1], "u": u,
            "xhat_x": est[:, 0], "xhat_theta": est[:, 1]}


def run_graph_case(case: Case, designs, nominal: RigParams, scenario: Scenario, initial_estimate, out_dir: str,
                   domain_id: int, label: str = "design", python: str = sys.executable,
                   timeout_s: float = DEFAULT_TIMEOUT_S) -> dict[str, Any]:
    """Run one case on the graph; returns its table row (``path`` = "graph", ``bag`` = the bag directory)."""
    inputs = case_inputs(case, nominal, designs["rate_hz"], scenario)
    if inputs["delay_samples"]:
        raise GraphRunError(f"case {case.index}: delay_samples {inputs['delay_samples']} has no counterpart in the "
                            "nodes; the graph path runs delay-free cases only")
    if not 0 <= int(domain_id) <= DOMAIN_ID_MAX:
        raise GraphRunError(f"case {case.index}: ROS_DOMAIN_ID {domain_id} outside 0..{DOMAIN_ID_MAX}")
    d = dataclasses.replace(designs[design_key(inputs["rate_hz"], case.design_overrides())], rig=inputs["rig"])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = f"case-{case.index:06d}"
    bag, params, log = out / name, out / f"{name}.params.yaml", out / f"{name}.log"
    if bag.exists():
        raise GraphRunError(f"{bag} exists: use another output directory or remove it")
    from cartpole_ros.core.gains import dump_gains

    params.write_text(dump_gains(case_params(case, d, scenario, initial_estimate, label)))
    env = dict(os.environ, ROS_DOMAIN_ID=str(int(domain_id)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    argv = [python, "-m", "cartpole_ros.cli.main", "launch", "--params", str(params), "--lockstep",
            "--duration", repr(float(scenario.duration)), "--record", str(bag), "--cpu-affinity", "none"]
    t0 = time.monotonic()
    with log.open("w") as out_log:
        out_log.write(f"# ROS_DOMAIN_ID={domain_id} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST\n# {' '.join(argv)}\n")
        out_log.flush()
        proc = subprocess.Popen(argv, stdout=out_log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=env, start_new_session=True)
        try:
            status = proc.wait(timeout=timeout_s)
        except BaseException:
            _end_group(proc)
            raise
        finally:
            if proc.poll() is None:
                _end_group(proc)
    wall = time.monotonic() - t0
    if status != 0:
        raise GraphRunError(f"case {case.index}: cartpole launch exited {status}; see {log}")
    n = int(round(scenario.duration * inputs["rate_hz"])) + 1
    a = bag_arrays(bag, inputs["rate_hz"], n)
    metrics = run_metrics(a["t"], a["x"], a["theta"], a["u"], a["xhat_x"], a["xhat_theta"], inputs["rig"],
                          scenario, scenario.x0)
    return {"case": case.index, "point": case.point, "noise_seed": case.noise_seed, **dict(case.values),
            **metrics, "_wall_s": wall, "_bag": str(bag), "_domain_id": int(domain_id),
            "lockstep_timeouts": lockstep_timeouts(log)}


def lockstep_timeouts(log: Path) -> int | None:
    """The plant's count of samples advanced without their command (its summary line), None if absent."""
    for line in reversed(log.read_text(errors="replace").splitlines()):
        m = re.search(r"lockstep timeouts: (\d+)", line)
        if m:
            return int(m.group(1))
    return None


def _end_group(proc: subprocess.Popen) -> None:
    """SIGINT the launcher's process group (it stops its nodes), then SIGKILL what is left."""
    end_group(proc, ((signal.SIGINT, 10.0), (signal.SIGKILL, 5.0)))


def compare(fast: dict[str, Any], graph: dict[str, Any]) -> dict[str, float | bool]:
    """Per metric: |graph - fast| (0.0 when equal, also both nan), or equality for the flags."""
    diff: dict[str, float | bool] = {}
    for key in METRIC_COLUMNS:
        a, b = fast.get(key), graph.get(key)
        if isinstance(a, (bool, str)) or isinstance(b, (bool, str)):
            diff[key] = a == b
        else:
            fa, fb = float(a), float(b)
            diff[key] = 0.0 if (math.isnan(fa) and math.isnan(fb)) or fa == fb else abs(fa - fb)
    return diff


__all__ = ["run_graph_case", "case_params", "bag_arrays", "compare", "GraphRunError", "DOMAIN_ID_MAX"]
