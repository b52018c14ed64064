"""Tolerance specs: how each varied key of a Monte-Carlo run is drawn (no rclpy, no Dask).

A spec maps a key to a distribution.  Keys are the rig keys of ``config/rig.yaml``
(:data:`cartpole_ros.core.rig.FIELDS`, friction and noise included), the loop keys
``rate_hz`` (loop rate, Hz: one of a list, each dividing the physics rate) and
``delay_samples`` (transport delay of the command, whole samples), and the scenario
key ``theta0`` (initial pendulum angle, rad).

Forms (YAML file | ``--tol KEY=SPEC`` on the command line)::

    M: 20%                | M=20%           uniform in nominal * (1 +- 0.20)  (also "±20%", "+-20%", {pct: 20})
    cart_viscous_friction: [0, 5.4]
                          | KEY=0:5.4       uniform in [0, 5.4]               (also {range: [0, 5.4]})
    noise_std_x: {normal: [0, 1e-4]}
                          | KEY=normal:0,1e-4   Gaussian, mean, std           ({normal: 5%}: mean nominal, std 5 %)
    rate_hz: {choice: [250, 500]}
                          | KEY=choice:250,500  one of the values, equally likely
    delay_samples: [0, 2] | KEY=0:2         integer keys: a whole number in [0, 2]
    R_a: 1.2              | KEY=1.2         fixed at this value (not varied)

A YAML file holds ``tolerances: {KEY: SPEC, ...}`` (or the mapping itself).  Everything
is checked before a case runs: unknown key, malformed spec, a bound outside the key's
physical range, a percentage of a zero nominal value -> :class:`SpecError`, one line
naming the source and the key.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import FIELDS as RIG_FIELDS
from cartpole_ros.core.paths import read_yaml

PHYSICS_RATE_HZ = 5000.0  # simulate()'s and plant_node's default integration rate
LOOP_KEYS = {
    "rate_hz": "loop rate, Hz (a divisor of the physics rate 5000 Hz)",
    "delay_samples": "transport delay of the command, whole samples (>= 0)",
}
SCENARIO_KEYS = {"theta0": "initial pendulum angle, rad"}
INTEGER_KEYS = frozenset({"encoder_counts_cart", "encoder_counts_pendulum", "delay_samples"})
CHOICE_ONLY_KEYS = frozenset({"rate_hz"})
ALL_KEYS = tuple(RIG_FIELDS) + tuple(LOOP_KEYS) + tuple(SCENARIO_KEYS)


class SpecError(CartpoleError):
    """A tolerance spec is malformed or physically impossible (names source and key)."""


def describe(key: str) -> str:
    if key in RIG_FIELDS:
        return RIG_FIELDS[key][0]
    return LOOP_KEYS.get(key) or SCENARIO_KEYS[key]


def check_value(key: str, value: float, where: str) -> None:
    """Raise SpecError when ``value`` is not a possible value of ``key``."""
    if not math.isfinite(value):
        raise SpecError(f"{where}: '{key}' value must be finite, got {value}")
    if key in RIG_FIELDS:
        check, need = RIG_FIELDS[key][1]
        if not check(value):
            raise SpecError(f"{where}: '{key}' ({describe(key)}) must be {need}, got {value:g}")
    elif key == "rate_hz":
        if value <= 0 or abs(PHYSICS_RATE_HZ / value - round(PHYSICS_RATE_HZ / value)) > 1e-9:
            raise SpecError(f"{where}: 'rate_hz' {value:g} must divide the physics rate "
                            f"{PHYSICS_RATE_HZ:g} Hz (e.g. 250, 500, 1000)")
    elif key == "delay_samples":
        if value < 0 or not float(value).is_integer():
            raise SpecError(f"{where}: 'delay_samples' must be a whole number >= 0, got {value:g}")
    elif key == "theta0":
        if abs(value) >= math.pi / 2:
            raise SpecError(f"{where}: 'theta0' must be within +-pi/2 rad, got {value:g}")
    if key in INTEGER_KEYS and not float(value).is_integer():
        raise SpecError(f"{where}: '{key}' ({describe(key)}) must be a whole number, got {value:g}")


@dataclass(frozen=True)
class Dist:
    """One key's distribution.

    kind: "fixed" (a), "pct" (a = fraction, uniform in nominal*(1 +- a)), "uniform" [a, b],
    "normal" (mean a, std b; ``relative``: mean nominal, std b * nominal), "choice" (values).
    """

    key: str
    kind: str
    a: float = 0.0
    b: float = 0.0
    values: tuple[float, ...] = ()
    relative: bool = False

    def bounds(self, nominal: float) -> tuple[float, float] | None:
        """The range a draw can take (None: unbounded, a normal)."""
        if self.kind == "fixed":
            return self.a, self.a
        if self.kind == "pct":
            return nominal * (1 - self.a), nominal * (1 + self.a)
        if self.kind == "uniform":
            return self.a, self.b
        if self.kind == "choice":
            return min(self.values), max(self.values)
        return None

    def varies(self, nominal: float) -> bool:
        lo_hi = self.bounds(nominal)
        return lo_hi is None or lo_hi[0] != lo_hi[1]

    def draw(self, rng, nominal: float) -> float:
        """One value (``rng``: numpy Generator).  Integer keys come out whole."""
        if self.kind == "fixed":
            return self.a
        if self.kind == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        if self.key in INTEGER_KEYS:  # uniform over the whole numbers in [a, b]
            return float(rng.integers(int(self.a), int(self.b) + 1))
        if self.kind == "pct":
            return nominal * (1.0 + self.a * (2.0 * rng.random() - 1.0))
        if self.kind == "uniform":
            return self.a + (self.b - self.a) * rng.random()
        mean, std = (nominal, self.b * nominal) if self.relative else (self.a, self.b)
        return mean + std * float(rng.standard_normal())

    def text(self) -> str:
        """The spec as the CLI would take it (for reports)."""
        if self.kind == "fixed":
            return f"{self.a:g}"
        if self.kind == "pct":
            return f"±{100 * self.a:g}%"
        if self.kind == "uniform":
            return f"{self.a:g}:{self.b:g}"
        if self.kind == "choice":
            return "choice:" + ",".join(f"{v:g}" for v in self.values)
        return f"normal:{100 * self.b:g}%" if self.relative else f"normal:{self.a:g},{self.b:g}"


_PCT = re.compile(r"^\s*(?:±|\+-|\+/-)?\s*([0-9.eE+-]+)\s*%\s*$")


def _number(text: Any, where: str, key: str) -> float:
    if isinstance(text, bool):
        raise SpecError(f"{where}: '{key}': expected a number, got {text!r}")
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise SpecError(f"{where}: '{key}': expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise SpecError(f"{where}: '{key}': numbers must be finite, got {text!r}")
    return value


def _numbers(items: Any, where: str, key: str, count: int | None = None) -> tuple[float, ...]:
    if isinstance(items, str):
        items = [s for s in items.split(",")]
    if not isinstance(items, (list, tuple)) or not items:
        raise SpecError(f"{where}: '{key}': expected a list of numbers, got {items!r}")
    values = tuple(_number(v, where, key) for v in items)
    if count is not None and len(values) != count:
        raise SpecError(f"{where}: '{key}': expected {count} numbers, got {len(values)}")
    return values


def _pct(text: str, where: str, key: str) -> float:
    m = _PCT.match(text)
    if not m:
        raise SpecError(f"{where}: '{key}': cannot read {text!r} as a percentage (e.g. 20%)")
    pct = _number(m.group(1), where, key)
    if pct < 0:
        raise SpecError(f"{where}: '{key}': the percentage must be >= 0, got {pct:g}")
    return pct / 100.0


def parse_dist(key: str, spec: Any, where: str) -> Dist:
    """One key's spec (a YAML value or the text after ``KEY=``) -> Dist (not yet checked against the nominal)."""
    if key not in ALL_KEYS:
        raise SpecError(f"{where}: unknown key '{key}' (known: {', '.join(ALL_KEYS)})")
    if isinstance(spec, Mapping):
        if len(spec) != 1:
            raise SpecError(f"{where}: '{key}': a mapping spec has exactly one of pct, range, uniform, normal, "
                            f"choice; got {sorted(map(str, spec))}")
        (kind, arg), = spec.items()
        kind = str(kind)
        if kind in ("pct", "percent"):
            dist = Dist(key, "pct", _number(arg, where, key) / 100.0)
        elif kind in ("range", "uniform"):
            a, b = _numbers(arg, where, key, 2)
            dist = Dist(key, "uniform", a, b)
        elif kind == "normal":
            if isinstance(arg, str) and "%" in arg:
                dist = Dist(key, "normal", 0.0, _pct(arg, where, key), relative=True)
            else:
                a, b = _numbers(arg, where, key, 2)
                dist = Dist(key, "normal", a, b)
        elif kind == "choice":
            dist = Dist(key, "choice", values=_numbers(arg, where, key))
        else:
            raise SpecError(f"{where}: '{key}': unknown distribution '{kind}' (pct, range, uniform, normal, choice)")
    elif isinstance(spec, (list, tuple)):
        a, b = _numbers(spec, where, key, 2)
        dist = Dist(key, "uniform", a, b)
    elif isinstance(spec, (int, float)) and not isinstance(spec, bool):
        dist = Dist(key, "fixed", _number(spec, where, key))
    elif isinstance(spec, str):
        text = spec.strip()
        if "%" in text and not text.startswith("normal:"):
            dist = Dist(key, "pct", _pct(text, where, key))
        elif text.startswith("normal:"):
            arg = text[len("normal:"):]
            if "%" in arg:
                dist = Dist(key, "normal", 0.0, _pct(arg, where, key), relative=True)
            else:
                a, b = _numbers(arg, where, key, 2)
                dist = Dist(key, "normal", a, b)
        elif text.startswith("choice:"):
            dist = Dist(key, "choice", values=_numbers(text[len("choice:"):], where, key))
        elif ":" in text:
            a, b = _numbers(text.split(":"), where, key, 2)
            dist = Dist(key, "uniform", a, b)
        else:
            dist = Dist(key, "fixed", _number(text, where, key))
    else:
        raise SpecError(f"{where}: '{key}': cannot read {spec!r} as a tolerance (20%, [lo, hi], "
                        "{normal: [mean, std]}, {choice: [...]} or a number)")
    _check_shape(dist, where)
    return dist


