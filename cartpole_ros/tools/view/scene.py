"""The rig as a 3D scene: geometry from the rig parameters, poses from x and theta.

Functional core: plain Python, no rclpy.  :func:`scene_update` and :func:`frame_transforms`
build Foxglove's own scene messages (``foxglove.messages.SceneUpdate`` / ``FrameTransforms``);
everything before them is plain numbers so the drawing (:mod:`cartpole_ros.tools.view.animate`) and
the tests use the same geometry.

Frames (REP-103, z up, the rail along x): ``rail`` (fixed, the rail's centre; also the URDF's
root link), ``cart_link`` (``rail`` translated by x), ``pendulum_link`` (the pivot on top of the
cart, rotated by theta about +y, so that theta > 0 leans the rod towards +x as in the model:
``x_bob = x + l sin(theta)``).  The same names are the links of the URDF
(:mod:`cartpole_ros.ros.urdf`), so Foxglove's URDF layer moves with these transforms.

The rig file gives masses and the rod length, not the shape of the cart: the cart's box and the
rail's cross-section are nominal display sizes (:class:`RigGeometry`), the same in the URDF.
"""

from __future__ import annotations

import math

from cartpole_ros.core.geometry import (  # noqa: F401 (re-exported: the scene's geometry)
    CART_FRAME, PENDULUM_FRAME, RAIL_FRAME, RigGeometry, bob_position, geometry_from_rig, pendulum_quaternion, pivot,
    rod_centre, theta_from_quaternion)

SCENE_TOPIC = "/cartpole/scene"
TRANSFORMS_TOPIC = "/cartpole/scene_tf"

# Entity ids of the scene (the tests and the layout refer to them).
ENTITY_RAIL = "rail"
ENTITY_CART = "cart"
ENTITY_PENDULUM = "pendulum"
ENTITY_REFERENCE = "reference"


# --------------------------------------------------------------------------- Foxglove messages
# Colours (r, g, b, a).
_RAIL = (0.55, 0.57, 0.60, 1.0)
_STOP = (0.80, 0.20, 0.15, 1.0)
_CART = (0.15, 0.45, 0.80, 1.0)
_ROD = (0.90, 0.90, 0.92, 1.0)
_BOB = (0.95, 0.55, 0.10, 1.0)
_REF = (0.20, 0.75, 0.30, 0.9)


def _fm():
    import foxglove.messages as fm  # foxglove-sdk (not the deprecated foxglove.schemas)

    return fm


def _timestamp(fm, ns: int):
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return fm.Timestamp(sec=sec, nsec=nsec)


def _pose(fm, position, quaternion=(0.0, 0.0, 0.0, 1.0)):
    return fm.Pose(
        position=fm.Vector3(x=position[0], y=position[1], z=position[2]),
        orientation=fm.Quaternion(x=quaternion[0], y=quaternion[1], z=quaternion[2], w=quaternion[3]),
    )


def _color(fm, rgba):
    return fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def static_entities(geom: RigGeometry, stamp_ns: int) -> list:
    """The rail and its end stops (they do not move)."""
    fm = _fm()
    ts = _timestamp(fm, stamp_ns)
    w, h = geom.rail_section
    stops = []
    for sign in (-1.0, 1.0):
        cx = sign * (geom.rail_half_length + geom.stop_size[0] / 2)
        stops.append(fm.CubePrimitive(
            pose=_pose(fm, (cx, 0.0, geom.stop_size[2] / 2 - h / 2)),
            size=fm.Vector3(x=geom.stop_size[0], y=geom.stop_size[1], z=geom.stop_size[2]),
            color=_color(fm, _STOP)))
    rail = fm.CubePrimitive(pose=_pose(fm, (0.0, 0.0, 0.0)),
                            size=fm.Vector3(x=geom.rail_length, y=w, z=h), color=_color(fm, _RAIL))
    return [fm.SceneEntity(timestamp=ts, frame_id=RAIL_FRAME, id=ENTITY_RAIL, cubes=[rail] + stops)]


