"""The topic contract (docs/interfaces.md): names, joint names, QoS, message builders/readers.

Shared by the nodes, the recorder, the benchmark and the tests.  Importing this
module does not import rclpy or any message package; :func:`qos_profile` and the
``make_*`` builders import them on first use.

Every /cartpole message is a ``sensor_msgs/JointState`` except the reference
(``std_msgs/Float64``)::

    /cartpole/joint_states    name [cart, pendulum]  position [x m, theta rad]      (encoders)
    /cartpole/voltage_cmd     name [cart_motor]      effort   [v_a V]
    /cartpole/state_estimate  name [cart, pendulum]  position [x_hat, theta_hat]
                                                     velocity [xdot_hat, thetadot_hat]
    /cartpole/true_state      name [cart, pendulum]  position + velocity (simulator only)

``header.stamp`` is the sample time of the measurement the message belongs to
(the voltage command carries the stamp of the sample it answers).

Hot path: the nodes build each message once (``make_*``) and then only write
numbers into it (``write_*``: in-place writes into the message's ``array('d')``
fields, ~0.3 us, against ~7 us for a fresh JointState).  ``publish`` serialises
synchronously, so reusing the object is safe.
"""

from __future__ import annotations

import math

# Names.  The constants are the FULL names in the default namespace ("/"), as bags, the recorder and
# outside tools see them.  The nodes create their topics with the RELATIVE form (:func:`relative`,
# "cartpole/joint_states"), which rcl resolves in the node's namespace: with the default namespace
# "/" that is exactly the constant, and ``--ros-args -r __ns:=/rig2`` gives "/rig2/cartpole/joint_states"
# -- a second rig in its own namespace.  /clock and /diagnostics stay absolute (the conventional
# names every tool expects; the nodes' diagnostics name the node, so several rigs can share them).
# A remap of the full name (``-r /cartpole/reference:=/x``) still applies: rcl matches remap rules
# against the resolved name.
NAMESPACE = "/cartpole"
JOINT_STATES = "/cartpole/joint_states"
VOLTAGE_CMD = "/cartpole/voltage_cmd"
STATE_ESTIMATE = "/cartpole/state_estimate"
REFERENCE = "/cartpole/reference"
TRUE_STATE = "/cartpole/true_state"
# Readback of the voltage the rig actually applies (after clamp, watchdog, faults): name [cart_motor],
# effort [V]; published by every rig (simulator and drivers) with each sample (stamp = the sample) so
# the watchdog and the clamp can be checked from outside.  See cartpole_ros/core/rig_interface.py.
APPLIED_VOLTAGE = "/cartpole/applied_voltage"
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"



def relative(topic: str) -> str:
    """The name a node uses for ``topic``: relative, resolved in its namespace ("/cartpole/x" -> "cartpole/x").

    /clock and /diagnostics are returned unchanged (absolute)."""
    if topic in (CLOCK, DIAGNOSTICS):
        return topic
    return topic.lstrip("/")


def in_namespace(topic: str, namespace: str = "/") -> str:
    """The full name ``topic`` (a constant above) has for nodes in ``namespace`` ("/rig2" or "rig2")."""
    if topic in (CLOCK, DIAGNOSTICS):
        return topic
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return ns + "/" + relative(topic)


LOOP_TOPICS = (JOINT_STATES, VOLTAGE_CMD, STATE_ESTIMATE, REFERENCE, TRUE_STATE, APPLIED_VOLTAGE)

CART = "cart"
PENDULUM = "pendulum"
CART_MOTOR = "cart_motor"
JOINT_NAMES = (CART, PENDULUM)
MOTOR_NAMES = (CART_MOTOR,)

# One QoS for every /cartpole topic: reliable, volatile, keep-last 10.  A reliable
# publisher matches both reliable subscribers (a default `ros2 topic echo`) and
# best-effort ones (rclpy's qos_profile_sensor_data); a best-effort publisher
# would not match the former.  Volatile: late joiners get no history (a stale
# sample is worse than none in a control loop).  Depth 10 = 20 ms at 500 Hz:
# room for a short stall of a subscriber without blocking the publisher.
QOS_DEPTH = 10

_qos = None


def qos_profile():
    """The QoS of every /cartpole topic (and /clock, /diagnostics from these nodes)."""
    global _qos
    if _qos is None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        _qos = QoSProfile(
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
            history=HistoryPolicy.KEEP_LAST,
            depth=QOS_DEPTH,
        )
    return _qos


def __getattr__(name):  # ``topics.QOS`` without importing rclpy at module import
    if name == "QOS":
        return qos_profile()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------- stamps

NS = 1_000_000_000


