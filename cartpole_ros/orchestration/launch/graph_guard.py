"""Refuse a second graph: before anything is started, are this launch's rig topics already published?

A second graph in the same domain and namespace would fight the first for the rig (issue 8).  The
check (:func:`refuse_second_graph`) joins the domain the nodes will join (the launch's env, not
this process's) with LOCALHOST discovery unless that env says otherwise, and asks only for the
topics the nodes started here publish and nobody else may (:func:`owned_topics`), so that
``--nodes observer,controller`` beside a plant started elsewhere (the rig's computer) is allowed.
The graph query itself is :mod:`cartpole_ros.ros.graph_check`'s.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterable, Iterator, Mapping

from cartpole_ros.orchestration.launch.options import NODES, LaunchError
from cartpole_ros.ros import graph_check, topics

DISCOVERY_RANGE_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
# How long the check for a graph already running waits for discovery when it finds nothing.
# Discovery on localhost took 0.1-0.5 s here unloaded; on the shared machine (load 10-15) a
# fresh participant saw a running plant's publishers after 0.2-3.1 s (often ~3 s: Fast DDS's
# participant announcement period), and with 1.5 s a second launch was not refused; a graph
# found later than this is still reported, by the nodes themselves (duplicate publisher = ERROR).
GRAPH_CHECK_WAIT_S = 3.5
# A shorter wait where the caller knows the domain is its own (the test suite: a fresh ROS_DOMAIN_ID
# per graph, where every launch would otherwise spend 3.5 s looking for nobody).
WAIT_ENV = "CARTPOLE_GRAPH_CHECK_WAIT_S"


def check_wait_s(env: Mapping[str, str]) -> float:
    """The check's wait (s): :data:`GRAPH_CHECK_WAIT_S`, or ``$CARTPOLE_GRAPH_CHECK_WAIT_S`` (>= 0)."""
    text = env.get(WAIT_ENV, "").strip()
    if not text:
        return GRAPH_CHECK_WAIT_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value >= 0 and value < 1e6):
        raise LaunchError(f"{WAIT_ENV}={text!r}: must be a number of seconds >= 0")
    return value
# The topics only one node of a rig publishes, by the node that publishes them: the check for a
# graph already running looks at the topics of the nodes started here only, so that
# `--nodes observer,controller` beside a plant started elsewhere (the rig's computer) is allowed.
OWNED_TOPICS_BY_NODE = {
    "plant": (topics.JOINT_STATES, topics.TRUE_STATE),
    "observer": (topics.STATE_ESTIMATE,),
    "controller": (topics.VOLTAGE_CMD,),
}


def owned_topics(nodes: Iterable[str]) -> tuple[str, ...]:
    """The rig topics (default names) the nodes ``nodes`` publish and nobody else may."""
    return tuple(t for n in NODES if n in set(nodes) for t in OWNED_TOPICS_BY_NODE[n])


@contextmanager
def discovery_range(value: str) -> Iterator[None]:
    """``ROS_AUTOMATIC_DISCOVERY_RANGE=value`` in this process's environment while the block runs,
    then as it was before (unset again if it was unset).

    Why the environment at all: rcl takes the discovery range from it once, when a context is
    initialised (rcl_init fills an unset ``automatic_discovery_range`` init option from
    ``ROS_AUTOMATIC_DISCOVERY_RANGE``; rcl's debug line "Automatic discovery range is ..." comes
    during ``rclpy.init``, none when a node is made), and rclpy offers no other way in: ``rclpy.init`` /
    ``Context.init`` take ``args`` and a ``domain_id``, and rclpy's InitOptions expose the domain
    id only, not rmw's discovery options; no ``--ros-args`` argument sets it either.  The check's
    context is made inside :func:`~cartpole_ros.ros.graph_check.existing_publishers`, so the value
    is set around that call only and put back as soon as it returns (or raises)."""
    previous = os.environ.get(DISCOVERY_RANGE_ENV)
    if previous == value:
        yield
        return
    os.environ[DISCOVERY_RANGE_ENV] = value
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(DISCOVERY_RANGE_ENV, None)
        else:
            os.environ[DISCOVERY_RANGE_ENV] = previous


def refuse_second_graph(nodes: Iterable[str], namespace: str, env: Mapping[str, str]) -> None:
    """LaunchError (one line) when the topics ``nodes`` own are already published in the domain of
    ``env`` and in ``namespace``."""
    # The domain the nodes will join (env), not this process's.
    domain = env.get("ROS_DOMAIN_ID", "").strip()
    domain_id = int(domain) if domain.isdigit() else 0
    with discovery_range(env[DISCOVERY_RANGE_ENV]):
        found = graph_check.existing_publishers(namespace or "/", topic_names=owned_topics(nodes),
                                                wait_s=check_wait_s(env), domain_id=domain_id)
    line = graph_check.conflict_line(found, namespace or "/", domain_id=domain_id)
    if line:
        raise LaunchError(line)
