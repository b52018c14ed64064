"""The cases of a run: rigs and loop conditions drawn from the tolerances, or a grid (no rclpy, no Dask).

Repeatability: case ``i`` of a run with master seed ``S`` draws from its own generator
``numpy.random.Generator(PCG64(SeedSequence([S, i])))`` - the same values whichever
worker runs it, in whatever order, on however many workers.  Keys are drawn in the
fixed order of :data:`.spec.ALL_KEYS`, after the case's noise seed (the seed of the
plant's measurement-noise generator, ``noise_seed`` of plant_node).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.tools.montecarlo.spec import (ALL_KEYS, INTEGER_KEYS, Dist, SpecError, check_value, describe, ordered,
                                          parse_dist)
from cartpole_ros.core.rig import FIELDS as RIG_FIELDS
from cartpole_ros.core.rig import RigParams

DESIGN_KEYS = {"q1": "LQR weight on x", "q2": "LQR weight on theta", "q3": "LQR weight on xdot",
               "q4": "LQR weight on thetadot", "r": "LQR weight on u^2"}
NOISE_SEED_RANGE = 2**31 - 1  # plant_node's noise_seed is a ROS integer parameter


class CaseError(CartpoleError):
    """Cases cannot be made as asked (names the key or option)."""


@dataclass(frozen=True)
class Case:
    """One evaluation: ``values`` holds every drawn / grid key (rig, loop, scenario, design keys)."""

    index: int
    noise_seed: int
    values: Mapping[str, float] = field(default_factory=dict)
    point: int = 0  # grid point (sweeps); 0 for a Monte-Carlo run

    def rig(self, nominal: RigParams) -> RigParams:
        changes = {k: (int(v) if k in INTEGER_KEYS else float(v)) for k, v in self.values.items() if k in RIG_FIELDS}
        return dataclasses.replace(nominal, **changes) if changes else nominal

    def get(self, key: str, default: float) -> float:
        return float(self.values.get(key, default))

    def design_overrides(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.values.items() if k in DESIGN_KEYS}


def nominal_values(rig: RigParams, rate_hz: float, theta0: float) -> dict[str, float]:
    """The value of every spec key when nothing is varied."""
    values = {k: float(v) for k, v in rig.as_dict().items() if v is not None}  # optional keys unset: None
    values.update(rate_hz=float(rate_hz), delay_samples=0.0, theta0=float(theta0))
    return values


def case_generator(seed: int, index: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(index)])))


def check_normals(spec: Mapping[str, Dist], nominal: Mapping[str, float]) -> None:
    """A normal that reaches impossible values within 6 std is refused up front (use a range)."""
    for key, d in spec.items():
        if d.kind != "normal":
            continue
        mean, std = (nominal[key], d.b * nominal[key]) if d.relative else (d.a, d.b)
        for v in (mean - 6 * std, mean + 6 * std):
            try:
                check_value(key, v, "tolerances")
            except SpecError:
                raise SpecError(f"tolerances: '{key}' ({describe(key)}): normal mean {mean:g} std {std:g} reaches "
                                f"{v:g} within 6 std, which the key cannot take; use a range lo:hi") from None


def draw_case(index: int, seed: int, spec: Sequence[Dist], nominal: Mapping[str, float],
              fixed: Mapping[str, float] | None = None, point: int = 0) -> Case:
    rng = case_generator(seed, index)
    noise_seed = int(rng.integers(NOISE_SEED_RANGE))
    values: dict[str, float] = {}
    for d in spec:
        v = d.draw(rng, nominal[d.key])
        check_value(d.key, v, f"case {index}")
        values[d.key] = v
    if fixed:
        values.update(fixed)
    return Case(index, noise_seed, values, point)


def montecarlo_cases(n: int, seed: int, spec: Mapping[str, Dist], nominal: Mapping[str, float]) -> list[Case]:
    """``n`` cases drawn from ``spec`` around ``nominal`` (see module doc)."""
    if n < 1:
        raise CaseError(f"--cases must be >= 1, got {n}")
    check_normals(spec, nominal)
    dists = ordered(spec)
    return [draw_case(i, seed, dists, nominal) for i in range(n)]


# --------------------------------------------------------------------------- grids (cartpole sweep)
def parse_grid_axis(item: str, nominal: Mapping[str, float]) -> tuple[str, tuple[float, ...]]:
    """``KEY=a,b,c`` (the values), ``KEY=lo:hi:n`` (n points, ends included) or ``KEY=±20%:n``."""
    key, sep, text = item.partition("=")
    key, text = key.strip(), text.strip()
    where = f"--grid {key}"
    if not sep or not key or not text:
        raise CaseError(f"--grid {item!r}: expected KEY=v1,v2,... or KEY=lo:hi:n (e.g. q1=1,5,15 or M=0.8:1.3:6)")
    if key not in ALL_KEYS and key not in DESIGN_KEYS:
        raise CaseError(f"{where}: unknown key '{key}' (known: {', '.join(ALL_KEYS + tuple(DESIGN_KEYS))})")
    parts = text.split(":")
    try:
        if len(parts) == 3:
            lo, hi, n = float(parts[0]), float(parts[1]), parts[2]
            values = _linspace(lo, hi, n, where)
        elif len(parts) == 2 and "%" in parts[0]:
            pct = parse_dist(key, parts[0], where).a if key in ALL_KEYS else None
            if pct is None:
                raise CaseError(f"{where}: percentages apply to rig keys only")
            nom = nominal[key]
            values = _linspace(nom * (1 - pct), nom * (1 + pct), parts[1], where)
        elif len(parts) == 1:
            values = tuple(float(v) for v in text.split(","))
        else:
            raise ValueError
    except ValueError:
        raise CaseError(f"{where}: cannot read {text!r} (v1,v2,... or lo:hi:n or ±P%:n)") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise CaseError(f"{where}: values must be finite numbers, got {text!r}")
    for v in values:
        if key in DESIGN_KEYS:
            if key == "r" and not v > 0 or key != "r" and not v >= 0:
                raise CaseError(f"{where}: '{key}' ({DESIGN_KEYS[key]}) must be {'> 0' if key == 'r' else '>= 0'}, "
                                f"got {v:g}")
        else:
            check_value(key, v, where)
    return key, values


def _linspace(lo: float, hi: float, n_text: str, where: str) -> tuple[float, ...]:
    n = int(n_text)
    if n < 1:
        raise CaseError(f"{where}: the number of points must be >= 1, got {n}")
    if n == 1:
        return (lo,)
    return tuple(float(v) for v in np.linspace(lo, hi, n))


def grid_cases(axes: Sequence[tuple[str, Sequence[float]]], draws: int, seed: int, spec: Mapping[str, Dist],
               nominal: Mapping[str, float]) -> list[Case]:
    """Every grid point (the product of the axes) times ``draws`` draws of the tolerances.

    Case index = point * draws + draw; a grid key overrides the same key of the tolerances.
    """
    if draws < 1:
        raise CaseError(f"--draws must be >= 1, got {draws}")
    keys = [k for k, _ in axes]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise CaseError(f"--grid: key(s) {', '.join(dup)} given twice")
    check_normals(spec, nominal)
    dists = [d for d in ordered(spec) if d.key not in keys]
    cases = []
    for p, point in enumerate(itertools.product(*(v for _, v in axes))):
        fixed = dict(zip(keys, point))
        for j in range(draws):
            i = p * draws + j
            cases.append(draw_case(i, seed, dists, nominal, fixed, point=p))
    return cases


__all__ = ["Case", "CaseError", "DESIGN_KEYS", "montecarlo_cases", "grid_cases", "parse_grid_axis",
           "nominal_values", "case_generator", "draw_case"]
