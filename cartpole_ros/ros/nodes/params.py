"""Node parameters: declared with descriptors, defaults from the shipped config/gains.yaml, checked.

Every parameter is declared with a ParameterDescriptor (description with the
unit, a range where one makes sense, read_only where a run-time change makes
no sense).  The declared default is the value of the shipped
``config/gains.yaml`` (its ``/**`` section merged with the node's own
section), so a node started without ``--params-file`` runs the shipped
design, never zero gains.  A few operational parameters that are not in the
file have code defaults (:class:`Param.default`).  The values are checked at
start (a failure is one line naming the parameter, exit status 2) and on every
set (refused with the reason, ``SetParametersResult(successful=False)``; see
:class:`cartpole_ros.ros.nodes.base.NodeMixin`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Callable

import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import ALL_FIELDS as RIG_FIELDS
from cartpole_ros.core.rig import rig_from_values  # noqa: F401 (the node framework's name for it)
from cartpole_ros.core.rig import CART_ENCODER_FIELDS, INTEGER_FIELDS


# --------------------------------------------------------------------------- defaults

def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def shipped_defaults(node_name: str) -> tuple[dict, str | None]:
    """Flat ``{name: value}`` of the shipped config/gains.yaml for ``node_name``.

    Returns ``({}, reason)`` when the file cannot be found or read, so a node given
    every value in its own params file can still start; a parameter left without a
    value is then refused with that reason.
    """
    from cartpole_ros.core.paths import config_path

    try:
        path = config_path("gains.yaml")
        doc = yaml.safe_load(path.read_text())
    except CartpoleError as exc:
        return {}, str(exc)
    except (OSError, yaml.YAMLError) as exc:
        return {}, f"cannot read the shipped gains file: {exc}".replace("\n", " ")
    if not isinstance(doc, dict):
        return {}, f"{path}: not a ROS 2 parameter file"
    out: dict = {}
    for section in ("/**", node_name):
        block = doc.get(section)
        if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
            out.update(_flatten(block["ros__parameters"]))
    return out, None


# --------------------------------------------------------------------------- parameters

_TYPE_WORD = {
    "double": "a number",
    "integer": "an integer",
    "bool": "true or false",
    "string": "a string",
    "double[]": "a list of numbers",
}


@dataclass(frozen=True)
class Param:
    """One declared parameter.

    ``default`` is used when the shipped config/gains.yaml has no value for
    ``name``; ``None`` means the value must come from a file.  ``lo``/``hi``
    become a FloatingPointRange / IntegerRange.  ``check(value) -> reason | None``
    adds a per-value rule (length and finiteness are checked for every array).
    """

    name: str
    type: str
    description: str
    read_only: bool = False
    lo: float | None = None
    hi: float | None = None
    length: int | None = None
    default: object = None
    check: Callable | None = None
    dynamic: bool = False  # informational records (design.*): any type
    optional: bool = False  # may stay unset (value None): declared by type only
    # Names of alternative parameters (one form of several, e.g. the cart encoder keys): the shipped
    # default is used only when the params file / -p give none of them (no mixing of two forms).
    alternatives: tuple = ()


def _ptype(kind: str):
    from rclpy.parameter import Parameter

    return {
        "double": Parameter.Type.DOUBLE,
        "integer": Parameter.Type.INTEGER,
        "bool": Parameter.Type.BOOL,
        "string": Parameter.Type.STRING,
        "double[]": Parameter.Type.DOUBLE_ARRAY,
    }[kind]


def _coerce(value, kind: str):
    """A value from the shipped YAML as the declared type (ints in a float list, ...)."""
    if kind == "double" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind == "double[]" and isinstance(value, list):
        return [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    return value


def plain(value):
    """A parameter value as plain Python (arrays -> list of float)."""
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return [float(v) for v in value]
    return value


def check_value(spec: Param, value) -> str | None:
    """Reason ``value`` is not acceptable for ``spec`` (rclpy checks type, range, read-only)."""
    if spec.dynamic:
        return None
    if spec.type == "double":
        if not math.isfinite(value):
            return f"must be finite, got {value}"
        if (spec.lo is not None and value < spec.lo) or (spec.hi is not None and value > spec.hi):
            return f"must be within {range_text(spec)}, got {value:g}"
    elif spec.type == "integer":
        if (spec.lo is not None and value < spec.lo) or (spec.hi is not None and value > spec.hi):
            return f"must be within {range_text(spec)}, got {value}"
    elif spec.type == "double[]":
        values = plain(value)
        if spec.length is not None and len(values) != spec.length:
            return f"must have {spec.length} entries, got {len(values)}"
        if not all(math.isfinite(v) for v in values):
            return "has a non-finite entry"
    if spec.check is not None:
        return spec.check(plain(value))
    return None


def range_text(spec: Param) -> str:
    lo = "-inf" if spec.lo is None else f"{spec.lo:g}"
    hi = "inf" if spec.hi is None else f"{spec.hi:g}"
    return f"[{lo}, {hi}]"


def realtime_params() -> list[Param]:
    """``rt_priority``, ``lock_memory`` (every node; applied by :func:`run`, see nodes/realtime.py)."""
    from cartpole_ros.ros.nodes import realtime

    return [
        Param("rt_priority", "integer",
              f"SCHED_FIFO priority of the node's threads but Fast DDS' re-send thread (1..99), 0 = normal "
              f"scheduling; not permitted: "
              f"one-line notice, normal scheduling; default from ${realtime.ENV_PRIORITY} or "
              f"{realtime.DEFAULT_PRIORITY}", read_only=True, lo=0, hi=99,
              default=realtime.default_priority(os.environ)),
        Param("lock_memory", "bool", "with real-time scheduling: mlockall(MCL_CURRENT | MCL_FUTURE)",
              read_only=True, default=True),
    ]


def rig_params() -> list[Param]:
    """``rig.*``: the rig the design was made for (read-only; from config/rig.yaml)."""
    out = []
    for key, (desc, _check) in RIG_FIELDS.items():
        kind = "integer" if key in INTEGER_FIELDS else "double"
        # The cart encoder comes in one of several key sets (rig.py): those keys are optional and
        # never taken from the shipped (Table 1) file, which could add a second, conflicting form.
        encoder = key in CART_ENCODER_FIELDS
        out.append(Param(f"rig.{key}", kind, f"rig: {desc} (from the rig file via the design)",
                         read_only=True, lo=0 if kind == "double" else 1,
                         hi=1e12 if kind == "double" else 2**31 - 1, optional=encoder,
                         alternatives=tuple(f"rig.{k}" for k in CART_ENCODER_FIELDS) if encoder else ()))
    return out


def loop_input_params(stamped: str, jumping: str) -> list[Param]:
    """The checks of incoming loop messages the observer and the controller share, and ``lockstep``.

    ``stamped``: what the future-stamp check refuses ("a message"); ``jumping``: what the jump check watches.
    """
    from cartpole_ros.core import stamps

    return [
        Param("stamp_future_tolerance_s", "double",
              f"{stamped} stamped later than this node's clock plus this (plus two sample periods) is refused "
              "as from the future, s", lo=0.0, hi=10.0, default=stamps.DEFAULT_FUTURE_TOLERANCE_S),
        Param("jump_safety", "double",
              f"{jumping}-jump check: safety factor on the rig's fastest motion (cartpole_ros.core.stamps.JumpBound)",
              lo=1.0, hi=1e6, default=stamps.DEFAULT_JUMP_SAFETY),
        Param("lockstep", "bool", "lockstep mode (implies use_sim_time: time from the plant's /clock)",
              read_only=True, default=False),
    ]


def design_record_params(defaults: dict) -> list[Param]:
    """``design.*``: how the gains were made (informational, read-only, any type)."""
    return [Param(k, "dynamic", "design record of config/gains.yaml (informational)", read_only=True,
                  default=v, dynamic=True)
            for k, v in defaults.items() if k.startswith("design.")]


# The value an optional parameter has while "not given".  A parameter left NOT_SET makes
# GetParameters of *all* names answer nothing, so `ros2 param dump` would print `{}` (issue 8):
# every parameter gets a value, and these markers (outside every valid value: the optional
# numbers are positive, the optional arrays have a fixed length) read back as None.
_UNSET = {"double": 0.0, "integer": 0, "double[]": [], "string": ""}


def unset_marker(spec: Param):
    return _UNSET.get(spec.type)


def param_value(spec: Param, value):
    """The plain value of ``spec``: None for an optional parameter holding its "not given" marker."""
    value = plain(value)
    if spec.optional and value is not None and value == _UNSET.get(spec.type, object()):
        return None
    return value


def _descriptor(spec: Param):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    description = spec.description
    if spec.optional and spec.type in _UNSET:
        description += f" ({_UNSET[spec.type]!r} = not given)"
    kw = {"description": description, "read_only": spec.read_only}
    if spec.dynamic:
        kw["dynamic_typing"] = True
    elif spec.type == "double" and (spec.lo is not None or spec.hi is not None):
        lo = -1e300 if spec.lo is None else float(spec.lo)
        hi = 1e300 if spec.hi is None else float(spec.hi)
        kw["floating_point_range"] = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    elif spec.type == "integer" and (spec.lo is not None or spec.hi is not None):
        lo = -(2**63) if spec.lo is None else int(spec.lo)
        if spec.optional:
            lo = min(lo, _UNSET["integer"])
        hi = 2**63 - 1 if spec.hi is None else int(spec.hi)
        kw["integer_range"] = [IntegerRange(from_value=lo, to_value=hi, step=1)]
    if spec.length is not None:
        kw["additional_constraints"] = f"exactly {spec.length} entries"
    return ParameterDescriptor(**kw)


def declare(node, specs: list[Param], defaults: dict, missing_reason: str | None) -> dict:
    """Declare ``specs`` on ``node``; returns ``{name: plain value}``.

    Raises CartpoleError (one line, naming the parameter) for a wrong type, an
    out-of-range or invalid value, or a parameter without any value.
    """
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    from cartpole_ros.ros.internals import parameter_overrides

    values = {}
    overrides = parameter_overrides(node)
    for spec in specs:
        given_alternative = any(name in overrides for name in spec.alternatives)
        default = spec.default if (spec.dynamic or given_alternative) else defaults.get(spec.name, spec.default)
        # Leniency at start only: `-p duration_s:=10` or `K: [1, 2, 3, 4]` in a file mean floats.
        # (A run-time `ros2 param set` keeps rclpy's strict typing.)
        lenient = _integers_as_floats(overrides.get(spec.name), spec.type)
        try:
            if lenient is not None:
                p = node.declare_parameter(spec.name, lenient, _descriptor(spec), ignore_override=True)
            elif spec.dynamic:
                p = node.declare_parameter(spec.name, default, _descriptor(spec))
            elif default is None and spec.optional and spec.type in _UNSET and spec.type != "double[]":
                # "Not given" as a value (read-only parameters cannot be set after declaring); an
                # override from a file or -p still wins.
                p = node.declare_parameter(spec.name, _UNSET[spec.type], _descriptor(spec))
            elif default is None:
                p = node.declare_parameter(spec.name, _ptype(spec.type), _descriptor(spec))
            elif isinstance(default, list) and not default:
                # rclpy cannot infer a type from []: declare the type, then set the empty value.  A
                # parameter left NOT_SET would make GetParameters of *all* names return nothing
                # (an empty `ros2 param dump`).
                p = node.declare_parameter(spec.name, _ptype(spec.type), _descriptor(spec))
                if p.type_ == p.Type.NOT_SET:
                    from rclpy.parameter import Parameter as RclParameter

                    node.set_parameters([RclParameter(spec.name, _ptype(spec.type), [])])
                    p = node.get_parameter(spec.name)
            else:
                p = node.declare_parameter(spec.name, _coerce(default, spec.type), _descriptor(spec))
        except InvalidParameterTypeException as exc:
            got = first_line(exc).split(" of type ", 1)[-1].split(",", 1)[0].strip("'")
            raise CartpoleError(f"parameter '{spec.name}' ({spec.description}) must be "
                                f"{_TYPE_WORD.get(spec.type, spec.type)}, got {got.lower().replace('_', ' ')}") from None
        except InvalidParameterValueException as exc:
            text = first_line(exc)
            text = text.split("Reason: ", 1)[-1].removesuffix(f": {spec.name}")
            raise CartpoleError(f"parameter '{spec.name}' ({spec.description}): {text}") from None
        if p.type_ == p.Type.NOT_SET and spec.optional and spec.type in _UNSET:
            from rclpy.parameter import Parameter as RclParameter

            # Callbacks are not registered yet: this is the declared value, not a run-time set.
            node.set_parameters([RclParameter(spec.name, _ptype(spec.type), _UNSET[spec.type])])
            values[spec.name] = None
            continue
        if p.type_ == p.Type.NOT_SET and spec.optional:
            values[spec.name] = None
            continue
        if spec.optional and param_value(spec, p.value) is None:
            values[spec.name] = None  # loaded back from a dump: the "not given" marker
            continue
        if p.type_ == p.Type.NOT_SET:
            why = f" ({missing_reason})" if missing_reason else ""
            raise CartpoleError(f"parameter '{spec.name}' ({spec.description}) has no value: "
                                f"not in the params file nor in the shipped config/gains.yaml{why}")
        value = plain(p.value)
        reason = check_value(spec, value)
        if reason:
            raise CartpoleError(f"parameter '{spec.name}' ({spec.description}) {reason}")
        values[spec.name] = value
    return values


def _integers_as_floats(override, kind: str):
    """The override's value as floats when a double (array) parameter was given integers, else None."""
    if override is None or kind not in ("double", "double[]"):
        return None
    value = override.value
    if kind == "double" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind == "double[]" and not isinstance(value, (str, bytes)) and hasattr(value, "__len__") and len(value) \
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        return [float(v) for v in value]
    return None


def first_line(exc) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
