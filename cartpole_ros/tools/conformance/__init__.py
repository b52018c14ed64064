"""``cartpole conformance``: the checks a rig driver must pass (``checks``, pure) and the probe that
records a running driver over its topics (``probe``, rclpy)."""
