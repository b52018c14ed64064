"""A whole run: fast path over every case, graph path over a chosen few, table and report.

Output directory ``OUT``::

    results.csv          one row per case (written as cases finish, sorted at the end)
    results.parquet      the same, when pyarrow is installed
    graph.csv            the graph-path runs: their metrics from the bag and whether they agree with simulate()
    graph/case-NNNNNN/   the bag of each graph run (with params.yaml): cartpole analyze / plot / play it
    summary.md, *.png    the report (:mod:`.report`)
    run.yaml             what was run (design, scenario, tolerances, seed, cluster)
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

import numpy as np
import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.tools.montecarlo import report as rep
from cartpole_ros.tools.montecarlo.cases import Case, case_generator
from cartpole_ros.tools.montecarlo.designs import DesignSource
from cartpole_ros.tools.montecarlo.evaluate import METRIC_COLUMNS, Scenario, evaluate_fast, make_designs
from cartpole_ros.tools.montecarlo.results import TableWriter, columns, write_parquet, write_sorted
from cartpole_ros.tools.montecarlo.runner import Progress, open_cluster, run_all
from cartpole_ros.tools.montecarlo.spec import Dist

GRAPH_SELECT = ("worst", "random")
N_WORST_PLOTTED = 5


class RunError(CartpoleError):
    """A run cannot start as asked (names the option or path)."""


@dataclass
class RunConfig:
    command: str
    source: DesignSource
    scenario: Scenario
    spec: dict[str, Dist]
    cases: list[Case]
    varied: list[str]
    seed: int
    out: Path
    graph: int = 0
    graph_select: str = "worst"
    domain_base: int = 30
    scheduler: str | None = None
    workers: int | None = None
    title: str = ""
    settings: dict[str, Any] = field(default_factory=dict)
    grid_keys: list[str] = field(default_factory=list)


def fast_task(case: Case, designs, nominal, scenario, initial_estimate) -> dict[str, Any]:
    return evaluate_fast(case, designs, nominal, scenario, initial_estimate)


def graph_task(case: Case, designs, nominal, scenario, initial_estimate, *, out_dir: str, label: str,
               domain_id: int, fast_row: dict[str, Any]) -> dict[str, Any]:
    """One graph run, compared with its fast-path row; a failed run comes back as a row with ``error``."""
    from cartpole_ros.tools.montecarlo.graph import compare, run_graph_case

    try:
        row = run_graph_case(case, designs, nominal, scenario, initial_estimate, out_dir, domain_id, label)
    except CartpoleError as exc:
        return {"case": case.index, "_domain_id": domain_id, "error": str(exc), "agree": False}
    diff = compare(fast_row, row)
    row["agree"] = all(v is True or v == 0.0 for v in diff.values())
    row["differs"] = ", ".join(k for k, v in diff.items() if not (v is True or v == 0.0))
    row["bag"] = row.pop("_bag")
    return row


def select_graph_cases(rows: list[dict[str, Any]], cases: list[Case], n: int, how: str, seed: int) -> list[Case]:
    """``n`` cases for the graph path: the worst (:func:`.report.severity`) or drawn at random
    (seeded), among the cases without a transport delay (the nodes have none)."""
    by_index = {c.index: c for c in cases}
    eligible = [r for r in rows if not r.get("delay_samples")]
    if how == "worst":
        chosen = sorted(eligible, key=lambda r: (rep.severity(r), r["case"]))[:n]
    else:
        rng = case_generator(seed, -1 % (2**32))
        idx = sorted(int(i) for i in rng.choice(len(eligible), size=min(n, len(eligible)), replace=False))
        chosen = [sorted(eligible, key=lambda r: r["case"])[i] for i in idx]
    return [by_index[int(r["case"])] for r in chosen]


def execute(cfg: RunConfig, log: Callable[[str], None] = print, status: TextIO | None = None) -> int:
    """Run everything; returns the exit status (0, or 130 when interrupted)."""
    out = cfg.out
    if (out / "results.csv").exists():
        raise RunError(f"{out}/results.csv exists: give another -o DIR or remove it")
    nominal = cfg.source.rig
    cols = columns(cfg.varied)
    designs = make_designs(cfg.source, cfg.cases)
    cluster = open_cluster(cfg.scheduler, cfg.workers)  # before anything is written: a bad --scheduler leaves no trace
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.yaml").write_text(yaml.safe_dump({"command": cfg.command,
                                                      **{k: str(v) for k, v in cfg.settings.items()}},
                                                     sort_keys=False, allow_unicode=True))
        log(f"{cfg.command}: {len(cfg.cases)} cases on {cluster.description}; results -> {out / 'results.csv'}")
        writer = TableWriter(out / "results.csv", cols)
        try:
            outcome = run_all(cluster, fast_task, cfg.cases,
                              (designs, nominal, cfg.scenario, cfg.source.initial_estimate), writer.add,
                              Progress(len(cfg.cases), status))
        finally:
            writer.close()
        rows = outcome.rows
        write_sorted(out / "results.csv", rows, cols)
        for e in outcome.errors[:5]:
            log(f"  case failed: {e}")
        if outcome.interrupted:
            log(f"interrupted: {len(rows)} of {len(cfg.cases)} cases finished and are in {out / 'results.csv'}; "
                "no report")
            return 130
        rate = len(rows) / outcome.wall_s if outcome.wall_s > 0 else math.nan
        log(f"fast path: {len(rows)} cases in {outcome.wall_s:.1f} s wall ({rate:.2f} cases/s)"
            + (f", {len(outcome.errors)} failed" if outcome.errors else ""))
        log(write_parquet(out / "results.parquet", rows, cols))
        graph_rows: list[dict[str, Any]] = []
        if cfg.graph and rows:
            graph_rows = _graph_path(cfg, cluster, designs, rows, log, status)
            if graph_rows is None:
                return 130
    finally:
        cluster.close()
    _report(cfg, rows, graph_rows, log)
    return 0


def _graph_path(cfg: RunConfig, cluster, designs, rows, log, status):
    out = cfg.out
    chosen = select_graph_cases(rows, cfg.cases, cfg.graph, cfg.graph_select, cfg.seed)
    if not chosen:
        log("graph path: no case without a transport delay to run")
        return []
    if cfg.domain_base + len(chosen) - 1 > 101:
        raise RunError(f"--domain-base {cfg.domain_base} + {len(chosen)} graph runs exceeds ROS_DOMAIN_ID 101")
    fast_by_case = {r["case"]: r for r in rows}
    log(f"graph path: {len(chosen)} {cfg.graph_select} case(s) through the node graph in lockstep, "
        f"ROS_DOMAIN_ID {cfg.domain_base}..{cfg.domain_base + len(chosen) - 1}, bags -> {out / 'graph'}")
    gcols = ["case", "_domain_id", *[c for c in columns(cfg.varied) if c not in ("case",)], "agree", "differs",
             "lockstep_timeouts", "_wall_s", "bag", "error"]
    writer = TableWriter(out / "graph.csv", gcols)
    try:
        outcome = run_all(
            cluster, graph_task, chosen,
            (designs, cfg.source.rig, cfg.scenario, cfg.source.initial_estimate), writer.add,
            Progress(len(chosen), status, label="graph runs"),
            kwargs_for=lambda i, c: {"out_dir": str(out / "graph"), "label": cfg.source.label,
                                     "domain_id": cfg.domain_base + i, "fast_row": fast_by_case[c.index]})
    finally:
        writer.close()
    grows = outcome.rows
    write_sorted(out / "graph.csv", grows, gcols)
    if outcome.interrupted:
        log(f"interrupted: {len(grows)} of {len(chosen)} graph runs finished, in {out / 'graph.csv'}; no report")
        return None
    ok = [g for g in grows if "error" not in g]
    walls = [g["_wall_s"] for g in ok]
    per_min = 60.0 * len(ok) / outcome.wall_s if outcome.wall_s > 0 else math.nan
    agree = sum(bool(g.get("agree")) for g in ok)
    log(f"graph path: {len(ok)} runs in {outcome.wall_s:.1f} s wall ({per_min:.2f} runs/min; "
        f"{np.median(walls) if walls else math.nan:.1f} s median per run); {agree} of {len(ok)} agree with "
        "simulate() on every metric")
    for g in grows:
        if "error" in g:
            log(f"  graph case {g['case']}: {g['error']}")
        elif not g["agree"]:
            log(f"  graph case {g['case']}: differs from simulate() in {g['differs']}"
                + (f" (the plant advanced {g['lockstep_timeouts']} sample(s) without their command: "
                   "lockstep timeouts on a loaded machine)" if g.get("lockstep_timeouts") else ""))
    return grows


def _report(cfg: RunConfig, rows, graph_rows, log) -> None:
    from cartpole_ros.core.simulate import simulate

    out = cfg.out
    rows = sorted(rows, key=lambda r: r["case"])
    keys = [k for k in columns(cfg.varied)[3:] if k not in METRIC_COLUMNS]
    figures = []
    for path in (rep.plot_success(out / "success_vs_params.png", rows, keys),
                 rep.plot_distributions(out / "distributions.png", rows)):
        if path is not None:
            figures.append(path.name)
    worst = sorted(rows, key=lambda r: (rep.severity(r), r["case"]))[:N_WORST_PLOTTED]
    designs = make_designs(cfg.source, cfg.cases)
    traces = []
    by_index = {c.index: c for c in cfg.cases}
    import dataclasses

    from cartpole_ros.tools.montecarlo.evaluate import case_inputs, design_key

    for r in worst:
        case = by_index[int(r["case"])]
        inp = case_inputs(case, cfg.source.rig, designs["rate_hz"], cfg.scenario)
        d = dataclasses.replace(designs[design_key(inp["rate_hz"], case.design_overrides())], rig=inp["rig"])
        try:
            res = simulate(d, cfg.scenario.duration, cfg.scenario.step, initial_state=inp["initial_state"],
                           initial_estimate=cfg.source.initial_estimate, seed=case.noise_seed,
                           delay_samples=inp["delay_samples"])
        except FloatingPointError:
            continue
        n = int(r["samples"]) if math.isfinite(r["samples"]) and r["samples"] > 0 else res.t.size
        res.t, res.state = res.t[:n], res.state[:n]
        traces.append((f"case {case.index}" + (f" ({r['fault']} fault)" if r["fault"] else ""), res))
    p = rep.plot_worst(out / "worst_cases.png", traces)
    if p is not None:
        figures.append(p.name)
    drivers = rep.drivers(rows, keys) if rows else []
    meta = {"command": f"cartpole {cfg.command}", "title": cfg.title, "settings": cfg.settings,
            "grid_keys": cfg.grid_keys}
    (out / "summary.md").write_text(rep.summary_markdown(meta, rows, keys, drivers, worst, graph_rows, figures))
    n = len(rows)
    held = sum(bool(r["held"]) for r in rows)
    lo, hi = rep.wilson(held, n)
    log(f"held: {held} of {n} cases = {100 * held / max(n, 1):.1f} % (95 % interval {100 * lo:.1f}-{100 * hi:.1f} %)")
    if drivers and math.isfinite(drivers[0]["spearman_fail"]):
        d = drivers[0]
        log(f"failures follow {d['key']} most (Spearman rho {d['spearman_fail']:+.2f}; failed in the low third "
            f"{100 * d['fail_rate_low_third']:.0f} %, high third {100 * d['fail_rate_high_third']:.0f} %)")
    worst_bag = next((g["bag"] for g in sorted((g for g in graph_rows if "bag" in g),
                                               key=lambda g: (rep.severity(g), g["case"]))), None)
    if worst_bag:
        log(f"worst graph case's bag: {worst_bag} (cartpole analyze {worst_bag})")
    log(f"wrote {out / 'summary.md'} and {', '.join(figures)}")


__all__ = ["RunConfig", "RunError", "execute", "select_graph_cases", "fast_task", "graph_task", "GRAPH_SELECT"]
