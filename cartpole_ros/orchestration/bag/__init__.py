"""Bags: record, replay and read rosbag2 bags (on the ``rosbags`` library).

``reader``, ``recover``, ``mcap_scan``, ``series`` and ``metrics`` import no
rclpy; ``recorder`` and ``player`` are rclpy nodes.  See docs/bags.md.
"""
