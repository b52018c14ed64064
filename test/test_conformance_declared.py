"""How the suite reads a driver's declared parameters (no ROS): the forms the nodes really declare give the
resolution an independent formula gives, and ANY value a driver may declare gives either usable figures or
one clear line naming the parameter (CI once had a ZeroDivisionError traceback for the 0.0 "not given"
marker of rig.cart_encoder_counts_per_metre)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cartpole_ros.tools.conformance import declared as C
from cartpole_ros.core.rig import RigParams

RIG = RigParams()


def plant_like(**over):
    """What plant_node declares today: the cart encoder on the motor pulley, the other forms at their 0 marker."""
    vals = {"sensor_rate_hz": 500.0, "command_timeout_s": 0.05, "rig.voltage_limit": RIG.voltage_limit,
            "rig.r_1": RIG.r_1, "rig.encoder_counts_cart": RIG.encoder_counts_cart,
            "rig.encoder_counts_pendulum": RIG.encoder_counts_pendulum, "rig.rail_half_length": RIG.rail_half_length,
            "rig.cart_encoder_pinion_radius": 0.0, "rig.cart_encoder_counts_per_metre": 0.0}
    vals.update(over)
    return vals


def test_the_zero_marker_means_not_given():
    d = C.declared_from_parameters(plant_like(), "/plant_node")
    assert d.x_resolution_m == pytest.approx(2 * math.pi * RIG.r_1 / RIG.encoder_counts_cart)
    assert d.theta_resolution_rad == pytest.approx(2 * math.pi / RIG.encoder_counts_pendulum)
    # the same with the forms NOT_SET (None) instead, as a driver declaring them without value has them
    d2 = C.declared_from_parameters(plant_like(**{"rig.cart_encoder_pinion_radius": None,
                                                  "rig.cart_encoder_counts_per_metre": None}), "/d")
    assert d2.x_resolution_m == d.x_resolution_m


def test_each_encoder_form():
    d = C.declared_from_parameters(plant_like(**{"rig.encoder_counts_cart": 0,
                                                 "rig.cart_encoder_counts_per_metre": 43956.04396}), "/d")
    assert d.x_resolution_m == pytest.approx(22.75e-6, rel=1e-6)  # the IP02's K_ec
    d = C.declared_from_parameters(plant_like(**{"rig.encoder_counts_cart": 1024,
                                                 "rig.cart_encoder_pinion_radius": 0.0148}), "/d")
    assert d.x_resolution_m == pytest.approx(2 * math.pi * 0.0148 / 1024)


@pytest.mark.parametrize("over, words", [
    ({"rig.encoder_counts_cart": 0}, "no cart encoder declared"),
    ({"rig.encoder_counts_cart": None}, "no cart encoder declared"),
    ({"rig.cart_encoder_counts_per_metre": 1000.0}, "both given"),
    ({"rig.cart_encoder_counts_per_metre": -5.0}, "rig.cart_encoder_counts_per_metre must be a finite number > 0"),
    ({"rig.encoder_counts_pendulum": 0}, "rig.encoder_counts_pendulum must be a finite number > 0"),
    ({"rig.r_1": 0.0}, "needs rig.cart_encoder_pinion_radius or rig.r_1"),
    ({"sensor_rate_hz": None}, "sensor_rate_hz is not declared"),
    ({"sensor_rate_hz": "fast"}, "sensor_rate_hz must be a number, got str 'fast'"),
    ({"sensor_rate_hz": 1e9}, "sensor_rate_hz = 1000000000.0 is outside what the suite can judge"),
    ({"command_timeout_s": math.nan}, "command_timeout_s must be a finite number > 0, got nan"),
    ({"command_timeout_s": 3600.0}, "command_timeout_s = 3600.0 is outside"),
    ({"rig.voltage_limit": True}, "rig.voltage_limit must be a number, got bool"),
    ({"rig.rail_half_length": [1.5]}, "rig.rail_half_length must be a number, got list"),
])
def test_bad_declarations_are_one_line_naming_the_parameter(over, words):
    with pytest.raises(C.ConformanceError) as exc:
        C.declared_from_parameters(plant_like(**over), "/plant_node")
    msg = str(exc.value)
    assert words in msg and msg.startswith("/plant_node") and "\n" not in msg


ANY_VALUE = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=50),
    st.lists(st.floats(allow_nan=True), max_size=3), st.lists(st.integers(), max_size=3),
    st.binary(max_size=4).map(list), st.lists(st.text(max_size=5), max_size=3),
)


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.sampled_from(C.DECLARED_PARAMETERS), ANY_VALUE), st.booleans())
def test_any_declared_value_gives_figures_or_one_line(over, from_plant):
    vals = plant_like(**over) if from_plant else over
    try:
        d = C.declared_from_parameters(vals, "/drv")
    except C.ConformanceError as exc:
        msg = str(exc)
        assert "\n" not in msg and len(msg) < 400
        assert any(name in msg for name in C.DECLARED_PARAMETERS), msg
        return
    for figure in (d.sample_rate_hz, d.command_timeout_s, d.voltage_limit_v, d.x_resolution_m,
                   d.theta_resolution_rad, d.rail_half_length_m):
        assert math.isfinite(figure) and figure > 0
    # what the probe does with them must not overflow either
    assert math.isfinite(2 * d.voltage_limit_v) and int(1e9 / d.sample_rate_hz) > 0
    assert 4 * d.command_timeout_s <= 40
