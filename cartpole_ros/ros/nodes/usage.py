"""``--help`` of a node process: every parameter with its type, range, unit and default."""

from __future__ import annotations

import sys

from cartpole_ros.ros.nodes.params import Param, range_text, shipped_defaults
from cartpole_ros.ros.nodes.spin import EXECUTOR_ENV


def parameter_specs(factory) -> list[Param]:
    """The parameters a node class declares, without creating it: the class's
    ``parameter_specs()`` if it has one, else its module's ``<name>_params()``
    (``plant_params`` for ``plant_node``, which imports it from nodes/plant_params.py), plus what
    :meth:`NodeMixin.setup_common` adds."""
    specs_fn = getattr(factory, "parameter_specs", None)
    if specs_fn is None:
        module = sys.modules.get(getattr(factory, "__module__", ""), None)
        short = getattr(factory, "NODE_NAME", "").removesuffix("_node")
        specs_fn = getattr(module, f"{short}_params", None)
    specs = list(specs_fn()) if specs_fn is not None else []
    specs.append(Param("executor", "string", "executor: 'events' (rclpy.experimental.EventsExecutor) or "
                       f"'single' (SingleThreadedExecutor); default from ${EXECUTOR_ENV}", read_only=True,
                       default="events"))
    return specs


def usage(factories, program: str) -> str:
    """``--help`` text: how to run the node(s), then every parameter with its type, range,
    unit (in its description) and the value it gets without a params file."""
    lines = [
        f"usage: {program} [-h] [--ros-args [--params-file FILE] [-p NAME:=VALUE ...] [-r FROM:=TO ...]]",
        "",
        f"  ros2 run cartpole_ros {program} --ros-args --params-file config/gains.yaml -p NAME:=VALUE",
        "",
        "Parameters come from a ROS 2 parameter file (--params-file FILE; the node's own section",
        "'<node>: ros__parameters:' and the shared '/**: ros__parameters:') and -p NAME:=VALUE",
        "(YAML literals: -p initial_state:=[0.0,0.05,0.0,0.0]); without them a parameter has the",
        "value of the shipped config/gains.yaml, else the default shown. Read-only ones cannot be",
        "changed while running; the others with `ros2 param set`.",
    ]
    for factory in factories:
        name = getattr(factory, "NODE_NAME", program)
        defaults, _ = shipped_defaults(name)
        doc = (sys.modules.get(factory.__module__).__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
        doc = doc.removeprefix(f"{name}:").strip()
        lines += ["", f"{name}: {doc}" if doc else f"{name}:", "", "parameters:"]
        for spec in parameter_specs(factory):
            value = defaults.get(spec.name, spec.default)
            facts = [spec.type]
            if spec.read_only:
                facts.append("read-only")
            if spec.lo is not None or spec.hi is not None:
                facts.append(range_text(spec))
            if spec.length is not None:
                facts.append(f"{spec.length} entries")
            facts.append("no default: give it" if value is None and not spec.optional
                         else f"default {_fmt_default(value)}")
            lines.append(f"  {spec.name} ({', '.join(facts)})")
            lines.append(f"      {spec.description}")
    return "\n".join(lines)


def _fmt_default(value) -> str:
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt_default(v) for v in value) + "]"
    return f"{value:g}" if isinstance(value, float) else str(value)
