"""``bag.common.tool_node``: the node that `cartpole record` and `cartpole play` run in.

What both tools rely on: the node is named ``PREFIX_PID`` (two tools on one graph never clash), and
the rclpy context is shut down when the block ends, also when it raises -- the recorder's error
handling closes the bag after it, with rclpy gone."""

from __future__ import annotations

import os

import pytest

from rosgraph import unique_domain_id

from cartpole_ros.orchestration.bag.common import tool_node


@pytest.fixture
def own_domain(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(unique_domain_id()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def test_the_node_is_named_for_the_tool_and_this_process(own_domain):
    with tool_node("cartpole_tooltest") as node:
        assert node.get_name() == f"cartpole_tooltest_{os.getpid()}"
        assert node.context.ok()
        context = node.context
    assert not context.ok()


def test_the_context_is_shut_down_when_the_block_raises(own_domain):
    seen = {}
    with pytest.raises(RuntimeError, match="the body failed"):
        with tool_node("cartpole_tooltest") as node:
            seen["context"] = node.context
            raise RuntimeError("the body failed")
    assert not seen["context"].ok()
