"""The physical rig: parameters of Table 1 plus what a real rig adds.

``load_rig(path)`` reads ``config/rig.yaml`` strictly: every key required, no
unknown key, every value a finite number within its physical range.  Any
violation raises :class:`~cartpole_ros.errors.CartpoleError` naming the file
and the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from cartpole_ros.errors import CartpoleError

# key -> (description with unit, check, what the check requires)
_POSITIVE = (lambda v: v > 0, "> 0")
_NONNEG = (lambda v: v >= 0, ">= 0")
_COUNTS = (lambda v: v >= 1 and float(v).is_integer(), "a whole number >= 1")

FIELDS: dict[str, tuple[str, tuple]] = {
    "M": ("cart mass, kg", _POSITIVE),
    "m": ("pendulum mass, kg", _POSITIVE),
    "l": ("pendulum length, m", _POSITIVE),
    "K_t": ("motor torque constant, N*m/A", _POSITIVE),
    "R_a": ("armature resistance, ohm", _POSITIVE),
    "r_1": ("motor pulley radius, m", _POSITIVE),
    "K_b": ("back-emf constant, V*s/rad", _NONNEG),
    "g": ("gravity, m/s^2", _POSITIVE),
    "voltage_limit": ("amplifier voltage limit, V", _POSITIVE),
    "rail_half_length": ("rail half-length, m", _POSITIVE),
    "encoder_counts_cart": ("cart encoder counts per revolution", _COUNTS),
    "encoder_counts_pendulum": ("pendulum encoder counts per revolution", _COUNTS),
    "cart_viscous_friction": ("cart viscous friction, N*s/m", _NONNEG),
    "cart_coulomb_friction": ("cart Coulomb friction, N", _NONNEG),
    "pendulum_viscous_friction": ("pivot viscous friction, N*m*s/rad", _NONNEG),
    "noise_std_x": ("x measurement noise std, m", _NONNEG),
    "noise_std_theta": ("theta measurement noise std, rad", _NONNEG),
}


@dataclass(frozen=True)
class RigParams:
    """Parameters of the rig, SI units. Defaults are Table 1 and an ideal rig."""

    M: float = 1.04
    m: float = 0.19
    l: float = 0.4
    K_t: float = 0.01
    R_a: float = 1.0
    r_1: float = 0.1
    K_b: float = 0.407
    g: float = 9.81
    voltage_limit: float = 12.0
    rail_half_length: float = 1.5
    encoder_counts_cart: int = 4096
    encoder_counts_pendulum: int = 4096
    cart_viscous_friction: float = 0.0
    cart_coulomb_friction: float = 0.0
    pendulum_viscous_friction: float = 0.0
    noise_std_x: float = 0.0
    noise_std_theta: float = 0.0

    # Eqs. (37), (38): c1 = K_r K_b / r_1^2 (N*s/m), c2 = K_r / r_1 (N/V), K_r = K_t / R_a.
    @property
    def c1(self) -> float:
        return self.K_t * self.K_b / (self.R_a * self.r_1**2)

    @property
    def c2(self) -> float:
        return self.K_t / (self.R_a * self.r_1)

    @property
    def x_resolution(self) -> float:
        """Cart position per encoder count, m (the encoder is on the motor pulley)."""
        return 2.0 * math.pi * self.r_1 / self.encoder_counts_cart

    @property
    def theta_resolution(self) -> float:
        """Pendulum angle per encoder count, rad."""
        return 2.0 * math.pi / self.encoder_counts_pendulum

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def validate_rig_dict(data: object, source: str) -> RigParams:
    """Check a mapping of rig keys and build :class:`RigParams`.

    Raises CartpoleError naming ``source`` and the offending key.
    """
    if not isinstance(data, dict):
        raise CartpoleError(f"{source}: expected a mapping of rig parameters, got {type(data).__name__}")
    unknown = sorted(set(map(str, data)) - set(FIELDS))
    if unknown:
        raise CartpoleError(f"{source}: unknown key(s) {', '.join(unknown)} (known: {', '.join(FIELDS)})")
    missing = [k for k in FIELDS if k not in data]
    if missing:
        raise CartpoleError(f"{source}: missing key(s) {', '.join(missing)}")
    values = {}
    for key, (desc, (check, need)) in FIELDS.items():
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CartpoleError(f"{source}: key '{key}' ({desc}) must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise CartpoleError(f"{source}: key '{key}' ({desc}) must be finite, got {value}")
        if not check(value):
            raise CartpoleError(f"{source}: key '{key}' ({desc}) must be {need}, got {value:g}")
        values[key] = int(value) if key.startswith("encoder_counts") else value
    return RigParams(**values)


def load_rig(path: str | os.PathLike) -> RigParams:
    """Read and validate a rig YAML file.

    Parameters
    ----------
    path : path of a YAML mapping with exactly the keys of :data:`FIELDS`.

    Returns
    -------
    RigParams

    Raises
    ------
    CartpoleError
        Unreadable file, malformed YAML, unknown/missing key, non-numeric,
        non-finite or non-physical value; the message names file and key.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise CartpoleError(f"{path}: cannot read rig file: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CartpoleError(f"{path}: malformed YAML: {exc}".replace("\n", " ")) from None
    return validate_rig_dict(data, str(path))


def rig_file_hash(path: str | os.PathLike) -> str:
    """sha256 of the rig file's bytes, to trace a gains file back to its rig."""
    return "sha256:" + hashlib.sha256(Path(path).read_bytes()).hexdigest()


def default_rig_path() -> Path:
    """``config/rig.yaml`` of the installed package share dir, else of the source tree."""
    from cartpole_ros.paths import config_path

    return config_path("rig.yaml")
