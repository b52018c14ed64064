"""The executor and the spin loop of the node processes.

``rclpy.experimental.EventsExecutor`` by default, ``SingleThreadedExecutor``
with ``CARTPOLE_EXECUTOR=single`` or the ``executor`` parameter.  Always
``spin_once(timeout_sec=...)`` in a loop: in this rclpy build the
EventsExecutor's ``spin()`` without a timeout burns a core and runs nothing.
"""

from __future__ import annotations

EXECUTORS = ("events", "single")
EXECUTOR_ENV = "CARTPOLE_EXECUTOR"
SPIN_TIMEOUT_S = 0.05  # also how soon a signal is acted on (Python runs handlers between spins)


def make_executor(kind: str):
    if kind == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor

    return EventsExecutor()


def spin_nodes(nodes, guard: "cartpole_ros.ros.nodes.lifetime.ShutdownGuard | None" = None) -> None:
    """Spin ``nodes`` on one executor (the first node's ``executor`` parameter) until shutdown
    (``guard`` requested, or the context shut down by someone else)."""
    import rclpy

    executor = make_executor(nodes[0].params.get("executor", "events"))
    for node in nodes:
        executor.add_node(node)
    # Which class really spins the nodes (docs/interfaces.md, `executor`; test_nodes_lockstep checks it).
    nodes[0].get_logger().info(f"spinning on {type(executor).__module__}.{type(executor).__name__}")
    try:
        while rclpy.ok() and (guard is None or not guard.requested):
            try:
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            except Exception:  # noqa: BLE001 - judged below
                # A callback racing the shutdown (context gone under it, a publisher already
                # invalid) is dropped silently: that is the shutdown we asked for, not a
                # crash.  Anything while still running is.
                if rclpy.ok() and (guard is None or not guard.requested):
                    raise
                break
    finally:
        for node in nodes:
            try:
                executor.remove_node(node)
            except Exception:  # noqa: BLE001 - context already gone after a signal
                pass
