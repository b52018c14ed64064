"""The design under test and its versions at each loop rate / grid point (no rclpy, no Dask).

A design comes from a gains file (default: the package's ``config/gains.yaml``, the
shipped design) or from ``--q``/``--r``/observer options on a rig file.  At the
gains file's own rate its discrete gains are used exactly as the nodes load them
(K, N-bar, L, Ad, Bd); at another loop rate, or at a sweep's grid point with other
weights, the design is re-made from the file's design record (q, r, observer poles,
observer kind) and its rig block, as ``cartpole design`` would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import RigParams, validate_rig_dict

DEFAULT_THETA_TRIP_RAD = 0.35  # controller_node's default theta_trip_rad


class DesignSourceError(CartpoleError):
    """The design cannot be loaded or made (names the file or option)."""


@dataclass(frozen=True)
class DesignSource:
    """How to make the design at a rate; ``gains`` are the file's discrete gains (None: designed)."""

    rig: RigParams  # the nominal rig the design was made for
    q: tuple[float, ...]
    r: float
    observer_poles: tuple[float, ...]
    observer: str
    rate_hz: float
    label: str  # what the report calls it ("config/gains.yaml", "--q 15,1,0,0")
    theta_trip_rad: float = DEFAULT_THETA_TRIP_RAD
    initial_estimate: tuple[float, ...] | None = None  # None: from the first measurement, as observer_node
    gains: Mapping[str, np.ndarray] | None = None

    def make(self, rate_hz: float | None = None, overrides: Mapping[str, float] | None = None):
        """The :class:`cartpole_ros.core.design.Design` at ``rate_hz`` with weights ``overrides`` (q1..q4, r)."""
        from cartpole_ros.core.design import design

        rate = self.rate_hz if rate_hz is None else float(rate_hz)
        q = list(self.q)
        r = self.r
        for key, value in (overrides or {}).items():
            if key == "r":
                r = float(value)
            else:
                q[int(key[1]) - 1] = float(value)
        made = design(self.rig, tuple(q), r, self.observer_poles, rate, self.observer)
        if self.gains is None or rate != self.rate_hz or tuple(q) != self.q or r != self.r:
            return made
        from cartpole_ros.core.gains import with_file_gains

        return with_file_gains(made, self.gains)  # the file's own gains at its own rate: exactly what the nodes run


def from_gains_file(path: str | Path, label: str | None = None) -> DesignSource:
    """The design of a gains file written by ``cartpole design -o`` (its record says how it was made)."""
    from cartpole_ros.core.gains import GLOBAL, load_gains

    path = Path(path)
    gains = load_gains(path)  # strict: names the file and parameter
    doc = yaml.safe_load(path.read_text())
    common = doc[GLOBAL]["ros__parameters"]
    record = common.get("design")
    if not isinstance(record, dict):
        raise DesignSourceError(f"{path}: no 'design' record under /** (write the file with cartpole design -o)")
    try:
        q = tuple(float(v) for v in record["q"])
        r = float(record["r"])
        poles = tuple(float(v) for v in record["observer_poles"])
        observer = str(record.get("observer", "place"))
    except (KeyError, TypeError, ValueError) as exc:
        raise DesignSourceError(f"{path}: design record incomplete or malformed ({exc})") from None
    rig = validate_rig_dict(common["rig"], f"{path} (/** rig)")
    ctl = doc.get("controller_node", {}).get("ros__parameters", {})
    obs = doc.get("observer_node", {}).get("ros__parameters", {})
    trip = float(ctl.get("theta_trip_rad", DEFAULT_THETA_TRIP_RAD))
    x0 = obs.get("initial_estimate")  # absent: the observer starts from the first measurement (observer.py)
    x0 = None if x0 is None else tuple(float(v) for v in x0)
    return DesignSource(rig, q, r, poles, observer, float(gains["rate_hz"]), label or str(path), trip, x0,
                        {k: gains[k] for k in ("Ad", "Bd", "K", "Nbar", "L")})


def from_options(rig: RigParams, rig_label: str, q, r: float, poles, observer: str, rate_hz: float) -> DesignSource:
    from cartpole_ros.core.design import design

    design(rig, q, r, poles, rate_hz, observer)  # refuse a bad design now, with the design's own message
    label = f"--q {','.join(f'{v:g}' for v in q)} on {rig_label}"
    return DesignSource(rig, tuple(float(v) for v in q), float(r), tuple(float(v) for v in poles), observer,
                        float(rate_hz), label)


def check_theta_trip(value: float) -> float:
    if not (math.isfinite(value) and 0 < value <= math.pi):
        raise DesignSourceError(f"--theta-trip must be in (0, pi] rad, got {value:g}")
    return float(value)


__all__ = ["DesignSource", "DesignSourceError", "from_gains_file", "from_options", "DEFAULT_THETA_TRIP_RAD"]
