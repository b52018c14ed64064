"""``cartpole view``: a Foxglove WebSocket server for a running graph (or a bag being played)."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    from cartpole_ros.tools.view.bridge import DEFAULT_BACKLOG, DEFAULT_HOST, DEFAULT_PORT, DEFAULT_SCENE_RATE_HZ

    p = sub.add_parser(
        "view",
        help="live view in Foxglove: serve the graph's topics and a 3D scene of the rig over WebSocket",
        description="Bridges the topics of a running graph (this ROS_DOMAIN_ID) to Foxglove over the Foxglove "
        "WebSocket protocol (foxglove-sdk): every loop topic and /diagnostics with its ROS 2 schema (CDR as "
        "received), /robot_description, and a 3D scene of the rig (/cartpole/scene, /cartpole/scene_tf) driven by "
        "/cartpole/joint_states. Runs until Ctrl-C. `cartpole launch --view` and `cartpole play --view` start it "
        "for you. See docs/view.md.",
    )
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="TCP port (default %(default)s; 0: any free port)")
    p.add_argument("--host", default=DEFAULT_HOST,
                   help="address to bind (default %(default)s: this machine only; 0.0.0.0 opens it to the network)")
    p.add_argument("--params", metavar="FILE",
                   help="parameter file whose rig.* values size the scene (default: config/gains.yaml of the package)")
    p.add_argument("--scene-rate", type=float, default=DEFAULT_SCENE_RATE_HZ, metavar="HZ",
                   help="scene frames per second (default %(default)s)")
    p.add_argument("--backlog", type=int, default=DEFAULT_BACKLOG, metavar="N",
                   help="messages queued per client before the oldest are dropped (default %(default)s)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S wall seconds")
    p.add_argument("--cpu-affinity", metavar="LIST", default="none",
                   help="pin the viewer to these CPUs (e.g. 1); default none")
    p.add_argument("--nice", type=int, default=10, help="lower the viewer's priority by this much (default %(default)s)")
    p.add_argument("--namespace", metavar="NS", default="/",
                   help="the graph's namespace (cartpole launch --namespace NS): serve /NS/cartpole/... (default /)")
    p.add_argument("--layout", metavar="FILE", nargs="?", const="-", default=None,
                   help="do not serve: write the Foxglove layout of the package to FILE (default: print its path)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.layout is not None:
        from cartpole_ros.tools.view.layout import export_layout

        print(export_layout(None if args.layout == "-" else args.layout))
        return 0
    from cartpole_ros.orchestration.launch import parse_cpu_affinity
    from cartpole_ros.tools.view.bridge import ViewOptions, rig_from_params_file, run_view

    rig, reference = rig_from_params_file(args.params)
    options = ViewOptions(host=args.host, port=args.port, rig=rig, reference=reference,
                          scene_rate_hz=args.scene_rate, backlog=args.backlog, duration=args.duration,
                          nice=args.nice, cpu_affinity=parse_cpu_affinity(args.cpu_affinity),
                          namespace=_namespace(args.namespace))
    return run_view(options)


def _namespace(text: str) -> str:
    from cartpole_ros.orchestration.launch.options import parse_namespace

    return parse_namespace(text) or "/"
