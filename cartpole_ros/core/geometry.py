"""The rig's drawn geometry: frames, sizes and poses from the rig parameters, x and theta.

Plain numbers, no rclpy and no message package: the URDF (:mod:`cartpole_ros.ros.urdf`), the 3D
scene (:mod:`cartpole_ros.tools.view.scene`) and the animation share it.

Frames (REP-103, z up, the rail along x): ``rail`` (fixed, the rail's centre; also the URDF's
root link), ``cart_link`` (``rail`` translated by x), ``pendulum_link`` (the pivot on top of the
cart, rotated by theta about +y, so that theta > 0 leans the rod towards +x as in the model:
``x_bob = x + l sin(theta)``).

The rig file gives masses and the rod length, not the shape of the cart: the cart's box and the
rail's cross-section are nominal display sizes (:class:`RigGeometry`), the same in the URDF.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cartpole_ros.core.rig import RigParams

RAIL_FRAME = "rail"
CART_FRAME = "cart_link"
PENDULUM_FRAME = "pendulum_link"



@dataclass(frozen=True)
class RigGeometry:
    """Sizes of what is drawn, m.  From the rig: rod length, rail half-length, masses."""

    rod_length: float
    rail_half_length: float
    cart_mass: float
    bob_mass: float
    # Nominal display sizes (not in the rig file).
    cart_size: tuple[float, float, float] = (0.20, 0.12, 0.08)
    rail_section: tuple[float, float] = (0.04, 0.02)  # width (y), height (z)
    stop_size: tuple[float, float, float] = (0.03, 0.10, 0.10)
    rod_diameter: float = 0.012
    bob_diameter: float = 0.05

    @property
    def pivot_height(self) -> float:
        """z of the pivot above the rail's centre line (top of the cart)."""
        return self.rail_section[1] / 2 + self.cart_size[2]

    @property
    def rail_length(self) -> float:
        """Total drawn length of the rail: between the end stops plus the stops themselves."""
        return 2 * self.rail_half_length + 2 * self.stop_size[0]


def geometry_from_rig(rig: RigParams) -> RigGeometry:
    return RigGeometry(rod_length=rig.l, rail_half_length=rig.rail_half_length, cart_mass=rig.M, bob_mass=rig.m)


def pendulum_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by theta about +y."""
    return (0.0, math.sin(theta / 2), 0.0, math.cos(theta / 2))


def theta_from_quaternion(q) -> float:
    """Inverse of :func:`pendulum_quaternion` (for a rotation about +y)."""
    x, y, z, w = q
    return 2.0 * math.atan2(y, w)


def pivot(geom: RigGeometry, x: float) -> tuple[float, float, float]:
    return (x, 0.0, geom.pivot_height)


def bob_position(geom: RigGeometry, x: float, theta: float) -> tuple[float, float, float]:
    """Centre of the bob in the rail frame: the pivot plus l (sin theta, 0, cos theta)."""
    px, _, pz = pivot(geom, x)
    return (px + geom.rod_length * math.sin(theta), 0.0, pz + geom.rod_length * math.cos(theta))


def rod_centre(geom: RigGeometry, x: float, theta: float) -> tuple[float, float, float]:
    px, _, pz = pivot(geom, x)
    h = geom.rod_length / 2
    return (px + h * math.sin(theta), 0.0, pz + h * math.cos(theta))
