"""cartpole_ros: a ROS 2 emulator of the cart-inverted-pendulum rig of the paper
"State-feedback control with a full-state estimator for a cart-inverted pendulum system".

The functional core (``rig``, ``model``, ``design``, ``observer``, ``controller``,
``plant``, ``simulate``) imports no rclpy; the nodes under ``cartpole_ros.nodes``
are thin ROS 2 shells around it.
"""

__version__ = "0.1.0"
