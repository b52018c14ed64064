"""``cartpole launch``: a plain Python launcher and supervisor for the node graph (no ROS ``launch``).

One module per concern:

* :mod:`~cartpole_ros.orchestration.launch.options` -- what the user asks (parsed, checked, no processes);
* :mod:`~cartpole_ros.orchestration.launch.config` -- :class:`LaunchOptions`: the options of a launch, checked together;
* :mod:`~cartpole_ros.orchestration.launch.argv` -- the nodes' and the recorder's command lines;
* :mod:`~cartpole_ros.orchestration.launch.params` -- the parameter file: checked first, written beside a bag;
* :mod:`~cartpole_ros.orchestration.launch.processes` -- starting/stopping processes, no orphans;
* :mod:`~cartpole_ros.orchestration.launch.output` -- console and per-run log files, never blocking a node;
* :mod:`~cartpole_ros.orchestration.launch.logdir` -- the run's log directory, opened and closed;
* :mod:`~cartpole_ros.orchestration.launch.graph_guard` -- refuse to start beside a graph already running;
* :mod:`~cartpole_ros.orchestration.launch.recording` -- ``--record``: the recorder and the lossless start;
* :mod:`~cartpole_ros.orchestration.launch.record_run` -- ``--record`` in a launch: the release, the bag at the end;
* :mod:`~cartpole_ros.orchestration.launch.startup` -- the start order;
* :mod:`~cartpole_ros.orchestration.launch.supervise` -- the supervision loop, signals, stopping;
* :mod:`~cartpole_ros.orchestration.launch.respawn` -- ``--respawn`` (the steps: ``recovery``);
* :mod:`~cartpole_ros.orchestration.launch.client` -- the rclpy graph client (steps, graph time, summary data);
* :mod:`~cartpole_ros.orchestration.launch.summary` -- the run summary (plain numpy);
* :mod:`~cartpole_ros.orchestration.launch.supervisor` -- :class:`Launcher`, which puts them together.

The topic names and QoS are the contract's (:mod:`cartpole_ros.ros.topics`).
"""

from cartpole_ros.orchestration.launch.options import (
    NODES,
    LaunchError,
    ReferenceStep,
    format_param,
    node_name,
    parse_cpu_affinity,
    parse_nodes,
    parse_reference_step,
)
from cartpole_ros.orchestration.launch.params import check_params_file, default_params_path
from cartpole_ros.orchestration.launch.recording import RecordSpec
from cartpole_ros.orchestration.launch.summary import format_summary
from cartpole_ros.orchestration.launch.config import DEFAULT_CPU_AFFINITY, ExtraProcess, LaunchOptions
from cartpole_ros.orchestration.launch.supervisor import Launcher, launch


def __getattr__(name):  # the rclpy client only when asked for
    if name == "GraphClient":
        from cartpole_ros.orchestration.launch.client import GraphClient

        return GraphClient
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "NODES", "DEFAULT_CPU_AFFINITY", "Launcher", "LaunchOptions", "LaunchError", "launch",
    "ExtraProcess", "RecordSpec", "ReferenceStep", "parse_reference_step", "parse_nodes", "parse_cpu_affinity",
    "check_params_file", "default_params_path", "format_param", "format_summary", "node_name",
]
