"""The launcher's error class, in a module of its own so that every launch module can raise it."""

from cartpole_ros.core.errors import CartpoleError


class LaunchError(CartpoleError):
    """A launch cannot be done as asked (bad option, missing file, a graph already running)."""
