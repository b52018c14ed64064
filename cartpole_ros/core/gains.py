"""The ROS 2 parameter file the nodes load (``config/gains.yaml``), no rclpy.

Layout (``node_name: ros__parameters:``; matrices flattened row-major, since
ROS parameters are flat arrays)::

    /**:                    design record, read by every node (read-only)
      ros__parameters:
        design: {q, r, observer_poles, rate_hz, rig_file, rig_sha256, observer, K_continuous, Nbar_continuous, L_continuous}
        rig:    {...every key of config/rig.yaml...}
        Ad: [16], Bd: [4], C: [8]     discrete model at rate_hz (ZOH)
        rate_hz: loop rate
    plant_node:      {sensor_rate_hz, physics_rate_hz, initial_state, command_timeout_s, noise_seed,
                      hold_until_first_command, push_cart_impulse_ns, kick_pendulum_rad_s,
                      lockstep, lockstep_timeout_s}
    observer_node:   {L: [8] discrete predictor gain (eig(Ad - L C) = exp(p Ts)), [initial_estimate],
                      command_timeout_s, lockstep}
    controller_node: {K: [4] discrete LQR gain, Nbar, reference, theta_trip_rad, estimate_timeout_s, lockstep}

(docs/interfaces.md describes every node parameter, with units.)
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import INTEGER_FIELDS, validate_rig_dict

if TYPE_CHECKING:  # the nodes import this module: keep python-control/scipy out of their start-up
    from cartpole_ros.core.design import Design

GLOBAL = "/**"
NODES = ("plant_node", "observer_node", "controller_node")

PLANT_DEFAULTS = {
    "physics_rate_hz": 5000.0,
    "initial_state": [0.0, 0.02, 0.0, 0.0],
    "command_timeout_s": 0.05,
    "noise_seed": 0,
    "hold_until_first_command": True,
    "push_cart_impulse_ns": 0.1,
    "kick_pendulum_rad_s": 0.2,
    "lockstep": False,
    "lockstep_timeout_s": 1.0,
}
# No initial_estimate: the observer starts from the first measurement (observer.py); set it to override.
OBSERVER_DEFAULTS = {"command_timeout_s": 0.05, "lockstep": False}
CONTROLLER_DEFAULTS = {"reference": 0.0, "theta_trip_rad": 0.35, "estimate_timeout_s": 0.05, "lockstep": False}


def _flat(matrix) -> list[float]:
    return [float(v) for v in np.asarray(matrix, dtype=float).ravel()]


def gains_document(design: Design, rig_file: str, rig_sha256: str, rig_name: str | None = None) -> dict:
    """The parameter-file mapping for ``design`` (see module docstring)."""
    d = design
    # Node sections first, /** last: rcl files command-line `-p name:=value` overrides under
    # /**, and rclpy applies the sections in the order they first appear, so with /** last a
    # `-p lockstep:=true` wins over `plant_node: lockstep: false` (with /** first it would not).
    return {
        "plant_node": {"ros__parameters": {"sensor_rate_hz": d.rate_hz, **PLANT_DEFAULTS}},
        "observer_node": {"ros__parameters": {"L": _flat(d.Lp), **OBSERVER_DEFAULTS}},
        "controller_node": {"ros__parameters": {"K": _flat(d.Kd), "Nbar": float(d.Nbar_d), **CONTROLLER_DEFAULTS}},
        GLOBAL: {
            "ros__parameters": {
                "rate_hz": d.rate_hz,
                "rig": {k: (int(v) if k in INTEGER_FIELDS else float(v)) for k, v in d.rig.as_dict().items()},
                "Ad": _flat(d.Ad),
                "Bd": _flat(d.Bd),
                "C": _flat(d.C),
                "design": {
                    "q": [float(v) for v in d.q],
                    "r": d.r,
                    "observer": d.observer_kind,
                    "observer_poles": [float(v) for v in d.observer_poles],
                    **({"rig_name": rig_name} if rig_name else {}),
                    "rig_file": rig_file,
                    "rig_sha256": rig_sha256,
                    "K_continuous": _flat(d.K),
                    "Nbar_continuous": float(d.Nbar),
                    "L_continuous": _flat(d.L),
                    "discretisation": "ZOH; K by dlqr(Ad, Bd, Q*Ts, R*Ts); L places eig(Ad - L C) at exp(p*Ts)",
                },
            }
        },
    }


HEADER = """\
# ROS 2 parameter file for the cartpole_ros nodes, written by `cartpole design -o`.
# Do not edit the gains by hand: re-run the design (the record under /** says how
# this file was made). K and L here are the DISCRETE gains for rate_hz; the
# continuous design is recorded under design.*. Matrices are row-major.
# The /** section comes last on purpose: it lets `--ros-args -p name:=value`
# override the node sections (rcl files -p values under /**).
"""


def dump_gains(document: dict) -> str:
    return HEADER + yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=120)


def write_gains(design: Design, path: str | os.PathLike, rig_file: str, rig_sha256: str,
                rig_name: str | None = None) -> None:
    Path(path).write_text(dump_gains(gains_document(design, rig_file, rig_sha256, rig_name)))


def _section(doc: dict, name: str, source: str) -> dict:
    block = doc.get(name)
    if not isinstance(block, dict) or not isinstance(block.get("ros__parameters"), dict):
        raise CartpoleError(f"{source}: missing '{name}: ros__parameters:' section")
    return block["ros__parameters"]


def _vector(params: dict, key: str, n: int, source: str) -> np.ndarray:
    if key not in params:
        raise CartpoleError(f"{source}: missing parameter '{key}'")
    value = params[key]
    if not isinstance(value, list) or len(value) != n:
        got = len(value) if isinstance(value, list) else type(value).__name__
        raise CartpoleError(f"{source}: parameter '{key}' must be a list of {n} numbers, got {got}")
    try:
        arr = np.array([float(v) for v in value])
    except (TypeError, ValueError):
        raise CartpoleError(f"{source}: parameter '{key}' has a non-numeric entry") from None
    if not np.all(np.isfinite(arr)):
        raise CartpoleError(f"{source}: parameter '{key}' has a non-finite entry")
    return arr


def _scalar(params: dict, key: str, source: str) -> float:
    if key not in params:
        raise CartpoleError(f"{source}: missing parameter '{key}'")
    value = params[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CartpoleError(f"{source}: parameter '{key}' must be a finite number, got {value!r}")
    return float(value)


def load_gains(path: str | os.PathLike) -> dict:
    """Read a gains file for offline use (re-estimation, analysis).

    Returns a dict with ``Ad (4,4), Bd (4,1), C (2,4), L (4,2), K (4,), Nbar,
    rate_hz, voltage_limit, rig (dict)``.  Raises CartpoleError naming the file
    and the parameter when something is missing, malformed or unstable.
    """
    source = str(path)
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise CartpoleError(f"{source}: cannot read gains file: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise CartpoleError(f"{source}: malformed YAML: {exc}".replace("\n", " ")) from None
    if not isinstance(doc, dict):
        raise CartpoleError(f"{source}: expected a ROS 2 parameter file (a mapping of node names)")
    common = _section(doc, GLOBAL, source)
    obs = _section(doc, "observer_node", source)
    ctl = _section(doc, "controller_node", source)
    rig = common.get("rig")
    if not isinstance(rig, dict):
        raise CartpoleError(f"{source}: '/**' has no rig block (the keys of the rig file)")
    validate_rig_dict(rig, f"{source}: '/**' rig block")
    out = {
        "Ad": _vector(common, "Ad", 16, source).reshape(4, 4),
        "Bd": _vector(common, "Bd", 4, source).reshape(4, 1),
        "C": _vector(common, "C", 8, source).reshape(2, 4),
        "rate_hz": _scalar(common, "rate_hz", source),
        "L": _vector(obs, "L", 8, source).reshape(4, 2),
        "K": _vector(ctl, "K", 4, source),
        "Nbar": _scalar(ctl, "Nbar", source),
        "rig": rig,
        "voltage_limit": float(rig["voltage_limit"]),
    }
    problem = check_observer_gain(out["Ad"], out["C"], out["L"]) or check_feedback_gain(out["Ad"], out["Bd"], out["K"])
    if problem:
        raise CartpoleError(f"{source}: {problem}")
    return out


def spectral_radius(matrix: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def check_feedback_gain(Ad: np.ndarray, Bd: np.ndarray, K) -> str | None:
    """None if ``Ad - Bd K`` is stable (all |eig| < 1), else the reason."""
    rho = spectral_radius(Ad - np.asarray(Bd).reshape(4, 1) @ np.asarray(K, dtype=float).reshape(1, 4))
    return None if rho < 1.0 else f"K leaves the discrete closed loop unstable (spectral radius of Ad - Bd K = {rho:.6f} >= 1)"


def check_observer_gain(Ad: np.ndarray, C: np.ndarray, L) -> str | None:
    """None if ``Ad - L C`` is stable, else the reason."""
    rho = spectral_radius(Ad - np.asarray(L, dtype=float).reshape(4, 2) @ C)
    return None if rho < 1.0 else f"L leaves the observer error unstable (spectral radius of Ad - L C = {rho:.6f} >= 1)"


def with_file_gains(design: "Design", gains: dict) -> "Design":
    """``design`` running the discrete gains of a gains file: exactly what the nodes run.

    ``gains`` is :func:`load_gains`'s dict. ``Ad (4,4)``, ``Bd (4,1)``, ``Kd (1,4)``, ``Nbar_d``,
    ``Lp (4,2)`` come from the file and ``M_d = Ad^-1 Lp`` is formed as observer_node forms it;
    the rest of ``design`` (rig, continuous design) stays.  Simulate this, not a new design,
    wherever a simulation must equal the graph: ``cartpole design`` on another CPU writes gains
    that differ from the committed file in the last digits (L by ~2e-6 relative, K by ~1e-11;
    docs/design.md, "Gains made on another machine"), and the quantised limit cycle turns any
    such difference into a different trajectory.
    """
    import dataclasses

    return dataclasses.replace(design, Ad=gains["Ad"], Bd=gains["Bd"], Kd=np.asarray(gains["K"]).reshape(1, 4),
                               Nbar_d=float(gains["Nbar"]), Lp=gains["L"],
                               M_d=np.linalg.solve(gains["Ad"], gains["L"]))