def _check_shape(d: Dist, where: str) -> None:
    if d.key in CHOICE_ONLY_KEYS and d.kind not in ("fixed", "choice"):
        raise SpecError(f"{where}: '{d.key}' takes a value or a choice (e.g. choice:250,500), not a {d.kind}")
    if d.key in INTEGER_KEYS and d.kind in ("pct", "normal"):
        raise SpecError(f"{where}: '{d.key}' is a whole number: give a value, a range lo:hi or a choice, "
                        f"not a {d.kind}")
    if d.kind == "uniform" and d.a > d.b:
        raise SpecError(f"{where}: '{d.key}': range {d.a:g}:{d.b:g} has lo > hi")
    if d.kind == "normal" and not d.b > 0:
        raise SpecError(f"{where}: '{d.key}': the normal's standard deviation must be > 0, got {d.b:g}")
    if d.kind == "pct" and d.a == 0:
        raise SpecError(f"{where}: '{d.key}': 0% varies nothing; give the value instead")


def check_against_nominal(spec: Mapping[str, Dist], nominal: Mapping[str, float], where: str = "tolerances") -> None:
    """Every value a spec can draw must be possible for its key (normals: checked per draw)."""
    for key, d in spec.items():
        nom = nominal[key]
        if d.kind == "pct" and nom == 0:
            raise SpecError(f"{where}: '{key}': a percentage of the nominal value 0 varies nothing; "
                            f"give a range (e.g. {key}=0:1)")
        if d.kind == "normal" and d.relative and nom == 0:
            raise SpecError(f"{where}: '{key}': a relative normal of the nominal value 0 varies nothing; "
                            f"give normal:MEAN,STD")
        if d.kind == "choice":
            for v in d.values:
                check_value(key, v, where)
        else:
            bounds = d.bounds(nom)
            if bounds is not None:
                for v in bounds:
                    check_value(key, v, where)


