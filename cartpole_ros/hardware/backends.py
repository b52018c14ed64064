"""Which rig the generic rig node drives (no rclpy): ``make_rig(spec, params)``.

``spec`` is the node's ``rig_backend`` parameter:

* ``sim`` (default): :class:`cartpole_ros.core.sim_rig.SimulatedRig` -- the nonlinear model,
  quantised noisy encoders, amplifier limit, end stops (``rig.*``, ``physics_rate_hz``,
  ``initial_state``, ``noise_seed``).
* ``serial:PORT[,BAUD]``: :class:`cartpole_ros.hardware.serial_rig.SerialRig` -- the home-built
  serial rig of docs/hardware.md (``rig.*`` for the limits and the encoders it must report).
* ``example``: :class:`cartpole_ros.hardware.example_backend.ExampleRig` -- the tutorial's driver.

Other backends register here (the serial driver adds ``serial:PORT[,BAUD]``): a
function ``(argument, params) -> Rig`` under the part of the spec before the first ``:``.
"""

from __future__ import annotations

from typing import Callable

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig_interface import Rig


class BackendError(CartpoleError):
    """``rig_backend`` names no known backend, or its argument is malformed."""


def _sim(argument: str, params: dict) -> Rig:
    from cartpole_ros.core.rig import rig_from_values
    from cartpole_ros.core.sim_rig import SimulatedRig

    if argument:
        raise BackendError(f"parameter 'rig_backend': 'sim' takes no argument, got 'sim:{argument}'")
    return SimulatedRig(rig_from_values(params), params["sensor_rate_hz"], params["physics_rate_hz"],
                        params["initial_state"], seed=params["noise_seed"])


def limits_from_params(params: dict):
    from cartpole_ros.core.rig import rig_from_values
    from cartpole_ros.core.rig_interface import RigLimits

    rig = rig_from_values(params)
    return RigLimits(voltage_limit_v=rig.voltage_limit, rail_half_length_m=rig.rail_half_length,
                     x_resolution_m=rig.x_resolution, theta_resolution_rad=rig.theta_resolution,
                     sample_rate_hz=float(params["sensor_rate_hz"]))


def _serial(argument: str, params: dict) -> Rig:
    from cartpole_ros.hardware.serial_rig import SerialRig, parse_serial_spec

    port, baud = parse_serial_spec(f"serial:{argument}")
    rig = SerialRig(port, limits_from_params(params), baud=baud,
                    expected_counts=(int(params["rig.encoder_counts_cart"]), int(params["rig.encoder_counts_pendulum"])))
    rig.open()  # RigError naming the port when it is absent or not this rig
    return rig


def _example(argument: str, params: dict) -> Rig:
    from cartpole_ros.hardware.example_backend import ExampleRig

    if argument:
        raise BackendError(f"parameter 'rig_backend': 'example' takes no argument, got 'example:{argument}'")
    return ExampleRig(limits_from_params(params))


BACKENDS: dict[str, Callable[[str, dict], Rig]] = {"sim": _sim, "serial": _serial, "example": _example}


def backend_names() -> list[str]:
    return sorted(BACKENDS)


def parse_spec(spec: str) -> tuple[str, str]:
    """``"serial:/dev/ttyACM0,115200"`` -> ``("serial", "/dev/ttyACM0,115200")``; checks the name."""
    text = (spec or "").strip()
    name, _, argument = text.partition(":")
    if name not in BACKENDS:
        raise BackendError(f"parameter 'rig_backend': unknown backend {text!r} (known: {', '.join(backend_names())})")
    return name, argument


def make_rig(spec: str, params: dict) -> Rig:
    """The rig ``spec`` names, built from the node's parameter values ``params``."""
    name, argument = parse_spec(spec)
    return BACKENDS[name](argument, params)
