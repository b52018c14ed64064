"""Several of the nodes in one process, on one executor (as a ROS 2 component container does).

    python -m cartpole_ros.ros.nodes.container [--nodes plant,observer,controller] --ros-args --params-file FILE ...

They stay separate nodes (own names, parameters, services, diagnostics); only the
transport between them is cheaper (same process: no inter-process wake-up per hop).
Measured on the 2-core development machine, lockstep at 500 Hz: three separate
processes ~2x real time, all three in one container ~7.7x.  Parameters given with
``-p`` apply to every node of the container (the plant ignores ``use_sim_time``).
Exit status as the single nodes: 0 on SIGINT/SIGTERM, 2 (one line) on bad parameters.
"""

from __future__ import annotations

from cartpole_ros.ros.nodes import early_signals

early_signals.install()  # first: a stop signal during the imports below ends the process quietly

import sys  # noqa: E402 - after the early signal handling, as every import below

from cartpole_ros.ros.nodes.common import run  # noqa: E402

NODES = ("plant", "observer", "controller")


def _classes():
    from cartpole_ros.ros.nodes.controller_node import ControllerNode
    from cartpole_ros.ros.nodes.observer_node import ObserverNode
    from cartpole_ros.ros.nodes.plant_node import PlantNode

    return {"plant": PlantNode, "observer": ObserverNode, "controller": ControllerNode}


def parse_nodes(text: str) -> list[str]:
    names = [n.strip().removesuffix("_node") for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in NODES]
    if unknown or not names or len(set(names)) != len(names):
        raise ValueError(f"--nodes: expected a comma-separated subset of {','.join(NODES)}, got {text!r}")
    return [n for n in NODES if n in names]


def main(args=None) -> int:
    argv = list(sys.argv if args is None else args)
    names = list(NODES)
    if "--nodes" in argv:
        i = argv.index("--nodes")
        ros_start = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
        if i > ros_start or i + 1 >= len(argv):
            print("container: error: --nodes LIST must come before --ros-args", file=sys.stderr)
            return 2
        try:
            names = parse_nodes(argv[i + 1])
        except ValueError as exc:
            print(f"container: error: {exc}", file=sys.stderr)
            return 2
        del argv[i:i + 2]
    classes = _classes()
    return run([classes[n] for n in names], "container", argv)


if __name__ == "__main__":
    sys.exit(main())
