"""The launcher's graph client over real DDS: a reference step is not sent before the controller hears it.

The step's topic is volatile: a step published before the controller's subscription has matched
is lost, and the cart never goes to it (seen in a loaded suite run of test_graph_1khz).  Here the
"controller" joins well after the step is due, and must still receive it exactly once.
"""

from __future__ import annotations

import os

import pytest

from rosgraph import ros_env, unique_domain_id, wait_until

from cartpole_ros.orchestration.launch.client import GraphClient
from cartpole_ros.orchestration.launch.options import ReferenceStep

pytestmark = pytest.mark.slow


def test_a_step_due_before_the_controller_listens_reaches_it(monkeypatch):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    env = ros_env(unique_domain_id())
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    client = GraphClient(env, [ReferenceStep(value=0.3, at=0.0)], log=lambda line: None,
                         reference_listener="/controller_node")
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    plant = rclpy.create_node("plant_node", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(plant)
    late = None
    heard = []
    try:
        client.start()
        cmd = plant.create_publisher(JointState, "/cartpole/voltage_cmd", 10)
        meas = plant.create_publisher(JointState, "/cartpole/joint_states", 10)
        wait_until(lambda: cmd.get_subscription_count() and meas.get_subscription_count(), 30,
                   what="the client to match the plant's publishers")

        def sample(effort=None):
            msg = JointState()
            msg.header.stamp = plant.get_clock().now().to_msg()
            msg.position = [0.0, 0.0]
            if effort is not None:
                msg.effort = [effort]
            return msg

        cmd.publish(sample(0.0))  # the client's t0: the first command seen
        # the step is due (t >= 0) for 1 s of samples while no controller listens
        deadline = plant.get_clock().now().nanoseconds + 1_000_000_000
        while plant.get_clock().now().nanoseconds < deadline:
            meas.publish(sample())
            executor.spin_once(timeout_sec=0.01)
        assert client.now() is not None and client.now() > 0.5, client.now()
        assert client.published == [], client.published  # kept: nobody who must hear it is matched

        late = rclpy.create_node("controller_node", context=ctx)
        late.create_subscription(Float64, "/cartpole/reference", lambda m: heard.append(m.data), 10)
        executor.add_node(late)

        def progressed():
            meas.publish(sample())
            executor.spin_once(timeout_sec=0.02)
            return heard

        wait_until(progressed, 30, what="the late controller to receive the step")
        for _ in range(20):  # and only once
            progressed()
        assert heard == [0.3], heard
        assert [v for _t, v in client.published] == [0.3], client.published
    finally:
        client.stop()
        executor.shutdown()
        if late is not None:
            late.destroy_node()
        plant.destroy_node()
        ctx.try_shutdown()
