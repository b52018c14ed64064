"""Orchestration: starting, supervising, recording and replaying node graphs.

- ``launch/``: ``cartpole launch``, the plain-Python launcher and supervisor
- ``bag/``: rosbag2 record, play, read, analyse (``rosbags``)
- ``experiment``: a launch with recording, as the tools run it; ``process_group``, ``progress``
- ``procs``: what the kernel tells about processes (psutil, and by hand what it lacks)
"""
