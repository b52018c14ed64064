"""The physical rig: parameters of Table 1 plus what a real rig adds.

``load_rig(path)`` reads a rig file (``config/rigs/<name>.yaml``) strictly: every
key of :data:`REQUIRED_FIELDS` required, no unknown key, every value a finite number within
its physical range.  Any violation raises :class:`RigError` naming the file and the
key.

The cart encoder is given in exactly one of three ways (:data:`CART_ENCODER_FORMS`):

* ``encoder_counts_cart`` alone: counts per revolution of the motor pulley,
  ``x = r_1 * angle`` (the paper's rig; resolution ``2 pi r_1 / counts``);
* ``encoder_counts_cart`` and ``cart_encoder_pinion_radius``: an encoder on its own
  pinion of that radius (resolution ``2 pi r / counts``), as on a geared rig whose
  motor pulley is not the cart's encoder;
* ``cart_encoder_counts_per_metre`` alone: the resolution as the datasheet gives it
  (e.g. the Quanser IP02's 22.75 um/count = 43956.04 counts/m).

Any other combination is an error naming the keys.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from cartpole_ros.core.errors import CartpoleError


class RigError(CartpoleError):
    """A rig file or rig mapping that is not a valid rig."""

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
    "encoder_counts_cart": ("cart encoder counts per revolution (of the motor pulley, or of "
                            "cart_encoder_pinion_radius)", _COUNTS),
    "encoder_counts_pendulum": ("pendulum encoder counts per revolution", _COUNTS),
    "cart_viscous_friction": ("cart viscous friction, N*s/m", _NONNEG),
    "cart_coulomb_friction": ("cart Coulomb friction, N", _NONNEG),
    "pendulum_viscous_friction": ("pivot viscous friction, N*m*s/rad", _NONNEG),
    "noise_std_x": ("x measurement noise std, m", _NONNEG),
    "noise_std_theta": ("theta measurement noise std, rad", _NONNEG),
}

# FIELDS: the keys of the paper's rig file (every one of them but the cart encoder's is required).
# The cart encoder: one of these key sets, exactly (module docstring).
CART_ENCODER_FIELDS: dict[str, tuple[str, tuple]] = {
    "encoder_counts_cart": FIELDS["encoder_counts_cart"],
    "cart_encoder_pinion_radius": ("radius of the cart encoder's own pinion, m", _POSITIVE),
    "cart_encoder_counts_per_metre": ("cart encoder counts per metre of travel", _POSITIVE),
}
CART_ENCODER_FORMS: tuple[frozenset, ...] = (
    frozenset({"encoder_counts_cart"}),
    frozenset({"encoder_counts_cart", "cart_encoder_pinion_radius"}),
    frozenset({"cart_encoder_counts_per_metre"}),
)
INTEGER_FIELDS = ("encoder_counts_cart", "encoder_counts_pendulum")
# Keys every rig file must give.
REQUIRED_FIELDS: dict[str, tuple[str, tuple]] = {k: v for k, v in FIELDS.items() if k not in CART_ENCODER_FIELDS}
# Every key a rig mapping may hold, in file order (the cart encoder after the rail).
_CUT = list(FIELDS).index("rail_half_length") + 1
ALL_FIELDS: dict[str, tuple[str, tuple]] = {
    **dict(list(REQUIRED_FIELDS.items())[:_CUT]), **CART_ENCODER_FIELDS, **dict(list(REQUIRED_FIELDS.items())[_CUT:])}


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
    encoder_counts_pendulum: int = 4096
    cart_viscous_friction: float = 0.0
    cart_coulomb_friction: float = 0.0
    pendulum_viscous_friction: float = 0.0
    noise_std_x: float = 0.0
    noise_std_theta: float = 0.0
    # cart encoder (CART_ENCODER_FORMS); None = not given in this form
    encoder_counts_cart: int | None = 4096
    cart_encoder_pinion_radius: float | None = None
    cart_encoder_counts_per_metre: float | None = None

    # Eqs. (37), (38): c1 = K_r K_b / r_1^2 (N*s/m), c2 = K_r / r_1 (N/V), K_r = K_t / R_a.
    @property
    def c1(self) -> float:
        return self.K_t * self.K_b / (self.R_a * self.r_1**2)

    @property
    def c2(self) -> float:
        return self.K_t / (self.R_a * self.r_1)

    @property
    def x_resolution(self) -> float:
        """Cart position per encoder count, m (module docstring: the three encoder forms)."""
        if self.cart_encoder_counts_per_metre is not None:
            return 1.0 / self.cart_encoder_counts_per_metre
        radius = self.r_1 if self.cart_encoder_pinion_radius is None else self.cart_encoder_pinion_radius
        return 2.0 * math.pi * radius / self.encoder_counts_cart

    @property
    def cart_encoder_text(self) -> str:
        """How the cart encoder is given, in words (for reports)."""
        if self.cart_encoder_counts_per_metre is not None:
            return f"{self.cart_encoder_counts_per_metre:g} counts/m"
        if self.cart_encoder_pinion_radius is not None:
            return f"{self.encoder_counts_cart} counts/rev on a {1e3 * self.cart_encoder_pinion_radius:g} mm pinion"
        return f"{self.encoder_counts_cart} counts/rev of the motor pulley (r_1)"

    @property
    def theta_resolution(self) -> float:
        """Pendulum angle per encoder count, rad."""
        return 2.0 * math.pi / self.encoder_counts_pendulum

    def as_dict(self) -> dict:
        """The rig as its file gives it: every required key plus the cart-encoder keys in use."""
        values = dataclasses.asdict(self)
        return {k: values[k] for k in ALL_FIELDS if k in REQUIRED_FIELDS or values[k] is not None}


def validate_rig_dict(data: object, source: str) -> RigParams:
    """Check a mapping of rig keys and build :class:`RigParams`.

    Raises CartpoleError naming ``source`` and the offending key.
    """
    if not isinstance(data, dict):
        raise RigError(f"{source}: expected a mapping of rig parameters, got {type(data).__name__}")
    unknown = sorted(set(map(str, data)) - set(ALL_FIELDS))
    if unknown:
        raise RigError(f"{source}: unknown key(s) {', '.join(unknown)} (known: {', '.join(ALL_FIELDS)})")
    missing = [k for k in REQUIRED_FIELDS if k not in data]
    encoder = frozenset(k for k in CART_ENCODER_FIELDS if k in data)
    if not encoder:
        missing.append("encoder_counts_cart (or cart_encoder_counts_per_metre)")
    if missing:
        raise RigError(f"{source}: missing key(s) {', '.join(missing)}")
    if encoder not in CART_ENCODER_FORMS:
        raise RigError(f"{source}: cart encoder keys {', '.join(sorted(encoder))} do not go together: give "
                       "encoder_counts_cart (on the motor pulley), encoder_counts_cart + cart_encoder_pinion_radius, "
                       "or cart_encoder_counts_per_metre alone")
    values = {k: None for k in CART_ENCODER_FIELDS}
    for key, (desc, (check, need)) in ALL_FIELDS.items():
        if key not in data:
            continue
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise RigError(f"{source}: key '{key}' ({desc}) must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise RigError(f"{source}: key '{key}' ({desc}) must be finite, got {value}")
        if not check(value):
            raise RigError(f"{source}: key '{key}' ({desc}) must be {need}, got {value:g}")
        values[key] = int(value) if key in INTEGER_FIELDS else value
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
        raise RigError(f"{path}: cannot read rig file: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RigError(f"{path}: malformed YAML: {exc}".replace("\n", " ")) from None
    return validate_rig_dict(data, str(path))


def rig_file_hash(path: str | os.PathLike) -> str:
    """sha256 of the rig file's bytes, to trace a gains file back to its rig."""
    return "sha256:" + hashlib.sha256(Path(path).read_bytes()).hexdigest()


def default_rig_path() -> Path:
    """The default rig profile (``config/rigs/paper_table1.yaml``, Table 1) of the package."""
    from cartpole_ros.core.paths import config_path

    return config_path("rigs/paper_table1.yaml")


def rig_from_values(values: dict) -> RigParams:
    """The rig of a node's ``rig.*`` parameter values (``{"rig.M": 1.04, ...}``; None = not given),
    validated like a rig file; RigError naming ``parameters rig.*`` otherwise."""
    return validate_rig_dict({k: values[f"rig.{k}"] for k in ALL_FIELDS if values.get(f"rig.{k}") is not None},
                             "parameters rig.*")
