"""One graph per rig: who else publishes a rig's topics (graph queries; rclpy imported on use).

The nodes call :func:`other_publishers` on their own output topics once a second and report a
second publisher as an ERROR on /diagnostics (cartpole_ros.ros.nodes.base).  A launcher calls
:func:`existing_publishers` before it starts a graph: "are these topics already published on
this domain, in this namespace?" -- and refuses with :func:`conflict_line` when they are.
"""

from __future__ import annotations

import os
import time

from cartpole_ros.ros import topics
from cartpole_ros.core.errors import CartpoleError

# The topics only one node of a rig publishes (a second publisher means a second graph).
OWNED_TOPICS = (topics.JOINT_STATES, topics.VOLTAGE_CMD, topics.STATE_ESTIMATE, topics.TRUE_STATE)
DISCOVERY_WAIT_S = 2.5  # discovery on localhost takes 0.5-2.5 s (docs/interfaces.md)


class GraphCheckError(CartpoleError):
    """The graph query itself failed (no rclpy, bad domain id, ...)."""


UNKNOWN = "_NODE_NAME_UNKNOWN_"  # rmw's name for an endpoint whose node is not discovered yet


def node_label(namespace: str, name: str) -> str:
    if name == UNKNOWN:
        return "a node not yet discovered by name"
    return f"{namespace.rstrip('/')}/{name}"


def other_publishers(infos, me: tuple[str, str], own: int = 1) -> list[str]:
    """Names of the publishing nodes in ``infos`` (rclpy TopicEndpointInfo list) other than ``me``.

    ``me`` = (namespace, name) publishes ``own`` of the endpoints itself; further endpoints with
    the same name belong to another node of the same name (a second rig started in the same
    namespace), reported as "another /plant_node".  Several publishers of one node count once.
    """
    out = []
    mine = 0
    for info in infos:
        key = (info.node_namespace, info.node_name)
        label = node_label(*key)
        if key == me:
            mine += 1
            if mine <= own:
                continue
            label = f"another {label}"
        if label not in out:
            out.append(label)
    return out


def existing_publishers(namespace: str = "/", topic_names=OWNED_TOPICS, wait_s: float = DISCOVERY_WAIT_S,
                        domain_id: int | None = None) -> dict[str, list[str]]:
    """{full topic name: [publishing nodes]} of the rig topics already published in ``namespace``.

    Joins the graph with its own short-lived node (its own rclpy context) and waits up to
    ``wait_s`` for discovery; returns as soon as a publisher is seen, else after ``wait_s``
    ({} = nobody).  ``domain_id``: default $ROS_DOMAIN_ID.  Sets nothing in the environment;
    ROS_AUTOMATIC_DISCOVERY_RANGE is the caller's (the launcher sets LOCALHOST).
    """
    try:
        import rclpy
        from rclpy.context import Context
    except ImportError as exc:  # pragma: no cover - rclpy is a dependency
        raise GraphCheckError(f"cannot query the ROS graph: {exc}") from None
    names = [topics.in_namespace(t, namespace) for t in topic_names]
    ctx = Context()
    kw = {"context": ctx, "args": []}
    if domain_id is None and os.environ.get("ROS_DOMAIN_ID", "").strip():
        domain_id = int(os.environ["ROS_DOMAIN_ID"])
    if domain_id is not None:
        kw["domain_id"] = int(domain_id)
    try:
        rclpy.init(**kw)
    except Exception as exc:  # noqa: BLE001 - RCLError
        raise GraphCheckError(f"cannot join the ROS graph (domain {domain_id}): {exc}") from None
    try:
        node = rclpy.create_node("cartpole_graph_check", context=ctx, start_parameter_services=False,
                                 enable_rosout=False)
        try:
            deadline = time.monotonic() + wait_s
            while True:
                found = {}
                for name in names:
                    pubs = other_publishers(node.get_publishers_info_by_topic(name), ("", ""))
                    if pubs:
                        found[name] = pubs
                named = all(node_label("", UNKNOWN) not in pubs for pubs in found.values())
                if (found and named) or time.monotonic() >= deadline + (1.0 if found else 0.0):
                    return found
                time.sleep(0.1)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def conflict_line(found: dict[str, list[str]], namespace: str = "/", domain_id: int | None = None) -> str | None:
    """One line for a launcher refusing to start, or None when ``found`` is empty.

    ``domain_id``: the domain that was checked (default $ROS_DOMAIN_ID, else 0)."""
    if not found:
        return None
    if domain_id is None:
        domain_id = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0"
    where = "the default namespace" if namespace.strip("/") == "" else f"namespace /{namespace.strip('/')}"
    topic, nodes = next(iter(found.items()))
    more = f" (and {len(found) - 1} more topic(s))" if len(found) > 1 else ""
    return (f"a rig graph is already running in {where} on ROS_DOMAIN_ID {domain_id}: "
            f"{topic} is published by {', '.join(nodes)}{more}; stop it or use another namespace or domain")
