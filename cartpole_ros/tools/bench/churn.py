"""Participant churn beside a running graph: what users do with the ``ros2`` CLI, one process each.

Every ``ros2 param get``, ``ros2 param dump``, ``ros2 node info``, ``ros2 topic echo --once``
and ``ros2 topic hz`` is a new process, i.e. a new DDS participant joining the graph,
discovering every endpoint, doing one small thing and leaving.  The ``ros2`` CLI is not
installed here, so :func:`client` does the same rcl calls the CLI makes (rcl_interfaces
services, graph queries, a subscription) in a fresh rclpy process.

``python -m cartpole_ros.tools.bench.churn client KIND``   one client (KIND in :data:`KINDS`), exits
``python -m cartpole_ros.tools.bench.churn run --seconds 60 --every 0.5``
    starts a new client process every ``every`` seconds, cycling through the kinds, for
    ``seconds``; the domain / discovery range are the caller's environment.  Prints one
    JSON line with the counts at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

from cartpole_ros.orchestration.process_group import stop_groups

KINDS = ("param_get", "param_dump", "node_info", "echo_once", "hz")
DISCOVERY_S = 1.0  # the CLI without a daemon spins about this long before it answers
# How long a client waits for what it needs (a service, a node's endpoints, a first message), from its
# node's creation.  A user at a terminal waits some seconds, and on a loaded host a new participant needs
# them: beside two CPU-bound processes, clients that gave up after 2-3 s left 12 of 32 unanswered.
PATIENCE_S = 10.0
NODES = ("/plant_node", "/observer_node", "/controller_node")
# After the last start, how long the run waits for the clients still running.  Each ends by itself
# (PATIENCE_S from its node's creation), but on a loaded host starting Python and rclpy takes
# seconds before that clock starts; only a client still running after this is killed (unfinished).
FINISH_S = 60.0


def _call(node, srv_type, name: str, request, until: float):
    """The service's answer, or None when ``until`` (monotonic time) passes first."""
    import rclpy

    cli = node.create_client(srv_type, name)
    try:
        if not cli.wait_for_service(timeout_sec=max(0.0, until - time.monotonic())):
            return None
        fut = cli.call_async(request)
        rclpy.spin_until_future_complete(node, fut, timeout_sec=max(0.1, until - time.monotonic()))
        return fut.result()
    finally:
        node.destroy_client(cli)


def client(kind: str, target: str = "/controller_node", ns: str = "/cartpole") -> int:
    import rclpy
    from rclpy.node import Node

    rclpy.init()
    node = Node(f"churn_{kind}_{os.getpid()}")
    ok = False
    until = time.monotonic() + PATIENCE_S
    try:
        t_end = time.monotonic() + DISCOVERY_S
        while time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.05)
        if kind in ("param_get", "param_dump"):
            from rcl_interfaces.srv import GetParameters, ListParameters

            names = ["K"]
            if kind == "param_dump":
                res = _call(node, ListParameters, f"{target}/list_parameters", ListParameters.Request(), until)
                names = list(res.result.names) if res is not None else []
            res = _call(node, GetParameters, f"{target}/get_parameters", GetParameters.Request(names=names), until)
            ok = res is not None and len(res.values) == len(names) > 0
        elif kind == "node_info":
            while not ok and time.monotonic() < until:
                ok = all(_node_info(node, n.lstrip("/")) for n in NODES)
                if not ok:
                    rclpy.spin_once(node, timeout_sec=0.05)
            node.get_topic_names_and_types()
        elif kind in ("echo_once", "hz"):
            from sensor_msgs.msg import JointState

            from cartpole_ros.ros import topics

            got = []
            # ros2 topic echo/hz use the publisher's QoS when they can: reliable here
            node.create_subscription(JointState, f"{ns}/joint_states", got.append, topics.qos_profile())
            while time.monotonic() < until and not got:
                rclpy.spin_once(node, timeout_sec=0.05)
            if kind == "hz" and got:  # then counts for a while, as ros2 topic hz prints a rate
                t_end = time.monotonic() + 2.0
                while time.monotonic() < t_end:
                    rclpy.spin_once(node, timeout_sec=0.05)
            ok = bool(got)
        else:
            print(f"churn: unknown client kind {kind!r}", file=sys.stderr)
            return 2
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0 if ok else 1


def _node_info(node, name: str) -> bool:
    """What ``ros2 node info`` lists; False while the node (or its publishers) is not discovered yet."""
    try:
        pubs = node.get_publisher_names_and_types_by_node(name, "/")
        node.get_subscriber_names_and_types_by_node(name, "/")
        node.get_service_names_and_types_by_node(name, "/")
        node.get_client_names_and_types_by_node(name, "/")
    except Exception:  # noqa: BLE001 - node not (yet) discovered: what ros2 node info reports
        return False
    return bool(pubs)


def run(seconds: float, every: float, kinds=KINDS, log=None) -> dict:
    """Start a new client process every ``every`` s for ``seconds`` s; wait for them all."""
    procs: list[subprocess.Popen] = []
    done: list[int] = []
    by_kind: dict[str, list[int]] = {k: [0, 0] for k in kinds}  # kind -> [started, answered]
    started = 0
    t0 = time.monotonic()
    next_t = t0
    try:
        while time.monotonic() - t0 < seconds:
            kind = kinds[started % len(kinds)]
            proc = subprocess.Popen([sys.executable, "-m", "cartpole_ros.tools.bench.churn", "client", kind],
                                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, start_new_session=True)
            proc.kind = kind
            by_kind[kind][0] += 1
            procs.append(proc)
            started += 1
            next_t += every
            time.sleep(max(0.0, next_t - time.monotonic()))
            for p in procs:
                if p.poll() is not None:
                    done.append(p.returncode)
                    by_kind[p.kind][1] += p.returncode == 0
            procs = [p for p in procs if p.returncode is None]
        deadline = time.monotonic() + FINISH_S
        for p in procs:
            try:
                done.append(p.wait(timeout=max(0.1, deadline - time.monotonic())))
                by_kind[p.kind][1] += p.returncode == 0
            except subprocess.TimeoutExpired:
                pass
    finally:
        stop_groups(procs, ((signal.SIGKILL, 5.0),), kill_leftovers=False)
        for p in procs:
            p.wait()
    return {"clients": started, "answered": done.count(0), "gave_up": len(done) - done.count(0),
            "unfinished": started - len(done), "seconds": seconds, "every_s": every,
            "by_kind": {k: {"started": v[0], "answered": v[1]} for k, v in by_kind.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cartpole_ros.tools.bench.churn", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("client")
    c.add_argument("kind", choices=KINDS)
    r = sub.add_parser("run")
    r.add_argument("--seconds", type=float, default=60.0)
    r.add_argument("--every", type=float, default=0.5)
    a = ap.parse_args(argv)
    if a.cmd == "client":
        return client(a.kind)
    print(json.dumps(run(a.seconds, a.every)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
