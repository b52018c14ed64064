"""``cartpole montecarlo``: a design over rigs drawn from tolerances, on Dask (docs/montecarlo.md)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

DEFAULT_CASES = 200
DEFAULT_OUT = "cartpole_montecarlo"


def add_common_arguments(p: argparse.ArgumentParser, out_default: str) -> None:
    """Options shared by ``montecarlo`` and ``sweep``."""
    g = p.add_argument_group("design under test")
    g.add_argument("--params", metavar="FILE",
                   help="gains file (cartpole design -o) whose discrete gains are tested (default: the package's "
                   "config/gains.yaml, the shipped design, unless --q is given)")
    g.add_argument("--q", metavar="Q1,Q2,Q3,Q4", help="design with these LQR weights instead of a gains file")
    g.add_argument("--r", metavar="R", type=float, default=None, help="with --q: LQR weight on u^2 (default 1)")
    g.add_argument("--observer-poles", metavar="P1,P2,P3,P4",
                   help="with --q: continuous observer poles, rad/s (default -40,-41,-42,-43)")
    g.add_argument("--observer", choices=("place", "kalman"), default=None,
                   help="with --q: pole placement (default) or steady-state Kalman")
    g.add_argument("--rig", metavar="NAME|FILE", help="with --q: nominal rig, a profile name (e.g. quanser_ip02) or a "
                   "rig file (default: the paper's rig)")
    g.add_argument("--rate", metavar="HZ", type=float, default=None, help="with --q: loop rate (default 500)")
    g = p.add_argument_group("tolerances and loop conditions")
    g.add_argument("--tolerances", metavar="FILE",
                   help="YAML file 'tolerances: {KEY: SPEC}' (KEY: a rig key, rate_hz, delay_samples, theta0)")
    g.add_argument("--tol", metavar="KEY=SPEC", action="append", default=[],
                   help="one key's tolerance, on top of the file (repeatable): M=20%%, cart_viscous_friction=0:5.4, "
                   "noise_std_x=normal:0,1e-4, rate_hz=choice:250,500, delay_samples=0:2, R_a=1.2")
    g.add_argument("--seed", metavar="S", type=int, default=0,
                   help="master seed: case i draws from SeedSequence([S, i]) (default %(default)s)")
    g = p.add_argument_group("scenario (every case)")
    g.add_argument("--duration", metavar="S", type=float, default=10.0, help="simulated seconds (default %(default)s)")
    g.add_argument("--step", metavar="M", type=float, default=0.5,
                   help="reference from t = 0, m (default %(default)s; within 80 %% of the rail)")
    g.add_argument("--theta0", metavar="RAD", type=float, default=0.02,
                   help="initial pendulum angle, rad (default %(default)s)")
    g.add_argument("--x0", metavar="M", type=float, default=0.0, help="initial cart position, m (default 0)")
    g.add_argument("--theta-trip", metavar="RAD", type=float, default=None,
                   help="controller trip angle, rad (default: the gains file's theta_trip_rad, else 0.35)")
    g = p.add_argument_group("graph path (real node graph in lockstep, recorded)")
    g.add_argument("--graph", metavar="N", type=int, default=0,
                   help="also run N cases through the node graph in lockstep, each recorded, on its own "
                   "ROS_DOMAIN_ID (default 0)")
    g.add_argument("--graph-select", choices=("worst", "random"), default="worst",
                   help="which cases --graph runs: the worst of the fast path (default) or a seeded random pick")
    g.add_argument("--domain-base", metavar="ID", type=int, default=30,
                   help="graph run j uses ROS_DOMAIN_ID ID + j (default %(default)s; at most 101)")
    g = p.add_argument_group("Dask")
    g.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="an existing Dask scheduler (default: a LocalCluster on this machine)")
    g.add_argument("--workers", metavar="N", type=int, default=None,
                   help="LocalCluster worker processes (default: one per core); with --scheduler: wait for N workers")
    p.add_argument("-o", "--output", metavar="DIR", default=out_default,
                   help="output directory (default %(default)s; refused if it already holds results.csv)")


def register(sub) -> None:
    p = sub.add_parser(
        "montecarlo",
        help="how often does a design hold the pendulum over rigs drawn from tolerances (Dask)",
        description="Evaluate a design over rigs drawn from stated tolerances and loop conditions: every case "
        "through the ideal loop simulate() on a Dask cluster, the worst (or random) few also through the real "
        "node graph in lockstep; a table (CSV, Parquet with pyarrow) and a report (PNG + markdown). "
        "See docs/montecarlo.md.",
    )
    p.add_argument("--cases", metavar="N", type=int, default=DEFAULT_CASES,
                   help="number of cases (default %(default)s)")
    p.add_argument("--bench", action="store_true",
                   help="benchmark instead: the cases on 1 and on 2 LocalCluster workers (cases/s), and --graph N "
                   "graph runs (runs/min)")
    add_common_arguments(p, DEFAULT_OUT)
    p.set_defaults(func=run)


def _positive_int(value: int, option: str) -> int:
    from cartpole_ros.core.errors import CartpoleError

    if value < 0:
        raise CartpoleError(f"{option} must be >= 0, got {value}")
    return value


def design_source(args):
    """The design under test from --params or --q & co."""
    from cartpole_ros.core.design import DEFAULT_OBSERVER_POLES, DEFAULT_R, DEFAULT_RATE_HZ, parse_floats
    from cartpole_ros.core.errors import CartpoleError
    from cartpole_ros.tools.montecarlo import designs
    from cartpole_ros.core.paths import config_path

    with_q = [o for o, v in (("--r", args.r), ("--observer-poles", args.observer_poles), ("--observer", args.observer),
                             ("--rig", args.rig), ("--rate", args.rate)) if v is not None]
    if args.q is None:
        if with_q:
            raise CartpoleError(f"{', '.join(with_q)} need(s) --q (a gains file carries its own design)")
        if args.params:
            return designs.from_gains_file(args.params)
        return designs.from_gains_file(config_path("gains.yaml"), "config/gains.yaml (the shipped design)")
    if args.params:
        raise CartpoleError("give --params FILE or --q Q1,Q2,Q3,Q4, not both")
    from cartpole_ros.core.rigs import resolve_rig

    ref = resolve_rig(args.rig)  # a profile name (config/rigs/, user rigs) or a file
    rig = ref.rig
    q = parse_floats(args.q, 4, "--q")
    poles = parse_floats(args.observer_poles, 4, "--observer-poles") if args.observer_poles else DEFAULT_OBSERVER_POLES
    return designs.from_options(rig, ref.name, q, DEFAULT_R if args.r is None else args.r, poles,
                                args.observer or "place", DEFAULT_RATE_HZ if args.rate is None else args.rate)


def prepare(args, command: str):
    """Design, scenario, tolerances, checked against each other; returns (source, scenario, spec, nominal)."""
    from cartpole_ros.tools.montecarlo import cases as mc_cases
    from cartpole_ros.tools.montecarlo import spec as mc_spec
    from cartpole_ros.tools.montecarlo.designs import check_theta_trip
    from cartpole_ros.tools.montecarlo.evaluate import Scenario

    source = design_source(args)
    file_spec = mc_spec.load_spec_file(args.tolerances) if args.tolerances else {}
    spec = mc_spec.merge(file_spec, mc_spec.parse_cli_tolerances(args.tol))
    trip = check_theta_trip(args.theta_trip if args.theta_trip is not None else source.theta_trip_rad)
    scenario = Scenario(duration=args.duration, step=args.step, theta0=args.theta0, x0=args.x0, theta_trip=trip)
    scenario.check(source.rig)
    nominal = mc_cases.nominal_values(source.rig, source.rate_hz, scenario.theta0)
    mc_spec.check_against_nominal(spec, nominal, args.tolerances or "--tol")
    _positive_int(args.graph, "--graph")
    from cartpole_ros.core.errors import CartpoleError

    if not 0 <= args.domain_base <= 101:
        raise CartpoleError(f"--domain-base must be in 0..101, got {args.domain_base}")
    if args.scheduler:
        from cartpole_ros.tools.montecarlo.runner import parse_scheduler

        parse_scheduler(args.scheduler)
    if args.workers is not None and args.workers < 1:
        raise CartpoleError(f"--workers must be >= 1, got {args.workers}")
    return source, scenario, spec, nominal


def settings(args, source, scenario, spec, extra: dict) -> dict:
    s = {
        "design": source.label + f" (q = {', '.join(f'{v:g}' for v in source.q)}, r = {source.r:g}, "
        f"observer {source.observer} {', '.join(f'{v:g}' for v in source.observer_poles)}, {source.rate_hz:g} Hz)",
        "scenario": f"reference {scenario.step:g} m from t = 0, x0 = {scenario.x0:g} m, theta0 = {scenario.theta0:g} "
        f"rad, {scenario.duration:g} simulated s, trip at |theta_hat| > {scenario.theta_trip:g} rad or |x_hat| "
        "beyond the rail",
        "tolerances": ", ".join(f"{d.key} {d.text()}" for d in spec.values()) or "none (the nominal rig)",
        "seed": args.seed,
    }
    s.update(extra)
    s["Dask"] = args.scheduler or (f"LocalCluster, {args.workers} worker{'s' if args.workers > 1 else ''}" if args.workers else "LocalCluster, one worker per core")
    return s


def run(args) -> int:
    from cartpole_ros.core.errors import CartpoleError
    from cartpole_ros.tools.montecarlo import cases as mc_cases
    from cartpole_ros.tools.montecarlo.run import RunConfig, execute

    if args.cases < 1:
        raise CartpoleError(f"--cases must be >= 1, got {args.cases}")
    source, scenario, spec, nominal = prepare(args, "montecarlo")
    cases = mc_cases.montecarlo_cases(args.cases, args.seed, spec, nominal)
    varied = [d.key for d in spec.values()]
    cfg = RunConfig("montecarlo", source, scenario, spec, cases, varied, args.seed, Path(args.output),
                    graph=args.graph, graph_select=args.graph_select, domain_base=args.domain_base,
                    scheduler=args.scheduler, workers=args.workers,
                    title=f"{args.cases} rigs drawn from the tolerances",
                    settings=settings(args, source, scenario, spec, {"cases": args.cases}))
    if args.bench:
        from cartpole_ros.tools.montecarlo.bench import bench

        if args.scheduler:
            raise CartpoleError("--bench measures LocalClusters of 1 and 2 workers; it takes no --scheduler")
        bench(cfg, graph_runs=args.graph)
        return 0
    return execute(cfg, status=sys.stderr)
