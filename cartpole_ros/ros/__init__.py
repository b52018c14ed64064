"""The ROS 2 shell: the three nodes and what they need from rclpy and DDS.

- ``nodes/``: plant, observer and controller nodes (thin shells over :mod:`cartpole_ros.core`)
- ``topics``: topic names, QoS and message fill/read helpers (the graph's interface)
- ``dds_transport``: the nodes' Fast DDS profile; ``graph_check``: second-graph detection
- ``internals``: every private rclpy/rosbags name the project uses; ``urdf``: /robot_description
"""
