"""What a rig driver declares (its parameters), read into the figures the suite holds it to (no rclpy).

:func:`declared_from_parameters` turns the values of :data:`DECLARED_PARAMETERS` (read from the
driver's node by :mod:`cartpole_ros.tools.conformance.probe`) into a :class:`Declared`, or a one-line
:class:`~cartpole_ros.tools.conformance.errors.ConformanceError` naming the parameter at fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cartpole_ros.tools.conformance.errors import ConformanceError


@dataclass
class Declared:
    """What the driver declares (its parameters): the suite holds it to these."""

    sample_rate_hz: float
    command_timeout_s: float
    voltage_limit_v: float
    x_resolution_m: float
    theta_resolution_rad: float
    rail_half_length_m: float
    source: str = "parameters"


# The parameters the suite reads from the driver (GetParameters on its node), and how it reads them.
DECLARED_PARAMETERS = ("sensor_rate_hz", "command_timeout_s", "rig.voltage_limit", "rig.r_1", "rig.encoder_counts_cart",
                       "rig.encoder_counts_pendulum", "rig.rail_half_length", "rig.cart_encoder_pinion_radius",
                       "rig.cart_encoder_counts_per_metre")
# The cart encoder's forms (cartpole_ros/core/rig.py): optional, 0 / 0.0 = "not given" (the nodes' marker,
# docs/interfaces.md), and exactly one form may be given.
_CART_ENCODER_OPTIONAL = ("rig.encoder_counts_cart", "rig.cart_encoder_pinion_radius",
                          "rig.cart_encoder_counts_per_metre")
# What the suite can judge: its phases last a few timeouts and a few dozen periods, so a rate or timeout
# outside these would make it wait for hours (or divide by nothing); a driver declaring one is refused.
_RANGES = {"sensor_rate_hz": (1.0, 1e5, "Hz"), "command_timeout_s": (1e-4, 10.0, "s"),
           "rig.voltage_limit": (1e-3, 1e6, "V")}


def _number(name: str, value, source: str, *, optional: bool = False):
    """``value`` as a finite positive float, None when an optional parameter is not given.  One-line
    ConformanceError naming the parameter otherwise."""
    if value is None:
        if optional:
            return None
        raise ConformanceError(f"{source}: parameter {name} is not declared or has no value (the suite holds the "
                               f"driver to its declared rate, timeout, limit and resolution)")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        shown = repr(value)
        shown = shown if len(shown) <= 40 else shown[:37] + "..."
        raise ConformanceError(f"{source}: parameter {name} must be a number, got {type(value).__name__} {shown}")
    if optional and value == 0:
        return None
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v) or v <= 0:
        raise ConformanceError(f"{source}: parameter {name} must be a finite number > 0, got {value!r}")
    lo_hi = _RANGES.get(name)
    if lo_hi is not None and not lo_hi[0] <= v <= lo_hi[1]:
        raise ConformanceError(f"{source}: parameter {name} = {value!r} is outside what the suite can judge "
                               f"({lo_hi[0]:g}..{lo_hi[1]:g} {lo_hi[2]})")
    return v


def declared_from_parameters(values: dict, source: str) -> "Declared":
    """The driver's declared figures from its parameter values (``{name: plain Python value or None}``, None =
    not declared / NOT_SET).  Any value a driver may declare gives either a Declared with finite positive
    figures or a one-line :class:`ConformanceError` naming the parameter -- never another exception."""
    got = {name: _number(name, values.get(name), source, optional=name in _CART_ENCODER_OPTIONAL or name == "rig.r_1")
           for name in DECLARED_PARAMETERS}
    per_metre, counts = got["rig.cart_encoder_counts_per_metre"], got["rig.encoder_counts_cart"]
    radius = got["rig.cart_encoder_pinion_radius"]
    if per_metre is not None and (counts is not None or radius is not None):
        raise ConformanceError(f"{source}: parameters rig.cart_encoder_counts_per_metre and "
                               f"rig.{'encoder_counts_cart' if counts is not None else 'cart_encoder_pinion_radius'} "
                               f"both given: the cart encoder is one of the forms of cartpole_ros/core/rig.py")
    if per_metre is not None:
        x_res = 1.0 / per_metre
    elif counts is not None:
        radius = radius if radius is not None else got["rig.r_1"]
        if radius is None:
            raise ConformanceError(f"{source}: parameter rig.encoder_counts_cart needs rig.cart_encoder_pinion_radius "
                                   f"or rig.r_1 (> 0) to give the cart resolution in metres")
        x_res = 2 * math.pi * radius / counts
    else:
        raise ConformanceError(f"{source}: no cart encoder declared: parameter rig.encoder_counts_cart (> 0) or "
                               f"rig.cart_encoder_counts_per_metre (> 0) is needed (0 = not given)")
    theta_res = 2 * math.pi / got["rig.encoder_counts_pendulum"]
    if not (math.isfinite(x_res) and x_res > 0 and math.isfinite(theta_res) and theta_res > 0):
        raise ConformanceError(f"{source}: the declared encoder parameters give no usable resolution "
                               f"({x_res!r} m, {theta_res!r} rad)")
    return Declared(sample_rate_hz=got["sensor_rate_hz"], command_timeout_s=got["command_timeout_s"],
                    voltage_limit_v=got["rig.voltage_limit"], x_resolution_m=x_res, theta_resolution_rad=theta_res,
                    rail_half_length_m=got["rig.rail_half_length"], source=f"{source} parameters")