def moving_entities(geom: RigGeometry, stamp_ns: int, x: float, theta: float, reference: float | None) -> list:
    """Cart, pendulum (rod + bob) and reference marker at (x, theta, r), poses in the rail frame."""
    fm = _fm()
    ts = _timestamp(fm, stamp_ns)
    cs = geom.cart_size
    cart = fm.SceneEntity(
        timestamp=ts, frame_id=RAIL_FRAME, id=ENTITY_CART,
        cubes=[fm.CubePrimitive(pose=_pose(fm, (x, 0.0, geom.rail_section[1] / 2 + cs[2] / 2)),
                                size=fm.Vector3(x=cs[0], y=cs[1], z=cs[2]), color=_color(fm, _CART))])
    q = pendulum_quaternion(theta)
    d = geom.rod_diameter
    pendulum = fm.SceneEntity(
        timestamp=ts, frame_id=RAIL_FRAME, id=ENTITY_PENDULUM,
        cylinders=[fm.CylinderPrimitive(pose=_pose(fm, rod_centre(geom, x, theta), q),
                                        size=fm.Vector3(x=d, y=d, z=geom.rod_length),
                                        bottom_scale=1.0, top_scale=1.0, color=_color(fm, _ROD))],
        spheres=[fm.SpherePrimitive(pose=_pose(fm, bob_position(geom, x, theta), q),
                                    size=fm.Vector3(x=geom.bob_diameter, y=geom.bob_diameter, z=geom.bob_diameter),
                                    color=_color(fm, _BOB))],
        metadata=[fm.KeyValuePair(key="x", value=repr(float(x))), fm.KeyValuePair(key="theta", value=repr(float(theta)))])
    out = [cart, pendulum]
    if reference is not None and math.isfinite(reference):
        top = geom.pivot_height + geom.rod_length + 0.15
        # A downward arrow above the rail at x = r, and its value.
        arrow = fm.ArrowPrimitive(pose=_pose(fm, (reference, 0.0, top), pendulum_quaternion(math.pi / 2)),
                                  shaft_length=0.08, shaft_diameter=0.015, head_length=0.05, head_diameter=0.04,
                                  color=_color(fm, _REF))
        text = fm.TextPrimitive(pose=_pose(fm, (reference, 0.0, top + 0.06)), billboard=True, font_size=14.0,
                                scale_invariant=True, color=_color(fm, _REF), text=f"r = {reference:.3f} m")
        out.append(fm.SceneEntity(timestamp=ts, frame_id=RAIL_FRAME, id=ENTITY_REFERENCE,
                                  arrows=[arrow], texts=[text]))
    return out


def scene_update(geom: RigGeometry, stamp_ns: int, x: float, theta: float, reference: float | None):
    """One complete ``foxglove.messages.SceneUpdate`` (static parts included: a client that joins
    late, or a dropped frame, loses nothing)."""
    fm = _fm()
    return fm.SceneUpdate(entities=static_entities(geom, stamp_ns) + moving_entities(geom, stamp_ns, x, theta, reference))


def frame_transforms(geom: RigGeometry, stamp_ns: int, x: float, theta: float):
    """``foxglove.messages.FrameTransforms``: rail -> cart_link (x), cart_link -> pendulum_link (theta)."""
    fm = _fm()
    ts = _timestamp(fm, stamp_ns)
    q = pendulum_quaternion(theta)
    return fm.FrameTransforms(transforms=[
        fm.FrameTransform(timestamp=ts, parent_frame_id=RAIL_FRAME, child_frame_id=CART_FRAME,
                          translation=fm.Vector3(x=x, y=0.0, z=0.0),
                          rotation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        fm.FrameTransform(timestamp=ts, parent_frame_id=CART_FRAME, child_frame_id=PENDULUM_FRAME,
                          translation=fm.Vector3(x=0.0, y=0.0, z=geom.pivot_height),
                          rotation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])),
    ])
