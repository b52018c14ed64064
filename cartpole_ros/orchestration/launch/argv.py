"""The command lines of a launch, from its checked :class:`~cartpole_ros.orchestration.launch.config.LaunchOptions`.

Plain functions (no processes, no state): each node's argv::

    python -m cartpole_ros.ros.nodes.<name>_node --ros-args --params-file FILE [-p key:=value ...]

(an ``exec:PATH`` driver in place of plant_node, a stand-in command from ``commands``), its ``-p``
overrides, the recorder's argv under ``--record``, the names of the run's processes, nodes and
topics, and the run's parameter file (``params.yaml`` beside a bag).
"""

from __future__ import annotations

from pathlib import Path

from cartpole_ros.orchestration.launch import recording
from cartpole_ros.orchestration.launch.config import LaunchOptions
from cartpole_ros.orchestration.launch.options import format_param, node_name
from cartpole_ros.orchestration.launch.params import write_run_params
from cartpole_ros.ros import topics

NODE_MODULE = "cartpole_ros.ros.nodes.{}_node"


def resolve(opts: LaunchOptions, topic: str) -> str:
    """A contract topic's full name in this run's namespace (/clock, /diagnostics stay global)."""
    return topics.in_namespace(topic, opts.namespace)


def process_name(opts: LaunchOptions, short: str) -> str:
    """The name of a role's process: its output prefix and log file."""
    if short == "plant" and short not in opts.commands:
        return opts.plant.process_name
    return node_name(short)


def node_fqn(opts: LaunchOptions, short: str) -> str:
    """The ROS name of a loop node (an exec driver's is found in the graph)."""
    return f"{opts.namespace}/{node_name(short)}"


def node_argv(opts: LaunchOptions, short: str) -> list[str]:
    if short in opts.commands:
        return list(opts.commands[short])
    plant = opts.plant
    if short == "plant" and plant.kind == "exec":
        argv = [plant.path, "--ros-args", "--params-file", str(opts.params)]
    else:
        argv = [opts.python, "-m", NODE_MODULE.format(short), "--ros-args", "--params-file",
                str(opts.params)]
    for key, value in overrides(opts, short).items():
        argv += ["-p", f"{key}:={format_param(value)}"]
    if opts.namespace:
        argv += ["-r", f"__ns:={opts.namespace}"]
    for src, dst in opts.remaps.get(short, {}).items():
        argv += ["-r", f"{src}:={dst}"]
    return argv + list(opts.ros_args.get(short, ()))


def overrides(opts: LaunchOptions, short: str, plumbing: bool = True) -> dict[str, object]:
    """The ``-p`` overrides of one node (``plumbing=False``: without the recording ones)."""
    result: dict[str, object] = {}
    if opts.lockstep:
        result["lockstep"] = True  # the observer and controller then take /clock (use_sim_time)
        if short == "plant" and opts.duration is not None:
            result["duration_s"] = float(opts.duration)  # sampling stops exactly there
    if short == "plant" and opts.plant.backend is not None:
        result["rig_backend"] = opts.plant.backend
    if opts.record is not None and plumbing:
        if short == "plant" and holds_plant(opts):
            result["paused"] = True  # released once the recorder listens (startup)
        for topic in loop_topics(opts, short):
            result[f"qos_overrides.{topic}.publisher.depth"] = int(opts.record.publisher_depth)
    result.update(opts.node_params.get(short, {}))
    if not plumbing:
        result = {k: v for k, v in result.items() if not k.startswith(recording.PLUMBING)}
    return result


def loop_topics(opts: LaunchOptions, short: str) -> tuple[str, ...]:
    return recording.loop_topics(short, opts.lockstep, lambda topic: resolve(opts, topic),
                                 simulator=opts.plant.kind == "sim",
                                 plant_node=opts.plant.kind != "exec")


def holds_plant(opts: LaunchOptions) -> bool:
    """Whether the plant can be held (``paused``) until the recorder listens: plant_node can, a
    third-party driver is not assumed to."""
    return opts.plant.kind != "exec"


def recorder_argv(opts: LaunchOptions, ready_file: Path | None) -> list[str]:
    assert opts.record is not None and ready_file is not None
    # A driver that cannot be held: the recorder is ready once it has matched the driver's
    # topics, and the observer and controller are started only then (startup).
    ready_roles = opts.nodes if holds_plant(opts) else ("plant",)
    wait_for = [t for short in ready_roles for t in loop_topics(opts, short)]
    also = [*(t for short in opts.nodes if short not in ready_roles for t in loop_topics(opts, short)),
            resolve(opts, topics.REFERENCE), resolve(opts, topics.DIAGNOSTICS)]
    only = ([resolve(opts, t) for t in (*topics.LOOP_TOPICS, topics.CLOCK, topics.DIAGNOSTICS)]
            if opts.namespace else [])  # this rig's topics, not another's on the domain
    return recording.recorder_argv(opts.python, opts.record, ready_file, wait_for, also, only)


def params_overrides(opts: LaunchOptions) -> dict[str, dict[str, object]]:
    return {s: overrides(opts, s, plumbing=False) for s in opts.nodes}


def write_params(opts: LaunchOptions, path: Path) -> Path:
    """The run's parameter file (the params file with every node's overrides and remaps)."""
    return write_run_params(path, opts.params, params_overrides(opts), opts.remaps)
