"""The conformance suite's error (no rclpy)."""

from __future__ import annotations

from cartpole_ros.core.errors import CartpoleError


class ConformanceError(CartpoleError):
    """The suite cannot run against this driver (not found, two commanders, unusable declared parameters):
    the message names what is missing or wrong."""