def load_spec_file(path: str | Path) -> dict[str, Dist]:
    """A YAML tolerance file: ``tolerances: {KEY: SPEC}`` or the mapping itself."""
    path = Path(path)
    data = read_yaml(path, "tolerance file", SpecError)
    if isinstance(data, Mapping) and set(map(str, data)) == {"tolerances"}:
        data = data["tolerances"]
    if not isinstance(data, Mapping) or not data:
        raise SpecError(f"{path}: expected a mapping 'tolerances: {{KEY: SPEC, ...}}'")
    return {str(k): parse_dist(str(k), v, str(path)) for k, v in data.items()}


def parse_cli_tolerances(items: Sequence[str]) -> dict[str, Dist]:
    """``["M=20%", "cart_viscous_friction=0:5.4"]`` -> {key: Dist}; a key given twice is an error."""
    out: dict[str, Dist] = {}
    for item in items:
        key, sep, spec = item.partition("=")
        key = key.strip()
        if not sep or not key or not spec.strip():
            raise SpecError(f"--tol {item!r}: expected KEY=SPEC, e.g. M=20% or cart_viscous_friction=0:5.4")
        if key in out:
            raise SpecError(f"--tol: key '{key}' given twice")
        out[key] = parse_dist(key, spec, f"--tol {key}")
    return out


def merge(file_spec: Mapping[str, Dist], cli_spec: Mapping[str, Dist]) -> dict[str, Dist]:
    """The file's tolerances with the command line's on top (a CLI key replaces the file's)."""
    merged = dict(file_spec)
    merged.update(cli_spec)
    return merged


def ordered(spec: Mapping[str, Dist]) -> list[Dist]:
    """Keys in the fixed order of :data:`ALL_KEYS`: draws do not depend on how the spec was written."""
    return [spec[k] for k in ALL_KEYS if k in spec]


__all__ = ["Dist", "SpecError", "ALL_KEYS", "LOOP_KEYS", "SCENARIO_KEYS", "INTEGER_KEYS", "parse_dist",
           "parse_cli_tolerances", "load_spec_file", "merge", "check_against_nominal", "check_value", "ordered",
           "describe", "PHYSICS_RATE_HZ"]