def stamp_ns(msg) -> int:
    """``header.stamp`` of a message as integer nanoseconds."""
    st = msg.header.stamp
    return st.sec * NS + st.nanosec


def set_stamp(msg, ns: int) -> None:
    st = msg.header.stamp
    st.sec, st.nanosec = divmod(int(ns), NS)


def time_msg(ns: int):
    """builtin_interfaces/Time for ``ns`` nanoseconds."""
    from builtin_interfaces.msg import Time

    sec, nsec = divmod(int(ns), NS)
    return Time(sec=sec, nanosec=nsec)


# --------------------------------------------------------------------------- builders

def _joint_state(names, position=0, velocity=0, effort=0):
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.name = list(names)
    msg.position = [0.0] * position
    msg.velocity = [0.0] * velocity
    msg.effort = [0.0] * effort
    return msg


def make_joint_states():
    """Measurement: name [cart, pendulum], position [x, theta]; velocity/effort empty."""
    return _joint_state(JOINT_NAMES, position=2)


def make_state_estimate():
    """Estimate: name [cart, pendulum], position [x_hat, theta_hat], velocity [xdot_hat, thetadot_hat]."""
    return _joint_state(JOINT_NAMES, position=2, velocity=2)


def make_true_state():
    """Simulator's exact state, same layout as the estimate."""
    return _joint_state(JOINT_NAMES, position=2, velocity=2)


def make_voltage_cmd():
    """Command: name [cart_motor], effort [volts]; position/velocity empty."""
    return _joint_state(MOTOR_NAMES, effort=1)


def write_measurement(msg, ns: int, x: float, theta: float):
    set_stamp(msg, ns)
    p = msg.position
    p[0] = x
    p[1] = theta
    return msg


def write_state(msg, ns: int, state):
    """Estimate or true state: ``state`` = (x, theta, xdot, thetadot)."""
    set_stamp(msg, ns)
    p = msg.position
    v = msg.velocity
    p[0] = state[0]
    p[1] = state[1]
    v[0] = state[2]
    v[1] = state[3]
    return msg


def write_voltage(msg, ns: int, volts: float):
    set_stamp(msg, ns)
    msg.effort[0] = volts
    return msg


# --------------------------------------------------------------------------- readers
# Each returns None when the message does not have the contract's form (wrong
# names, missing entries); finiteness is the caller's business (a NaN command is
# "refused", a malformed one "malformed": both are counted).

def _pair(msg, field: str):
    values = getattr(msg, field)
    names = msg.name
    if len(names) == 2 and names[0] == CART and names[1] == PENDULUM:
        if len(values) != 2:
            return None
        return values[0], values[1]
    # Another order (a driver may list its joints differently): look them up.
    try:
        i = names.index(CART)
        j = names.index(PENDULUM)
        return values[i], values[j]
    except (ValueError, IndexError):
        return None


def read_measurement(msg):
    """(x, theta) from a /cartpole/joint_states message, or None if malformed."""
    return _pair(msg, "position")


def read_state(msg):
    """(x, theta, xdot, thetadot) from a state_estimate / true_state message, or None."""
    p = _pair(msg, "position")
    v = _pair(msg, "velocity")
    if p is None or v is None:
        return None
    return p[0], p[1], v[0], v[1]


def read_voltage(msg):
    """Volts from a /cartpole/voltage_cmd message, or None if malformed.

    The contract's form is name [cart_motor], effort [v]; an unnamed single
    effort is accepted too.
    """
    effort = msg.effort
    names = msg.name
    if len(effort) == 1 and (not names or (len(names) == 1 and names[0] == CART_MOTOR)):
        return effort[0]
    if len(names) == len(effort) and CART_MOTOR in names:
        return effort[names.index(CART_MOTOR)]
    return None


def finite(*values) -> bool:
    for v in values:
        if not math.isfinite(v):
            return False
    return True


__all__ = [
    "JOINT_STATES", "VOLTAGE_CMD", "STATE_ESTIMATE", "REFERENCE", "TRUE_STATE", "APPLIED_VOLTAGE", "CLOCK", "DIAGNOSTICS",
    "NAMESPACE", "LOOP_TOPICS", "relative", "in_namespace",
    "JOINT_NAMES", "MOTOR_NAMES", "CART", "PENDULUM", "CART_MOTOR", "QOS_DEPTH", "qos_profile",
    "stamp_ns", "set_stamp", "time_msg",
    "make_joint_states", "make_state_estimate", "make_true_state", "make_voltage_cmd",
    "write_measurement", "write_state", "write_voltage",
    "read_measurement", "read_state", "read_voltage", "finite",
]
