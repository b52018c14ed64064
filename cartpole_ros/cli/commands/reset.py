"""``cartpole reset``: the one way back from a latched fault or a fallen pendulum.

Calls the three nodes' ``~/reset`` services (std_srvs/Trigger), in this order:

1. ``plant_node/reset``: the rig back to ``initial_state``, held there until the first valid
   command (real time);
2. ``observer_node/reset``: estimate re-initialised, stamp / jump / command history cleared;
3. ``controller_node/reset``: fault cleared; the controller commands again once it has seen
   ``REARM_SAMPLES`` fresh estimates inside its trip limits.

Any order and any time between the calls work (docs/interfaces.md, "Recovery"): a faulted or
re-arming controller publishes no command, so it cannot release the plant's hold, and the
observer restarts its estimate by itself when the measurements jump and stay (the plant's
reset).  The same with ``ros2 service call /plant_node/reset std_srvs/srv/Trigger`` etc.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from cartpole_ros.core.errors import CartpoleError

NODES = ("plant_node", "observer_node", "controller_node")
MAX_DOMAIN_ID = 232  # the largest id Fast DDS's default port mapping allows


class ResetError(CartpoleError):
    """A reset service is missing or did not answer."""


def service_name(node: str, namespace: str = "/") -> str:
    ns = namespace.strip("/")
    return f"/{ns}/{node}/reset" if ns else f"/{node}/reset"


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "reset",
        help="recover the rig: reset the plant, the observer and the controller (their ~/reset services)",
        description=(
            "Back from a latched fault or a fallen pendulum: calls plant_node/reset, observer_node/reset "
            "and controller_node/reset (std_srvs/Trigger) in that order and prints each answer. "
            "Any order and any pause between the calls work; see docs/interfaces.md (Recovery)."
        ),
    )
    parser.add_argument("--namespace", default="/", metavar="NS",
                        help="namespace of the rig's nodes (default /, e.g. rig2 for /rig2/plant_node)")
    parser.add_argument("--node", action="append", choices=NODES, metavar="NODE",
                        help=f"reset only this node (repeatable; one of {', '.join(NODES)}; default all three)")
    parser.add_argument("--pause", type=float, default=0.0, metavar="S",
                        help="seconds to wait between the calls (default 0)")
    parser.add_argument("--timeout", type=float, default=10.0, metavar="S",
                        help="seconds to wait for each service (discovery included; default 10)")
    parser.set_defaults(func=run)


def run(args) -> int:
    if not (args.pause >= 0 and args.timeout > 0):
        raise CartpoleError("--pause must be >= 0 and --timeout > 0")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    domain = os.environ.get("ROS_DOMAIN_ID", "").strip()
    # Fast DDS computes its ports from the id and exits the whole process on one it cannot use.
    if domain and not (domain.isdigit() and int(domain) <= MAX_DOMAIN_ID):
        raise CartpoleError(f"ROS_DOMAIN_ID {domain!r} must be an integer in [0, {MAX_DOMAIN_ID}]")
    nodes = [n for n in NODES if n in (args.node or NODES)]
    answers = call_resets([service_name(n, args.namespace) for n in nodes], args.timeout, args.pause)
    for name, message in answers:
        print(f"{name}: {message}", flush=True)
    return 0


def call_resets(services: list[str], timeout: float, pause: float = 0.0) -> list[tuple[str, str]]:
    """Call each Trigger service in turn; [(service, answer message)].  ResetError on a missing one."""
    import rclpy
    from rclpy.context import Context
    from std_srvs.srv import Trigger

    ctx = Context()
    try:
        rclpy.init(args=[], context=ctx)
    except Exception as exc:  # noqa: BLE001 - RCLError: e.g. an invalid ROS_DOMAIN_ID
        raise ResetError(f"cannot join the ROS graph: {str(exc).strip().splitlines()[0]}") from None
    out = []
    try:
        try:
            node = rclpy.create_node("cartpole_reset", context=ctx, start_parameter_services=False)
        except Exception as exc:  # noqa: BLE001 - RCLError: e.g. a domain id the middleware refuses
            raise ResetError(f"cannot join the ROS graph (ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID', '0')}): "
                             f"{str(exc).strip().splitlines()[0]}") from None
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        try:
            for i, name in enumerate(services):
                if i and pause:
                    time.sleep(pause)
                client = node.create_client(Trigger, name)
                if not client.wait_for_service(timeout_sec=timeout):
                    raise ResetError(f"service {name} not available after {timeout:g} s (is the node running, "
                                     f"on this ROS_DOMAIN_ID and namespace?)")
                future = client.call_async(Trigger.Request())
                executor.spin_until_future_complete(future, timeout_sec=timeout)
                if not future.done():
                    raise ResetError(f"service {name} did not answer within {timeout:g} s")
                res = future.result()
                if not res.success:
                    raise ResetError(f"{name} refused: {res.message}")
                out.append((name, res.message))
                node.destroy_client(client)
        finally:
            executor.shutdown()
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return out


if __name__ == "__main__":  # pragma: no cover
    from cartpole_ros.cli.main import main

    sys.exit(main(["reset", *sys.argv[1:]]))
