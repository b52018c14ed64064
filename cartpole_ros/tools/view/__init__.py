"""Seeing the rig: the live Foxglove view, the 3D scene, the URDF, the layout, animations.

``scene`` and ``urdf`` are the functional core (no rclpy); ``bridge`` is the ROS shell that
serves a running graph over the Foxglove WebSocket protocol (``cartpole view``,
``cartpole launch --view``); ``animate`` draws a bag as a GIF/MP4.
"""
