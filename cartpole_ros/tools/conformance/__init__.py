"""``cartpole conformance``: the checks a rig driver must pass (``checks``, pure) and the probe that
records a running driver over its topics (``probe``, rclpy).  Beside them, no rclpy: ``declared`` (the
driver's declared parameters), ``record`` (what the probe saw), ``pulses`` (the sign-convention
pulses) and ``errors`` (:class:`~cartpole_ros.tools.conformance.errors.ConformanceError`)."""
