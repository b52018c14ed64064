"""The design's defaults, in a module that imports nothing: the CLI parsers and rig selection use
them without importing python-control (~1 s), which :mod:`cartpole_ros.core.design` needs."""

DEFAULT_Q = (15.0, 1.0, 0.0, 0.0)  # LQR weights on x, theta, xdot, thetadot
DEFAULT_R = 1.0  # LQR weight on v_a^2
DEFAULT_OBSERVER_POLES = (-40.0, -41.0, -42.0, -43.0)  # continuous observer poles, rad/s (the paper's)
DEFAULT_RATE_HZ = 500.0  # loop rate of the discrete design, Hz
