"""``cartpole sweep``: a grid over design weights, rig keys and loop conditions (docs/montecarlo.md)."""

from __future__ import annotations

import sys
from pathlib import Path

from cartpole_ros.cli.commands.montecarlo import add_common_arguments, prepare, settings

DEFAULT_OUT = "cartpole_sweep"


def register(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="a grid of designs / rigs / loop conditions (one design per grid point), on Dask",
        description="Evaluate every point of a grid (the product of the --grid axes): design weights q1..q4, r "
        "(one design per grid point), rig keys, rate_hz, delay_samples, theta0; each point --draws times over "
        "the tolerances. Same outputs as cartpole montecarlo; the 'point' column names the grid point. "
        "See docs/montecarlo.md.",
    )
    p.add_argument("--grid", metavar="KEY=VALUES", action="append", default=[], required=True,
                   help="one axis (repeatable): q1=1,5,15 (the values), M=0.8:1.3:6 (6 points, ends included), "
                   "l=±20%%:5 (5 points over nominal ±20 %%)")
    p.add_argument("--draws", metavar="N", type=int, default=1,
                   help="cases per grid point drawn from the tolerances (default %(default)s: with no tolerances, "
                   "each point once)")
    add_common_arguments(p, DEFAULT_OUT)
    p.set_defaults(func=run)


def run(args) -> int:
    from cartpole_ros.tools.montecarlo import cases as mc_cases
    from cartpole_ros.tools.montecarlo.run import RunConfig, execute

    source, scenario, spec, nominal = prepare(args, "sweep")
    axes = [mc_cases.parse_grid_axis(item, nominal) for item in args.grid]
    cases = mc_cases.grid_cases(axes, args.draws, args.seed, spec, nominal)
    varied = [d.key for d in spec.values()] + [k for k, _ in axes]
    points = len(cases) // args.draws
    grid_text = "; ".join(f"{k} = {', '.join(f'{v:g}' for v in vals)}" for k, vals in axes)
    cfg = RunConfig("sweep", source, scenario, spec, cases, varied, args.seed, Path(args.output),
                    graph=args.graph, graph_select=args.graph_select, domain_base=args.domain_base,
                    scheduler=args.scheduler, workers=args.workers,
                    title=f"{points} grid points x {args.draws} draw(s)",
                    settings=settings(args, source, scenario, spec, {"grid": grid_text, "draws per point": args.draws,
                                                                     "cases": len(cases)}),
                    grid_keys=[k for k, _ in axes])
    return execute(cfg, status=sys.stderr)
