"""``cartpole montecarlo --bench``: fast-path cases per second on 1 and on 2 Dask workers, and
graph-path runs per minute.  Prints figures; never used as a test.

The same cases run on a LocalCluster of 1 worker, then of 2 (each started and warmed
up before the clock starts: one case per worker first, so imports and the scatter of the
designs are not timed).  The machine's load average is printed next to each figure: on a
shared machine the figure is what this machine gave then, not what the code can do.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable

from cartpole_ros.tools.montecarlo.results import cell
from cartpole_ros.tools.montecarlo.run import RunConfig, fast_task, graph_task
from cartpole_ros.tools.montecarlo.runner import open_cluster, run_all


def _load() -> str:
    try:
        a, b, c = os.getloadavg()
    except OSError:
        return "load average unknown"
    return f"load average {a:.2f} / {b:.2f} / {c:.2f} (1/5/15 min) on {os.cpu_count()} cores"


def bench(cfg: RunConfig, worker_counts=(1, 2), graph_runs: int = 0, log: Callable[[str], None] = print) -> dict:
    from cartpole_ros.tools.montecarlo.evaluate import make_designs

    designs = make_designs(cfg.source, cfg.cases)
    shared = (designs, cfg.source.rig, cfg.scenario, cfg.source.initial_estimate)
    figures: dict[str, Any] = {"cases": len(cfg.cases), "duration_s": cfg.scenario.duration, "fast": {}}
    log(f"bench: {len(cfg.cases)} cases of {cfg.scenario.duration:g} simulated s each, fast path; {_load()}")
    first_rows = None
    for n in worker_counts:
        cluster = open_cluster(None, n)
        try:
            run_all(cluster, fast_task, cfg.cases[:n], shared, lambda _r: None)  # warm-up, not timed
            t0 = time.monotonic()
            outcome = run_all(cluster, fast_task, cfg.cases, shared, lambda _r: None)
            wall = time.monotonic() - t0
        finally:
            cluster.close()
        # compared as the table writes them (repr, "nan"): nan != nan would make equal rows differ
        rows = sorted((tuple((k, cell(v)) for k, v in r.items() if k != "_wall_s") for r in outcome.rows))
        same = "" if first_rows is None else (", table identical to 1 worker" if rows == first_rows
                                               else ", TABLE DIFFERS from 1 worker")
        first_rows = first_rows or rows
        rate = len(rows) / wall
        figures["fast"][n] = {"wall_s": wall, "cases_per_s": rate, "load": _load()}
        log(f"  {n} worker{'s' if n > 1 else ''}: {len(rows)} cases in {wall:.1f} s = {rate:.2f} cases/s{same}; {_load()}")
    if len(worker_counts) >= 2:
        a, b = worker_counts[0], worker_counts[1]
        speedup = figures["fast"][b]["cases_per_s"] / figures["fast"][a]["cases_per_s"]
        figures["speedup"] = speedup
        log(f"  speed-up {b} vs {a} workers: {speedup:.2f}x (ideal {b / a:g}x)")
    if graph_runs:
        out = Path(cfg.out) / "bench_graph"
        cluster = open_cluster(None, 1)
        try:
            chosen = cfg.cases[:graph_runs]
            fast = {c.index: fast_task(c, *shared) for c in chosen}
            t0 = time.monotonic()
            outcome = run_all(cluster, graph_task, chosen, shared, lambda _r: None,
                              kwargs_for=lambda i, c: {"out_dir": str(out), "label": cfg.source.label,
                                                       "domain_id": cfg.domain_base + i, "fast_row": fast[c.index]})
            wall = time.monotonic() - t0
        finally:
            cluster.close()
        ok = [r for r in outcome.rows if "error" not in r]
        agree = sum(bool(r.get("agree")) for r in ok)
        per_min = 60.0 * len(ok) / wall
        figures["graph"] = {"runs": len(ok), "wall_s": wall, "runs_per_min": per_min, "agree": agree}
        log(f"  graph path, 1 worker: {len(ok)} lockstep runs in {wall:.1f} s = {per_min:.2f} runs/min; "
            f"{agree} of {len(ok)} agree with simulate() on every metric; {_load()}")
        for r in outcome.rows:
            if "error" in r:
                log(f"  graph case {r['case']}: {r['error']}")
    return figures


__all__ = ["bench"]
